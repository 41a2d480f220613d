"""Fit the multiple-scattering octaves (core/octaves.py) against Cycles with volume bounces.

    .venv-4.5/bin/python bench/fit_octaves.py [--work out/octaves] [--output bench/results]
    .venv-4.5/bin/python bench/fit_octaves.py --test-data     (tests/data/octaves_cycles.npz)
    .venv-4.5/bin/python bench/fit_octaves.py --gpu-only      (the GPU images and cost only)

Cycles 4.5 (bench/cycles_reference.py, ``volume_bounces=16``, two seeds, cached in the work
folder by Bench.run_cycles) renders a set of FIT clouds (albedo 0.5 to 0.99, density 0.5 to 8,
g 0 to 0.8) and the bench's HELD-OUT clouds (sparse, dense, forward at albedo 0.9, never used to
fit). The continuous reference's samples are lit once per cloud (``octave_samples``: the light's
optical depth in front of and behind each sample), so a parameter set's image is a few
bincounts: a grid search over a, b, c and the build-up (p, k_l, k_b; BUILD_UPS) per octave
count, the fewest octaves within COUNT_TOLERANCE of the best count, then coordinate steps
minimise the mean relative RMSE over the fit clouds; the same search without build-up gives the
report's comparison column (about 4 min once Cycles' images are cached; 6 to 9 min more with
Cycles on 2 cores).
Writes ``<output>/octaves_fit.csv`` (per cloud: single scattering, fitted octaves, Cycles noise)
and ``octaves_fit.md``; then (``--gpu-only``: only) ``octaves_gpu.csv``/``.md``: the GPU gathers
with the shipped constants (core/octaves.FITTED) against Cycles, and their cost side by side.
"""

if __name__ == "__main__" and not __package__:
    import as_package
    as_package.run("fit_octaves")
    raise SystemExit(0)

import argparse
import itertools
import os
import sys
import time
from dataclasses import replace
from pathlib import Path

import gpu
import numpy as np

from ..core import octaves
from ..core.model import CloudError
from ..core.optics import henyey_greenstein
from ..core.particles import expand_particles
from ..core.rays import camera_rays
from ..core.reference_continuous import octave_samples, render_continuous
from ..gpu_start import ensure_gpu
from . import configs, metrics
from .run import Bench, machine_header, write_csv

BOUNCES = 16
FIT_SHOT = configs.Shot(48, 48)
HELD_OUT_SHOT = configs.QUICK.validation_shot     # 64 x 64, the bench's validation image
VOXEL_SIZE = 0.02                                 # voxelisation error: bench/results/*_voxels.csv
SAMPLES = 256                                     # per seed: 4 to 12 % noise (the .md table)
HELD_OUT_SAMPLES = 512
TIMING_SIZE = 256                                 # where the gathers are most of the frame
SEEDS = (0, 1)


def _fit_case(name, albedo, density, anisotropy, seed):
    return configs.CloudCase(name, particles=1000, blocks=10, density=density, anisotropy=anisotropy,
                             albedo=(albedo,) * 3, particle_radius=0.15, seed=seed)


# Spread over albedo x density x g (not a full grid: Cycles time); seeds differ from the held-out clouds'.
FIT_CASES = (
    _fit_case("fit_a0.5_d2_g0", 0.5, 2.0, 0.0, 11),
    _fit_case("fit_a0.8_d0.5_g0.4", 0.8, 0.5, 0.4, 12),
    _fit_case("fit_a0.95_d8_g0", 0.95, 8.0, 0.0, 13),
    _fit_case("fit_a0.99_d1_g0.8", 0.99, 1.0, 0.8, 14),
    _fit_case("fit_a0.9_d4_g0.4", 0.9, 4.0, 0.4, 15),
    _fit_case("fit_a0.7_d8_g0.8", 0.7, 8.0, 0.8, 16),
    _fit_case("fit_a0.99_d4_g0", 0.99, 4.0, 0.0, 17),
    _fit_case("fit_a0.95_d0.5_g0.8", 0.95, 0.5, 0.8, 18),
)
HELD_OUT_CASES = configs.QUICK.validation_cases   # sparse, dense, forward_g0.8 (albedo 0.9)

# The stored test case (tests/test_octaves.py): small, quick to render, one of each optic.
TEST_CASE = configs.CloudCase("octaves_test", particles=200, blocks=4, density=2.0, anisotropy=0.4,
                              albedo=(0.9, 0.9, 0.9), particle_radius=0.25, seed=5)
TEST_SHOT = configs.Shot(32, 32)
TEST_SAMPLES = 1024
TEST_VOXEL_SIZE = 0.04


def shot_for(case, shot):
    """The bench's rule: a forward-scattering cloud is seen nearly against the sun."""
    return configs.backlit(shot) if case.anisotropy > 0.5 else shot


def cycles_images(bench, cases, shot, samples, voxel_size):
    """{case name: (mean of the seeds, per-image relative noise, seconds)} with BOUNCES bounces."""
    jobs = []
    for case in cases:
        particles = expand_particles(configs.cloud_blocks(case))
        renders = [(f"b{BOUNCES}_s{seed}", samples, seed, BOUNCES) for seed in SEEDS]
        jobs.append(bench.cycles_job(case.name, case, particles, shot_for(case, shot), voxel_size, renders))
    rendered = bench.run_cycles(jobs)
    out = {}
    for case in cases:
        images = [rendered[(case.name, f"b{BOUNCES}_s{seed}")] for seed in SEEDS]
        _, noise = metrics.seed_noise(images[0][0], images[1][0])
        out[case.name] = (0.5 * (images[0][0] + images[1][0]), noise / np.sqrt(2.0),
                          sum(seconds for _, seconds in images))
    return out


# -- the fit: the continuous reference's samples lit once, octaves applied per candidate ---------

class CloudFit:
    """One cloud's reference samples, its Cycles truth, and cached per-pixel sums
    ``sum w exp(-e OD - k OD_behind)`` for each (e, k) seen so far."""

    def __init__(self, bench, case, shot, truth):
        self.case, self.shot = case, shot_for(case, shot)
        self.particles = expand_particles(configs.cloud_blocks(case))
        self.view = bench.view(self.shot)
        self.lights = self.shot.lights()
        alpha, self.per_light, (self.g, self.albedo) = octave_samples(self.particles, self.lights, self.view)
        self.truth = truth
        self.covered = (truth[..., 3] > metrics.COVERED_ALPHA).reshape(-1)
        self.pixels = self.view.width * self.view.height
        self._sums = {}
        directions = camera_rays(self.view)[1].reshape(-1, 3)
        self.cos = [-(directions @ np.asarray(light.direction, dtype=float) / np.linalg.norm(light.direction))
                    for light in self.lights]

    def sums(self, light, extinction, behind=0.0, view=0.0):
        key = (light, round(float(extinction), 9), round(float(behind), 9), round(float(view), 9))
        if key not in self._sums:
            pixel, weight, depth, _, far_side, view_depth = self.per_light[light]
            lit = weight * np.exp(-extinction * depth - behind * far_side + view * view_depth)[:, None]
            self._sums[key] = np.stack([np.bincount(pixel, lit[:, c], minlength=self.pixels) for c in range(3)], 1)
        return self._sums[key]

    def image_rgb(self, model):
        """(P, 3) RGB of ``model`` (octaves.Octaves): the same sum as _gather's, per pixel (the
        build-up factor 1 - p exp(-k_l OD - k_b OD_behind) expanded into two sums)."""
        energy = model.terms(self.albedo)[0]
        extinction, anisotropy = model.octave_optics(self.g, self.albedo)
        view = float(model.view_gain(self.g, self.albedo))
        rgb = np.zeros((self.pixels, 3))
        for light in range(len(self.lights)):
            for i, (b_i, a_i, g_i) in enumerate(zip(energy, extinction, anisotropy)):
                phase = henyey_greenstein(self.cos[light], g_i)
                lit = self.sums(light, a_i, 0.0, view if i else 0.0)
                if i and model.build_up > 0.0:
                    lit = lit - model.build_up * self.sums(light, a_i + model.build_up_light, model.build_up_behind,
                                                           view)
                rgb += b_i[None, :] * phase[:, None] * lit
        return rgb

    def rel_rmse(self, model):
        """metrics.image_errors' rel_rmse_covered, in numpy (the search's inner loop)."""
        ref = self.truth[..., :3].reshape(-1, 3)[self.covered]
        diff = self.image_rgb(model)[self.covered] - ref
        return float(np.sqrt(np.mean(diff ** 2)) / np.mean(ref))


def objective(fits, model):
    return float(np.mean([fit.rel_rmse(model) for fit in fits]))


# The octave count: the fewest whose best mean error is within this of the best count's (each
# octave costs exps per light lookup on the GPU; 4 octaves fit 1 point better than 3).
COUNT_TOLERANCE = 0.02
# The build-up factors searched (p, k_l, k_b): none (the papers' octaves) and a grid.
BUILD_UPS = ((0.0, 0.0, 0.0),) + tuple(itertools.product((0.5, 0.75, 1.0), (0.0, 0.25, 0.5, 1.0, 2.0),
                                                         (0.0, 0.05, 0.1, 0.25, 0.5)))


def grid_search(fits, log, build_ups=BUILD_UPS):
    """The best Octaves over a coarse grid of (a, b, c) with a <= b and ``build_ups`` per octave
    count, the count chosen by COUNT_TOLERANCE, then coordinate steps about the best of that
    count."""
    log(f"single scattering: mean rel. RMSE {objective(fits, octaves.SINGLE):.3f}")
    a_values, b_values, c_values = np.arange(1, 11) / 10, np.arange(1, 11) / 10, np.arange(6) / 5
    per_count = {}
    for count in range(2, octaves.MAX_OCTAVES + 1):
        candidates = [octaves.Octaves(count, float(a), float(b), float(c), *build_up)
                      for a, b, c in itertools.product(a_values, b_values, c_values) if a <= b
                      for build_up in build_ups]
        per_count[count] = min((objective(fits, model), model) for model in candidates)
        log(f"{count} octaves: {per_count[count][1]} mean rel. RMSE {per_count[count][0]:.3f}")
    lowest = min(error for error, _ in per_count.values())
    best = next(per_count[count] for count in sorted(per_count) if per_count[count][0] <= lowest + COUNT_TOLERANCE)
    fields = ("extinction", "energy", "anisotropy") + (("build_up", "build_up_light", "build_up_behind")
                                                       if best[1].build_up > 0.0 else ())
    return refine(fits, best, fields, log)[1]


def refine(fits, best, fields, log):
    """Coordinate steps of ``fields`` about ``best`` (error, Octaves); the best (error, Octaves)."""
    for step in (0.05, 0.02):
        for _ in range(3):
            for field, sign in itertools.product(fields, (-2, -1, 1, 2)):
                value = max(round(getattr(best[1], field) + sign * step * (2 if field == "build_up_light" else 1), 3), 0.0)
                model = replace(best[1], **{field: value})
                try:
                    model.validated()
                except CloudError:
                    continue
                best = min(best, (objective(fits, model), model), key=lambda item: item[0])
        log(f"refined at step {step}: {best[1]} mean rel. RMSE {best[0]:.3f}")
    return best


# Similarity (delta-Eddington) scaling of octaves i >= 1 (core/octaves.py): the forms searched,
# (name, m, similar_phase, fields fitted besides c): light extinction a^i (1 - s albedo |g|^m),
# view extinction 1 - s_v albedo |g|^m, anisotropy g c^i or g' c^(i-1).
SIMILARITY_FORMS = (("light, m=2", 2, False, ("similarity",)), ("light, m=1", 1, False, ("similarity",)),
                    ("light, g' phase, m=2", 2, True, ("similarity",)),
                    ("light, g' phase, m=1", 1, True, ("similarity",)),
                    ("view, m=2", 2, False, ("view_similarity",)), ("view, m=1", 1, False, ("view_similarity",)),
                    ("light and view, m=2", 2, False, ("similarity", "view_similarity")),
                    ("light and view, m=1", 1, False, ("similarity", "view_similarity")))
# A form replaces the build-up alone only if it lowers the fit clouds' mean error by this much
# (half a point: below it the choice would be noise of the fit clouds' Cycles images, 2 to 15 %).
SIMILARITY_GAIN = 0.005


def similarity_search(fits, base, log):
    """Per SIMILARITY_FORMS form: the best (fit mean error, Octaves) from ``base`` (today's form,
    fitted): a grid over c and the form's scales (0 to 1 by 0.1), then coordinate steps of them.
    a, b and the build-up are held: with them every form is today's octaves exactly at g = 0
    (c scales only g), so the g = 0 clouds (sparse and dense among them) cannot move."""
    out = {}
    steps = [float(v) for v in np.round(np.arange(0.0, 1.001, 0.1), 3)]
    for name, power, phase, fields in SIMILARITY_FORMS:
        form = replace(base, similarity_power=power, similar_phase=phase)
        candidates = [replace(form, anisotropy=c, **dict(zip(fields, scales)))
                      for c in steps for scales in itertools.product(steps, repeat=len(fields))]
        best = min(((objective(fits, model), model) for model in candidates), key=lambda item: item[0])
        log(f"similarity {name}: grid {best[1]} mean rel. RMSE {best[0]:.4f}")
        out[name] = refine(fits, best, fields + ("anisotropy",), log)
    return out


# -- the report ---------------------------------------------------------------------------------

CSV_COLUMNS = ("set", "case", "albedo", "density", "anisotropy", "width", "height", "cycles_samples",
               "cycles_noise_rel", "single_rel_rmse", "plain_octaves_rel_rmse", "build_up_octaves_rel_rmse",
               "octaves_rel_rmse", "single_alpha_rmse", "octaves_alpha_rmse")


def error_rows(name, fits, cycles, model, samples, plain, build_up):
    """Per cloud: single scattering, ``plain`` (the best octaves without build-up), ``build_up``
    (the best without similarity) and ``model`` (the real render_continuous(octaves=...)) against
    Cycles with BOUNCES bounces."""
    rows = []
    for fit in fits:
        single = render_continuous(fit.particles, fit.lights, fit.view)
        multi = render_continuous(fit.particles, fit.lights, fit.view, octaves=model)
        truth, noise, _ = cycles[fit.case.name]

        def rel(other):
            image = render_continuous(fit.particles, fit.lights, fit.view, octaves=other)
            return metrics.image_errors(image, truth)["rel_rmse_covered"]

        single_errors, multi_errors = metrics.image_errors(single, truth), metrics.image_errors(multi, truth)
        rows.append({"set": name, "case": fit.case.name, "albedo": fit.case.albedo[0], "density": fit.case.density,
                     "anisotropy": fit.case.anisotropy, "width": fit.view.width, "height": fit.view.height,
                     "cycles_samples": 2 * samples, "cycles_noise_rel": noise,
                     "single_rel_rmse": single_errors["rel_rmse_covered"],
                     "plain_octaves_rel_rmse": rel(plain), "build_up_octaves_rel_rmse": rel(build_up),
                     "octaves_rel_rmse": multi_errors["rel_rmse_covered"],
                     "single_alpha_rmse": single_errors["alpha_rmse"],
                     "octaves_alpha_rmse": multi_errors["alpha_rmse"]})
    return rows


def _constants(model):
    text = (f"n = {model.count}, a = {model.extinction:.3f}, b = {model.energy:.3f}, c = {model.anisotropy:.3f}; "
            f"build-up p = {model.build_up:.3f}, k_l = {model.build_up_light:.3f}, k_b = {model.build_up_behind:.3f}")
    if model.similarity > 0.0 or model.similar_phase or model.view_similarity > 0.0:
        text += (f"; similarity s = {model.similarity:.3f}, s_v = {model.view_similarity:.3f}, "
                 f"m = {model.similarity_power}{', anisotropy g/(1+|g|) c^(i-1)' if model.similar_phase else ''}")
    return text


def candidates_markdown(candidates):
    """The similarity forms searched: each one's constants, fit-set mean and held-out errors."""
    lines = ["", "Similarity forms searched (chosen by the fit clouds' mean; the held-out clouds only report; "
             "errors of the fit's per-pixel sums):", "",
             "| form | constants | fit mean | sparse | dense | forward_g0.8 |", "|---|---|---|---|---|---|"]
    for form, (model, fit_mean, held) in candidates.items():
        lines.append(f"| {form} | {_constants(model)} | {100 * fit_mean:.1f} % | "
                     + " | ".join(f"{100 * e:.1f} %" for e in held) + " |")
    return lines


def summary_markdown(model, plain, build_up, rows, seconds, candidates):
    lines = ["# Multiple-scattering octaves fitted against Cycles", "",
             f"Cycles 4.5, {BOUNCES} volume bounces, mean of seeds {SEEDS}; voxel size {VOXEL_SIZE}; "
             f"fit and report by bench/fit_octaves.py in {seconds:.0f} s.", "",
             f"Fitted (chosen): {_constants(model)}", "",
             f"Build-up without similarity (the form before issue 10's forward work): {_constants(build_up)}", "",
             f"Without build-up (the papers' octaves, fitted the same way): n = {plain.count}, "
             f"a = {plain.extinction:.3f}, b = {plain.energy:.3f}, c = {plain.anisotropy:.3f}", "",
             "| set | cloud | albedo | density | g | Cycles noise | single scattering | octaves without build-up "
             "| build-up, no similarity | octaves (chosen) |", "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['set']} | {r['case']} | {r['albedo']:g} | {r['density']:g} | {r['anisotropy']:g} | "
                     f"{100 * r['cycles_noise_rel']:.1f} % | {100 * r['single_rel_rmse']:.1f} % | "
                     f"{100 * r['plain_octaves_rel_rmse']:.1f} % | {100 * r['build_up_octaves_rel_rmse']:.1f} % | "
                     f"{100 * r['octaves_rel_rmse']:.1f} % |")
    for name in ("build_up_octaves_rel_rmse", "octaves_rel_rmse"):
        lines.append("")
        lines.append(f"Fit-set mean {name}: {100 * np.mean([r[name] for r in rows if r['set'] == 'fit']):.1f} %")
    return "\n".join(lines + candidates_markdown(candidates)) + "\n"


def gpu_rows(bench, cases, cycles, rounds=6, frames=3):
    """Per held-out cloud and gather: the GPU image with the shipped octaves (core/octaves.FITTED)
    and without against Cycles (HELD_OUT_SHOT), and the frame and gather-pass times at
    TIMING_SIZE: ``rounds`` alternating rounds of ``frames`` warm frames, the on/off ratio of
    each round (its two halves ran back to back) and their median (the 2 shared cores' other
    load moves whole rounds)."""
    rows = []
    for case in cases:
        blocks, shot, truth = configs.cloud_blocks(case), shot_for(case, HELD_OUT_SHOT), cycles[case.name][0]
        for gather in ("VOLUME", "PAPER"):
            base = replace(configs.QUICK.render, gather_mode=gather)
            chosen = {False: base, True: replace(base, multiple_scattering=True)}
            row = {"case": case.name, "gather": gather}
            for on, settings in chosen.items():
                image = bench.renderer.render(blocks, shot.lights(), bench.view(shot), settings).image
                row["octaves_rel_rmse" if on else "single_rel_rmse"] = \
                    metrics.image_errors(image, truth)["rel_rmse_covered"]
            timed = {False: [], True: []}
            for _ in range(rounds):
                for on, settings in chosen.items():
                    timed[on].append(bench.time_ours(blocks, shot.sized(TIMING_SIZE), settings, frames=frames)[1])
            for key, name in (("frame_ms_median", "frame"), ("pass_gather_ms", "gather")):
                off = np.array([t[key] for t in timed[False]])
                on = np.array([t[key] for t in timed[True]])
                row.update({f"single_{name}_ms": float(np.median(off)), f"octaves_{name}_ms": float(np.median(on)),
                            f"{name}_ratio": float(np.median(on / off))})
            rows.append(row)
    return rows


def gpu_markdown(rows, renderer):
    lines = ["# The fitted octaves on the GPU gathers", "",
             f"VOLUME: core/octaves.FITTED = {octaves.FITTED}; PAPER (no per-octave view transmittance): "
             f"FITTED_WITHOUT_VIEW = {octaves.FITTED_WITHOUT_VIEW}; {renderer}; QUICK render settings. Rel. RMSE against "
             f"Cycles with {BOUNCES} bounces at {HELD_OUT_SHOT.width} x {HELD_OUT_SHOT.height}; frame and "
             f"gather-pass ms at {TIMING_SIZE} x {TIMING_SIZE} (median rounds) and the median of the rounds' "
             "octaves / single ratios.", "",
             "| cloud | gather | single scattering | octaves | frame ms single | frame ms octaves | frame ratio "
             "| gather ms single | gather ms octaves | gather ratio |", "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['case']} | {r['gather']} | {100 * r['single_rel_rmse']:.1f} % | "
                     f"{100 * r['octaves_rel_rmse']:.1f} % | {r['single_frame_ms']:.1f} | "
                     f"{r['octaves_frame_ms']:.1f} | "
                     f"{r['frame_ratio']:.2f} | {r['single_gather_ms']:.1f} | {r['octaves_gather_ms']:.1f} | "
                     f"{r['gather_ratio']:.2f} |")
    return "\n".join(lines) + "\n"


def write_test_data(bench, path):
    """tests/data/octaves_cycles.npz: TEST_CASE by Cycles with BOUNCES bounces (mean of SEEDS)."""
    truth, noise, seconds = cycles_images(bench, [TEST_CASE], TEST_SHOT, TEST_SAMPLES, TEST_VOXEL_SIZE)[TEST_CASE.name]
    np.savez_compressed(path, image=truth.astype(np.float32), noise_rel=noise, bounces=BOUNCES,
                        samples=2 * TEST_SAMPLES, voxel_size=TEST_VOXEL_SIZE, seconds=seconds)
    bench.log(f"wrote {path}: Cycles noise {100 * noise:.1f} % in {seconds:.0f} s")


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--work", default="out/octaves", help="VDB files and EXR images (not committed)")
    parser.add_argument("--output", default="bench/results")
    parser.add_argument("--test-data", action="store_true", help="render tests/data/octaves_cycles.npz only")
    parser.add_argument("--no-gpu", action="store_true", help="skip the GPU images and timings")
    parser.add_argument("--gpu-only", action="store_true", help="only the GPU images and timings (no fit)")
    parser.add_argument("--shipped-build-up", action="store_true",
                        help="take the build-up form's constants from core/octaves.FITTED_WITHOUT_VIEW (its "
                             "grid search reproduces them) and fit only the similarity on top")
    args = parser.parse_args(argv)
    ensure_gpu()
    bench = Bench(configs.QUICK, args.output, args.work)
    output = Path(args.output)
    output.mkdir(parents=True, exist_ok=True)
    if args.test_data:
        write_test_data(bench, Path(__file__).resolve().parent.parent / "tests" / "data" / "octaves_cycles.npz")
        return
    start = time.perf_counter()
    held_truth = cycles_images(bench, HELD_OUT_CASES, HELD_OUT_SHOT, HELD_OUT_SAMPLES, VOXEL_SIZE)
    if not args.gpu_only:
        fit_truth = cycles_images(bench, FIT_CASES, FIT_SHOT, SAMPLES, VOXEL_SIZE)
        fits = [CloudFit(bench, case, FIT_SHOT, fit_truth[case.name][0]) for case in FIT_CASES]
        held = [CloudFit(bench, case, HELD_OUT_SHOT, held_truth[case.name][0]) for case in HELD_OUT_CASES]
        bench.log(f"reference samples lit: {sum(len(f.per_light[0][0]) for f in fits + held):,} "
                  f"in {time.perf_counter() - start:.0f} s")
        plain = grid_search(fits, bench.log, build_ups=BUILD_UPS[:1])
        build_up = octaves.FITTED_WITHOUT_VIEW if args.shipped_build_up else grid_search(fits, bench.log)
        forms = similarity_search(fits, build_up, bench.log)
        candidates = {name: (found, error, [fit.rel_rmse(found) for fit in held])
                      for name, (error, found) in forms.items()}
        error, model = min(forms.values(), key=lambda item: item[0])
        if error >= objective(fits, build_up) - SIMILARITY_GAIN:
            bench.log(f"no similarity form beats the build-up alone by {SIMILARITY_GAIN}: keeping {build_up}")
            model = build_up
        if model != octaves.FITTED:
            bench.log(f"the fit {model} is not core/octaves.FITTED {octaves.FITTED}: update FITTED")
        if not args.shipped_build_up and build_up != octaves.FITTED_WITHOUT_VIEW:
            bench.log(f"the build-up form {build_up} is not core/octaves.FITTED_WITHOUT_VIEW: update it")
        rows = error_rows("fit", fits, fit_truth, model, SAMPLES, plain, build_up) + error_rows(
            "held-out", held, held_truth, model, HELD_OUT_SAMPLES, plain, build_up)
        header = machine_header("octaves", bench.cycles_blender) + [f"octaves fitted: {model}"]
        write_csv(output / "octaves_fit.csv", header, CSV_COLUMNS, rows)
        (output / "octaves_fit.md").write_text(summary_markdown(model, plain, build_up, rows,
                                                                time.perf_counter() - start, candidates))
        print((output / "octaves_fit.md").read_text())
    if not args.no_gpu:
        on_gpu = gpu_rows(bench, HELD_OUT_CASES, held_truth)
        header = machine_header("octaves", bench.cycles_blender) + [f"octaves: {octaves.FITTED}"]
        write_csv(output / "octaves_gpu.csv", header, tuple(on_gpu[0]), on_gpu)
        (output / "octaves_gpu.md").write_text(gpu_markdown(on_gpu, gpu.platform.renderer_get()))
        print((output / "octaves_gpu.md").read_text())


if __name__ == "__main__":
    main()
    sys.stdout.flush()
    os._exit(0)
