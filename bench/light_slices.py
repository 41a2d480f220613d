"""Light slices and brightness (issue 10; docs/accuracy.md "Light slices and brightness"): a
cloud's mean RGB at 4, 8, 32 and 64 light slices against 16, and its error against
render_continuous, on the two clouds of tests/test_density_invariance.py (CONSTANT, 64 x 64
orthographic): the CPU emulation with exact slice boundaries and each lookup of
core/volume_emulation.LOOKUPS, then the GPU (VOLUME and PAPER gathers, its lookup), then where
the emulated darkening lies (the slice in which the light enters the medium, or deeper).
``--bench-clouds``: instead, the GPU on the benchmark's validation and contender clouds (96 x 96,
the benchmark's rel_rmse_covered against render_continuous) at the automatic count and 4..64.

    .venv-4.5/bin/python bench/light_slices.py [--lookups LINEAR,CUBIC] [--no-gpu]   (about 5 min on 2 shared cores)
    .venv-4.5/bin/python bench/light_slices.py --bench-clouds                          (about 1 min)
"""

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
import conftest  # noqa: F401,E402  (links the package as impostor_clouds)
from impostor_clouds.core.model import RenderSettings  # noqa: E402
from impostor_clouds.core.optics import LightDepthGrid  # noqa: E402
from impostor_clouds.core.particles import expand_particles  # noqa: E402
from impostor_clouds.core.reference_continuous import render_continuous  # noqa: E402
from impostor_clouds.core.slice_count import automatic_slices  # noqa: E402
from impostor_clouds.core.volume_emulation import (LOOKUPS, SliceLookup, render_volume_emulated,  # noqa: E402
                                                   slice_bounds)
from impostor_clouds.gpu_shaders.light_pass import light_map_bounds  # noqa: E402
from impostor_clouds.gpu_shaders.volume_pass import froxel_range  # noqa: E402
from image_measures import relative_rmse  # noqa: E402
import test_density_invariance as cases  # noqa: E402

SLICES = (4, 8, 16, 32, 64)     # emulated; the renderer takes MIN_LIGHT_SLICES (8) and up
GPU_SLICES = SLICES[1:]


def row(images, reference):
    """'S: change of mean RGB from 16 / relative RMSE against the reference' for each S."""
    base = images[16][..., :3].mean()
    return "  ".join(f"{s}: {images[s][..., :3].mean() / base - 1.0:+.3f} / {relative_rmse(images[s], reference):.3f}"
                     for s in images)


def light_range(blocks, direction):
    extents = np.array([p.extent for p in blocks.prototypes])
    return light_map_bounds(blocks, extents, direction)[2]


def entry_share(particles, light, depth_range, slices, lookup, samples=100000):
    """(lit ratio, share of the lit change from the slice where the light enters the medium):
    random points in the particles weighted by density x volume x view-less transmittance."""
    direction = light.direction / np.linalg.norm(light.direction)
    grid = LightDepthGrid(particles["positions"], particles["radii"], particles["densities"], direction)
    rng = np.random.default_rng(0)
    index = rng.integers(0, len(particles["radii"]), samples)
    offsets = rng.normal(size=(samples, 3))
    offsets *= (particles["radii"][index] * rng.random(samples) ** (1 / 3) / np.linalg.norm(offsets, axis=1))[:, None]
    points = particles["positions"][index] + offsets
    weight = particles["densities"][index] * particles["radii"][index] ** 3
    exact = np.exp(-grid.optical_depth(points))
    looked = np.exp(-SliceLookup(grid, slices, depth_range, lookup).optical_depth(points))
    kf = np.clip((points @ direction - depth_range[0]) / (depth_range[1] - depth_range[0]) * slices, 0, slices)
    lower = SliceLookup(grid, slices, depth_range)._boundary(points, points @ direction,
                                                              np.minimum(np.floor(kf), slices - 1))
    entry = lower <= 0.0
    total = np.sum(weight * exact)
    return np.sum(weight * looked) / total, np.sum((weight * (looked - exact))[entry]) / total


def bench_clouds(size=96):
    """The GPU on the benchmark's clouds: 'S: mean RGB change from 16 / error' at AUTO and 4..64."""
    from impostor_clouds.bench import configs, metrics
    from impostor_clouds.bench.run import shot_view
    from impostor_clouds.core.slice_count import AUTO_SLICES
    from impostor_clouds.gpu_start import ensure_gpu
    from impostor_clouds.gpu_shaders.renderer import CloudRenderer
    ensure_gpu()
    renderer = CloudRenderer(reuse=False)
    cases = list(configs.QUICK.validation_cases) + [configs.QUICK.contender_case]
    for case in cases:
        shot = configs.Shot(size, size)
        shot = configs.backlit(shot) if case.anisotropy > 0.5 else shot
        blocks, view = configs.cloud_blocks(case), shot_view(shot)
        truth = render_continuous(expand_particles(blocks), shot.lights(), view)
        for mode in ("VOLUME", "PAPER"):
            cells = {}
            for slices in (AUTO_SLICES,) + GPU_SLICES:
                result = renderer.render(blocks, shot.lights(), view, RenderSettings(slices=slices, gather_mode=mode))
                name = f"auto {result.counters['slices']}" if slices == AUTO_SLICES else str(slices)
                error = metrics.image_errors(result.image, truth)["rel_rmse_covered"]
                cells[name] = (result.image[..., :3].mean(), error)
            base = cells["16"][0]
            print(f"{case.name} {mode}: " + "  ".join(f"{name}: {mean / base - 1.0:+.3f} / {error:.3f}"
                                                       for name, (mean, error) in cells.items()), flush=True)


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--lookups", default=",".join(LOOKUPS))
    parser.add_argument("--no-gpu", action="store_true")
    parser.add_argument("--bench-clouds", action="store_true")
    args = parser.parse_args()
    if args.bench_clouds:
        bench_clouds()
        return
    renderer = None
    for cloud, (make, view, light) in cases.CLOUDS.items():
        blocks = make("CONSTANT")
        particles = expand_particles(blocks)
        direction = light.direction / np.linalg.norm(light.direction)
        reference = render_continuous(particles, [light], view)
        depth_range = light_range(blocks, direction)
        w = particles["positions"] @ direction
        print(f"{cloud}: automatic slices {automatic_slices(blocks, [direction])}; light depth range "
              f"{depth_range[0]:.3f} .. {depth_range[1]:.3f} (the particles' {np.min(w - particles['radii']):.3f} .. "
              f"{np.max(w + particles['radii']):.3f})")
        print("  (S: mean RGB change from 16 / error against continuous)")
        bounds = slice_bounds(*froxel_range(blocks, view, view.width), 32, "EXPONENTIAL")
        exact = render_volume_emulated(particles, [light], view, bounds)
        print(f"  emulated, exact light: error {relative_rmse(exact, reference):.3f}")
        for lookup in args.lookups.split(","):
            images = {s: render_volume_emulated(particles, [light], view, bounds,
                                                light_slices=(s, [depth_range], lookup)) for s in SLICES}
            print(f"  emulated {lookup:8s} {row(images, reference)}", flush=True)
        for lookup in ("LINEAR", "CUBIC"):
            shares = [entry_share(particles, light, depth_range, s, lookup) for s in (4, 8, 16)]
            print(f"  {lookup} lit / exact (entry slice's part of the change) at 4, 8, 16: " +
                  ", ".join(f"{lit:.3f} ({entry:+.3f})" for lit, entry in shares))
        if args.no_gpu:
            continue
        from impostor_clouds.gpu_start import ensure_gpu
        from impostor_clouds.gpu_shaders.renderer import CloudRenderer
        ensure_gpu()
        renderer = renderer or CloudRenderer(reuse=False)
        for mode in ("VOLUME", "PAPER"):
            images = {s: renderer.render(blocks, [light], view, RenderSettings(slices=s, gather_mode=mode)).image
                      for s in GPU_SLICES}
            print(f"  GPU {mode:8s}     {row(images, reference)}", flush=True)


if __name__ == "__main__":
    main()
