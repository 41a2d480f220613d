"""How well a texel's depth profile of n numbers holds the medium along the texel's line: the
measurement behind docs/accuracy.md "Depth detail" (what might bring the Standard detail toward
Fine without its cost). CPU only, seconds.

For lines through a block's prototype (random directions, random points of its disc), the exact
optical depth in front of each depth C(z) (core/optics.py chords) against four profiles of n
values and the line's front and back:
- FIXED: the impostor's (impostor_pass.py): C at n knots over [-E, E], linear between, the
  medium inside [front, back];
- SPAN: C at n knots spread over the line's own [front, back];
- QUANTILE: the depths where C reaches k / n of the total;
- CENTROID: FIXED's n intervals, each interval's medium placed about its own centre (n more
  numbers: the intervals' first moments, additive like the knots).
The measure is what the froxels see: the medium in depth bins of width w (random phase), the
summed absolute difference over the line's total (0: every bin right), weighted by the total,
for w a multiple of E and for the froxel thickness of the tests' cloud (K = 32 over its depth
range, at its mean depth, in units of its blocks' s E).

    .venv-5.3/bin/python bench/knot_profiles.py [--lines 1500] [--output bench/results/knot_profiles.md]
"""

if __name__ == "__main__" and not __package__:
    # Run as a script: as a module of the package, so its relative imports work (as_package.py).
    import as_package
    as_package.run("knot_profiles")
    raise SystemExit(0)

import argparse
from pathlib import Path
import sys

import numpy as np

from ..core.model import orthonormal_basis
from ..core.optics import partial_optical_depth, sphere_chords
from ..core.rays import view_depths
from . import configs

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))
from render_inputs import cloud_blocks, view_of  # noqa: E402

SAMPLES = 2001          # depths of the exact C(z) along a line
COUNTS = (8, 12, 16)
BINS = (0.5, 0.25, 0.125)


def exact_profile(prototype, origin, direction, depths):
    """C(depths) along the line ``origin + z direction`` (z from the block centre), front, back;
    None where the line misses every particle."""
    smooth = prototype.profile == "SMOOTH"
    t0, t1 = (t[0] for t in sphere_chords(origin[None], direction[None], prototype.positions, prototype.radii))
    hit = t1 > t0
    if not np.any(hit):
        return None
    half = 0.5 * (t1[hit] - t0[hit])
    tau, radius = np.asarray(prototype.densities, dtype=float)[hit], np.asarray(prototype.radii, dtype=float)[hit]
    before = partial_optical_depth(tau[None], radius[None], half[None], depths[:, None] - t0[hit][None], smooth)
    return before.sum(axis=1), float(t0[hit].min()), float(t1[hit].max())


def fixed(depths, c, front, back, knots):
    """The impostor's profile: C at ``knots`` (n + 1 depths, the first C = 0), linear between,
    each interval's medium inside [front, back]."""
    at = np.interp(knots, depths, c)
    out = np.zeros_like(depths)
    for k in range(len(knots) - 1):
        lo, hi = max(knots[k], front), min(knots[k + 1], back)
        if hi > lo:
            out += (at[k + 1] - at[k]) * np.clip((depths - lo) / (hi - lo), 0.0, 1.0)
    return out


def quantile(depths, c, front, back, n):
    levels = c[-1] * np.arange(n + 1) / n
    at = np.interp(levels, c, depths)
    at[0], at[-1] = front, back
    return np.interp(depths, at, levels)


def centroid(depths, c, front, back, knots):
    """FIXED's intervals between ``knots``, each interval's medium placed about its own centre."""
    n = len(knots) - 1
    density = np.gradient(c, depths)
    out = np.zeros_like(depths)
    for k in range(n):
        inside = (depths >= knots[k]) & (depths <= knots[k + 1])
        od = np.interp(knots[k + 1], depths, c) - np.interp(knots[k], depths, c)
        lo, hi = max(knots[k], front), min(knots[k + 1], back)
        if od <= 0 or hi <= lo:
            continue
        centre = float(np.sum(density[inside] * depths[inside]) / np.sum(density[inside]))
        half = max(min(centre - lo, hi - centre), 1e-6)
        out += od * np.clip((depths - (centre - half)) / (2.0 * half), 0.0, 1.0)
    return out


def bin_error(depths, c, profile, width, rng):
    edges = np.arange(depths[0] - rng.uniform(0.0, width), depths[-1] + width, width)
    truth, approx = np.interp(edges, depths, c), np.interp(edges, depths, profile)
    return float(np.abs(np.diff(truth) - np.diff(approx)).sum() / c[-1])


def profiles(depths, c, front, back, extent, n):
    knots = extent * (-1.0 + 2.0 * np.arange(n + 1) / n)
    return {"FIXED": fixed(depths, c, front, back, knots),
            "SPAN": fixed(depths, c, front, back, front + (back - front) * np.arange(n + 1) / n),
            "QUANTILE": quantile(depths, c, front, back, n),
            "CENTROID": centroid(depths, c, front, back, knots)}


def froxel_width(blocks, view, slices=32):
    """The tests' cloud's froxel thickness at its mean block depth over its blocks' s E."""
    from ..gpu_shaders.volume_pass import froxel_range
    near, far = froxel_range(blocks, view, 64)
    depth = float(np.mean(view_depths(blocks.centers, view)))
    extents = np.array([p.extent for p in blocks.prototypes])[np.asarray(blocks.prototype_ids)]
    return depth * np.log(far / near) / slices / float(np.mean(np.asarray(blocks.scales) * extents))


def measure(prototype, lines, widths, rng):
    """{(profile, n, width): weighted mean bin error} over ``lines`` random lines."""
    extent = prototype.extent
    depths = np.linspace(-extent, extent, SAMPLES)
    sums, weight = {}, 0.0
    for _ in range(lines):
        u, v, d = orthonormal_basis(rng.normal(size=3))
        radius, angle = extent * np.sqrt(rng.uniform()), rng.uniform(0.0, 2.0 * np.pi)
        exact = exact_profile(prototype, radius * (np.cos(angle) * u + np.sin(angle) * v), d, depths)
        if exact is None:
            continue
        c, front, back = exact
        front, back = max(front, -extent), min(back, extent)
        weight += c[-1]
        for n in COUNTS:
            for name, profile in profiles(depths, c, front, back, extent, n).items():
                for width in widths:
                    key = (name, n, width)
                    sums[key] = sums.get(key, 0.0) + c[-1] * bin_error(depths, c, profile, width * extent, rng)
    return {key: value / weight for key, value in sums.items()}


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--lines", type=int, default=1500)
    parser.add_argument("--output", default=str(Path(__file__).parent / "results" / "knot_profiles.md"))
    args = parser.parse_args()
    rng = np.random.default_rng(1)
    tests = cloud_blocks()
    froxel = froxel_width(tests, view_of("PERSP", 64))
    clouds = (("tests' 8000-particle cloud", tests), ("contender (fig5)", configs.cloud_blocks(configs.FIG5)),
              ("dense", configs.cloud_blocks(configs.DENSE)))
    widths = BINS + (froxel,)
    lines = [f"Medium misplaced among depth bins (weighted mean over {args.lines} lines through prototype 0; "
             f"bin widths in units of the block's E; {froxel:.3f} E is the tests' cloud's froxel at K = 32). "
             "FIXED n is the product's (Standard 8, Fine 16).", "",
             "| cloud | profile | n | " + " | ".join(f"w = {w:.3f} E" for w in widths) + " |",
             "|---|---|---|" + "---|" * len(widths)]
    for label, blocks in clouds:
        result = measure(blocks.prototypes[0], args.lines, widths, rng)
        for name in ("FIXED", "SPAN", "QUANTILE", "CENTROID"):
            for n in COUNTS:
                cells = " | ".join(f"{100 * result[(name, n, w)]:.1f} %" for w in widths)
                lines.append(f"| {label} | {name} | {n} | {cells} |")
        print(label, "done", flush=True)
    text = "\n".join(lines) + "\n"
    Path(args.output).write_text(text)
    print(text)


if __name__ == "__main__":
    main()
