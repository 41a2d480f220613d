"""A slider drag as a user makes it: 20 steps of one cloud setting through its property, each
followed by ``api.render_frame`` at 128 x 128, on a mesh-filled ellipsoid of about 8800 particles
(43 blocks of 200). Prints the whole drag's time, the median per step (property update + frame)
and of the ``blocks`` time (scene data), and which passes ran on the last step. Under a minute on
2 cores; the machine is shared, so compare drags run side by side.

    .venv-5.3/bin/python bench/settings_drag.py [albedo|density|anisotropy|swirl_speed|still]

Measured on bpy 5.3.1, llvmpipe, 2 shared cores, three rounds run side by side with the code
before the settings table (commit 703ada4), whole drag in ms (median ``blocks`` ms per step):

    drag       before                                  after
    still      2385 2901 2155   (1.0 1.0 0.8)          2294 2372 2141   (0.9 0.9 1.1)
    albedo     2273 2420 2960   (9.5 9.9 13.9)         2603 2468 2130   (1.5 1.0 1.1)
    density    5116 5812 5909   (8.9 9.5 10.7)         3169 2853 2774   (1.3 1.1 1.1)

An albedo step now costs a still frame (the gather, which dominates on llvmpipe, runs either
way); a density step no longer renders impostors, only the light slices.
"""

if __name__ == "__main__" and not __package__:
    # Run as a script: as a module of the package, so its relative imports work (as_package.py).
    import as_package
    as_package.run("settings_drag")
    raise SystemExit(0)

import math
import sys
import time

import bpy
import numpy as np

from .. import api, register, unregister

STEPS = 20
# The value of step i of each drag (a real drag: every step a new value).
DRAGS = {
    "albedo": lambda i: (0.5 + 0.02 * i, 0.7, 0.9),
    "density": lambda i: 2.0 + 0.1 * i,
    "anisotropy": lambda i: 0.02 * i,
    "swirl_speed": lambda i: 0.05 * i,
    "still": None,
}


def ellipsoid_cloud():
    """An ellipsoid (UV sphere scaled 2 x 1.2 x 1) filled with 43 blocks of 200 particles (8600)."""
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    bpy.ops.mesh.primitive_uv_sphere_add(radius=1.0, segments=24, ring_count=12)
    obj = bpy.context.object
    obj.scale = (2.0, 1.2, 1.0)
    bpy.ops.object.camera_add(location=(0.0, -8.0, 0.0), rotation=(math.pi / 2, 0.0, 0.0))
    scene.camera = bpy.context.object
    bpy.ops.object.light_add(type="SUN", rotation=(0.5, 0.3, 0.0))
    bpy.context.object.data.energy = 3.0
    api.create_cloud(obj, block_radius=0.62, particles_per_block=200)
    return scene, obj


def drag(name):
    scene, obj = ellipsoid_cloud()
    api.render_frame(scene, width=128, height=128)   # the still frame the drag starts from
    step_ms, blocks_ms = [], []
    for i in range(STEPS):
        start = time.perf_counter()
        if DRAGS[name] is not None:
            setattr(obj.impostor_cloud, name, DRAGS[name](i))
        image, info = api.render_frame(scene, width=128, height=128)
        step_ms.append((time.perf_counter() - start) * 1e3)
        blocks_ms.append(info["timings"]["blocks"])
    assert np.all(np.isfinite(image))
    counters = info["counters"]
    print(f"{name}: {info['particles']} particles, {STEPS} steps: {np.sum(step_ms):.0f} ms in all, median "
          f"{np.median(step_ms):.1f} ms per step (blocks {np.median(blocks_ms):.1f} ms); "
          f"last step impostor {counters['impostor']}, "
          f"light {counters['light']}", flush=True)


if __name__ == "__main__":
    register()
    try:
        for name in sys.argv[1:] or ["still", "albedo"]:
            drag(name)
    finally:
        unregister()
