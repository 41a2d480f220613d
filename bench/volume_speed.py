"""Frame time of the VOLUME gather against the PAPER gather and the flat method (b = 1, PAPER),
side by side in one run, every pass recomputed (reuse off), on the benchmark's N = 8000 cloud;
and the slice grid's texture bytes. Ratios only: llvmpipe on shared cores is no absolute clock.

    .venv-5.3/bin/python bench/volume_speed.py [--sizes 256 512] [--frames 3]
"""

if __name__ == "__main__" and not __package__:
    # Run as a script: as a module of the package, so its relative imports work (as_package.py).
    import as_package
    as_package.run("volume_speed")
    raise SystemExit(0)

import argparse
import time
from dataclasses import replace

from ..core.model import RenderSettings
from ..core.particles import flat_blocks
from ..gpu_start import ensure_gpu
from ..gpu_shaders.renderer import CloudRenderer
from ..gpu_shaders.volume_pass import VOLUME_SLICES, VolumePass, grid_size
from . import configs
from .run import shot_view


def frame_ms(renderer, blocks, shot, settings, frames):
    """Minimum wall time of ``frames`` frames after one warm-up, and the last frame's pass times."""
    view, lights = shot_view(shot), shot.lights()
    renderer.render(blocks, lights, view, settings)
    times = []
    for _ in range(frames):
        start = time.perf_counter()
        result = renderer.render(blocks, lights, view, settings)
        times.append((time.perf_counter() - start) * 1e3)
    return min(times), result.timings


def grid_bytes(width, height, scale, slices=VOLUME_SLICES):
    """Slice and material targets and the grid's image ((K/4 + 2) RGBA32F of the grid's size),
    and at a reduced grid the full-resolution optical depth (R32F) and image (RGBA32F)."""
    grid = grid_size(width, height, scale)
    full = width * height * (4 + 16) if scale > 1 else 0
    return (slices // 4 + 2) * grid[0] * grid[1] * 16 + full


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--sizes", type=int, nargs="+", default=[256, 512])
    parser.add_argument("--frames", type=int, default=3)
    parser.add_argument("--grid-scales", type=int, nargs="+", default=[1, 2])
    args = parser.parse_args()
    ensure_gpu()
    case = configs.QUICK.contender_case
    blocks = configs.cloud_blocks(case)
    methods = [(f"VOLUME grid {scale}", blocks, "VOLUME", scale) for scale in args.grid_scales]
    methods += [("PAPER", blocks, "PAPER", 1), ("flat", flat_blocks(blocks), "PAPER", 1)]
    for size in args.sizes:
        shot = configs.Shot(size, size)
        row = {}
        for name, these, mode, scale in methods:
            renderer = CloudRenderer(reuse=False)
            renderer.volume_pass = VolumePass(grid_scale=scale)
            row[name], timings = frame_ms(renderer, these, shot, replace(RenderSettings(), gather_mode=mode),
                                          args.frames)
            renderer.free()
            print(f"{size}^2 {name}: {row[name]:.0f} ms, passes {({k: round(v) for k, v in timings.items()})}",
                  flush=True)
        for scale in args.grid_scales:
            volume = row[f"VOLUME grid {scale}"]
            print(f"{size}^2, grid {scale}: flat / VOLUME {row['flat'] / volume:.2f}x, PAPER / VOLUME "
                  f"{row['PAPER'] / volume:.2f}x", flush=True)
    for width, height in ((512, 512), (1920, 1080)):
        for scale in args.grid_scales:
            print(f"slice grid at {width}x{height}, K = {VOLUME_SLICES}, grid {scale}: "
                  f"{grid_bytes(width, height, scale) / 2 ** 20:.1f} MiB")


if __name__ == "__main__":
    main()
    import os
    import sys
    sys.stdout.flush()
    os._exit(0)
