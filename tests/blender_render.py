"""Render a glTF plane in Blender (bpy, Cycles on the CPU) under the flash geometry of scenes/flash.xml.

Usage: python blender_render.py FILE.gltf RES SAMPLES OUT.json
Imports the glTF with Blender's own importer, adds the flash camera (0, 0, 4) with a horizontal field of view
of 53.13 degrees, a co-located point light of radiant intensity 16 pi W/sr (power 4 pi I), a black world,
renders it, then renders the same plane with a white Lambertian material (the light-unit calibration) and
writes {"version", "mean_rgb", "white_mean", ...} to OUT.json. Run in a child process (bpy is large, and it
pins its own numpy).
"""
import json
import math
import sys

import bpy
import numpy as np

gltf, res, samples, out = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), sys.argv[4]
bpy.ops.wm.read_factory_settings(use_empty=True)
bpy.ops.import_scene.gltf(filepath=gltf)
scene = bpy.context.scene
plane = [o for o in scene.objects if o.type == "MESH"][0]

cam_data = bpy.data.cameras.new("flash_camera")
cam_data.sensor_fit = "HORIZONTAL"
cam_data.angle = math.radians(53.13010235415598)
cam_data.clip_start, cam_data.clip_end = 0.01, 100.0
cam = bpy.data.objects.new("flash_camera", cam_data)
cam.location = (0.0, 0.0, 4.0)                 # Blender cameras look down their local -z: straight at the plane
scene.collection.objects.link(cam)
scene.camera = cam

light_data = bpy.data.lights.new("flash", type="POINT")
light_data.energy = 4 * math.pi * 16 * math.pi  # power of an isotropic 16 pi W/sr point light
light_data.shadow_soft_size = 0.0
if hasattr(light_data, "use_soft_falloff"):
    light_data.use_soft_falloff = False
light = bpy.data.objects.new("flash", light_data)
light.location = (0.0, 0.0, 4.0)
scene.collection.objects.link(light)

world = bpy.data.worlds.new("black")
world.use_nodes = True
world.node_tree.nodes["Background"].inputs["Color"].default_value = (0, 0, 0, 1)
scene.world = world

scene.render.engine = "CYCLES"
scene.cycles.device = "CPU"
scene.cycles.samples = samples
scene.cycles.use_denoising = False
scene.cycles.max_bounces = 0
scene.cycles.seed = 0
scene.render.resolution_x = scene.render.resolution_y = res
scene.render.resolution_percentage = 100
scene.render.filter_size = 0.01
scene.render.threads_mode = "FIXED"
scene.render.threads = 2
scene.view_settings.view_transform = "Standard"
scene.view_settings.look = "None"
scene.view_settings.exposure = 0.0
scene.view_settings.gamma = 1.0
scene.render.image_settings.file_format = "OPEN_EXR"
scene.render.image_settings.color_depth = "32"


def render(path):
    scene.render.filepath = path
    bpy.ops.render.render(write_still=True)
    img = bpy.data.images.load(path)
    px = np.array(img.pixels[:], dtype=np.float64).reshape(img.size[1], img.size[0], img.channels)
    bpy.data.images.remove(img)
    return px[::-1, :, :3]                     # Blender stores rows bottom-up


img = render(out + ".material.exr")
white = bpy.data.materials.new("white_lambert")
white.use_nodes = True
bsdf = white.node_tree.nodes["Principled BSDF"]
bsdf.inputs["Base Color"].default_value = (1, 1, 1, 1)
bsdf.inputs["Roughness"].default_value = 1.0
bsdf.inputs["Metallic"].default_value = 0.0
key = "Specular IOR Level" if "Specular IOR Level" in bsdf.inputs else "Specular"
bsdf.inputs[key].default_value = 0.0
plane.data.materials.clear()
plane.data.materials.append(white)
ref = render(out + ".white.exr")
m = img.reshape(-1, 3).mean(0)
with open(out, "w") as f:
    json.dump({"version": bpy.app.version_string, "mean_rgb": m.tolist(), "white_mean": float(ref.mean()),
               "centre": img[res // 2 - 2:res // 2 + 2, res // 2 - 2:res // 2 + 2].reshape(-1, 3).mean(0).tolist(),
               "quadrants": [img[:res // 2, :res // 2].mean(), img[:res // 2, res // 2:].mean(),
                             img[res // 2:, :res // 2].mean(), img[res // 2:, res // 2:].mean()],
               "res": res, "samples": samples}, f)
