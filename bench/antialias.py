"""Aliasing measurements (docs/accuracy.md, "Aliasing"): how fast the pixel-averaged references
converge in the sub-pixel count, and the anti-aliased renderer's error and frame time against them.

    .venv-5.3/bin/python bench/antialias.py convergence [--size 64]
    .venv-5.3/bin/python bench/antialias.py renderer [--size 64] [--no-errors] [--gather VOLUME]
        [--clouds test_8000 bench_dense] [--frames 7]

Clouds: the tests' 8000-particle cloud (tests/render_inputs.py, orthographic) and the benchmark's
dense validation cloud (bench/configs.py DENSE, its camera as a pinhole of the same lens).
"""

if __name__ == "__main__" and not __package__:
    # Run as a script: as a module of the package, so its relative imports work (as_package.py).
    import as_package
    as_package.run("antialias")
    raise SystemExit(0)

import argparse
from pathlib import Path
import sys
import time
from dataclasses import replace

import numpy as np

from ..core.model import View
from ..core.particles import expand_particles
from ..core.reference_continuous import render_continuous
from ..core.supersample import jittered_view
from . import configs
from .run import shot_view

# The tests' cloud and image measures (tests/render_inputs.py, tests/image_measures.py).
sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))
from image_measures import relative_rmse  # noqa: E402


def clouds(size):
    """[(name, blocks, lights, view)]: the tests' cloud and the benchmark's dense cloud."""
    from render_inputs import SUN, cloud_blocks, look_at, orthographic
    test_view = View(look_at((0.5, -6.0, 1.0), (0.0, 0.0, 0.0)), orthographic(1.9, 1.9, 0.1, 100.0), size, size)
    shot = configs.Shot(size, size)
    bench_view = shot_view(shot)
    return [("test_8000", cloud_blocks(), [SUN], test_view),
            ("bench_dense", configs.cloud_blocks(configs.DENSE), shot.lights(), bench_view)]


def convergence(size):
    for name, blocks, lights, view in clouds(size):
        particles = expand_particles(blocks)
        images = {}
        for n in (1, 2, 3, 4, 6):
            start = time.perf_counter()
            images[n] = render_continuous(particles, lights, view, subpixels=n)
            print(f"{name} {size}px n={n}: {time.perf_counter() - start:.1f} s", flush=True)
        truth = images[6]
        for n in (1, 2, 3, 4):
            step = relative_rmse(images[n], images[n + 1 if n < 4 else 6])
            print(f"{name}: n={n} vs n=6 {100 * relative_rmse(images[n], truth):.2f} %, "
                  f"vs next n {100 * step:.2f} %")
        quarter = render_continuous(particles, lights, jittered_view(view, 0.25, 0.25), subpixels=1)
        quarter4 = render_continuous(particles, lights, jittered_view(view, 0.25, 0.25), subpixels=4)
        print(f"{name}: quarter-pixel shift changes n=1 by {100 * relative_rmse(quarter, images[1]):.2f} %, "
              f"n=4 by {100 * relative_rmse(quarter4, images[4]):.2f} %", flush=True)


def _timed(renders, frames):
    """{name: (image, min ms, median ms, {pass: median ms})} of ``frames`` calls of each ``renders``
    [name]() -> FrameResult after a warm-up, interleaved (one frame of each in turn), so a load
    change on the shared machine touches every candidate alike; the min is the least disturbed."""
    times = {name: [] for name in renders}
    passes = {name: [] for name in renders}
    results = {name: render() for name, render in renders.items()}
    for _ in range(frames):
        for name, render in renders.items():
            start = time.perf_counter()
            results[name] = render()
            times[name].append((time.perf_counter() - start) * 1e3)
            passes[name].append(results[name].timings)
    out = {}
    for name in renders:
        keys = sorted({k for t in passes[name] for k in t})
        out[name] = (results[name].image, float(np.min(times[name])), float(np.median(times[name])),
                     {k: float(np.median([t.get(k, 0.0) for t in passes[name]])) for k in keys})
    return out


def _candidates(blocks, lights, settings):
    """name -> render(view, full) -> FrameResult: centre samples; supersampled n = 2 (the default:
    the supersampled frame's own VOLUME grid) and with the colour grid of the centre-sampled frame
    (CloudRenderer antialias_colour_grid, tried for issue 14 and rejected); n = 3; two jittered
    gathers (the diagonal pair of the 2 x 2 grid, averaged; impostors and light slices reused
    across them); centre samples with the VOLUME slice grid at full resolution. ``full``: every pass runs (reuse forgotten), else impostors and light slices
    are kept (a still view)."""
    from ..gpu_shaders.renderer import CloudRenderer
    from ..gpu_shaders.volume_pass import VolumePass
    # One renderer per candidate: its targets are sized per resolution, so a renderer shared by
    # candidates of different sizes would reallocate them every interleaved frame.
    renderers = []

    def frame(n=1, grid_scale=None, **options):
        renderer = CloudRenderer(**options)
        if grid_scale is not None:       # the VOLUME slice grid's scale (volume_pass.VOLUME_GRID_SCALE)
            renderer.volume_pass = VolumePass(grid_scale=grid_scale)
        renderers.append(renderer)

        def render(view, full):
            if full:
                renderer.forget()
            return renderer.render(blocks, lights, view, replace(settings, antialias=n))
        return render

    now = CloudRenderer()
    renderers.append(now)

    def jittered(view, full):
        if full:
            now.forget()
        first = now.render(blocks, lights, jittered_view(view, -0.25, -0.25), settings)
        second = now.render(blocks, lights, jittered_view(view, 0.25, 0.25), settings)
        timings = {k: first.timings.get(k, 0.0) + second.timings.get(k, 0.0) for k in first.timings}
        return replace(first, image=0.5 * (first.image + second.image), timings=timings)

    return {"centre": frame(), "supersample 2": frame(2),
            "supersample 2, colour grid of the centre frame": frame(2, antialias_colour_grid=True),
            "supersample 3": frame(3), "jitter 2 samples": jittered,
            "centre, full slice grid": frame(grid_scale=1)}, renderers


def renderer_candidates(size, frames=7, truth_subpixels=4, errors=True, gather_mode="VOLUME", only=None):
    """Error against the pixel-averaged continuous reference and frame time of each candidate (one
    script, side by side, interleaved per candidate: full frames, then still frames), where the
    time goes (median ms per pass), and the half-pixel flicker (the change a half-pixel camera
    shift makes that the truth does not)."""
    import bpy  # noqa: F401  (the GPU lives in Blender)
    from ..core.model import RenderSettings
    from ..gpu_start import ensure_gpu
    ensure_gpu()
    for name, blocks, lights, view in clouds(size):
        if only and name not in only:
            continue
        moved_view = jittered_view(view, 0.5, 0.5)
        if errors:
            particles = expand_particles(blocks)
            truth = render_continuous(particles, lights, view, subpixels=truth_subpixels)
            centre = render_continuous(particles, lights, view)
            moved_truth = render_continuous(particles, lights, moved_view, subpixels=truth_subpixels)
            covered = truth[..., 3] > 1e-3
            print(f"{name} {size}px: continuous at pixel centres vs averaged "
                  f"{100 * relative_rmse(centre, truth):.2f} %", flush=True)
        candidates, renderers = _candidates(blocks, lights, RenderSettings(gather_mode=gather_mode))
        lines = {label: f"{name} {size}px {gather_mode} {label}:" for label in candidates}
        for full in (True, False):
            kind = "full" if full else "still"
            measured = _timed({label: (lambda r=render: r(view, full)) for label, render in candidates.items()}, frames)
            base = measured["centre"][1]
            for label, (image, least, median, passes) in measured.items():
                spent = " / ".join(f"{k} {v:.0f}" for k, v in passes.items() if v >= 0.5)
                lines[label] += f" {kind} frame min {least:.0f} ms ({least / base:.2f}x), median {median:.0f} ({spent});"
        for label, render in candidates.items():
            line = lines[label]
            if errors:
                image = render(view, True).image
                flicker = (render(moved_view, True).image - image) - (moved_truth - truth)
                flicker = float(np.sqrt(np.mean(flicker[covered, :3] ** 2)) / np.mean(truth[covered, :3]))
                line += (f" error {100 * relative_rmse(image, truth):.2f} % "
                         f"(vs the centre-sampled reference {100 * relative_rmse(image, centre):.2f} %), "
                         f"half-pixel flicker {100 * flicker:.2f} %")
            print(line, flush=True)
        for renderer in renderers:
            renderer.free()


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("what", choices=("convergence", "renderer"))
    parser.add_argument("--size", type=int, default=64)
    parser.add_argument("--no-errors", action="store_true", help="frame times only (no CPU references)")
    parser.add_argument("--gather", default="VOLUME", choices=("VOLUME", "PAPER"))
    parser.add_argument("--clouds", nargs="*", help="test_8000, bench_dense (default: both)")
    parser.add_argument("--frames", type=int, default=7)
    args = parser.parse_args(argv)
    if args.what == "convergence":
        convergence(args.size)
    else:
        renderer_candidates(args.size, args.frames, errors=not args.no_errors, gather_mode=args.gather,
                            only=args.clouds)


if __name__ == "__main__":
    main()
