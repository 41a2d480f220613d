"""Aliasing measurements (docs/accuracy.md, "Aliasing"): how fast the pixel-averaged references
converge in the sub-pixel count, and the anti-aliased renderer's error and frame time against them.

    .venv-5.3/bin/python bench/antialias.py convergence [--size 64]
    .venv-5.3/bin/python bench/antialias.py renderer [--size 64]

Clouds: the tests' 8000-particle cloud (tests/render_inputs.py, orthographic) and the benchmark's
dense validation cloud (bench/configs.py DENSE, its camera as a pinhole of the same lens).
"""

if __name__ == "__main__" and not __package__:
    import pathlib
    import runpy
    import sys

    _repo = pathlib.Path(__file__).resolve().parent.parent
    _root = _repo / ".pytest_pkgroot"
    _root.mkdir(exist_ok=True)
    if not (_root / "impostor_clouds").exists():
        (_root / "impostor_clouds").symlink_to(_repo, target_is_directory=True)
    sys.path.insert(0, str(_root))
    runpy.run_module("impostor_clouds.bench.antialias", run_name="__main__", alter_sys=True)
    raise SystemExit(0)

import argparse
import math
import time
from dataclasses import replace

import numpy as np

from ..core.model import View
from ..core.particles import expand_particles
from ..core.reference_continuous import render_continuous
from ..core.supersample import jittered_view
from . import configs


def _look_at(eye, target, up=(0.0, 0.0, 1.0)):
    eye = np.asarray(eye, dtype=float)
    forward = np.asarray(target, dtype=float) - eye
    forward /= np.linalg.norm(forward)
    side = np.cross(forward, up)
    side /= np.linalg.norm(side)
    matrix = np.eye(4)
    matrix[0, :3], matrix[1, :3], matrix[2, :3] = side, np.cross(side, forward), -forward
    matrix[:3, 3] = -matrix[:3, :3] @ eye
    return matrix


def _projection(size, near=0.1, far=100.0, half_height=None, lens=50.0, sensor=36.0):
    """A square pinhole of ``lens`` mm on a ``sensor`` mm film, or orthographic of ``half_height``."""
    matrix = np.zeros((4, 4))
    if half_height is not None:
        matrix[0, 0] = matrix[1, 1] = 1.0 / half_height
        matrix[2, 2], matrix[2, 3], matrix[3, 3] = -2.0 / (far - near), -(far + near) / (far - near), 1.0
        return matrix
    matrix[0, 0] = matrix[1, 1] = 2.0 * lens / sensor
    matrix[2, 2], matrix[2, 3], matrix[3, 2] = (far + near) / (near - far), 2.0 * far * near / (near - far), -1.0
    return matrix


def clouds(size):
    """[(name, blocks, lights, view)]: the tests' cloud and the benchmark's dense cloud."""
    import sys
    from pathlib import Path
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))
    from render_inputs import SUN, cloud_blocks
    test_view = View(_look_at((0.5, -6.0, 1.0), (0.0, 0.0, 0.0)), _projection(size, half_height=1.9), size, size)
    shot = configs.Shot(size, size)
    bench_view = View(_look_at(shot.location, shot.target), _projection(size, lens=shot.lens), size, size)
    return [("test_8000", cloud_blocks(), [SUN], test_view),
            ("bench_dense", configs.cloud_blocks(configs.DENSE), shot.lights(), bench_view)]


def relative_rmse(image, reference):
    """RGB RMSE over the covered pixels (reference alpha > 1e-3) over the mean reference colour."""
    covered = reference[..., 3] > 1e-3
    return float(np.sqrt(np.mean((image[covered, :3] - reference[covered, :3]) ** 2))
                 / np.mean(reference[covered, :3]))


def convergence(size):
    for name, blocks, lights, view in clouds(size):
        particles = expand_particles(blocks)
        images = {}
        for n in (1, 2, 3, 4, 6):
            start = time.perf_counter()
            images[n] = render_continuous(particles, lights, view, subpixels=n)
            print(f"{name} {size}px n={n}: {time.perf_counter() - start:.1f} s", flush=True)
        truth = images[6]
        for n in (1, 2, 3, 4):
            step = relative_rmse(images[n], images[n + 1 if n < 4 else 6])
            print(f"{name}: n={n} vs n=6 {100 * relative_rmse(images[n], truth):.2f} %, "
                  f"vs next n {100 * step:.2f} %")
        quarter = render_continuous(particles, lights, jittered_view(view, 0.25, 0.25), subpixels=1)
        quarter4 = render_continuous(particles, lights, jittered_view(view, 0.25, 0.25), subpixels=4)
        print(f"{name}: quarter-pixel shift changes n=1 by {100 * relative_rmse(quarter, images[1]):.2f} %, "
              f"n=4 by {100 * relative_rmse(quarter4, images[4]):.2f} %", flush=True)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("what", choices=("convergence", "renderer"))
    parser.add_argument("--size", type=int, default=64)
    args = parser.parse_args(argv)
    if args.what == "convergence":
        convergence(args.size)
    else:
        renderer_candidates(args.size)


if __name__ == "__main__":
    main()
