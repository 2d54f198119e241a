<?xml version="1.0" encoding="utf-8"?>
<!-- The paper's flash: a point light co-located with the camera at (0, 0, 4), radiant intensity 16*pi W/sr
     per channel (a white Lambertian centre pixel renders as its albedo). -->
<scene version="3.0.0">
    <emitter type="point" id="light">
        <point name="position" x="0" y="0" z="4"/>
        <rgb name="intensity" value="50.26548245743669"/>
    </emitter>
</scene>
