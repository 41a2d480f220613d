"""The automatic light slice count (core/slice_count.py) and the renderer's AUTO setting."""

import numpy as np
import pytest

from impostor_clouds.core.model import MIN_LIGHT_SLICES, CloudError, RenderSettings, View
from impostor_clouds.core.particles import expand_particles
from impostor_clouds.core.reference_continuous import render_continuous
from impostor_clouds.core.slice_count import (AUTO_SLICES, SLICE_ERROR_TARGET, automatic_slices,
                                              light_optical_thickness)
from impostor_clouds.gpu_shaders.renderer import CloudRenderer
from image_measures import relative_rmse
from render_inputs import SUN, look_at, perspective, stretched_cloud

DIRECTION = SUN.direction / np.linalg.norm(SUN.direction)


cloud = stretched_cloud


def test_thickness_is_the_optical_depth_of_the_thickest_column():
    thin = cloud(density=0.5)
    # Linear in density, as an optical depth must be; colour plays no part.
    assert light_optical_thickness(cloud(density=2.0), DIRECTION) == pytest.approx(
        4.0 * light_optical_thickness(thin, DIRECTION))
    # One block: its particles' extinction times volume over its disc's area.
    one = cloud(count=1)
    prototype = one.prototypes[one.prototype_ids[0]]
    mass = np.sum(prototype.densities * 4.0 / 3.0 * np.pi * prototype.radii ** 3) * one.scales[0] ** 3
    disc = np.pi * (one.scales[0] * prototype.extent) ** 2
    assert light_optical_thickness(one, DIRECTION) == pytest.approx(mass / disc)
    # Stretched along the light, the same blocks pile up in fewer columns... across it, spread out.
    along = light_optical_thickness(cloud(stretch=3.0), DIRECTION)
    assert along >= light_optical_thickness(cloud(), DIRECTION)
    assert light_optical_thickness(cloud(count=0), DIRECTION) == 0.0


def test_thickness_and_count_do_not_move_with_the_cloud():
    # The renderer recentres the blocks; the estimate bins from the blocks' own corner, over four
    # grids half a cell apart. From the origin, one grid gave the cloud below 48 slices and, moved
    # by the recentring, 56.
    from dataclasses import replace
    blocks = cloud(density=2.0, count=80, seed=7)
    for offset in ((3.0, -2.0, 1.5), (-0.37, 0.11, 0.05), (100.0, 0.0, -50.0)):
        moved = replace(blocks, centers=blocks.centers + np.array(offset))
        assert light_optical_thickness(moved, DIRECTION) == pytest.approx(light_optical_thickness(blocks, DIRECTION))
        assert automatic_slices(moved, [DIRECTION]) == automatic_slices(blocks, [DIRECTION])


def test_slice_count_grows_with_thickness_within_two_to_sixteen_textures():
    counts = [automatic_slices(cloud(density=d), [DIRECTION]) for d in (1e-4, 0.5, 2.0, 8.0, 1e4)]
    assert counts == sorted(counts) and counts[0] == MIN_LIGHT_SLICES and counts[-1] == 64
    assert all(c % 4 == 0 for c in counts) and counts[1] < counts[3]
    # Several lights: the thickest decides.
    sideways = np.cross(DIRECTION, [0.0, 0.0, 1.0])
    stretched = cloud(stretch=3.0)
    both = automatic_slices(stretched, [sideways / np.linalg.norm(sideways), DIRECTION])
    assert both == automatic_slices(stretched, [DIRECTION])


def test_automatic_count_meets_the_error_target_where_the_fewest_slices_do_not():
    view = View(look_at((0.5, -6.0, 1.0), (0.0, 0.0, 0.0)), perspective(0.6, 1.0, 0.1, 100.0), 64, 64)
    renderer = CloudRenderer(reuse=False)
    fewest = []
    # A thin cloud and a dense one under the 64 slices' cap (where the error is 0 by definition).
    for blocks in (cloud(density=0.5), cloud(density=2.0, count=80, seed=7)):
        converged = renderer.render(blocks, [SUN], view, RenderSettings(slices=64)).image
        automatic = renderer.render(blocks, [SUN], view, RenderSettings(slices=AUTO_SLICES))
        eight = renderer.render(blocks, [SUN], view, RenderSettings(slices=8)).image
        # The colour's error: alpha does not depend on the slices (the rule was once fitted to
        # colour and alpha together, which hid up to 21 % in the colour of dark clouds).
        error = relative_rmse(automatic.image, converged)
        print(f"{automatic.counters['slices']} automatic slices: error {error:.4f}, "
              f"8 slices {relative_rmse(eight, converged):.4f}")
        assert automatic.counters["slices"] == automatic_slices(blocks, [DIRECTION])
        assert error < SLICE_ERROR_TARGET
        fewest.append(relative_rmse(eight, converged))
    # Measured 0.107 (thin, automatic 20: error 0.0120) and 0.297 (dense, automatic 48: error 0.0117) for 8 slices.
    assert max(fewest) > 2 * SLICE_ERROR_TARGET


def test_automatic_count_is_as_good_as_sixty_four_against_the_reference():
    blocks = cloud(density=2.0, count=20, particles=60, seed=3)
    view = View(look_at((0.5, -6.0, 1.0), (0.0, 0.0, 0.0)), perspective(0.6, 1.0, 0.1, 100.0), 48, 48)
    reference = render_continuous(expand_particles(blocks), [SUN], view)
    renderer = CloudRenderer(reuse=False)
    errors = {slices: relative_rmse(renderer.render(blocks, [SUN], view, RenderSettings(
        slices=slices, self_shadowing=False)).image, reference) for slices in (8, AUTO_SLICES, 64)}
    print("against the continuous reference:", errors)
    # The colour's error: measured 0.0926 at the automatic count, 0.0882 at 64 and 0.1316 at 8
    # (bpy 5.3.1); bound: the measured gap 0.0044 + 0.004.
    assert errors[AUTO_SLICES] < errors[64] + 0.0084 and errors[AUTO_SLICES] < errors[8]


def test_the_automatic_count_is_reused_with_the_slices_and_bad_values_are_refused():
    blocks = cloud()
    view = View(look_at((0.5, -6.0, 1.0), (0.0, 0.0, 0.0)), perspective(0.6, 1.0, 0.1, 100.0), 32, 32)
    renderer = CloudRenderer()
    first = renderer.render(blocks, [SUN], view, RenderSettings(slices=AUTO_SLICES))
    second = renderer.render(blocks, [SUN], view, RenderSettings(slices=AUTO_SLICES))
    assert second.counters["light"] == "reused" and second.counters["slices"] == first.counters["slices"]
    # A denser cloud on the same instances (its prototypes' particles change, its blocks do not)
    # gets its own count: the kept count was once keyed by the instances alone, and the benchmark's
    # dense cloud, drawn after the sparse one, kept the sparse one's 8.
    denser = cloud(density=6.0)
    assert automatic_slices(denser, [DIRECTION]) > first.counters["slices"]
    assert renderer.render(denser, [SUN], view, RenderSettings(slices=AUTO_SLICES)).counters["slices"] == \
        automatic_slices(denser, [DIRECTION])
    for bad in ("auto", "SIXTEEN", 0, 65):
        with pytest.raises(CloudError, match="slices"):
            renderer.render(blocks, [SUN], view, RenderSettings(slices=bad))
