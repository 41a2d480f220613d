"""The camera impostor fan (RenderSettings.impostor_views: views x views directions, each block
gathered with the nearest) against the continuous reference and its cost, VOLUME gather, on the
benchmark's validation clouds and its contender cloud: the measurement behind the
impostor_views default (docs/accuracy.md "Camera impostor fan"). A few minutes on 2 cores.

    .venv-5.3/bin/python bench/impostor_views.py [--size 96] [--views 1 2 3 4] [--frames 3]

Each view count has its own renderer (reuse off: every pass recomputed, as for a moving camera)
and the frames are interleaved across them, so a load burst hits all alike; times are the minimum
frame time as a ratio to views = 1 in the same run.
"""

if __name__ == "__main__" and not __package__:
    import as_package
    as_package.run("impostor_views")
    raise SystemExit(0)

import argparse
import time
from dataclasses import replace

from ..core.model import RenderSettings
from ..core.particles import expand_particles
from ..core.reference_continuous import render_continuous
from ..gpu_start import ensure_gpu
from ..gpu_shaders.renderer import CloudRenderer
from . import configs, metrics
from .run import shot_view


def measure(case, shot, views, frames):
    """{views: (error, min frame ms)} for one cloud."""
    shot = configs.backlit(shot) if case.anisotropy > 0.5 else shot
    blocks = configs.cloud_blocks(case)
    view = shot_view(shot)
    truth = render_continuous(expand_particles(blocks), shot.lights(), view)
    renderers = {v: CloudRenderer(reuse=False) for v in views}
    times = {v: [] for v in views}
    errors = {}
    for _ in range(frames):
        for v, renderer in renderers.items():
            settings = replace(RenderSettings(), impostor_views=v)
            start = time.perf_counter()
            image = renderer.render(blocks, shot.lights(), view, settings).image
            times[v].append((time.perf_counter() - start) * 1e3)
            errors[v] = metrics.image_errors(image, truth)["rel_rmse_covered"]
    for renderer in renderers.values():
        renderer.free()
    return {v: (errors[v], min(times[v])) for v in views}


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--size", type=int, default=96)
    parser.add_argument("--views", type=int, nargs="+", default=[1, 2, 3, 4])
    parser.add_argument("--frames", type=int, default=3)
    args = parser.parse_args()
    ensure_gpu()
    cases = list(configs.QUICK.validation_cases) + [configs.QUICK.contender_case]
    print(f"| cloud ({args.size}x{args.size}) | " + " | ".join(f"views {v}: error, time" for v in args.views) + " |")
    print("|---|" + "---|" * len(args.views))
    for case in cases:
        row = measure(case, configs.Shot(args.size, args.size), args.views, args.frames)
        base = row[args.views[0]][1]
        print(f"| {case.name} (N {case.particles}, M {case.blocks}) | "
              + " | ".join(f"{e:.3f}, {t / base:.2f}x" for e, t in row.values()) + f" | ({base:.0f} ms at views "
              f"{args.views[0]})", flush=True)


if __name__ == "__main__":
    main()
    import os
    import sys
    sys.stdout.flush()
    os._exit(0)
