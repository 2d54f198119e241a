<?xml version="1.0" encoding="utf-8"?>
<!-- lambert_ggx: tilegen_mi's registered BSDF, the built-in flash model exactly
     (Lambert (1-metallic)*albedo/pi + GGX, alpha = roughness^2, Smith-GGX G, Schlick F0 = lerp(0.04, albedo, metallic)).
     Included by flash.xml / preview.xml through bsdf="lambert_ggx". Needs `import tilegen_mi` (registers the plugin). -->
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
        <bsdf type="lambert_ggx">
            <texture type="bitmap" name="albedo">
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
        </bsdf>
    </bsdf>
</scene>
