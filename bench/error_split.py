"""The error split (docs/benchmarks.md, "Cycles validation and the error split"): of the difference
between the continuous reference and Cycles, how much is the voxel grid, Cycles' noise and aliasing;
and what Cycles' user-default pixel filter does against references filtered the same way.

    .venv-5.3/bin/python bench/error_split.py [--size 64] [--samples 256] [--output bench/results]

Per cloud (the quick plan's sparse, dense and forward clouds, and ``EDGES``, made for this: few
large dense particles, so much of the image is particle edges):
- Cycles (cycles_reference, Blender 4.5) with the truth's BOX 1 px filter at voxel sizes 0.04,
  0.02 and 0.01 (the benchmark's), two seeds each; with the user's Blackman-Harris 1.5 px, two
  seeds; and one seed each with the filters the benchmark had before issue 14 (Blackman-Harris
  0.01 px) and with BOX 0.01 px (what /work/shared/notes/blender-gpu-facts.md measured).
- The continuous reference through pixel centres, and at 4 x 4 sub-pixels filtered with each
  Cycles filter (bench/metrics.pixel_filtered): BOX 1 px is the pixel average.
- The split, in relative RMSE over the covered pixels (metrics.image_errors), errors adding in
  quadrature: noise from the two seeds (metrics.seed_noise, of their mean); the grid from the
  error against the box reference at the three voxel sizes, fitted as E(h)^2 = E0^2 + (k h)^2
  (the voxelisation error of the optical depth is linear in h: quick_voxels.csv); aliasing as
  sqrt(E_centre^2 - E_box^2) at the benchmark's grid; the rest is E0 without the noise.
- The product (CloudRenderer at its defaults) at pixel centres and with the final renders'
  anti-aliasing, against the BOX Cycles truth.
Writes ``<output>/error_split_<size>.csv`` and ``.md``.
"""

if __name__ == "__main__" and not __package__:
    # Run as a script: as a module of the package, so its relative imports work (as_package.py).
    import as_package
    as_package.run("error_split")
    raise SystemExit(0)

import argparse
import math
import os
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from ..core.particles import expand_particles
from ..core.reference_continuous import render_continuous
from ..core.model import SceneSettings
from ..core.supersample import REFERENCE_SUBPIXELS, supersampled_view
from ..gpu_start import ensure_gpu
from . import configs, cycles_reference, metrics
from .run import Bench, machine_header, write_csv

# Made for the test: 400 particles of radius 0.3 at density 3, so edges cover much of the image.
EDGES = configs.CloudCase("edges", particles=400, blocks=8, density=3.0, particle_radius=0.3)
FINAL_ANTIALIAS = SceneSettings().final_antialias      # as api.FINAL_ANTIALIAS (final renders)
VOXEL_SIZES = (0.04, 0.02, 0.01)        # the last is the benchmark's (configs.QUICK.voxel_size)
LEGACY_FILTER = ("BLACKMAN_HARRIS", 0.01)   # what render_cycles had before issue 14
NARROW_BOX = ("BOX", 0.01)
FILTERS = {"box": cycles_reference.PIXEL_FILTER, "user": cycles_reference.USER_PIXEL_FILTER}

COLUMNS = ("case", "noise", "grid_e0", "grid_share", "aliasing_share", "rest",
           "box_vs_centre", "box_vs_box", "box_h0.04", "box_h0.02", "box_h0.01",
           "user_vs_user", "user_vs_box", "user_vs_centre", "user_noise",
           "legacy_vs_centre", "legacy_vs_box", "narrow_box_vs_centre", "narrow_box_vs_box",
           "centre_vs_box", "user_ref_vs_box",
           "ours_centre_vs_cycles", "ours_aa_vs_cycles", "ours_centre_vs_box", "ours_aa_vs_box", "ours_removed")


def rel(image, reference):
    return metrics.image_errors(image, reference)["rel_rmse_covered"]


def cases():
    return [configs.SPARSE, configs.DENSE, configs.FORWARD, EDGES]


def shot_of(case, size):
    shot = configs.Shot(size, size)
    return configs.backlit(shot) if case.anisotropy > 0.5 else shot


def cycles_jobs(bench, case, particles, shot, samples):
    """The Cycles jobs of ``case``: one per voxel size (BOX 1 px, seeds 0 and 1); the benchmark's
    grid also with the user's filter (two seeds), the legacy and the narrow box (one seed)."""
    jobs = []
    for h in VOXEL_SIZES:
        job = bench.cycles_job(f"split_{case.name}_{h}", case, particles, shot, h,
                               [("box0", samples, 0), ("box1", samples, 1)])
        if h == VOXEL_SIZES[-1]:
            for tag, seed, pixel_filter in (("user0", 0, FILTERS["user"]), ("user1", 1, FILTERS["user"]),
                                            ("legacy", 0, LEGACY_FILTER), ("narrow", 0, NARROW_BOX)):
                job["renders"].append({"tag": tag, "samples": samples, "seed": seed, "volume_bounces": 0,
                                       "pixel_filter": list(pixel_filter),
                                       "exr": str(bench.work / f"{job['name']}_{tag}.exr")})
        jobs.append(job)
    return jobs


def references(bench, particles, shot):
    """{"centre", "box", "user"}: the continuous reference through pixel centres and at 4 x 4
    sub-pixels filtered with the truth's and the user's Cycles filter."""
    view = bench.view(shot)
    start = time.perf_counter()
    centre = render_continuous(particles, shot.lights(), view)
    n = REFERENCE_SUBPIXELS
    big = render_continuous(particles, shot.lights(), supersampled_view(view, n))
    bench.log(f"continuous references {shot.width}px: {time.perf_counter() - start:.0f} s")
    return {"centre": centre, **{name: metrics.pixel_filtered(big, n, f) for name, f in FILTERS.items()}}


def grid_fit(errors):
    """(E0, k) of E(h)^2 = E0^2 + (k h)^2 fitted by least squares to {h: E}."""
    h = np.array(sorted(errors))
    e2 = np.array([errors[v] ** 2 for v in h])
    design = np.stack([np.ones_like(h), h ** 2], axis=1)
    (a, b), *_ = np.linalg.lstsq(design, e2, rcond=None)
    return math.sqrt(max(a, 0.0)), math.sqrt(max(b, 0.0))


def ours(case, shot, view, truth, refs, row):
    """Add to ``row`` the product's error (the hierarchical renderer at its defaults, VOLUME) at
    pixel centres and with the final renders' anti-aliasing, against the BOX Cycles ``truth`` and
    the pixel-averaged reference, and the share of the aliasing that anti-aliasing removes (in
    squares, as errors add in quadrature)."""
    from ..core.model import RenderSettings
    from ..gpu_shaders.renderer import CloudRenderer
    blocks, renderer = configs.cloud_blocks(case), CloudRenderer()
    images = {label: renderer.render(blocks, shot.lights(), view, RenderSettings(antialias=n)).image
              for label, n in (("centre", 1), ("aa", FINAL_ANTIALIAS))}
    renderer.free()
    for label, image in images.items():
        row[f"ours_{label}_vs_cycles"] = rel(image, truth)
        row[f"ours_{label}_vs_box"] = rel(image, refs["box"])
    share = row["aliasing_share"]
    row["ours_removed"] = (row["ours_centre_vs_cycles"] ** 2 - row["ours_aa_vs_cycles"] ** 2) / share ** 2 \
        if share > 0 else 0.0
    return row


def split(case, refs, rendered):
    """The row of ``case``: the split and every error it is made of."""
    name = lambda h: f"split_{case.name}_{h}"
    box = {}
    for h in VOXEL_SIZES:
        first, second = rendered[(name(h), "box0")][0], rendered[(name(h), "box1")][0]
        box[h] = (0.5 * (first + second), first, second)
    h = VOXEL_SIZES[-1]
    truth, first, second = box[h]
    noise = metrics.seed_noise(first, second)[1] / math.sqrt(2.0)
    errors = {v: rel(box[v][0], refs["box"]) for v in VOXEL_SIZES}
    e0, k = grid_fit(errors)
    vs_centre = rel(truth, refs["centre"])
    user0, user1 = rendered[(name(h), "user0")][0], rendered[(name(h), "user1")][0]
    user = 0.5 * (user0 + user1)
    legacy, narrow = rendered[(name(h), "legacy")][0], rendered[(name(h), "narrow")][0]
    return {"case": case.name, "noise": noise, "grid_e0": e0, "grid_share": k * h,
            "aliasing_share": math.sqrt(max(vs_centre ** 2 - errors[h] ** 2, 0.0)),
            "rest": math.sqrt(max(e0 ** 2 - noise ** 2, 0.0)),
            "box_vs_centre": vs_centre, "box_vs_box": errors[h],
            **{f"box_h{v}": errors[v] for v in VOXEL_SIZES},
            "user_vs_user": rel(user, refs["user"]), "user_vs_box": rel(user, refs["box"]),
            "user_vs_centre": rel(user, refs["centre"]),
            "user_noise": metrics.seed_noise(user0, user1)[1] / math.sqrt(2.0),
            "legacy_vs_centre": rel(legacy, refs["centre"]), "legacy_vs_box": rel(legacy, refs["box"]),
            "narrow_box_vs_centre": rel(narrow, refs["centre"]), "narrow_box_vs_box": rel(narrow, refs["box"]),
            "centre_vs_box": rel(refs["centre"], refs["box"]), "user_ref_vs_box": rel(refs["user"], refs["box"])}


def markdown(rows, size, samples):
    pct = lambda v: f"{100 * v:.1f} %"
    lines = [f"<!-- generated by bench/error_split.py at {size}x{size}, Cycles {samples} spp per seed -->", "",
             "### The split (Cycles BOX 1 px, voxel size 0.01, mean of 2 seeds, against the continuous reference)", "",
             "| case | vs centre-sampled | vs pixel-averaged | noise | voxel grid at 0.01 | grid extrapolated to 0 (E0) "
             "| aliasing | rest (E0 without noise) |",
             "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['case']} | {pct(r['box_vs_centre'])} | {pct(r['box_vs_box'])} | {pct(r['noise'])} "
                     f"| {pct(r['grid_share'])} | {pct(r['grid_e0'])} | {pct(r['aliasing_share'])} | {pct(r['rest'])} |")
    lines += ["", "### Voxel size (Cycles BOX 1 px against the pixel-averaged reference)", "",
              "| case | " + " | ".join(f"h = {h}" for h in VOXEL_SIZES) + " |",
              "|---|" + "---|" * len(VOXEL_SIZES)]
    for r in rows:
        lines.append(f"| {r['case']} | " + " | ".join(pct(r[f'box_h{h}']) for h in VOXEL_SIZES) + " |")
    lines += ["", "### Pixel filters (voxel size 0.01)", "",
              "| case | Blackman-Harris 1.5 px (user default) vs the reference filtered likewise | vs pixel-averaged "
              "| vs centre-sampled | its noise | BH 0.01 px (bench before) vs centre-sampled | vs pixel-averaged "
              "| BOX 0.01 px vs centre-sampled | vs pixel-averaged | references: centre vs averaged "
              "| BH-filtered vs averaged |",
              "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['case']} | {pct(r['user_vs_user'])} | {pct(r['user_vs_box'])} | {pct(r['user_vs_centre'])} "
                     f"| {pct(r['user_noise'])} | {pct(r['legacy_vs_centre'])} | {pct(r['legacy_vs_box'])} "
                     f"| {pct(r['narrow_box_vs_centre'])} | {pct(r['narrow_box_vs_box'])} "
                     f"| {pct(r['centre_vs_box'])} | {pct(r['user_ref_vs_box'])} |")
    lines += ["", "Single-seed columns (BH 0.01, BOX 0.01) carry sqrt 2 times the noise of the two-seed mean.", "",
              f"### The product (hierarchical, VOLUME, defaults) at pixel centres and anti-aliased ({FINAL_ANTIALIAS} x "
              f"{FINAL_ANTIALIAS}, final renders)", "",
              "| case | centre vs Cycles BOX | anti-aliased vs Cycles BOX | centre vs pixel-averaged | anti-aliased vs "
              "pixel-averaged | aliasing share removed (squares) |", "|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['case']} | {pct(r['ours_centre_vs_cycles'])} | {pct(r['ours_aa_vs_cycles'])} "
                     f"| {pct(r['ours_centre_vs_box'])} | {pct(r['ours_aa_vs_box'])} | {100 * r['ours_removed']:.0f} % |")
    return "\n".join(lines) + "\n"


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=int, default=64)
    parser.add_argument("--samples", type=int, default=256)
    parser.add_argument("--output", default="bench/results")
    parser.add_argument("--work", default="out/error_split", help="VDB files and EXR images (not committed)")
    parser.add_argument("--cases", nargs="*", help="case names (default: all)")
    args = parser.parse_args(argv)
    ensure_gpu()
    bench = Bench(replace(configs.QUICK, name="error_split"), args.output, args.work, True, False)
    chosen = [c for c in cases() if not args.cases or c.name in args.cases]
    inputs, jobs = [], []
    for case in chosen:
        particles = expand_particles(configs.cloud_blocks(case))
        shot = shot_of(case, args.size)
        jobs += cycles_jobs(bench, case, particles, shot, args.samples)
        inputs.append((case, particles, shot))
    rendered = bench.run_cycles(jobs)
    rows = []
    for case, particles, shot in inputs:
        refs = references(bench, particles, shot)
        row = split(case, refs, rendered)
        h = VOXEL_SIZES[-1]
        truth = 0.5 * (rendered[(f"split_{case.name}_{h}", "box0")][0] + rendered[(f"split_{case.name}_{h}", "box1")][0])
        rows.append(ours(case, shot, bench.view(shot), truth, refs, row))
        bench.log(", ".join(f"{k} {100 * v:.1f} %" if isinstance(v, float) else str(v) for k, v in rows[-1].items()))
    stem = Path(args.output) / f"error_split_{args.size}"
    write_csv(f"{stem}.csv", machine_header("error_split", bench.cycles_blender), COLUMNS, rows)
    Path(f"{stem}.md").write_text(markdown(rows, args.size, args.samples))
    print(f"{stem}.md")


if __name__ == "__main__":
    main()
    sys.stdout.flush()
    os._exit(0)
