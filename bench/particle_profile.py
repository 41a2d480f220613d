"""CONSTANT against SMOOTH particles (core/optics.py) against Cycles: the measurement behind the
particle_profile default (docs/accuracy.md "Particle profile"). Each of the benchmark's sparse,
dense and forward clouds in both profiles is voxelised in its profile (core.voxelize) and
rendered by Cycles 4.5 (single scattering, two seeds, their mean the truth, its noise from their
difference), and by the add-on at the default RenderSettings (VOLUME) and with the PAPER gather;
the continuous reference of each profile is compared too. About 5 minutes on 2 cores.

    .venv-5.3/bin/python bench/particle_profile.py [--size 64] [--samples 256] [--voxel 0.01] [--output CSV]
"""

if __name__ == "__main__" and not __package__:
    # Run as a script: as a module of the package, so its relative imports work (as_package.py).
    import as_package
    as_package.run("particle_profile")
    raise SystemExit(0)

import argparse
import csv
from dataclasses import replace
from pathlib import Path
import tempfile
import time

import numpy as np

from ..core.model import PARTICLE_PROFILES, RenderSettings
from ..core.particles import expand_particles
from ..core.reference_continuous import render_continuous
from ..gpu_start import ensure_gpu
from ..gpu_shaders.renderer import CloudRenderer
from . import configs, cycles_reference, metrics
from .run import shot_view

CASES = (configs.SPARSE, configs.DENSE, configs.FORWARD)
SEEDS = (0, 1)


def profiled(blocks, profile):
    return replace(blocks, prototypes=[replace(p, profile=profile) for p in blocks.prototypes])


def cycles_jobs(inputs, work, samples, voxel_size):
    jobs = []
    for (case, profile), (shot, particles) in inputs.items():
        start = time.perf_counter()
        grid, origin = cycles_reference.voxelise(particles["positions"], particles["radii"], particles["densities"],
                                                 voxel_size, smooth=particles["smooth"])
        vdb = work / f"{case.name}_{profile}.vdb"
        cycles_reference.write_vdb(vdb, grid, origin, voxel_size)
        print(f"voxelised {case.name} {profile} {grid.shape} in {time.perf_counter() - start:.1f} s", flush=True)
        jobs.append({"vdb": str(vdb), "camera": shot.camera_spec(), "lights": shot.light_specs(),
                     "albedo": list(case.albedo), "anisotropy": case.anisotropy,
                     "renders": [{"samples": samples, "seed": seed, "exr": str(work / f"{case.name}_{profile}_{seed}.exr")}
                                 for seed in SEEDS]})
    return jobs


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--size", type=int, default=64)
    parser.add_argument("--samples", type=int, default=256)
    parser.add_argument("--voxel", type=float, default=0.01)
    parser.add_argument("--output", default=str(Path(__file__).parent / "results" / "particle_profile_64.csv"))
    args = parser.parse_args()
    ensure_gpu()
    inputs = {}
    for case in CASES:
        base = configs.Shot(args.size, args.size)
        shot = configs.backlit(base) if case.anisotropy > 0.5 else base
        for profile in PARTICLE_PROFILES:
            inputs[(case, profile)] = (shot, expand_particles(profiled(configs.cloud_blocks(case), profile)))
    work = Path(tempfile.mkdtemp(prefix="particle_profile_"))
    jobs = cycles_jobs(inputs, work, args.samples, args.voxel)
    start = time.perf_counter()
    result = cycles_reference.run_cycles_jobs(jobs, work / "jobs.json")
    print(f"Cycles {result['blender']}: {time.perf_counter() - start:.0f} s", flush=True)
    renderer = CloudRenderer(reuse=False)
    rows = []
    for job, ((case, profile), (shot, particles)) in zip(jobs, inputs.items()):
        first, second = (cycles_reference.read_exr(render["exr"]) for render in job["renders"])
        truth = 0.5 * (first + second)
        noise = metrics.seed_noise(first, second)[1] / np.sqrt(2.0)
        view = shot_view(shot)
        blocks = profiled(configs.cloud_blocks(case), profile)
        images = {"continuous_ref": render_continuous(particles, shot.lights(), view)}
        for mode in ("VOLUME", "PAPER"):
            images[f"hierarchical_{mode}"] = renderer.render(blocks, shot.lights(), view,
                                                             RenderSettings(gather_mode=mode)).image
        for method, image in images.items():
            errors = metrics.image_errors(image, truth)
            rows.append({"case": case.name, "profile": profile, "method": method,
                         "cyc_rel_rmse": errors["rel_rmse_covered"], "cyc_alpha_rmse": errors["alpha_rmse"],
                         "cycles_noise_rel": noise, "mean_alpha": float(image[..., 3].mean()),
                         "cycles_mean_alpha": float(truth[..., 3].mean())})
            print(f"{case.name:>13} {profile:>8} {method:>19}: against Cycles {errors['rel_rmse_covered']:.3f} "
                  f"(alpha RMSE {errors['alpha_rmse']:.4f}; Cycles noise {noise:.3f})", flush=True)
    with open(args.output, "w", newline="") as f:
        f.write(f"# size {args.size}, Cycles {result['blender']} {args.samples} spp x seeds {SEEDS}, "
                f"voxel {args.voxel}\n")
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)


if __name__ == "__main__":
    main()
