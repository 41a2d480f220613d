"""Small images of each look preset (core/looks.py) for the README, optionally with Cycles beside it.

    .venv-5.3/bin/python scripts/look_images.py [--output docs/images] [--size 160x120] [--cycles]
        [--samples 64] [--bounces 0] [--looks CUMULUS FOG_BANK ...]

Each look is applied to the same cloud (a flattened sphere filled with blocks), lit by one sun
and seen by one camera, rendered by the add-on and written as DIR/looks_<name>.png over a sky
colour. ``--cycles`` also renders the same medium (the particles voxelised, bench/cycles_reference.py)
in Cycles 4.5 (the .venv-4.5 Python, about a minute a look on 2 cores) and puts it on the right
of the add-on's image; the script prints both images' mean alpha and colour over the cloud and
the add-on's errors against Cycles (bench/metrics.image_errors).
"""

import argparse
import importlib
import os
import sys
import tempfile
import time

import bpy
import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import render_animation  # noqa: E402  (the package loading)

# The shot of every look: a camera in front, slightly above, a sun from the upper left and front.
CAMERA = {"location": [0.0, -8.0, 1.2], "target": [0.0, 0.0, 0.0], "lens": 50.0, "sensor": 36.0,
          "clip_start": 0.1, "clip_end": 100.0}
SUN_DIRECTION = (0.7, 0.35, -0.6)      # the light travels along this (from the camera's upper left)
SUN_STRENGTH = 10.0
SKY = (0.22, 0.36, 0.65)               # linear background of the PNGs
CLOUD_SCALE = (1.6, 1.0, 0.8)          # the flattened sphere's half axes
BLOCK_RADIUS = 0.35


def cloud_scene(api, cycles_reference, width, height):
    """A fresh file with the camera, the sun and the cloud object (a cloud of default look)."""
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    cycles_reference.add_camera(scene, {**CAMERA, "width": width, "height": height})
    cycles_reference.add_sun(scene, SUN_DIRECTION, SUN_STRENGTH)
    scene.view_settings.view_transform = "Standard"   # as bench/cycles_reference.volume_scene
    bpy.ops.mesh.primitive_uv_sphere_add(radius=1.0, segments=24, ring_count=12)
    obj = bpy.context.object
    obj.name = "Cloud"
    obj.scale = CLOUD_SCALE
    api.create_cloud(obj, allow_large=True, block_radius=BLOCK_RADIUS, particle_radius=0.24 * BLOCK_RADIUS)
    return scene, obj


def cycles_job(api, cycles_reference, obj, look, folder, width, height, samples, bounces):
    """The Cycles job (bench/cycles_reference.render_jobs) of ``obj``'s particles with ``look``."""
    particles = api.expand_particles(obj)
    voxel = max(0.5 * float(np.min(particles["radii"])), 0.02)
    grid, origin = cycles_reference.voxelise(particles["positions"], particles["radii"], particles["densities"],
                                             voxel)
    vdb = os.path.join(folder, f"{look}.vdb")
    cycles_reference.write_vdb(vdb, grid, origin, voxel)
    settings = obj.impostor_cloud
    direction = np.asarray(SUN_DIRECTION) / np.linalg.norm(SUN_DIRECTION)
    return {"vdb": vdb, "camera": {**CAMERA, "width": width, "height": height},
            "lights": [{"direction": list(direction), "strength": SUN_STRENGTH}],
            "albedo": list(settings.albedo), "anisotropy": settings.anisotropy,
            "renders": [{"samples": samples, "seed": 0, "volume_bounces": bounces,
                         "exr": os.path.join(folder, f"{look}.exr")}]}


def over_sky(image):
    """Premultiplied ``image`` over the sky colour (opaque)."""
    sky = np.array([*SKY, 1.0], dtype=np.float32)
    return image + (1.0 - image[..., 3:4]) * sky


def describe(tag, image):
    """Mean alpha and unpremultiplied colour where the cloud is (alpha over 0.02)."""
    covered = image[..., 3] > 0.02
    alpha = image[..., 3][covered]
    colour = (image[..., :3][covered] / alpha[:, None]).mean(axis=0)
    return f"{tag}: covered {covered.mean():.2f}, mean alpha {alpha.mean():.2f}, colour {np.round(colour, 2)}"


def main():
    parser = argparse.ArgumentParser(description="Render a small image of each look preset.")
    parser.add_argument("--output", default="docs/images")
    parser.add_argument("--size", default="160x120", help="WIDTHxHEIGHT of each image")
    parser.add_argument("--cycles", action="store_true", help="render Cycles 4.5 beside each (slow)")
    parser.add_argument("--samples", type=int, default=64)
    parser.add_argument("--bounces", type=int, default=0, help="Cycles volume bounces (0: single scattering)")
    parser.add_argument("--looks", nargs="*", default=None)
    arguments = parser.parse_args()
    width, height = (int(part) for part in arguments.size.lower().split("x"))
    package = render_animation.load_package().__name__
    importlib.import_module(package + ".gpu_start").ensure_gpu()
    api = importlib.import_module(package + ".api")
    looks = importlib.import_module(package + ".core.looks")
    compositing = importlib.import_module(package + ".compositing")
    cycles_reference = importlib.import_module(package + ".bench.cycles_reference")
    metrics = importlib.import_module(package + ".bench.metrics")
    names = arguments.looks or list(looks.LOOKS)
    os.makedirs(arguments.output, exist_ok=True)
    work = tempfile.mkdtemp(prefix="look_images_")
    images, jobs = {}, []
    for name in names:
        started = time.perf_counter()
        scene, obj = cloud_scene(api, cycles_reference, width, height)
        api.apply_look(obj, name)
        images[name], _ = api.render_frame(scene, width=width, height=height, allow_large=True)
        print(f"{name}: rendered in {time.perf_counter() - started:.1f} s; " + describe("ours", images[name]),
              flush=True)
        if arguments.cycles:
            jobs.append(cycles_job(api, cycles_reference, obj, name, work, width, height, arguments.samples,
                                   arguments.bounces))
    if jobs:
        started = time.perf_counter()
        cycles_reference.run_cycles_jobs(jobs, os.path.join(work, "jobs.json"))
        print(f"Cycles: {len(jobs)} renders in {time.perf_counter() - started:.0f} s", flush=True)
    for index, name in enumerate(names):
        tiles = [images[name]]
        if jobs:
            truth = cycles_reference.read_exr(jobs[index]["renders"][0]["exr"])
            errors = metrics.image_errors(images[name], truth)
            print(f"{name}: " + describe("Cycles", truth) + f"; ours against it: relative RMSE "
                  f"{errors['rel_rmse_covered']:.3f} (covered pixels), alpha RMSE {errors['alpha_rmse']:.3f}",
                  flush=True)
            tiles.append(truth)
        path = os.path.join(arguments.output, f"looks_{name.lower()}.png")
        compositing.write_png(path, np.concatenate([over_sky(tile) for tile in tiles], axis=1), scene)
        print(f"wrote {path}", flush=True)


if __name__ == "__main__":
    main()
    sys.stdout.flush()
    os._exit(0)   # the bpy wheel can hang in its own teardown at interpreter exit
