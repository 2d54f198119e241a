<?xml version="1.0" encoding="utf-8"?>
<!-- A flash moved off the camera axis: point light at (1, 1, 4), intensity 16*pi W/sr
     (built-in equivalent: render_flash(..., light_pos=(1, 1, 4))). -->
<scene version="3.0.0">
    <emitter type="point" id="light">
        <point name="position" x="1" y="1" z="4"/>
        <rgb name="intensity" value="50.26548245743669"/>
    </emitter>
</scene>
