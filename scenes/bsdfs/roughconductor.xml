<?xml version="1.0" encoding="utf-8"?>
<!-- roughconductor: GGX metal, specular_reflectance = albedo (Schlick-free, F = albedo, material="none"),
     alpha textured with roughness^2 (the renderer fills the "alpha" texture with roughness**2, not roughness).
     The metallic map is ignored: this model is 100% metal. -->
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
        <bsdf type="roughconductor">
            <string name="distribution" value="ggx"/>
            <string name="material" value="none"/>
            <boolean name="sample_visible" value="true"/>
            <texture type="bitmap" name="specular_reflectance">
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
            <texture type="bitmap" name="alpha">
                <string name="filename" value="$texdir/alpha.exr"/>
                <boolean name="raw" value="true"/>
                <string name="filter_type" value="$filter"/>
                <string name="wrap_mode" value="$wrap"/>
                <transform name="to_uv">
                    <scale x="1" y="-1"/>
                    <translate x="0" y="1"/>
                    <scale x="$tile" y="$tile"/>
                </transform>
            </texture>
        </bsdf>
    </bsdf>
</scene>
