"""The automatic light slice count's fit (core/slice_count.py, docs/accuracy.md "The automatic
slice count"): per cloud, the colour's relative RMSE at 8..48 light slices against 64 (VOLUME),
the fewest slices from which it stays within SLICE_ERROR_TARGET, the thickness estimate and the
rule's count. Fit clouds: 10 made like tests/test_slice_count.py's (64 x 64, its perspective
view) and the benchmark's four (96 x 96, its shot); ``--check``: 7 more, of other block, particle
and shape parameters, kept out of the fit. About 2 minutes on 2 cores.

    .venv-5.3/bin/python bench/slice_count_fit.py [--check]
"""

if __name__ == "__main__" and not __package__:
    # Run as a script: as a module of the package, so its relative imports work (as_package.py).
    import as_package
    as_package.run("slice_count_fit")
    raise SystemExit(0)

import argparse
from pathlib import Path
import sys

import numpy as np

from ..core.model import RenderSettings, View
from ..core.slice_count import SLICE_ERROR_TARGET, automatic_slices, light_optical_thickness
from . import configs
from .run import shot_view

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))
from image_measures import relative_rmse  # noqa: E402
from render_inputs import SUN, cloud_blocks, look_at, perspective, stretched_cloud  # noqa: E402

SLICES = (8, 12, 16, 20, 24, 28, 32, 40, 48, 64)
# (density, blocks, spread, stretch along the light, particles a block, particle radius or None)
FIT = [(0.5, 40, 0.6, 1, 200, None), (2, 40, 0.6, 1, 200, None), (8, 40, 0.6, 1, 200, None),
       (2, 200, 1.0, 1, 200, None), (2, 80, 0.6, 3, 200, None), (6, 80, 0.6, 2, 200, None),
       (1, 120, 1.2, 1, 200, None), (4, 60, 0.4, 1, 200, None), (2, 40, 0.6, 2, 200, None)]
CHECK = [(1, 60, 0.8, 1, 100, None), (3, 30, 0.5, 1, 400, None), (0.3, 100, 1.0, 1, 200, None),
         (2, 60, 0.7, 0.4, 200, None), (2, 50, 0.6, 1, 200, 0.25), (5, 40, 0.9, 1, 150, 0.1),
         (1.5, 150, 0.9, 1.5, 100, None)]


def clouds(check):
    """[(name, blocks, lights, view)]."""
    view = View(look_at((0.5, -6.0, 1.0), (0.0, 0.0, 0.0)), perspective(0.6, 1.0, 0.1, 100.0), 64, 64)
    made = [(f"d{p[0]} n{p[1]} s{p[2]} x{p[3]} p{p[4]}" + (f" r{p[5]}" if p[5] else ""),
             stretched_cloud(*p[:5], radius=p[5], seed=(90 if check else 40) + i), [SUN], view)
            for i, p in enumerate(CHECK if check else FIT)]
    if check:
        return made
    made.append(("test cloud", cloud_blocks(), [SUN], view))
    for case in list(configs.QUICK.validation_cases) + [configs.QUICK.contender_case]:
        shot = configs.Shot(96, 96)
        shot = configs.backlit(shot) if case.anisotropy > 0.5 else shot
        made.append((case.name, configs.cloud_blocks(case), shot.lights(), shot_view(shot)))
    return made


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--check", action="store_true", help="the clouds kept out of the fit")
    args = parser.parse_args()
    from ..gpu_start import ensure_gpu
    from ..gpu_shaders.renderer import CloudRenderer
    ensure_gpu()
    renderer = CloudRenderer(reuse=False)
    print("| cloud | tau | S for 2 % | automatic S | its error | errors at " + ", ".join(map(str, SLICES[:-1])) + " |")
    print("|---|---|---|---|---|---|")
    for name, blocks, lights, view in clouds(args.check):
        images = {s: renderer.render(blocks, lights, view, RenderSettings(slices=s)).image for s in SLICES}
        errors = [relative_rmse(images[s], images[64]) for s in SLICES[:-1]]
        need = next((s for i, s in enumerate(SLICES[:-1]) if max(errors[i:]) <= SLICE_ERROR_TARGET), None)
        directions = [np.asarray(light.direction, dtype=float) for light in lights]
        count = automatic_slices(blocks, directions)
        error = 0.0 if count >= 64 else float(np.interp(count, SLICES[:-1], errors))
        tau = max(light_optical_thickness(blocks, d) for d in directions)
        print(f"| {name} | {tau:.1f} | {need or '> 48'} | {count} | {100 * error:.1f} % | "
              + " ".join(f"{100 * e:.1f}" for e in errors) + " |", flush=True)


if __name__ == "__main__":
    main()
    import os
    sys.stdout.flush()
    os._exit(0)
