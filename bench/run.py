"""The benchmark driver: frame time against error for our hierarchical renderer, the flat (b = 1)
method, EEVEE and Cycles; the paper's block-count curve; quality sweeps; cost growth with N.

    .venv-5.3/bin/python bench/run.py --plan quick --output bench/results     (make bench)
    .venv-5.3/bin/python bench/run.py --plan full  --output bench/results     (make bench-full)

Ground truths: the continuous single-scattering reference (core.reference_continuous) for
every configuration, and Cycles (Blender 4.5, see cycles_reference) where the plan says so,
the mean of two seeds, its noise measured from their difference. Tables go to
``<output>/<plan>_*.csv`` with a comment header naming the machine, Blender and renderer.
"""

if __name__ == "__main__" and not __package__:
    # Run as a script: as a module of the package, so its relative imports work (as_package.py).
    import as_package
    as_package.run("run")
    raise SystemExit(0)

import argparse
import csv
import hashlib
import json
import math
import os
import platform
import sys
import time
from dataclasses import replace
from pathlib import Path

import bpy
import gpu
import numpy as np

from .. import scene_bridge
from ..core.particles import expand_particles, flat_blocks
from ..core.rays import camera_rays, iter_tile_hits
from ..core.reference_continuous import render_continuous
from ..core.reference_discrete import hit_optical_depth, particle_arrays, render_discrete
from ..core.supersample import REFERENCE_SUBPIXELS
from ..gpu_start import ensure_gpu
from ..gpu_shaders.renderer import CloudRenderer
from . import configs, cycles_reference, eevee_contender, metrics, plots

PASSES = ("impostor", "light", "gather", "readback")
# Cycles single scattering, the continuous reference, Cycles with volume bounces (validation only).
ERROR_PREFIXES = ("cyc_", "cont_", "cycms_")
COLUMNS = (
    ("experiment", "case", "method", "particles", "blocks", "particles_per_block", "width", "height",
     "slices", "impostor_resolution", "light_resolution", "depth_detail", "self_shadowing", "multiple_scattering",
     "samples",
     "frame_ms_median", "frame_ms_min", "frame_ms_max", "frames", "python_ms_median")
    + tuple(f"pass_{name}_ms" for name in PASSES)
    + ("first_frame_ms", "texture_mb", "peak_rss_mb", "cycles_noise_rel")
    + tuple(prefix + name for prefix in ERROR_PREFIXES for name in metrics.ERROR_FIELDS)
)
VOXEL_COLUMNS = ("case", "voxel_size", "voxels", "voxelise_s", "alpha_rel_rmse", "od_rel_rmse", "covered_rays")


def machine_header(plan_name, cycles_blender):
    """Comment lines naming where and with what the numbers were measured."""
    return [
        f"plan: {plan_name}",
        f"date: {time.strftime('%Y-%m-%d %H:%M:%S')}",
        f"platform: {platform.platform()}",
        f"cpu_count: {os.cpu_count()}",
        f"processor: {platform.processor() or platform.machine()}",
        f"blender: {bpy.app.version_string}",
        f"gpu_renderer: {gpu.platform.renderer_get()}",
        f"gpu_version: {gpu.platform.version_get()}",
        f"cycles_blender: {cycles_blender}",
        f"commit: {_commit()}",
    ]


def _commit():
    """The repository's HEAD and whether the working tree differed from it (the code measured)."""
    import subprocess

    repo = Path(__file__).resolve().parent.parent
    try:
        head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=repo, capture_output=True,
                              text=True, timeout=10).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=repo,
                               capture_output=True, text=True, timeout=10).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return f"{head}{' (working tree modified)' if dirty else ''}" if head else "unknown"


def write_csv(path, header, columns, rows):
    with open(path, "w", newline="") as f:
        for line in header:
            f.write(f"# {line}\n")
        writer = csv.DictWriter(f, fieldnames=list(columns), extrasaction="raise")
        writer.writeheader()
        for row in rows:
            writer.writerow({name: _cell(row.get(name, "")) for name in columns})


def _cell(value):
    if isinstance(value, float):
        return f"{value:.6g}"
    return value


def read_csv(path):
    with open(path) as f:
        return list(csv.DictReader(line for line in f if not line.startswith("#")))


def shot_view(shot):
    """The View of ``shot``'s camera, built by the add-on's scene bridge from a Blender camera
    (in a fresh empty file)."""
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    camera = cycles_reference.add_camera(scene, shot.camera_spec())
    return scene_bridge.view_from_camera(scene, camera, shot.width, shot.height, bpy.context.evaluated_depsgraph_get())


class Bench:
    def __init__(self, plan, output, work, use_cycles=True, use_eevee=True):
        self.plan = plan
        self.output = Path(output)
        self.work = Path(work)
        self.output.mkdir(parents=True, exist_ok=True)
        self.work.mkdir(parents=True, exist_ok=True)
        self.use_cycles = use_cycles
        self.use_eevee = use_eevee and plan.eevee
        # Every frame does all its work (an animated cloud, a moving light): no reuse of the
        # previous frame's impostors and slices. ``static_renderer`` reuses them (a still view).
        self.renderer = CloudRenderer(reuse=False)
        self.static_renderer = CloudRenderer(reuse=True)
        self.cycles_blender = "not run"
        self.tables = {}
        self.notes = []
        self._views = {}
        self._continuous = {}

    # -- shared pieces ----------------------------------------------------------------------

    def log(self, message):
        print(f"[bench {time.strftime('%H:%M:%S')}] {message}", flush=True)

    def view(self, shot):
        """The View of ``shot``'s camera (``shot_view``), made once per shot."""
        if shot not in self._views:
            self._views[shot] = shot_view(shot)
        return self._views[shot]

    def time_ours(self, blocks, shot, settings, frames=None, raw=False, renderer=None, moving=None):
        """Render ``frames`` warm frames (after one warm-up); returns (image, timing row), or with
        ``raw`` (image, the per-frame measurements for ``merge_rounds``). ``moving``: "camera" or
        "light" turns that by 1 degree a frame (configs.turned) instead of a still shot."""
        renderer = renderer or self.renderer
        if all(len(p.radii) == 1 for p in blocks.prototypes):
            # b = 1 is the paper's flat particle method (every particle its own billboard, back to
            # front), unchanged by the VOLUME default, so the comparison stays honest (issue 9).
            settings = replace(settings, gather_mode="PAPER")
        count = frames or self.plan.frames
        shots = [shot if moving is None else configs.turned(shot, moving, index) for index in range(count + 1)]
        frame_ms, pass_ms, python_ms = [], [], []
        for this in shots:
            view, lights = self.view(this), this.lights()
            start = time.perf_counter()
            result = renderer.render(blocks, lights, view, settings)
            wall = (time.perf_counter() - start) * 1e3
            frame_ms.append(wall)
            pass_ms.append(result.timings)
            python_ms.append(wall - sum(result.timings.values()))
        # The first frame is the warm-up (shader compilation, targets, the first impostors).
        first_ms, frame_ms, pass_ms, python_ms = frame_ms[0], frame_ms[1:], pass_ms[1:], python_ms[1:]
        if raw:
            return result.image, {"frame_ms": frame_ms, "pass_ms": pass_ms, "python_ms": python_ms,
                                  "first_ms": first_ms, "settings": settings}
        return result.image, self.timing_row(frame_ms, pass_ms, python_ms, first_ms, settings, renderer)

    def merge_rounds(self, rounds):
        """One timing row from several rounds of ``time_ours(..., raw=True)``."""
        return self.timing_row(sum((r["frame_ms"] for r in rounds), []), sum((r["pass_ms"] for r in rounds), []),
                               sum((r["python_ms"] for r in rounds), []), rounds[0]["first_ms"],
                               rounds[0]["settings"], self.renderer)

    def timing_row(self, frame_ms, pass_ms, python_ms, first_ms, settings, renderer):
        row = metrics.timing_summary(frame_ms, pass_ms, python_ms)
        row.update(first_frame_ms=first_ms, texture_mb=renderer.texture_bytes() / 2 ** 20,
                   peak_rss_mb=metrics.peak_memory_mb(), slices=settings.slices,
                   impostor_resolution=settings.impostor_resolution,
                   light_resolution=settings.light_resolution, depth_detail=settings.depth_detail,
                   self_shadowing=int(settings.self_shadowing),
                   multiple_scattering=int(settings.multiple_scattering))
        return row

    @staticmethod
    def describe(case, blocks, shot, **extra):
        ids = np.asarray(blocks.prototype_ids)
        counts = np.array([len(p.radii) for p in blocks.prototypes])
        return {"case": case.name, "particles": int(counts[ids].sum()), "blocks": len(blocks),
                "particles_per_block": int(counts.max()), "width": shot.width, "height": shot.height, **extra}

    @staticmethod
    def errors(row, image, truths):
        """Add the errors of ``image`` against each ground truth present (cyc_, cont_)."""
        for prefix, truth in truths.items():
            if truth is not None and truth is not image:
                for name, value in metrics.image_errors(image, truth).items():
                    row[prefix + name] = value
        return row

    def continuous(self, particles, shot, key=None):
        """The continuous reference of ``particles`` from ``shot`` (kept under ``key`` if given)."""
        if key is not None and (key, shot) in self._continuous:
            return self._continuous[(key, shot)]
        start = time.perf_counter()
        image = render_continuous(particles, shot.lights(), self.view(shot))
        self.log(f"continuous reference {shot.width}x{shot.height}, {len(particles['radii'])} particles: "
                 f"{time.perf_counter() - start:.1f} s")
        if key is not None:
            self._continuous[(key, shot)] = image
        return image

    def cycles_job(self, name, case, particles, shot, voxel_size, renders):
        """A Cycles job for ``particles`` (the VDB written now); ``renders``: [(tag, samples, seed)]
        or [(tag, samples, seed, volume bounces)]."""
        start = time.perf_counter()
        grid, origin = cycles_reference.voxelise(particles["positions"], particles["radii"],
                                                 particles["densities"], voxel_size, smooth=particles["smooth"])
        vdb = self.work / f"{name}.vdb"
        cycles_reference.write_vdb(vdb, grid, origin, voxel_size)
        self.log(f"voxelised {name}: {grid.shape} at {voxel_size} in {time.perf_counter() - start:.1f} s")
        digest = hashlib.sha1(grid.tobytes() + np.asarray([*origin, voxel_size]).tobytes()).hexdigest()
        # The pixel filter is part of the job (and so of the reuse key: renders before issue 14
        # had Blackman-Harris at 0.01 px, centre samples).
        return {"vdb": str(vdb), "grid_sha1": digest, "camera": shot.camera_spec(), "lights": shot.light_specs(),
                "pixel_filter": list(cycles_reference.PIXEL_FILTER),
                "albedo": list(case.albedo), "anisotropy": case.anisotropy, "name": name,
                "renders": [{"tag": tag, "samples": samples, "seed": seed,
                             "volume_bounces": bounces[0] if bounces else 0,
                             "exr": str(self.work / f"{name}_{tag}.exr")} for tag, samples, seed, *bounces in renders]}

    def run_cycles(self, jobs):
        """Render the jobs in Blender 4.5; returns {(job name, tag): (image, seconds)}.

        A render whose EXR is already in the work folder from the same VDB, camera, lights,
        optics, samples and seed (its ``.key`` file) is reused, with the seconds it took then."""
        def key(job, render):
            described = {k: v for k, v in job.items() if k != "renders"}
            extra = [render["pixel_filter"]] if "pixel_filter" in render else []   # a render's own filter
            return json.dumps([described, render["samples"], render["seed"], render["volume_bounces"], *extra],
                              sort_keys=True)

        def cached(job, render):
            try:
                with open(render["exr"] + ".key") as f:
                    stored = json.load(f)
            except (OSError, ValueError):
                return None
            return stored if stored["key"] == key(job, render) and os.path.exists(render["exr"]) else None

        todo = [{**job, "renders": [r for r in job["renders"] if cached(job, r) is None]} for job in jobs]
        todo = [job for job in todo if job["renders"]]
        start = time.perf_counter()
        if todo:
            result = cycles_reference.run_cycles_jobs(todo, self.work / "cycles_jobs.json")
            seconds = {item["exr"]: item["seconds"] for item in result["renders"]}
            for job in todo:
                for render in job["renders"]:
                    with open(render["exr"] + ".key", "w") as f:
                        json.dump({"key": key(job, render), "seconds": seconds[render["exr"]],
                                   "blender": result["blender"]}, f)
        out = {}
        for job in jobs:
            for render in job["renders"]:
                stored = cached(job, render)
                self.cycles_blender = stored["blender"]
                out[(job["name"], render["tag"])] = (cycles_reference.read_exr(render["exr"]), stored["seconds"])
        self.log(f"Cycles ({self.cycles_blender}): {sum(len(j['renders']) for j in todo)} renders "
                 f"({len(out)} with reused ones) in {time.perf_counter() - start:.0f} s")
        return out

    def cycles_truth(self, rendered, name, rows_extra):
        """The reference (mean of seeds 0 and 1) and the Cycles rows (reference and low samples)."""
        first, first_s = rendered[(name, "ref0")]
        second, second_s = rendered[(name, "ref1")]
        truth = 0.5 * (first + second)
        _, noise_rel = metrics.seed_noise(first, second)
        # The mean of the two seeds has 1/sqrt(2) of one image's noise.
        truth_noise = noise_rel / np.sqrt(2.0)
        low, low_s = rendered[(name, "low")]
        rows = []
        for method, image, seconds, samples, noise in (
                ("cycles_ref", truth, first_s + second_s, 2 * self.plan.cycles_samples, truth_noise),
                ("cycles_low", low, low_s, self.plan.cycles_low_samples, None)):
            rows.append({**rows_extra, "method": method, "samples": samples, "frames": 1,
                         "frame_ms_median": seconds * 1e3, "frame_ms_min": seconds * 1e3,
                         "frame_ms_max": seconds * 1e3, "cycles_noise_rel": noise if noise is not None else "",
                         "_image": image})
        return truth, truth_noise, rows

    def cycles_renders(self):
        return [("ref0", self.plan.cycles_samples, 0), ("ref1", self.plan.cycles_samples, 1),
                ("low", self.plan.cycles_low_samples, 2)]

    # -- experiments --------------------------------------------------------------------------

    def validation(self):
        """References against Cycles on three clouds; self-shadowing on and off; multiple
        scattering on and off against Cycles with volume bounces; voxel sizes."""
        plan = self.plan
        rows, voxel_rows, jobs, inputs = [], [], [], []
        for case in plan.validation_cases:
            shot = configs.backlit(plan.validation_shot) if case.anisotropy > 0.5 else plan.validation_shot
            blocks = configs.cloud_blocks(case)
            particles = expand_particles(blocks)
            view = self.view(shot)
            origins, directions = camera_rays(view)
            checked = particle_arrays(particles)
            exact = np.zeros(view.width * view.height)
            ray_end = np.full((view.height, view.width), np.inf)
            for hits in iter_tile_hits(view, particles["positions"], particles["radii"], ray_end):
                exact[hits["pixels"]] += np.bincount(hits["ray"], hit_optical_depth(hits, checked),
                                                     minlength=len(hits["pixels"]))
            for voxel_size in plan.voxel_sizes:
                start = time.perf_counter()
                grid, origin = cycles_reference.voxelise(particles["positions"], particles["radii"],
                                                         particles["densities"], voxel_size,
                                                         smooth=particles["smooth"])
                seconds = time.perf_counter() - start
                depth = cycles_reference.grid_optical_depth(grid, origin, voxel_size, origins.reshape(-1, 3),
                                                            directions.reshape(-1, 3))
                voxel_rows.append({"case": case.name, "voxel_size": voxel_size, "voxels": grid.size,
                                   "voxelise_s": seconds, **cycles_reference.voxelisation_error(exact, depth)})
            if self.use_cycles:
                multi_render = [("multi", plan.cycles_samples, 3, plan.multi_bounces)] if plan.multi_bounces else []
                job = self.cycles_job(f"validation_{case.name}", case, particles, shot, plan.voxel_size,
                                      self.cycles_renders() + multi_render)
                jobs.append(job)
            inputs.append((case, shot, blocks, particles))
        rendered = self.run_cycles(jobs) if jobs else {}
        for case, shot, blocks, particles in inputs:
            base = self.describe(case, blocks, shot, experiment="validation")
            continuous = self.continuous(particles, shot)
            truth = multi = None
            if rendered:
                truth, _, cycles_rows = self.cycles_truth(rendered, f"validation_{case.name}", base)
                rows += cycles_rows
                if plan.multi_bounces:
                    multi, seconds = rendered[(f"validation_{case.name}", "multi")]
                    rows.append({**base, "method": "cycles_multi", "samples": plan.cycles_samples, "frames": 1,
                                 "frame_ms_median": seconds * 1e3, "frame_ms_min": seconds * 1e3,
                                 "frame_ms_max": seconds * 1e3, "_image": multi})
            truths = {"cyc_": truth, "cont_": continuous, "cycms_": multi}
            rows.append({**base, "method": "continuous_ref", "_image": continuous})
            # Pixel-averaged, as Cycles' pixels are (docs/accuracy.md "Aliasing"): against Cycles, its
            # difference from continuous_ref is the aliasing share.
            averaged = render_continuous(particles, shot.lights(), self.view(shot), subpixels=REFERENCE_SUBPIXELS)
            rows.append({**base, "method": "continuous_ref_averaged", "_image": averaged})
            for shadowing in (False, True):
                start = time.perf_counter()
                image = render_discrete(particles, shot.lights(), self.view(shot), self_shadowing=shadowing)
                ms = (time.perf_counter() - start) * 1e3
                rows.append({**base, "method": "discrete_ref", "self_shadowing": int(shadowing), "frames": 1,
                             "frame_ms_median": ms, "frame_ms_min": ms, "frame_ms_max": ms, "_image": image})
                for method, these in (("hierarchical", blocks), ("flat", flat_blocks(blocks))):
                    image, timing = self.time_ours(these, shot, replace(plan.render, self_shadowing=shadowing),
                                                   frames=3)
                    rows.append({**base, **timing, "method": method, "_image": image})
            # Multiple scattering: the octaves (core/octaves.py; self-shadowing at its default).
            for method, these in (("hierarchical", blocks), ("flat", flat_blocks(blocks))):
                image, timing = self.time_ours(these, shot, replace(plan.render, multiple_scattering=True), frames=3)
                rows.append({**base, **timing, "method": method, "_image": image})
            for row in rows:
                if row["case"] == case.name and "_image" in row:
                    self.errors(row, row["_image"], truths)
        self.tables["validation"] = rows
        self.tables["voxels"] = voxel_rows

    def contenders(self):
        """Every method on the N = 8000 cloud at one resolution, and the headline at 512 x 512."""
        plan = self.plan
        case, shot = plan.contender_case, plan.contender_shot
        blocks = configs.cloud_blocks(case)
        particles = expand_particles(blocks)
        flat = flat_blocks(blocks)
        base = self.describe(case, blocks, shot, experiment="contenders")
        rows, truth, job = [], None, None
        if self.use_cycles or self.use_eevee:
            job = self.cycles_job("contenders", case, particles, shot, plan.voxel_size,
                                     self.cycles_renders() if self.use_cycles else [])
        if self.use_cycles:
            truth, _, rows = self.cycles_truth(self.run_cycles([job]), "contenders", base)
        continuous = self.continuous(particles, shot, key=case.name)
        truths = {"cyc_": truth, "cont_": continuous}
        rows.append({**base, "method": "continuous_ref", "_image": continuous})
        sweep = {(s, plan.render.impostor_resolution) for s in plan.slices}
        sweep |= {(plan.render.slices, r) for r in plan.impostor_resolutions}
        for slices, resolution in sorted(sweep):
            for shadowing in plan.contender_self_shadowing:
                settings = replace(plan.render, slices=slices, impostor_resolution=resolution,
                                   self_shadowing=shadowing)
                image, timing = self.time_ours(blocks, shot, settings)
                rows.append({**base, **timing, "method": "hierarchical", "_image": image})
                if resolution == plan.render.impostor_resolution:
                    image, timing = self.time_ours(flat, shot, settings)
                    rows.append({**base, **timing, "method": "flat", "_image": image})
        # The FINE depth detail (core/model.py DEPTH_DETAILS) at the default slices and resolution.
        image, timing = self.time_ours(blocks, shot, replace(plan.render, depth_detail="FINE"))
        rows.append({**base, **timing, "method": "hierarchical_fine", "_image": image})
        # A still view: the renderer reuses the impostors and light slices of the previous frame.
        image, timing = self.time_ours(blocks, shot, plan.render, renderer=self.static_renderer)
        rows.append({**base, **timing, "method": "hierarchical_still", "_image": image})
        # Reuse while the camera orbits or the sun turns past the reuse tolerances: each frame
        # rebuilds what depends on the moving direction and keeps the rest (timed only).
        for moving in ("camera", "light"):
            renderer = CloudRenderer(reuse=True)
            _, timing = self.time_ours(blocks, shot, plan.render, renderer=renderer, moving=moving)
            renderer.free()
            rows.append({**base, **timing, "method": f"hierarchical_{moving}_moves"})
        if self.use_eevee:
            distance = float(np.linalg.norm(np.subtract(shot.location, shot.target)))
            for name, settings in eevee_contender.variants(distance, case.cloud_radius).items():
                image, first, seconds = eevee_contender.render_eevee(job, settings, plan.eevee_frames,
                                                                     self.work / f"{name}.exr")
                ms = [s * 1e3 for s in seconds]
                self.log(f"{name}: first {first:.1f} s, warm {np.median(seconds):.1f} s")
                rows.append({**base, "method": name, "frames": len(ms), "frame_ms_median": float(np.median(ms)),
                             "frame_ms_min": min(ms), "frame_ms_max": max(ms), "first_frame_ms": first * 1e3,
                             "_image": image})
        for row in rows:
            if "_image" in row:   # the moving camera and light rows are timed only
                self.errors(row, row["_image"], truths)
        # The headline size: our two methods (and EEVEE's defaults) timed at 512 x 512, errors
        # against the continuous reference there.
        big = shot.sized(plan.headline_size)
        big_truth = {"cont_": self.continuous(particles, big, key=case.name)}
        big_base = self.describe(case, blocks, big, experiment="headline")
        for method, these, settings in (("hierarchical", blocks, plan.render), ("flat", flat, plan.render),
                                        ("hierarchical_fine", blocks, replace(plan.render, depth_detail="FINE"))):
            image, timing = self.time_ours(these, big, settings)
            rows.append(self.errors({**big_base, **timing, "method": method}, image, big_truth))
        if self.use_eevee:
            big_job = {**job, "camera": big.camera_spec()}
            distance = float(np.linalg.norm(np.subtract(big.location, big.target)))
            best = eevee_contender.variants(distance, case.cloud_radius)["eevee_best"]
            image, first, seconds = eevee_contender.render_eevee(big_job, best, plan.eevee_frames,
                                                                 self.work / "eevee_headline.exr")
            ms = [s * 1e3 for s in seconds]
            rows.append(self.errors({**big_base, "method": "eevee_best", "frames": len(ms),
                                     "frame_ms_median": float(np.median(ms)), "frame_ms_min": min(ms),
                                     "frame_ms_max": max(ms), "first_frame_ms": first * 1e3}, image, big_truth))
        self.tables["contenders"] = rows

    def figure5(self):
        """N = 8000 particles in 1 to 8000 blocks: frame time and error of ours and of flat.

        The configurations are timed in interleaved rounds (each round a few frames of every
        one), so a burst of load from other processes spreads over all of them."""
        plan = self.plan
        configurations = []
        for count in plan.block_counts:
            case = plan.fig5_case.with_blocks(count)
            blocks = configs.cloud_blocks(case)
            truths = {"cont_": self.continuous(expand_particles(blocks), plan.fig5_shot)}
            base = self.describe(case, blocks, plan.fig5_shot, experiment="figure5")
            for method, these in (("hierarchical", blocks), ("flat", flat_blocks(blocks))):
                configurations.append((base, method, these, truths))
        timings = [[] for _ in configurations]
        images = [None] * len(configurations)
        for _ in range(plan.fig5_rounds):
            for index, (base, method, these, _) in enumerate(configurations):
                images[index], timing = self.time_ours(these, plan.fig5_shot, plan.render, raw=True)
                timings[index].append(timing)
        rows = []
        for (base, method, _, truths), image, rounds in zip(configurations, images, timings):
            row = self.merge_rounds(rounds)
            rows.append(self.errors({**base, **row, "method": method}, image, truths))
            if method == "flat":
                self.log(f"figure 5: M = {base['blocks']}: {rows[-2]['frame_ms_median']:.1f} ms, "
                         f"flat {row['frame_ms_median']:.1f} ms")
        self.tables["figure5"] = rows

    def sweeps(self):
        """Image size (time; error against the continuous reference up to 512) and N growth."""
        plan = self.plan
        case = plan.contender_case
        blocks = configs.cloud_blocks(case)
        particles = expand_particles(blocks)
        rows = []
        for size in plan.image_sizes:
            shot = plan.contender_shot.sized(size)
            truths = {"cont_": self.continuous(particles, shot, key=case.name) if size <= 512 else None}
            base = self.describe(case, blocks, shot, experiment="image_size")
            for method, these in (("hierarchical", blocks), ("flat", flat_blocks(blocks))):
                image, timing = self.time_ours(these, shot, plan.render)
                rows.append(self.errors({**base, **timing, "method": method}, image, truths))
        for count, per_block in plan.growth:
            n = count * per_block
            # The same ball and optical thickness at every N: particle volume x count fixed.
            grown = replace(case, name=f"growth_N{n}", particles=n, blocks=count,
                            particle_radius=case.particle_radius * (case.particles / n) ** (1.0 / 3.0))
            grown_blocks = configs.cloud_blocks(grown)
            base = self.describe(grown, grown_blocks, plan.contender_shot, experiment="growth")
            methods = [("hierarchical", grown_blocks)]
            if n <= plan.flat_growth_limit:
                methods.append(("flat", flat_blocks(grown_blocks)))
            for method, these in methods:
                _, timing = self.time_ours(these, plan.contender_shot, plan.render)
                rows.append({**base, **timing, "method": method})
            self.log(f"growth N = {n}: " + ", ".join(f"{r['method']} {r['frame_ms_median']:.0f} ms"
                                                      for r in rows[-len(methods):]))
        self.tables["sweeps"] = rows

    # -- output -------------------------------------------------------------------------------

    def points_to_volume(self):
        result = cycles_reference.points_to_volume_overlap()
        self.notes.append(f"Geometry Nodes Points to Volume, two spheres of density 1 overlapping: "
                          f"{result['overlap_density']:.3g} in the overlap, {result['single_density']:.3g} "
                          f"in one sphere ({'a union' if result['overlap_density'] < 1.5 else 'a sum'})")

    def write(self):
        header = machine_header(self.plan.name, self.cycles_blender) + [f"note: {n}" for n in self.notes]
        written = []
        for name, rows in self.tables.items():
            path = self.output / f"{self.plan.name}_{name}.csv"
            clean = [{k: v for k, v in row.items() if not k.startswith("_")} for row in rows]
            write_csv(path, header, VOXEL_COLUMNS if name == "voxels" else COLUMNS, clean)
            written.append(path)
        self.plot()
        summary_markdown(self.output, self.plan.name)
        return written

    def plot(self):
        name = self.plan.name
        rows = [{k: v for k, v in r.items() if not k.startswith("_")} for r in self.tables.get("contenders", [])]
        rows = [r for r in rows if r.get("experiment") == "contenders" and r["method"] != "continuous_ref"]
        if rows:
            for field, label in (("cyc_rel_rmse_covered", "Cycles"), ("cont_rel_rmse_covered", "continuous reference")):
                plots.time_against_error(rows, self.output / f"{name}_pareto_{field[:4].strip('_')}.png", field,
                                         f"Frame time against error vs {label} "
                                         f"(N = {rows[0]['particles']}, {rows[0]['width']}x{rows[0]['height']})")
        if self.tables.get("figure5"):
            first = self.tables["figure5"][0]
            plots.figure5(self.tables["figure5"], self.output / f"{name}_figure5.png",
                          f"N = {first['particles']} particles, {first['width']}x{first['height']}")
        growth = [r for r in self.tables.get("sweeps", []) if r["experiment"] == "growth"]
        if growth:
            plots.time_against_n(growth, self.output / f"{name}_time_vs_n.png",
                                 f"Frame time against N ({growth[0]['width']}x{growth[0]['height']})")


def _pct(value):
    return f"{100.0 * float(value):.1f} %" if value not in ("", None) and math.isfinite(float(value)) else "-"


def _ms(value):
    return f"{float(value):.0f}" if value not in ("", None) else "-"


def _table(rows, columns):
    """A markdown table of ``rows`` with ``columns`` [(title, function of a row)]."""
    lines = ["| " + " | ".join(title for title, _ in columns) + " |",
             "|" + "---|" * len(columns)]
    lines += ["| " + " | ".join(str(cell(row)) for _, cell in columns) + " |" for row in rows]
    return "\n".join(lines)


_CONFIG = [("method", lambda r: r["method"]), ("case", lambda r: r["case"]),
           ("size", lambda r: f"{r['width']}x{r['height']}"), ("slices", lambda r: r["slices"] or "-"),
           ("impostor", lambda r: r["impostor_resolution"] or "-"),
           ("self-shadow", lambda r: r["self_shadowing"] if r["self_shadowing"] != "" else "-"),
           ("multiple scattering", lambda r: r["multiple_scattering"] if r["multiple_scattering"] != "" else "-")]
_TIME = [("frame ms (median)", lambda r: _ms(r["frame_ms_median"])),
         ("min-max", lambda r: f"{_ms(r['frame_ms_min'])}-{_ms(r['frame_ms_max'])}" if r["frame_ms_min"] else "-")]
_ERRORS = [("rel. RMSE vs Cycles", lambda r: _pct(r["cyc_rel_rmse_covered"])),
           ("rel. RMSE vs continuous", lambda r: _pct(r["cont_rel_rmse_covered"])),
           ("alpha RMSE vs continuous", lambda r: f"{float(r['cont_alpha_rmse']):.4f}" if r["cont_alpha_rmse"] else "-")]
_MULTI = [("rel. RMSE vs Cycles with volume bounces", lambda r: _pct(r["cycms_rel_rmse_covered"]))]


def summary_markdown(output, plan_name):
    """Markdown tables and headline ratios from the CSVs of one plan (pasted into docs/benchmarks.md)."""
    output = Path(output)
    parts = [f"<!-- generated by bench/run.py from {plan_name}_*.csv -->"]
    path = output / f"{plan_name}_validation.csv"
    if path.exists():
        rows = read_csv(path)
        parts += ["### References against Cycles", _table(rows, _CONFIG[:2] + [
            ("Cycles noise (mean of 2 seeds)", lambda r: _pct(r["cycles_noise_rel"]) if r["cycles_noise_rel"] else "")]
            + _CONFIG[5:] + _TIME[:1] + _ERRORS + _MULTI)]
    path = output / f"{plan_name}_voxels.csv"
    if path.exists():
        parts += ["### Voxelisation error (optical depth along the camera rays)", _table(read_csv(path), [
            ("case", lambda r: r["case"]), ("voxel size", lambda r: r["voxel_size"]),
            ("voxels", lambda r: r["voxels"]), ("alpha rel. RMSE", lambda r: _pct(r["alpha_rel_rmse"])),
            ("optical depth rel. RMSE", lambda r: _pct(r["od_rel_rmse"]))])]
    path = output / f"{plan_name}_contenders.csv"
    if path.exists():
        rows = [r for r in read_csv(path) if r["method"] != "continuous_ref"]
        parts += ["### Contenders", _table(rows, _CONFIG[:1] + _CONFIG[2:] + [
            ("samples", lambda r: r["samples"] or "-")] + _TIME + _ERRORS)]
    path = output / f"{plan_name}_figure5.csv"
    if path.exists():
        rows = read_csv(path)
        hier = {int(r["blocks"]): r for r in rows if r["method"] == "hierarchical"}
        flat = {int(r["blocks"]): r for r in rows if r["method"] == "flat"}
        parts += ["### Figure 5: N particles in M blocks", _table(sorted(hier.values(), key=lambda r: int(r["blocks"])), [
            ("blocks M", lambda r: r["blocks"]), ("particles per block", lambda r: r["particles_per_block"]),
            ("hierarchical ms", lambda r: _ms(r["frame_ms_median"])),
            ("fps", lambda r: f"{1000.0 / float(r['frame_ms_median']):.1f}"),
            ("impostor / light / gather ms", lambda r: " / ".join(_ms(r[f"pass_{p}_ms"]) for p in PASSES[:3])),
            ("flat ms", lambda r: _ms(flat[int(r["blocks"])]["frame_ms_median"])),
            ("error hierarchical", lambda r: _pct(r["cont_rel_rmse_covered"])),
            ("error flat", lambda r: _pct(flat[int(r["blocks"])]["cont_rel_rmse_covered"]))])]
        if hier:
            best = min(hier.values(), key=lambda r: float(r["frame_ms_median"]))
            one = hier.get(max(hier)) if max(hier) == int(best["particles"]) else None
            lines = [f"Optimum: M = {best['blocks']} blocks ({best['particles_per_block']} particles each), "
                     f"{float(best['frame_ms_median']):.0f} ms; flat (b = 1, every particle a block) "
                     f"{float(flat[int(best['blocks'])]['frame_ms_median']):.0f} ms: "
                     f"speed-up {float(flat[int(best['blocks'])]['frame_ms_median']) / float(best['frame_ms_median']):.1f}x."]
            if one is not None:
                lines.append(f"Hierarchical code path at M = N (b = 1): {float(one['frame_ms_median']):.0f} ms, "
                             f"{float(one['frame_ms_median']) / float(best['frame_ms_median']):.1f}x the optimum.")
            parts += ["\n".join(lines)]
    path = output / f"{plan_name}_sweeps.csv"
    if path.exists():
        rows = read_csv(path)
        parts += ["### Image size and particle count", _table(rows, [
            ("experiment", lambda r: r["experiment"]), ("method", lambda r: r["method"]),
            ("N", lambda r: r["particles"]), ("blocks", lambda r: r["blocks"]),
            ("size", lambda r: f"{r['width']}x{r['height']}")] + _TIME + [
            ("impostor / light / gather ms", lambda r: " / ".join(_ms(r[f"pass_{p}_ms"]) for p in PASSES[:3])),
            ("texture MB", lambda r: f"{float(r['texture_mb']):.1f}"),
            ("peak RSS MB", lambda r: f"{float(r['peak_rss_mb']):.0f}"),
            ("rel. RMSE vs continuous", lambda r: _pct(r["cont_rel_rmse_covered"]))])]
    text = "\n\n".join(parts) + "\n"
    (output / f"{plan_name}_summary.md").write_text(text)
    return text


SECTIONS = ("validation", "contenders", "figure5", "sweeps")


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--plan", choices=sorted(configs.PLANS), default="quick")
    parser.add_argument("--output", default="bench/results")
    parser.add_argument("--work", default="out/bench", help="VDB files and EXR images (not committed)")
    parser.add_argument("--only", nargs="*", choices=SECTIONS, default=list(SECTIONS))
    parser.add_argument("--no-cycles", action="store_true", help="continuous reference only")
    parser.add_argument("--no-eevee", action="store_true")
    args = parser.parse_args(argv)
    ensure_gpu()
    bench = Bench(configs.PLANS[args.plan], args.output, args.work, not args.no_cycles, not args.no_eevee)
    start = time.perf_counter()
    renderer = gpu.platform.renderer_get()
    bench.log(f"plan {args.plan}: {', '.join(args.only)} on {renderer}")
    if "llvmpipe" in renderer.lower():
        bench.log("the GPU context is Mesa's software rasteriser: every pass time is CPU time")
    bench.points_to_volume()
    for section in args.only:
        getattr(bench, section)()
        bench.write()
        bench.log(f"{section} done at {time.perf_counter() - start:.0f} s")
    for path in bench.write():
        print(path)
    return bench


if __name__ == "__main__":
    main()
    sys.stdout.flush()
    os._exit(0)
