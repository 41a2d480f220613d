"""The depth detail (``RenderSettings.depth_detail``, core/model.py DEPTH_DETAILS): STANDARD
against FINE on the tests' 8000-particle cloud (64 x 64 perspective, the automatic light slices,
as tests/test_gpu_passes.py), on the benchmark's validation clouds (96 x 96) and contender cloud
(256 x 256; the benchmark's rel_rmse_covered against render_continuous, the benchmark's 16 light
slices and the automatic count), and the frame time of the contender cloud at 512 x 512, every
pass recomputed, the two details interleaved frame by frame (ratios only: llvmpipe on shared
cores is no absolute clock). Writes the table to ``--output`` (docs/accuracy.md "Depth detail").

    .venv-5.3/bin/python bench/depth_detail.py [--frames 7] [--output bench/results/depth_detail.md]   (about 2 min)
"""

if __name__ == "__main__" and not __package__:
    # Run as a script: as a module of the package, so its relative imports work (as_package.py).
    import as_package
    as_package.run("depth_detail")
    raise SystemExit(0)

import argparse
from dataclasses import replace
from pathlib import Path
import sys
import time

from ..core.model import DEPTH_DETAILS, RenderSettings, View
from ..core.particles import expand_particles
from ..core.reference_continuous import render_continuous
from ..core.slice_count import AUTO_SLICES
from ..gpu_start import ensure_gpu
from ..gpu_shaders.renderer import CloudRenderer
from . import configs, metrics
from .run import shot_view

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))
from image_measures import relative_rmse  # noqa: E402
from render_inputs import SUN, cloud_blocks, look_at, perspective  # noqa: E402

DETAILS = tuple(DEPTH_DETAILS)


def error_rows(renderer):
    """[(cloud, {detail: (error at 16 slices, error at the automatic count)})]."""
    blocks = cloud_blocks()
    view = View(look_at((0.5, -6.0, 1.0), (0.0, 0.0, 0.0)), perspective(0.6, 1.0, 0.1, 100.0), 64, 64)
    truth = render_continuous(expand_particles(blocks), [SUN], view)
    # tests/test_gpu_passes.py's measure (image_measures.relative_rmse) for the tests' cloud.
    rows = [("tests' 8000-particle cloud, 64² perspective", {
        detail: (None, relative_rmse(renderer.render(blocks, [SUN], view, RenderSettings(
            slices=AUTO_SLICES, depth_detail=detail)).image, truth)) for detail in DETAILS})]
    cases = [(case, configs.Shot(96, 96)) for case in configs.FULL.validation_cases]
    cases.append((configs.FULL.contender_case, configs.Shot(256, 256)))
    for case, shot in cases:
        shot = configs.backlit(shot) if case.anisotropy > 0.5 else shot
        blocks, view = configs.cloud_blocks(case), shot_view(shot)
        truth = render_continuous(expand_particles(blocks), shot.lights(), view)
        errors = {}
        for detail in DETAILS:
            errors[detail] = tuple(metrics.image_errors(renderer.render(blocks, shot.lights(), view, RenderSettings(
                slices=slices, depth_detail=detail)).image, truth)["rel_rmse_covered"] for slices in (16, AUTO_SLICES))
        rows.append((f"{case.name}, {shot.width}²", errors))
    return rows


def frame_times(frames):
    """{detail: (min frame ms, that frame's pass timings)} of the contender cloud at 512²."""
    case, shot = configs.FULL.contender_case, configs.Shot(512, 512)
    blocks, view, lights = configs.cloud_blocks(case), shot_view(shot), shot.lights()
    renderers = {detail: CloudRenderer(reuse=False) for detail in DETAILS}
    best = {}
    for index in range(frames + 1):
        for detail, renderer in renderers.items():
            start = time.perf_counter()
            result = renderer.render(blocks, lights, view, replace(RenderSettings(), depth_detail=detail))
            ms = (time.perf_counter() - start) * 1e3
            if index and (detail not in best or ms < best[detail][0]):   # frame 0: compilation
                best[detail] = (ms, result.timings)
    for renderer in renderers.values():
        renderer.free()
    return best


def _pct(value):
    return "-" if value is None else f"{100.0 * value:.2f} %"


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--frames", type=int, default=7)
    parser.add_argument("--output", type=Path, default=Path(__file__).resolve().parent / "results" / "depth_detail.md")
    args = parser.parse_args()
    ensure_gpu()
    renderer = CloudRenderer(reuse=False)
    lines = ["| cloud | STANDARD, 16 slices | FINE, 16 slices | STANDARD, automatic | FINE, automatic |",
             "|---|---|---|---|---|"]
    for name, errors in error_rows(renderer):
        lines.append(f"| {name} | {_pct(errors['STANDARD'][0])} | {_pct(errors['FINE'][0])} | "
                     f"{_pct(errors['STANDARD'][1])} | {_pct(errors['FINE'][1])} |")
        print(lines[-1], flush=True)
    renderer.free()
    best = frame_times(args.frames)
    lines += ["", f"Contender cloud at 512², every pass recomputed, min of {args.frames} interleaved frames:"]
    for detail, (ms, timings) in best.items():
        lines.append(f"- {detail}: {ms:.1f} ms (" + ", ".join(f"{k} {v:.1f}" for k, v in timings.items()) + ")")
    lines.append(f"- FINE / STANDARD: {best['FINE'][0] / best['STANDARD'][0]:.2f}x")
    print("\n".join(lines[-4:]), flush=True)
    args.output.write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
    import os
    import sys
    sys.stdout.flush()
    os._exit(0)
