"""The VOLUME slice grid's scale against the image size: texture bytes, frame time and the image's
distance from the full-resolution grid's (relative RMSE over covered pixels), at 512² and
1920x1080 on the benchmark's contender cloud (N = 8000). The measurement behind
volume_pass.MAX_GRID_TEXELS. Ratios and distances only: llvmpipe on shared cores is no clock.

    .venv-5.3/bin/python bench/grid_memory.py [--sizes 512x512 1920x1080] [--scales 1 2 3 4]
"""

if __name__ == "__main__" and not __package__:
    # Run as a script: as a module of the package, so its relative imports work (as_package.py).
    import as_package
    as_package.run("grid_memory")
    raise SystemExit(0)

import argparse
import time

from ..core.model import RenderSettings
from ..gpu_start import ensure_gpu
from ..gpu_shaders.renderer import CloudRenderer
from ..gpu_shaders.volume_pass import VolumePass
from . import configs, metrics
from .run import shot_view


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--sizes", nargs="+", default=["512x512", "1920x1080"])
    parser.add_argument("--scales", type=int, nargs="+", default=[1, 2, 3, 4])
    args = parser.parse_args()
    ensure_gpu()
    case = configs.QUICK.contender_case
    blocks = configs.cloud_blocks(case)
    print("| image | grid scale | grid | slice grid MB | frame ms | rel. RMSE vs grid scale 1 |")
    print("|---|---|---|---|---|---|")
    for size in args.sizes:
        width, height = (int(n) for n in size.split("x"))
        shot = configs.Shot(width, height)
        view, lights = shot_view(shot), shot.lights()
        full = None
        for scale in args.scales:
            renderer = CloudRenderer(reuse=False)
            renderer.volume_pass = VolumePass(grid_scale=scale, max_grid_texels=None)
            renderer.render(blocks, lights, view, RenderSettings())
            start = time.perf_counter()
            result = renderer.render(blocks, lights, view, RenderSettings())
            ms = (time.perf_counter() - start) * 1e3
            full = result.image if full is None else full
            error = metrics.image_errors(result.image, full)["rel_rmse_covered"]
            grid = result.counters["volume_grid_scale"]
            print(f"| {width}x{height} | {grid} | {-(-width // grid)}x{-(-height // grid)} | "
                  f"{renderer.volume_pass.texture_bytes() / 1e6:.1f} | {ms:.0f} | {error:.4f} |", flush=True)
            renderer.free()


if __name__ == "__main__":
    main()
    import os
    import sys
    sys.stdout.flush()
    os._exit(0)
