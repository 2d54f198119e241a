<?xml version="1.0" encoding="utf-8"?>
<!-- principled: Mitsuba's Disney-style BSDF with textured base colour, roughness and metallic
     (alpha = max(0.001, roughness^2); Burley diffuse; specular 0.5 = IOR 1.5, F0 = 0.04).
     In the co-located flash geometry it equals lambert_ggx up to the Burley retro-reflection term. -->
<scene version="3.0.0">
    <!-- Tangent-space normals from the torch height->normal (OpenGL: +x right, +y up), encoded n/2 + 1/2. -->
    <bsdf type="normalmap" id="material">
        <boolean name="use_shadowing_function" value="false"/>
        <texture type="bitmap" name="normalmap">
            <string name="filename" value="$texdir/normal.exr"/>
            <boolean name="raw" value="true"/>
            <string name="filter_type" value="$filter"/>
            <string name="wrap_mode" value="$wrap"/>
            <transform name="to_uv">
                <scale x="1" y="-1"/>
                <translate x="0" y="1"/>
                <scale x="$tile" y="$tile"/>
            </transform>
        </texture>
        <bsdf type="principled">
            <texture type="bitmap" name="base_color">
                <string name="filename" value="$texdir/albedo.exr"/>
                <boolean name="raw" value="true"/>
                <string name="filter_type" value="$filter"/>
                <string name="wrap_mode" value="$wrap"/>
                <transform name="to_uv">
                    <scale x="1" y="-1"/>
                    <translate x="0" y="1"/>
                    <scale x="$tile" y="$tile"/>
                </transform>
            </texture>
            <texture type="bitmap" name="roughness">
                <string name="filename" value="$texdir/roughness.exr"/>
                <boolean name="raw" value="true"/>
                <string name="filter_type" value="$filter"/>
                <string name="wrap_mode" value="$wrap"/>
                <transform name="to_uv">
                    <scale x="1" y="-1"/>
                    <translate x="0" y="1"/>
                    <scale x="$tile" y="$tile"/>
                </transform>
            </texture>
            <texture type="bitmap" name="metallic">
                <string name="filename" value="$texdir/metallic.exr"/>
                <boolean name="raw" value="true"/>
                <string name="filter_type" value="$filter"/>
                <string name="wrap_mode" value="$wrap"/>
                <transform name="to_uv">
                    <scale x="1" y="-1"/>
                    <translate x="0" y="1"/>
                    <scale x="$tile" y="$tile"/>
                </transform>
            </texture>
            <float name="specular" value="0.5"/>
        </bsdf>
    </bsdf>
</scene>
