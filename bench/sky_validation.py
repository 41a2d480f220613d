"""World light (core/sky.py) against Cycles 4.5: a uniform world and no sun, and sun + world, on
the benchmark's clouds at 64x64, single scattering (volume bounces 0). Fits the sky lights'
optical depth scale k on the continuous reference extended with the sky model (the sparse and
dense clouds), reports the GPU image's errors at that k (and the held-out forward cloud), the
frame-time ratio of sun + world to sun alone, and writes the Cycles results the tests keep
(tests/data/sky_<case>.npz, with this script's settings).

    .venv-5.3/bin/python bench/sky_validation.py [--work DIR] [--samples 256] [--store]
"""

if __name__ == "__main__" and not __package__:
    # Run as a script: as a module of the package, so its relative imports work (as_package.py).
    import as_package
    as_package.run("sky_validation")
    raise SystemExit(0)

import argparse
import json
import os
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from ..core.particles import expand_particles
from ..core.reference_continuous import render_continuous
from ..core.sky import SKY_OPTICAL_DEPTH_SCALE, sky_lights
from ..gpu_shaders.renderer import CloudRenderer
from ..gpu_start import ensure_gpu
from . import configs, cycles_reference, metrics
from .run import shot_view

REPO = Path(__file__).resolve().parent.parent
DATA = REPO / "tests" / "data"
SHOT = configs.Shot(64, 64)
VOXEL_SIZE = 0.01                       # as the quick plan's Cycles grid
WORLD_COLOUR = (0.25, 0.3, 0.4)         # about the sun's in-scattering (3 / (4 pi)) per unit
FIT_CASES = (configs.SPARSE, configs.DENSE)
HELD_OUT = (configs.FORWARD,)
SCALES = (1.0, 1.25, 1.5, 1.75, 2.0, 2.5)
SETTINGS = replace(configs.QUICK.render, slices=32)


def shot_of(case):
    return configs.backlit(SHOT) if case.anisotropy > 0.5 else SHOT


def cycles_images(cases, work, samples):
    """{(case name, "world" | "sun_world"): (mean of 2 seeds, seed noise relative)}."""
    jobs = []
    for case in cases:
        particles = expand_particles(configs.cloud_blocks(case))
        grid, origin = cycles_reference.voxelise(particles["positions"], particles["radii"],
                                                 particles["densities"], VOXEL_SIZE)
        vdb = work / f"sky_{case.name}.vdb"
        cycles_reference.write_vdb(vdb, grid, origin, VOXEL_SIZE)
        shot = shot_of(case)
        for tag, lights in (("world", []), ("sun_world", shot.light_specs())):
            jobs.append({"vdb": str(vdb), "camera": shot.camera_spec(), "lights": lights,
                         "albedo": list(case.albedo), "anisotropy": case.anisotropy,
                         "world_color": list(WORLD_COLOUR), "world_strength": 1.0,
                         "renders": [{"samples": samples, "seed": seed, "exr": str(work / f"sky_{case.name}_{tag}_{seed}.exr")}
                                     for seed in (0, 1)]})
    start = time.perf_counter()
    result = cycles_reference.run_cycles_jobs(jobs, work / "sky_jobs.json")
    print(f"Cycles {result['blender']}: {len(jobs) * 2} renders in {time.perf_counter() - start:.0f} s")
    images = {}
    for job in jobs:
        first, second = (cycles_reference.read_exr(render["exr"]) for render in job["renders"])
        name = Path(job["renders"][0]["exr"]).name[len("sky_"):-len("_0.exr")]
        case, tag = (name[:-len("_sun_world")], "sun_world") if name.endswith("_sun_world") else (name[:-len("_world")], "world")
        _, noise = metrics.seed_noise(first, second)
        images[(case, tag)] = (0.5 * (first + second), noise / np.sqrt(2.0))
    return images, result["blender"]


def lights_of(tag, shot, scale):
    sky = sky_lights(np.asarray(WORLD_COLOUR), optical_depth_scale=scale)
    return sky if tag == "world" else shot.lights() + sky


def error(image, truth):
    return metrics.image_errors(image, truth)["rel_rmse_covered"]


def frame_ms(renderer, blocks, lights, view, frames=5):
    renderer.render(blocks, lights, view, SETTINGS)
    times = []
    for _ in range(frames):
        start = time.perf_counter()
        renderer.render(blocks, lights, view, SETTINGS)
        times.append((time.perf_counter() - start) * 1e3)
    return float(np.median(times))


def main(argv=None):
    parser = argparse.ArgumentParser()
    parser.add_argument("--work", default="/tmp/impostor_sky")
    parser.add_argument("--samples", type=int, default=256)
    parser.add_argument("--store", action="store_true", help="write tests/data/sky_<case>.npz")
    args = parser.parse_args(argv)
    work = Path(args.work)
    work.mkdir(parents=True, exist_ok=True)
    ensure_gpu()
    cases = FIT_CASES + HELD_OUT
    truths, blender = cycles_images(cases, work, args.samples)
    rows, fit = [], {}
    for case in cases:
        shot = shot_of(case)
        particles = expand_particles(configs.cloud_blocks(case))
        view = shot_view(shot)
        # Sun + world is the sun's image plus the world's (the same alpha): one sun render.
        sun = render_continuous(particles, shot.lights(), view)
        for scale in SCALES:
            sky = render_continuous(particles, lights_of("world", shot, scale), view)
            both = np.concatenate([sun[..., :3] + sky[..., :3], sun[..., 3:]], axis=-1)
            fit[(case.name, "world", scale)] = error(sky, truths[(case.name, "world")][0])
            fit[(case.name, "sun_world", scale)] = error(both, truths[(case.name, "sun_world")][0])
        for tag in ("world", "sun_world"):
            noise = truths[(case.name, tag)][1]
            print(f"{case.name} {tag}: Cycles noise {noise:.4f}; continuous vs Cycles by k: "
                  + ", ".join(f"{s}: {fit[(case.name, tag, s)]:.4f}" for s in SCALES))
    best = min(SCALES, key=lambda s: sum(fit[(c.name, t, s)] ** 2 for c in FIT_CASES for t in ("world", "sun_world")))
    print(f"fitted k = {best} (core.sky.SKY_OPTICAL_DEPTH_SCALE is {SKY_OPTICAL_DEPTH_SCALE})")
    renderer = CloudRenderer()
    for case in cases:
        shot = shot_of(case)
        blocks = configs.cloud_blocks(case)
        view = shot_view(shot)
        for tag in ("world", "sun_world"):
            truth, noise = truths[(case.name, tag)]
            gpu_image = renderer.render(blocks, lights_of(tag, shot, best), view, SETTINGS).image
            rows.append({"case": case.name, "light": tag, "k": best, "cycles_noise": noise,
                         "continuous_vs_cycles": fit[(case.name, tag, best)],
                         "gpu_vs_cycles": error(gpu_image, truth),
                         "fitted_on": case in FIT_CASES})
            print(rows[-1])
        sun_ms = frame_ms(renderer, blocks, shot.lights(), view)
        both_ms = frame_ms(renderer, blocks, lights_of("sun_world", shot, best), view)
        print(f"{case.name}: frame ms sun {sun_ms:.1f}, sun + world {both_ms:.1f}, ratio {both_ms / sun_ms:.2f} "
              f"(llvmpipe)")
        rows[-1]["frame_ratio"] = both_ms / sun_ms
        if args.store:
            DATA.mkdir(exist_ok=True)
            np.savez_compressed(DATA / f"sky_{case.name}.npz",
                                world=truths[(case.name, "world")][0].astype(np.float32),
                                sun_world=truths[(case.name, "sun_world")][0].astype(np.float32),
                                noise=np.array([truths[(case.name, t)][1] for t in ("world", "sun_world")]),
                                meta=json.dumps({"case": case.name, "world_colour": WORLD_COLOUR,
                                                 "samples": 2 * args.samples, "voxel_size": VOXEL_SIZE,
                                                 "blender": blender, "script": "bench/sky_validation.py"}))
    with open(work / "sky_validation.json", "w") as f:
        json.dump({"k": best, "fit": {"|".join(map(str, k)): v for k, v in fit.items()}, "rows": rows}, f, indent=1)
    print(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
    sys.stdout.flush()
    os._exit(0)
