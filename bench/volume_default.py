"""VOLUME against PAPER (and the flat method, b = 1 PAPER) against the continuous reference on the
benchmark's validation clouds and its contender cloud, at the default RenderSettings: the
measurement behind the gather_mode default (docs/accuracy.md). A few minutes on 2 cores.

    .venv-5.3/bin/python bench/volume_default.py [--size 96]
"""

if __name__ == "__main__" and not __package__:
    # Run as a script: as a module of the package, so its relative imports work (as_package.py).
    import as_package
    as_package.run("volume_default")
    raise SystemExit(0)

import argparse
from dataclasses import replace

from ..core.model import RenderSettings
from ..core.particles import expand_particles, flat_blocks
from ..core.reference_continuous import render_continuous
from ..gpu_start import ensure_gpu
from ..gpu_shaders.renderer import CloudRenderer
from ..gpu_shaders.volume_pass import VolumePass
from . import configs, metrics
from .run import shot_view


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--size", type=int, default=96)
    parser.add_argument("--grid-scale", type=int, default=None, help="the VOLUME slice grid's (default: the module's)")
    args = parser.parse_args()
    size = args.size
    ensure_gpu()
    renderer = CloudRenderer(reuse=False)
    if args.grid_scale is not None:
        renderer.volume_pass = VolumePass(grid_scale=args.grid_scale)
    cases = [(case, configs.Shot(size, size)) for case in configs.QUICK.validation_cases]
    cases.append((configs.QUICK.contender_case, configs.Shot(size, size)))
    print(f"| cloud ({size}x{size}) | VOLUME | PAPER | flat (b = 1, PAPER) |")
    print("|---|---|---|---|")
    for case, shot in cases:
        shot = configs.backlit(shot) if case.anisotropy > 0.5 else shot
        blocks = configs.cloud_blocks(case)
        view = shot_view(shot)
        truth = render_continuous(expand_particles(blocks), shot.lights(), view)
        errors = []
        for these, mode in ((blocks, "VOLUME"), (blocks, "PAPER"), (flat_blocks(blocks), "PAPER")):
            image = renderer.render(these, shot.lights(), view, replace(RenderSettings(), gather_mode=mode)).image
            errors.append(metrics.image_errors(image, truth)["rel_rmse_covered"])
        print(f"| {case.name} (N {case.particles}, M {case.blocks}) | " + " | ".join(f"{e:.3f}" for e in errors) + " |",
              flush=True)


if __name__ == "__main__":
    main()
    import os
    import sys
    sys.stdout.flush()
    os._exit(0)
