"""Cloud shadows on the scene against Cycles (docs/benchmarks.md "Cloud shadows").

A cube cloud over a white diffuse ground plane, lit by one oblique sun, no world. Ours:
``api.render_frame(with_scene=True)`` with the scene (the plane) rendered by Cycles and the
sun's light on it scaled by the shadow pass's transmittance (a second render without the sun).
Truth: Cycles 4.5 rendering the cloud's particles voxelised (core/voxelize, as Bake to Volume)
over the same plane (``cycles_reference.volume_scene`` with ``ground_plane``). Compared: the
plane's pixels in the cloud's shadow that are not seen through the cloud.

    .venv-4.5/bin/python -c "from bench.as_package import run; run('cloud_shadows')" [--store]

``--store`` writes tests/data/shadow_cycles.npz (the Cycles image and the shot), which
tests/test_cloud_shadows.py compares against. ``--cost ENGINE SIZE`` (e.g. ``BLENDER_EEVEE_NEXT
128``) times the shadows' share of a frame instead.
"""

import argparse
import json
import os
import tempfile
import time

import bpy
import numpy as np

from .. import api, register, unregister
from ..gpu_start import ensure_gpu
from . import cycles_reference

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
STORED = os.path.join(REPO, "tests", "data", "shadow_cycles.npz")
SHOT = {
    "camera": {"location": [1.0, -9.0, 7.0], "target": [1.4, 0.0, -1.0], "lens": 40.0, "sensor": 36.0,
               "clip_start": 0.1, "clip_end": 100.0, "width": 64, "height": 64},
    "sun": {"direction": [0.8, 0.0, -0.6], "strength": 3.0},
    "ground_plane": {"height": -1.6, "size": 16.0},
    "cloud": {"density": 0.05},
    "voxel_size": 0.04,
    "samples": 64,
}
# Masks of the comparison: a pixel is seen through the cloud above this alpha, in its shadow
# below this transmittance.
CLOUD_ALPHA = 0.01
SHADOWED = 0.95


def product_scene(shot=SHOT, samples=16):
    """The shot in the current file (the add-on registered): the cloud "Cloud" (a 2 m cube at
    the origin), camera, sun and plane; the scene rendered by Cycles with pixel-centre rays, as
    the truth is. Returns the scene."""
    scene = bpy.context.scene
    scene.world = None
    scene.render.engine = "CYCLES"
    scene.cycles.device = "CPU"
    scene.cycles.samples = int(samples)
    scene.cycles.seed = 0
    scene.cycles.use_denoising = False
    scene.cycles.use_adaptive_sampling = False
    scene.cycles.filter_width = 0.01
    scene.render.film_transparent = True
    cycles_reference.add_camera(scene, shot["camera"])
    cycles_reference.add_sun(scene, shot["sun"]["direction"], shot["sun"]["strength"])
    cycles_reference.add_ground_plane(scene, shot["ground_plane"]["height"], shot["ground_plane"]["size"])
    bpy.ops.mesh.primitive_cube_add(size=2.0)
    cloud = bpy.context.active_object
    cloud.name = "Cloud"
    api.create_cloud(cloud, source="VOLUME", **shot["cloud"])
    bpy.context.view_layer.update()
    return scene


def render_ours(scene, antialias=1):
    """(composite, info) of render_frame(with_scene=True) at the scene's size."""
    return api.render_frame(scene, with_scene=True, antialias=antialias)


def cycles_truth(shot=SHOT, work=None):
    """The Cycles image (H, W, 4) of the cloud "Cloud" of the current file over the plane, and
    its seconds: its particles voxelised, rendered by Blender 4.5 in a separate process."""
    particles = api.expand_particles(bpy.data.objects["Cloud"])
    grid, origin = cycles_reference.voxelise(particles["positions"], particles["radii"], particles["densities"],
                                             shot["voxel_size"])
    work = work or tempfile.mkdtemp(prefix="cloud_shadows_")
    vdb = os.path.join(work, "cloud.vdb")
    cycles_reference.write_vdb(vdb, grid, origin, shot["voxel_size"])
    cloud = bpy.data.objects["Cloud"].impostor_cloud
    job = {"vdb": vdb, "camera": shot["camera"], "albedo": list(cloud.albedo), "anisotropy": float(cloud.anisotropy),
           "lights": [{"direction": shot["sun"]["direction"], "strength": shot["sun"]["strength"]}],
           "ground_plane": shot["ground_plane"],
           "renders": [{"samples": shot["samples"], "seed": 1, "exr": os.path.join(work, "cycles.exr")}]}
    result = cycles_reference.run_cycles_jobs([job], os.path.join(work, "jobs.json"))
    return cycles_reference.read_exr(job["renders"][0]["exr"]), result["renders"][0]["seconds"]


def shadow_errors(ours, info, truth):
    """Dict of the comparison on the plane's shadowed pixels not seen through the cloud:
    ``pixels``, ``mean_rel`` (mean |ours - truth| / truth), ``ratio_of_means`` - 1, ``max_rel``,
    and ``unshadowed_mean_rel`` (the plane's lit pixels: the scene render's own agreement)."""
    transmittance = next(iter(info["shadows"].values())) if info["shadows"] else np.ones(ours.shape[:2])
    plane = np.isfinite(info["scene_depth"]) & (info["cloud"][..., 3] < CLOUD_ALPHA)
    shadowed = plane & (transmittance < SHADOWED)
    lit = plane & (transmittance >= 1.0 - 1e-4)
    ours_l, truth_l = ours[..., :3].mean(axis=2), truth[..., :3].mean(axis=2)
    rel = np.abs(ours_l - truth_l) / np.maximum(truth_l, 1e-6)
    return {"pixels": int(shadowed.sum()), "lit_pixels": int(lit.sum()),
            "mean_rel": float(rel[shadowed].mean()) if shadowed.any() else float("nan"),
            "max_rel": float(rel[shadowed].max()) if shadowed.any() else float("nan"),
            "ratio_of_means": float(ours_l[shadowed].mean() / truth_l[shadowed].mean() - 1.0) if shadowed.any()
            else float("nan"),
            "unshadowed_mean_rel": float(rel[lit].mean()) if lit.any() else float("nan"),
            "transmittance_range": [float(transmittance[shadowed].min()), float(transmittance[shadowed].max())]
            if shadowed.any() else []}


def cost(engine, size, frames=3):
    """Median ms per part of render_frame(with_scene=True) for the shot at ``size`` x ``size``
    rendered by ``engine`` (the default anti-aliasing), and the shadows' share of the frame:
    the test and pass (``shadow``) and the second render (``shadow_render``)."""
    scene = product_scene(samples=16)
    scene.render.engine = engine
    scene.render.resolution_x = scene.render.resolution_y = int(size)
    runs = []
    for _ in range(frames + 1):   # the first compiles shaders
        start = time.perf_counter()
        _, info = api.render_frame(scene, with_scene=True)
        runs.append({**info["timings"], "total": (time.perf_counter() - start) * 1e3})
    median = {key: float(np.median([run[key] for run in runs[1:]])) for key in runs[1]}
    return {"engine": engine, "size": int(size), "shadow_renders": info["counters"]["shadow_renders"],
            "ms": median, "shadow_share": (median["shadow"] + median["shadow_render"]) / median["total"],
            "second_render_over_first": median["shadow_render"] / median["scene_render"]}


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--store", action="store_true", help="write tests/data/shadow_cycles.npz")
    parser.add_argument("--cost", nargs=2, metavar=("ENGINE", "SIZE"),
                        help="only the cost of the shadows with this scene engine at SIZE x SIZE")
    args = parser.parse_args(argv)
    ensure_gpu()
    bpy.ops.wm.read_factory_settings(use_empty=True)
    register()
    if args.cost:
        try:
            print(json.dumps({"blender": bpy.app.version_string, **cost(args.cost[0], int(args.cost[1]))}, indent=1))
        finally:
            unregister()
        return
    try:
        scene = product_scene()
        truth, cycles_s = cycles_truth()
        timings = []
        for _ in range(3):
            start = time.perf_counter()
            ours, info = render_ours(scene)
            timings.append({**info["timings"], "total": (time.perf_counter() - start) * 1e3})
        report = {"blender": bpy.app.version_string, "cycles_seconds": cycles_s, **shadow_errors(ours, info, truth),
                  "counters": {k: info["counters"][k] for k in ("shadows", "shadow_renders")},
                  "timings_ms": {k: float(np.median([t[k] for t in timings])) for k in timings[0]}}
        print(json.dumps(report, indent=1))
        if args.store:
            os.makedirs(os.path.dirname(STORED), exist_ok=True)
            np.savez_compressed(STORED, cycles=truth.astype(np.float32), shot=json.dumps(SHOT),
                                report=json.dumps(report))
            print("stored", STORED)
    finally:
        unregister()


if __name__ == "__main__":
    main()
