"""Design study of the VOLUME gather by CPU emulation (core/volume_emulation.py): K slices and
their spacing against render_continuous on the 8000-particle test cloud at 64x64.

    .venv-4.5/bin/python -m impostor_clouds.bench.volume_design   (from tests' sys.path setup)
"""

import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
import conftest  # noqa: F401,E402  (links the package as impostor_clouds)
from impostor_clouds.core.model import View  # noqa: E402
from impostor_clouds.core.particles import expand_particles  # noqa: E402
from impostor_clouds.core.reference_continuous import render_continuous  # noqa: E402
from impostor_clouds.core.sorting import view_depths  # noqa: E402
from impostor_clouds.core.volume_emulation import render_volume_emulated, slice_bounds  # noqa: E402
from image_measures import relative_rmse  # noqa: E402
from render_inputs import SUN, cloud_blocks, look_at, perspective  # noqa: E402


def main():
    blocks = cloud_blocks()
    view = View(look_at((0.5, -6.0, 1.0), (0.0, 0.0, 0.0)), perspective(0.6, 1.0, 0.1, 100.0), 64, 64)
    particles = expand_particles(blocks)
    start = time.perf_counter()
    reference = render_continuous(particles, [SUN], view)
    print(f"continuous reference {time.perf_counter() - start:.1f} s")
    depth = view_depths(particles["positions"], view)
    near, far = float(np.min(depth - particles["radii"])), float(np.max(depth + particles["radii"]))
    print(f"cloud view depth range {near:.2f} .. {far:.2f}")
    rows = []
    for count in (8, 16, 32, 64):
        for name, bounds, placement in (
                ("linear, fitted, light at the middle", slice_bounds(near, far, count), "MIDDLE"),
                ("exponential, fitted, light at the middle", slice_bounds(near, far, count, "EXPONENTIAL"), "MIDDLE"),
                ("exponential, fitted, light at the quantile", slice_bounds(near, far, count, "EXPONENTIAL"),
                 "QUANTILE"),
                ("exponential, fitted, light at the centroid", slice_bounds(near, far, count, "EXPONENTIAL"),
                 "CENTROID"),
                ("linear, fitted, light at both ends", slice_bounds(near, far, count), "ENDS"),
                ("exponential, fitted, light at both ends", slice_bounds(near, far, count, "EXPONENTIAL"), "ENDS"),
                ("linear from the near plane, both ends", slice_bounds(0.1, far, count), "ENDS"),
                ("exponential from the near plane, both ends", slice_bounds(0.1, far, count, "EXPONENTIAL"),
                 "ENDS")):
            start = time.perf_counter()
            image = render_volume_emulated(particles, [SUN], view, bounds, placement=placement)
            error = relative_rmse(image, reference)
            alpha = float(np.sqrt(np.mean((image[..., 3] - reference[..., 3]) ** 2)))
            rows.append((count, name, error, alpha))
            print(f"| {count} | {name} | {error:.4f} | {alpha:.2e} | {time.perf_counter() - start:.1f} s")


if __name__ == "__main__":
    main()
