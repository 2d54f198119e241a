<?xml version="1.0" encoding="utf-8"?>
<!-- The flash-photo scene of the paper: a square sample plane of side 4 at z = 0 (a "rectangle" scaled by 2),
     a perspective camera at (0, 0, 4) looking at the origin whose frame exactly covers the plane
     (fov = 2*atan(2/4) = 53.130102354 degrees along x), a point light co-located with the camera (16*pi W/sr),
     box pixel filter, linear RGB film.

     Parameters (override with mi.load_file(path, name=value), "mitsuba -Dname=value", or tilegen options):
       res         film width = height in pixels
       spp         samples per pixel
       integrator  direct | prb | path (the Python renderer passes its own integrator object instead)
       bsdf        lambert_ggx | principled | roughconductor   (file bsdfs/$bsdf.xml)
       light       point | moved | area | envmap               (file lights/$light.xml)
       tile        repeats of the material across the plane (texture UV scale)
       wrap        texture wrap mode: clamp (single tile, no edge blending) | repeat (tiling)
       filter      texture filter: bilinear | nearest
       texdir      folder of the float EXR placeholder textures (replaced at run time by torch tensors)
       envmap      latitude-longitude EXR used by lights/envmap.xml
     Texture names the renderer fills are documented in docs/scenes.md. -->
<scene version="3.0.0">
    <default name="res" value="256"/>
    <default name="spp" value="16"/>
    <default name="integrator" value="direct"/>
    <default name="bsdf" value="lambert_ggx"/>
    <default name="light" value="point"/>
    <default name="tile" value="1"/>
    <default name="wrap" value="clamp"/>
    <default name="filter" value="bilinear"/>
    <default name="texdir" value="textures"/>
    <default name="envmap" value="textures/sky.exr"/>

    <integrator type="$integrator"/>

    <sensor type="perspective" id="camera">
        <float name="fov" value="53.13010235415598"/>
        <string name="fov_axis" value="x"/>
        <float name="near_clip" value="0.01"/>
        <float name="far_clip" value="100"/>
        <transform name="to_world">
            <lookat origin="0, 0, 4" target="0, 0, 0" up="0, 1, 0"/>
        </transform>
        <sampler type="independent">
            <integer name="sample_count" value="$spp"/>
        </sampler>
        <film type="hdrfilm" id="film">
            <integer name="width" value="$res"/>
            <integer name="height" value="$res"/>
            <string name="pixel_format" value="rgb"/>
            <rfilter type="box"/>
        </film>
    </sensor>

    <include filename="bsdfs/$bsdf.xml"/>

    <shape type="rectangle" id="sample">
        <transform name="to_world">
            <scale value="2"/>
        </transform>
        <ref id="material"/>
    </shape>

    <include filename="lights/$light.xml"/>
</scene>
