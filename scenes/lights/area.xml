<?xml version="1.0" encoding="utf-8"?>
<!-- A small soft box just behind the camera: a 0.2 x 0.2 emitting rectangle at z = 4.01 facing down,
     radiance 16*pi / 0.04, i.e. the same on-axis intensity (16*pi W/sr) as the point flash. -->
<scene version="3.0.0">
    <shape type="rectangle" id="light_shape">
        <transform name="to_world">
            <scale value="0.1"/>
            <rotate x="1" angle="180"/>
            <translate z="4.01"/>
        </transform>
        <emitter type="area" id="light">
            <rgb name="radiance" value="1256.6370614359173"/>
        </emitter>
    </shape>
</scene>
