<?xml version="1.0" encoding="utf-8"?>
<!-- Environment lighting: a latitude-longitude HDR image ($envmap; tilegen_mi writes a procedural sky into its
     cache directory and passes its path), rotated so the map's zenith (+y) points along the plane normal (+z).
     The procedural sky is normalised so that a white Lambertian plane renders as 1. -->
<scene version="3.0.0">
    <emitter type="envmap" id="light">
        <string name="filename" value="$envmap"/>
        <float name="scale" value="1"/>
        <transform name="to_world">
            <rotate x="1" angle="90"/>
        </transform>
    </emitter>
</scene>
