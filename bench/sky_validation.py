"""World light (core/sky.py) against Cycles 4.5: a uniform world and no sun, and sun + world, on
the benchmark's clouds at 64x64, single scattering (volume bounces 0). Fits the sky lights'
optical depth scale k (sparse and dense clouds, g = 0) and anisotropy scale (the forward cloud,
g = 0.8) on the continuous reference extended with the sky model, for each of core.sky's
direction sets; reports the GPU image's errors at the fitted constants, on those clouds and on a
held-out one (g = 0.5), and writes the Cycles results the tests keep (tests/data/sky_<case>.npz,
with this script's settings). Cycles renders already in ``--work`` from the same job are reused
(16 Cycles renders: about 6 minutes on 2 shared cores; the fits about 3 minutes per direction
set). ``--split C [C ...]``: the sky's delta-Eddington split (core/sky.py): its c' (and with
``--split-k`` k) fitted on the forward cloud against the stored Cycles results, then every cloud
before and after (continuous reference and GPU; seconds, no Cycles run). ``--cost``: only the
frame times of sun + world (opposite sky lights sharing a slice set, the plain model without the
split, and a set per sky light) as ratios to the sun alone, for a still frame, a frame with the sun
turned and a full frame (with ``--main-tree``, a copy of main's package too).

    .venv-5.3/bin/python bench/sky_validation.py [--work DIR] [--samples 256] [--store] [--sets 6 4 2]
    .venv-5.3/bin/python bench/sky_validation.py --split 0.6 0.7 0.8 0.85 0.9 1.0 1.2 1.4 [--split-k 0.9 1 1.1]
    .venv-5.3/bin/python bench/sky_validation.py --cost [--size 128] [--sets 6] [--main-tree /tmp/s_main]
"""

if __name__ == "__main__" and not __package__:
    # Run as a script: as a module of the package, so its relative imports work (as_package.py).
    import as_package
    as_package.run("sky_validation")
    raise SystemExit(0)

import argparse
import json
import os
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from ..core.particles import expand_particles
from ..core.reference_continuous import render_continuous
from ..core.sky import (DIRECTION_SETS, SKY_ANISOTROPY_SCALE, SKY_DIRECTIONS, SKY_OPTICAL_DEPTH_SCALE,
                        SKY_SPLIT_ANISOTROPY_SCALE, sky_lights)
from ..gpu_shaders.renderer import CloudRenderer
from ..gpu_start import ensure_gpu
from . import configs, cycles_reference, metrics
from .run import shot_view

REPO = Path(__file__).resolve().parent.parent
DATA = REPO / "tests" / "data"
SHOT = configs.Shot(64, 64)
VOXEL_SIZE = 0.01                       # as the quick plan's Cycles grid
WORLD_COLOUR = (0.25, 0.3, 0.4)         # about the sun's in-scattering (3 / (4 pi)) per unit
FIT_CASES = (configs.SPARSE, configs.DENSE)          # k
ANISOTROPY_CASES = (configs.FORWARD,)                  # the anisotropy scale
HELD_OUT = (configs.CloudCase("sparse_g0.5", particles=2000, blocks=20, density=1.0, anisotropy=0.5),)
SCALES = (0.9, 1.0, 1.1)
ANISOTROPY_SCALES = (0.0, 0.5, 0.6, 0.7)
SETTINGS = replace(configs.QUICK.render, slices=32)


def shot_of(case):
    return configs.backlit(SHOT) if case.anisotropy > 0.5 else SHOT


def cycles_images(cases, work, samples):
    """({(case name, "world" | "sun_world"): (mean of 2 seeds, seed noise relative)}, Blender)."""
    jobs, done = [], []
    for case in cases:
        shot = shot_of(case)
        vdb = work / f"sky_{case.name}.vdb"
        for tag, lights in (("world", []), ("sun_world", shot.light_specs())):
            job = {"vdb": str(vdb), "camera": shot.camera_spec(), "lights": lights,
                   "albedo": list(case.albedo), "anisotropy": case.anisotropy,
                   "world_color": list(WORLD_COLOUR), "world_strength": 1.0, "tag": f"{case.name}|{tag}",
                   "renders": [{"samples": samples, "seed": seed,
                                "exr": str(work / f"sky_{case.name}_{tag}_{seed}.exr")} for seed in (0, 1)]}
            key = json.dumps({k: v for k, v in job.items()}, sort_keys=True)
            keyfile = work / f"sky_{case.name}_{tag}.key"
            stored = json.loads(keyfile.read_text()) if keyfile.exists() else {}
            (done if stored.get("key") == key else jobs).append((job, keyfile, key))
        if any(job["vdb"] == str(vdb) for job, _, _ in jobs):
            particles = expand_particles(configs.cloud_blocks(case))
            grid, origin = cycles_reference.voxelise(particles["positions"], particles["radii"],
                                                     particles["densities"], VOXEL_SIZE)
            cycles_reference.write_vdb(vdb, grid, origin, VOXEL_SIZE)
    if jobs:
        start = time.perf_counter()
        result = cycles_reference.run_cycles_jobs([job for job, _, _ in jobs], work / "sky_jobs.json")
        print(f"Cycles {result['blender']}: {len(jobs) * 2} renders in {time.perf_counter() - start:.0f} s")
        for _, keyfile, key in jobs:
            keyfile.write_text(json.dumps({"key": key, "blender": result["blender"]}))
    blender = ", ".join(sorted({json.loads(keyfile.read_text())["blender"] for _, keyfile, _ in jobs + done}))
    images = {}
    for job, _, _ in jobs + done:
        first, second = (cycles_reference.read_exr(render["exr"]) for render in job["renders"])
        _, noise = metrics.seed_noise(first, second)
        images[tuple(job["tag"].split("|"))] = (0.5 * (first + second), noise / np.sqrt(2.0))
    return images, blender


def lights_of(tag, shot, directions, scale, anisotropy_scale, split=None):
    """The lights of ``tag``; ``split``: the sky's delta-Eddington c' (None: the plain model, which
    ``fit`` fits)."""
    sky = sky_lights(np.asarray(WORLD_COLOUR), directions, scale, anisotropy_scale, split)
    return sky if tag == "world" else shot.lights() + sky


def error(image, truth):
    return metrics.image_errors(image, truth)["rel_rmse_covered"]


def _renderer_class(main_tree):
    """CloudRenderer of this tree, or of another copy of the package at ``main_tree`` (e.g. main's,
    exported with ``git archive``), imported under another name beside this one."""
    if main_tree is None:
        return CloudRenderer
    import importlib
    root = Path(main_tree).resolve().parent / "s_pkgroot"
    root.mkdir(exist_ok=True)
    link = root / "impostor_clouds_main"
    if not link.exists():
        link.symlink_to(Path(main_tree).resolve(), target_is_directory=True)
    sys.path.insert(0, str(root))
    return importlib.import_module("impostor_clouds_main.gpu_shaders.renderer").CloudRenderer


def _renderers(shot, directions, main_tree):
    """{configuration: (lights, renderer class, share the sky's slice sets)}."""
    sun, sky = shot.lights(), sky_lights(np.asarray(WORLD_COLOUR), directions)
    plain = sky_lights(np.asarray(WORLD_COLOUR), directions, split_anisotropy_scale=None)
    configurations = {"world off": (sun, CloudRenderer, True), "world on": (sun + sky, CloudRenderer, True),
                      "world on, no split": (sun + plain, CloudRenderer, True),
                      "world on, six sets": (sun + sky, CloudRenderer, False)}
    if main_tree is not None:
        configurations["world on, main"] = (sun + sky, _renderer_class(main_tree), True)
    return configurations


def frame_times(blocks, shot, view, directions, main_tree=None, rounds=3, frames=3):
    """{(configuration, frame kind): median ms}. Frame kinds: "still" (everything reused but the
    gather), "sun turned" (the sun turned 1 degree, past LIGHT_TOLERANCE, every frame: its light
    impostors and slices again) and "full" (``reuse=False``: every pass, as an animated cloud
    pays); interleaved rounds, one renderer per configuration and kind."""
    other = configs.turned(shot, "light", 1.0).lights()
    times = {}
    for kind in ("still", "sun turned", "full"):
        setups = {}
        for name, (lights, renderer_class, share) in _renderers(shot, directions, main_tree).items():
            renderer = renderer_class(reuse=kind != "full")
            renderer._share_sky_slices = share
            alternate = [other + lights[1:], lights] if kind == "sun turned" else [lights]
            renderer.render(blocks, lights, view, SETTINGS)
            setups[name] = (renderer, alternate)
            times[(name, kind)] = []
        for _ in range(rounds):
            for name, (renderer, alternate) in setups.items():
                for frame in range(frames):
                    start = time.perf_counter()
                    renderer.render(blocks, alternate[frame % len(alternate)], view, SETTINGS)
                    times[(name, kind)].append((time.perf_counter() - start) * 1e3)
        for renderer, _ in setups.values():
            renderer.free()
    return {key: float(np.median(values)) for key, values in times.items()}


def cost(sets, size, main_tree=None, names=None):
    """Frame times on the sparse, dense and forward clouds (``names``: some of them) at ``size``
    px, per direction set: the world light on (shared slice sets), on without the split, on with
    a set per sky light, and (``main_tree``) main's, each as
    a ratio to the world off."""
    for case in (c for c in FIT_CASES + ANISOTROPY_CASES if names is None or c.name in names):
        shot = shot_of(case).sized(size)
        blocks = configs.cloud_blocks(case)
        view = shot_view(shot)
        for directions in (d for d in DIRECTION_SETS if len(d) in sets):
            times = frame_times(blocks, shot, view, directions, main_tree)
            for kind in ("still", "sun turned", "full"):
                base = times[("world off", kind)]
                ratios = ", ".join(f"{name} {times[(name, k)] / base:.2f}x" for name, k in times
                                   if k == kind and name != "world off")
                split = times[("world on", kind)] / times[("world on, no split", kind)]
                print(f"cost {case.name}, {len(directions)} directions, {size} px, {kind} frame (llvmpipe): "
                      f"world off {base:.0f} ms; {ratios}; the split over no split {split:.2f}x", flush=True)


def map_scales(scales, rounds=3):
    """The sky's light-map window scale (core.sky.SKY_LIGHT_MAP_SCALE) against the stored Cycles
    results (tests/data/sky_<case>.npz): per scale and case, the GPU image's relative RMSE (world
    only, sun + world) and the full frame's light pass ms (median of ``rounds``)."""
    for scale in scales:
        for case in FIT_CASES + ANISOTROPY_CASES + HELD_OUT:
            stored = np.load(DATA / f"sky_{case.name}.npz")
            shot = shot_of(case)
            blocks, view = configs.cloud_blocks(case), shot_view(shot)
            renderer = CloudRenderer(reuse=False)
            renderer._sky_map_scale = float(scale)
            errors, light_ms = [], []
            for tag in ("world", "sun_world"):
                lights = lights_of(tag, shot, SKY_DIRECTIONS, SKY_OPTICAL_DEPTH_SCALE, SKY_ANISOTROPY_SCALE,
                                   SKY_SPLIT_ANISOTROPY_SCALE)
                results = [renderer.render(blocks, lights, view, SETTINGS) for _ in range(rounds)]
                errors.append(error(results[-1].image, stored[tag]))
                light_ms.append(float(np.median([r.timings["light"] for r in results])))
            renderer.free()
            print(f"sky map scale {scale}, {case.name}: GPU vs Cycles world {100 * errors[0]:.1f} %, sun + world "
                  f"{100 * errors[1]:.1f} %; light pass {light_ms[0]:.0f} / {light_ms[1]:.0f} ms (llvmpipe)", flush=True)


def continuous_errors(case, truths, directions, constants):
    """{(tag, k, anisotropy scale): continuous reference vs Cycles} of ``case``."""
    shot = shot_of(case)
    particles = expand_particles(configs.cloud_blocks(case))
    view = shot_view(shot)
    # Sun + world is the sun's image plus the world's (the same alpha): one sun render.
    sun = render_continuous(particles, shot.lights(), view)
    errors = {}
    for scale, anisotropy_scale in constants:
        sky = render_continuous(particles, lights_of("world", shot, directions, scale, anisotropy_scale), view)
        both = np.concatenate([sun[..., :3] + sky[..., :3], sun[..., 3:]], axis=-1)
        errors[("world", scale, anisotropy_scale)] = error(sky, truths[(case.name, "world")][0])
        errors[("sun_world", scale, anisotropy_scale)] = error(both, truths[(case.name, "sun_world")][0])
    print(f"{case.name}, {len(directions)} directions: " + ", ".join(
        f"{tag} k {k} c {c}: {e:.4f}" for (tag, k, c), e in errors.items()), flush=True)
    return errors


def fit(truths, directions):
    """(k, anisotropy scale, {case: errors}): k on FIT_CASES (g = 0), then the anisotropy scale
    on ANISOTROPY_CASES at that k; least squares over both lightings."""
    errors = {case.name: continuous_errors(case, truths, directions, [(k, 0.0) for k in SCALES])
              for case in FIT_CASES}
    k = min(SCALES, key=lambda k: sum(errors[c.name][(t, k, 0.0)] ** 2 for c in FIT_CASES
                                      for t in ("world", "sun_world")))
    errors.update({case.name: continuous_errors(case, truths, directions, [(k, c) for c in ANISOTROPY_SCALES])
                   for case in ANISOTROPY_CASES})
    c = min(ANISOTROPY_SCALES, key=lambda c: sum(errors[a.name][(t, k, c)] ** 2 for a in ANISOTROPY_CASES
                                                 for t in ("world", "sun_world")))
    errors.update({case.name: continuous_errors(case, truths, directions, [(k, 0.0), (k, c)]) for case in HELD_OUT})
    for case in FIT_CASES:   # g = 0: the anisotropy scale changes nothing
        assert case.anisotropy == 0.0
        errors[case.name].update({(t, k, c): errors[case.name][(t, k, 0.0)] for t in ("world", "sun_world")})
    return k, c, errors


def stored_truths(cases):
    """{(case name, tag): (stored Cycles image, its seed noise)} from tests/data/sky_<case>.npz."""
    truths = {}
    for case in cases:
        stored = np.load(DATA / f"sky_{case.name}.npz")
        for index, tag in enumerate(("world", "sun_world")):
            truths[(case.name, tag)] = (stored[tag], float(stored["noise"][index]))
    return truths


def split_errors(case, truths, constants):
    """{(tag, k, c'): continuous reference with the split sky (core/sky.py) vs Cycles}; c' None:
    the model without the split at SKY_ANISOTROPY_SCALE."""
    shot = shot_of(case)
    particles = expand_particles(configs.cloud_blocks(case))
    view = shot_view(shot)
    sun = render_continuous(particles, shot.lights(), view)
    errors = {}
    for k, c in constants:
        world = sky_lights(np.asarray(WORLD_COLOUR), SKY_DIRECTIONS, k, SKY_ANISOTROPY_SCALE, c)
        sky = render_continuous(particles, world, view)
        both = np.concatenate([sun[..., :3] + sky[..., :3], sun[..., 3:]], axis=-1)
        errors[("world", k, c)] = error(sky, truths[(case.name, "world")][0])
        errors[("sun_world", k, c)] = error(both, truths[(case.name, "sun_world")][0])
    print(f"{case.name} (split): " + ", ".join(f"{t} k {k} c' {c}: {100 * e:.1f} %" for (t, k, c), e in errors.items()),
          flush=True)
    return errors


def split_fit(split_scales, split_ks):
    """The delta-Eddington split's c' (and k) fitted on the forward cloud against the stored Cycles
    results (no Cycles run), then the continuous reference's errors on every cloud, before (no
    split) and after, and the GPU's (VOLUME) at the fitted constants."""
    cases = FIT_CASES + ANISOTROPY_CASES + HELD_OUT
    truths = stored_truths(cases)
    forward = split_errors(ANISOTROPY_CASES[0], truths, [(k, c) for k in split_ks for c in split_scales])
    k, c = min(((k, c) for k in split_ks for c in split_scales),
               key=lambda kc: sum(forward[(t, *kc)] ** 2 for t in ("world", "sun_world")))
    print(f"split fit on {ANISOTROPY_CASES[0].name}: k {k}, c' {c}", flush=True)
    renderer = CloudRenderer()
    for case in cases:
        errors = split_errors(case, truths, [(SKY_OPTICAL_DEPTH_SCALE, None), (k, c)])
        shot, blocks = shot_of(case), configs.cloud_blocks(case)
        view = shot_view(shot)
        for split in (None, c):
            world = sky_lights(np.asarray(WORLD_COLOUR), SKY_DIRECTIONS, k if split else SKY_OPTICAL_DEPTH_SCALE,
                               SKY_ANISOTROPY_SCALE, split)
            gpu = [error(renderer.render(blocks, world if t == "world" else shot.lights() + world, view,
                                         SETTINGS).image, truths[(case.name, t)][0]) for t in ("world", "sun_world")]
            model = [errors[(t, k if split else SKY_OPTICAL_DEPTH_SCALE, split)] for t in ("world", "sun_world")]
            print(f"| {case.name} | {'split' if split else 'before'} | {100 * model[0]:.1f} % | {100 * gpu[0]:.1f} % "
                  f"| {100 * model[1]:.1f} % | {100 * gpu[1]:.1f} % |", flush=True)


def main(argv=None):
    parser = argparse.ArgumentParser()
    parser.add_argument("--work", default="/tmp/impostor_sky")
    parser.add_argument("--samples", type=int, default=256)
    parser.add_argument("--store", action="store_true", help="write tests/data/sky_<case>.npz")
    parser.add_argument("--sets", type=int, nargs="*", default=[len(d) for d in DIRECTION_SETS],
                        help="direction counts to fit (6, 4, 2)")
    parser.add_argument("--cost", action="store_true", help="only the frame-time ratios")
    parser.add_argument("--size", type=int, default=128, help="--cost: image size in pixels")
    parser.add_argument("--cases", nargs="*", default=None,
                        help="--cost: only these clouds (sparse, dense, forward_g0.8; default all)")
    parser.add_argument("--map-scales", type=float, nargs="*", default=None,
                        help="only the sky light maps' window scales against the stored Cycles results")
    parser.add_argument("--split", type=float, nargs="*", default=None,
                        help="only the delta-Eddington split's c' values to fit on the forward cloud (stored Cycles results)")
    parser.add_argument("--split-k", type=float, nargs="*", default=[SKY_OPTICAL_DEPTH_SCALE],
                        help="--split: the k values to fit with it")
    parser.add_argument("--main-tree", default=None,
                        help="--cost: also time the package copy there (git -C main archive main | tar -x -C DIR)")
    args = parser.parse_args(argv)
    work = Path(args.work)
    work.mkdir(parents=True, exist_ok=True)
    ensure_gpu()
    if args.cost:
        cost(args.sets, args.size, args.main_tree, args.cases)
        return
    if args.map_scales:
        map_scales(args.map_scales)
        return
    if args.split:
        split_fit(args.split, args.split_k)
        return
    cases = FIT_CASES + ANISOTROPY_CASES + HELD_OUT
    truths, blender = cycles_images(cases, work, args.samples)
    if args.store:
        DATA.mkdir(exist_ok=True)
        for case in cases:
            np.savez_compressed(DATA / f"sky_{case.name}.npz",
                                world=truths[(case.name, "world")][0].astype(np.float32),
                                sun_world=truths[(case.name, "sun_world")][0].astype(np.float32),
                                noise=np.array([truths[(case.name, t)][1] for t in ("world", "sun_world")]),
                                meta=json.dumps({"case": case.name, "world_colour": WORLD_COLOUR,
                                                 "samples": 2 * args.samples, "voxel_size": VOXEL_SIZE,
                                                 "cycles": blender, "script": "bench/sky_validation.py"}))
    rows, constants = [], {}
    renderer = CloudRenderer()
    for directions in (d for d in DIRECTION_SETS if len(d) in args.sets):
        k, c, errors = fit(truths, directions)
        constants[len(directions)] = (k, c)
        print(f"{len(directions)} directions: fitted k = {k}, anisotropy scale = {c} "
              f"(core.sky: {SKY_OPTICAL_DEPTH_SCALE}, {len(SKY_DIRECTIONS)} directions)", flush=True)
        for case in cases:
            shot = shot_of(case)
            blocks = configs.cloud_blocks(case)
            view = shot_view(shot)
            row = {"directions": len(directions), "case": case.name, "k": k, "anisotropy_scale": c,
                   "role": "k fit" if case in FIT_CASES else "g fit" if case in ANISOTROPY_CASES else "held out"}
            for tag in ("world", "sun_world"):
                truth, noise = truths[(case.name, tag)]
                image = renderer.render(blocks, lights_of(tag, shot, directions, k, c), view, SETTINGS).image
                row.update({f"{tag}_cycles_noise": noise, f"{tag}_continuous": errors[case.name][(tag, k, c)],
                            f"{tag}_gpu": error(image, truth)})
            rows.append(row)
            print(row, flush=True)
    with open(work / "sky_validation.json", "w") as f:
        json.dump({"constants": constants, "rows": rows}, f, indent=1)
    print(f"| directions | cloud | role | world: continuous | world: GPU | sun + world: continuous | "
          f"sun + world: GPU |")
    for r in rows:
        print(f"| {r['directions']} | {r['case']} | {r['role']} | {100 * r['world_continuous']:.1f} % | "
              f"{100 * r['world_gpu']:.1f} % | {100 * r['sun_world_continuous']:.1f} % | "
              f"{100 * r['sun_world_gpu']:.1f} % |")


if __name__ == "__main__":
    main()
    sys.stdout.flush()
    os._exit(0)
