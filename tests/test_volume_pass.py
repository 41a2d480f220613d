"""The VOLUME gather (froxel injection and integration) against the continuous reference
(llvmpipe, 64x64), and its CPU emulation."""

import math

import gpu
import numpy as np
import pytest

from impostor_clouds.core.model import DEPTH_DETAILS, CloudError, RenderSettings, SunLight, View
from impostor_clouds.core.particles import expand_particles, single_particle_blocks
from impostor_clouds.core.reference_continuous import render_continuous
from impostor_clouds.core.volume_emulation import render_volume_emulated, slice_bounds
from impostor_clouds.gpu_shaders.renderer import CloudRenderer
from impostor_clouds.gpu_shaders.volume_pass import OPAQUE_OD, VolumePass, froxel_range, grid_scale_for
from image_measures import interior, relative_rmse
from render_inputs import SUN, cloud_blocks, look_at, perspective, view_of

SIDE_LIGHT = SunLight(np.array([1.0, 0.2, -0.3]) / np.linalg.norm([1.0, 0.2, -0.3]), np.array([3.0, 3.0, 3.0]))
FINE = dict(slices=64, light_resolution=256, impostor_resolution=128)


def interior_rmse(image, reference):
    """Relative RMSE of the colour over the reference's covered pixels off its silhouette."""
    inner = interior(reference[..., 3])
    return float(np.sqrt(np.mean((image[inner, :3] - reference[inner, :3]) ** 2)) / np.mean(reference[inner, :3]))


@pytest.fixture(scope="module")
def cloud_frame():
    """The 8000-particle cloud of test_gpu_passes and its continuous reference."""
    blocks = cloud_blocks()
    view = View(look_at((0.5, -6.0, 1.0), (0.0, 0.0, 0.0)), perspective(0.6, 1.0, 0.1, 100.0), 64, 64)
    return blocks, view, render_continuous(expand_particles(blocks), [SUN], view)


def test_cloud_against_the_continuous_reference(cloud_frame):
    blocks, view, continuous = cloud_frame
    renderer = CloudRenderer()
    errors = {}
    for mode in ("VOLUME", "PAPER"):
        result = renderer.render(blocks, [SUN], view, RenderSettings(slices=32, gather_mode=mode))
        errors[mode] = relative_rmse(result.image, continuous)
        print(f"cloud, {mode}: relative RMSE against continuous {errors[mode]:.4f}; ms {result.timings}")
    assert result.counters["gather_mode"] == "PAPER"
    # Measured 0.0863 (VOLUME; 64x64 renders the full-resolution grid; 0.241 before the ray profiles
    # and the cubic light-slice lookup) and 0.262 (PAPER), bpy 5.3.1. Bound: measured + 0.012.
    assert errors["VOLUME"] < 0.0863 + 0.012
    assert errors["VOLUME"] < errors["PAPER"] - 0.15


def test_interleaved_blocks_are_integrated_together():
    """Two overlapping spheres whose depth order flips across the image: the back-to-front
    gather composites one over the other whole (and lights a one-particle block at its centre),
    the volume gather sums them."""
    blocks = single_particle_blocks([[-0.3, 0.0, 0.0], [0.3, 0.15, 0.05]], [0.55, 0.55], [1.5, 1.5],
                                    (0.9, 0.9, 0.9), 0.0)
    view = view_of("ORTHO", size=64, eye=(0.0, -5.0, 0.0), half_height=1.0)
    reference = render_continuous(expand_particles(blocks), [SIDE_LIGHT], view, samples_per_segment=8)
    renderer = CloudRenderer()
    volume = renderer.render(blocks, [SIDE_LIGHT], view, RenderSettings(gather_mode="VOLUME", **FINE))
    paper = renderer.render(blocks, [SIDE_LIGHT], view, RenderSettings(gather_mode="PAPER", **FINE))
    errors = interior_rmse(volume.image, reference), interior_rmse(paper.image, reference)
    print(f"interleaved spheres: VOLUME {errors[0]:.4f} PAPER {errors[1]:.4f}")
    # Measured VOLUME 0.0051 (0.0115 with a half-resolution grid), PAPER 0.794.
    assert errors[0] < 0.02
    assert errors[1] > 0.2


def test_scene_depth_cuts_the_integral_at_the_surface(cloud_frame):
    blocks, view, continuous = cloud_frame
    depth = np.full((64, 64), np.inf, dtype=np.float32)
    depth[:, :40] = 6.1   # a wall through the cloud's middle over part of the image
    cut_reference = render_continuous(expand_particles(blocks), [SUN], view, scene_depth=depth)
    renderer = CloudRenderer()
    settings = RenderSettings(slices=32, gather_mode="VOLUME")
    full = renderer.render(blocks, [SUN], view, settings).image
    cut = renderer.render(blocks, [SUN], view, settings, scene_depth=depth).image
    ratio = cut[..., :3].sum() / full[..., :3].sum()
    reference_ratio = cut_reference[..., :3].sum() / continuous[..., :3].sum()
    errors = relative_rmse(full, continuous), relative_rmse(cut, cut_reference)
    print(f"cut: light kept {ratio:.4f} (reference {reference_ratio:.4f}); error uncut {errors[0]:.4f} "
          f"cut {errors[1]:.4f}")
    # Measured: the kept light within 0.25 % of the reference's (0.8680 against 0.8702); the cut adds 0.015.
    assert abs(ratio / reference_ratio - 1.0) < 0.01
    assert errors[1] < errors[0] + 0.02
    assert np.all(cut[..., 3] <= full[..., 3] + 1e-6)


def test_one_sphere_cut_through_its_middle():
    blocks = single_particle_blocks([[0.0, 0.0, 0.0]], [0.8], [1.5], (0.9, 0.8, 0.7), 0.3)
    view = view_of("ORTHO", size=64, eye=(0.0, -5.0, 0.0), half_height=1.0)
    depth = np.full((64, 64), 5.0, dtype=np.float32)
    reference = render_continuous(expand_particles(blocks), [SIDE_LIGHT], view, scene_depth=depth,
                                  samples_per_segment=8)
    cut = CloudRenderer().render(blocks, [SIDE_LIGHT], view, RenderSettings(gather_mode="VOLUME", **FINE),
                                 scene_depth=depth).image
    inner = interior(reference[..., 3])
    alpha_error = np.max(np.abs(cut[inner, 3] - reference[inner, 3]))
    print(f"sphere cut at its centre: colour {interior_rmse(cut, reference):.4f}, alpha max {alpha_error:.2e}")
    # Measured colour 0.0049, alpha 8.1e-4 (alpha: the impostor's bilinear chords).
    assert interior_rmse(cut, reference) < 0.01
    assert alpha_error < 1e-3


@pytest.mark.parametrize("detail", sorted(DEPTH_DETAILS))
@pytest.mark.parametrize("case", ["plain", "dense", "camera inside", "no light", "nothing in front"])
def test_volume_image_is_finite_with_alpha_in_range(case, detail):
    blocks = cloud_blocks()
    if case == "dense":
        # Light optical depths of hundreds: the slice integral must not overflow (it did, to NaN).
        blocks.density_scales = np.full(len(blocks), 40.0)
    eye = {"camera inside": (0.1, -0.2, 0.1), "nothing in front": (0.0, 5.0, 0.0)}.get(case, (0.5, -6.0, 1.0))
    target = (0.0, 10.0, 0.0) if case == "nothing in front" else (0.0, 1.0, 0.0)
    view = View(look_at(eye, target), perspective(0.9, 1.0, 0.1, 100.0), 48, 48)
    lights = [] if case == "no light" else [SUN, SIDE_LIGHT]
    result = CloudRenderer().render(blocks, lights, view, RenderSettings(gather_mode="VOLUME", depth_detail=detail))
    image = result.image
    print(case, "alpha max", image[..., 3].max(), "colour max", image[..., :3].max())
    assert np.all(np.isfinite(image))
    assert np.all(image[..., 3] >= 0.0) and np.all(image[..., 3] <= 1.0)
    assert np.all(image[..., :3] >= 0.0)
    if case == "nothing in front":
        assert np.all(image == 0.0)
    else:
        assert image[..., 3].max() > 0.5
    if case == "no light":
        assert np.all(image[..., :3] == 0.0)
    assert result.counters["volume_slices"] == DEPTH_DETAILS[detail].volume_slices
    assert result.counters["volume_draws"] == (2 if case != "nothing in front" else 0)   # K = 40 in two draws too


def test_emulation_error_falls_with_slices(cloud_frame):
    blocks, view, continuous = cloud_frame
    particles = expand_particles(blocks)
    near, far = froxel_range(blocks, view, 64)
    errors = [relative_rmse(render_volume_emulated(particles, [SUN], view, slice_bounds(near, far, k, "EXPONENTIAL")),
                            continuous) for k in (8, 16, 32)]
    print("emulated VOLUME error at 8, 16, 32 slices", errors)
    # Measured 0.279, 0.134, 0.056 (docs/accuracy.md; the GPU's depth range, wider than the particles').
    assert errors[0] > errors[1] > errors[2]
    assert errors[2] < 0.07


def test_bad_gather_mode_and_volume_slices_raise():
    with pytest.raises(CloudError, match="gather_mode"):
        CloudRenderer().render(cloud_blocks(), [SUN], view_of("PERSP"), RenderSettings(gather_mode="FROXEL"))
    for slices in (0, 6, 44, 2.5):
        with pytest.raises(CloudError, match="volume slices"):
            VolumePass(slices)
    for scale in (0, 5, 1.5):
        with pytest.raises(CloudError, match="grid scale"):
            VolumePass(grid_scale=scale)


def test_reduced_grid_keeps_alpha_and_follows_the_full_grid():
    """The half grid (from 192 px: MIN_GRID_TEXELS) against the full grid. Their errors against the
    continuous reference were measured once, 0.0952 (grid 1) and 0.1016 (grid 2) on bpy 5.3.1
    (60 s with the reference, so the test compares the grids only; docs/accuracy.md "Ray profiles")."""
    blocks = cloud_blocks()
    view = View(look_at((0.5, -6.0, 1.0), (0.0, 0.0, 0.0)), perspective(0.6, 1.0, 0.1, 100.0), 192, 192)
    images, sizes, scales = {}, {}, {}
    for scale in (1, 2):
        renderer = CloudRenderer()
        renderer.volume_pass = VolumePass(grid_scale=scale)
        result = renderer.render(blocks, [SUN], view, RenderSettings(slices=32))
        images[scale], scales[scale] = result.image, result.counters["volume_grid_scale"]
        sizes[scale] = renderer.volume_pass.texture_bytes()
    difference = relative_rmse(images[2], images[1])
    alpha = np.max(np.abs(images[2][..., 3] - images[1][..., 3]))
    print(f"192x192, grid 2 against grid 1: colour {difference:.4f}, alpha max {alpha:.2e}")
    assert scales == {1: 1, 2: 2}
    # Alpha comes from the full-resolution optical depth either way (measured 1e-6 or less), but
    # where the grid's totals show a pixel opaque (OD >= OPAQUE_OD 5: 1 - alpha <= exp(-5) = 6.7e-3,
    # the grid's alpha then stands in): measured 5.8e-3. Bound: exp(-OPAQUE_OD).
    assert alpha < math.exp(-OPAQUE_OD)
    # Measured 0.0326 apart (bpy 5.3.1). Bound: measured + 0.02.
    assert difference < 0.0326 + 0.02
    # 9 RGBA32F targets of the grid, and at grid 2 one R32F of the grid (its total) and an R32F and
    # a 32-bit depth of the image (the optical depth and its opaque marks).
    assert sizes[1] == 9 * 192 * 192 * 16 and sizes[2] == 9 * 96 * 96 * 16 + 96 * 96 * 4 + 2 * 192 * 192 * 4


def test_small_images_and_peaked_phase_keep_the_full_grid():
    blocks = cloud_blocks()
    assert grid_scale_for(blocks, view_of("PERSP", size=64), 2) == 1
    assert grid_scale_for(blocks, view_of("PERSP", size=96), 2) == 1
    assert grid_scale_for(blocks, view_of("PERSP", size=192), 2) == 2
    blocks.anisotropy = np.full(len(blocks), -0.95)
    assert grid_scale_for(blocks, view_of("PERSP", size=512), 2) == 1


def test_a_1080p_frame_keeps_the_slice_grid_under_eevees():
    """At 1920x1080 the half grid (960 x 540: 74.6 MB of slice and material targets and 8.3 MB of
    full-resolution optical depth) would equal EEVEE's default froxel grid (240 x 135 x 64 x 40
    bytes, 82.9 MB); above MAX_GRID_TEXELS the scale rises, to 3 there (bench/grid_memory.py: the
    image 0.47 % from the full grid's, against 1.07 % for the half grid at 512²)."""
    blocks = single_particle_blocks([[0.0, 0.0, 0.0]], [0.6], [1.5], (0.9, 0.8, 0.7), 0.0)
    assert grid_scale_for(blocks, view_of("PERSP", size=512), 2) == 2
    assert grid_scale_for(blocks, View(np.eye(4), np.eye(4), 1024, 1024), 2) == 2
    view = View(look_at((0.5, -6.0, 1.0), (0.0, 0.0, 0.0)), perspective(0.6, 1920 / 1080, 0.1, 100.0), 1920, 1080)
    renderer = CloudRenderer()
    result = renderer.render(blocks, [SUN], view, RenderSettings())
    assert result.counters["volume_grid_scale"] == 3
    # 9 RGBA32F targets of 640 x 360, the grid's R32F total, the image's R32F optical depth and its
    # 32-bit depth of opaque marks: 50.7 MB.
    assert renderer.volume_pass.texture_bytes() == 9 * 640 * 360 * 16 + 640 * 360 * 4 + 2 * 1920 * 1080 * 4 < 82.9e6
    assert result.image[..., 3].max() > 0.5 and np.all(np.isfinite(result.image))
    # The FINE depth detail's K = 40: 11 targets, 58.1 MB, still under EEVEE's.
    result = renderer.render(blocks, [SUN], view, RenderSettings(depth_detail="FINE"))
    assert result.counters["volume_grid_scale"] == 3 and result.counters["volume_slices"] == 40
    assert renderer.volume_pass.texture_bytes() == 11 * 640 * 360 * 16 + 640 * 360 * 4 + 2 * 1920 * 1080 * 4 < 82.9e6


def test_opaque_pixels_skip_their_full_resolution_depth_and_thin_objects_keep_theirs():
    """At a reduced grid the full-resolution optical depth draw skips, by its depth test, the
    pixels whose four grid texels all hold OD >= OPAQUE_OD (volume_opaque.frag.glsl writes them the
    grid's optical depth and depth 0): the image stays within about exp(-OPAQUE_OD) of the unskipped one, while
    a one-pixel bar in front of the dense cloud (scene depth before the froxels' far end) keeps
    its own, transparent ray."""
    blocks = cloud_blocks()
    blocks.density_scales = np.asarray(blocks.density_scales, dtype=float) * 8.0   # a dense cloud
    view = View(look_at((0.5, -6.0, 1.0), (0.0, 0.0, 0.0)), perspective(0.6, 1.0, 0.1, 100.0), 192, 192)
    depth = np.full((192, 192), np.inf, dtype=np.float32)
    depth[:, 96] = 2.0    # a thin bar in front of the whole cloud
    images, skipped = {}, {}
    for skip in (True, False):
        renderer = CloudRenderer(reuse=False)
        renderer.volume_pass = VolumePass(skip_opaque=skip)
        images[skip] = renderer.render(blocks, [SUN], view, RenderSettings(), scene_depth=depth).image
        marks = renderer.volume_pass._opaque_depth
        if marks is None:
            skipped[skip] = 0.0
            continue
        framebuffer = gpu.types.GPUFrameBuffer(depth_slot=marks)
        with framebuffer.bind():
            marked = np.array(framebuffer.read_depth(0, 0, 192, 192).to_list()) == 0.0
        skipped[skip] = np.mean(marked)
    difference = np.max(np.abs(images[True] - images[False]))
    print(f"opaque pixels skipped: {skipped[True]:.3f} of the image (unskipped {skipped[False]:.3f}); "
          f"largest difference {difference:.2e}; bar alpha {images[True][:, 96, 3].max():.2e}")
    # Measured: 0.59 of the image skipped (0.55 at OPAQUE_OD 10), 0 without the skip; the images
    # 1.0e-2 apart (exp(-5) = 6.7e-3 of alpha, times a colour above 1). Bounds: half the skipped
    # share; the difference at twice exp(-OPAQUE_OD).
    assert skipped[True] > 0.25 and skipped[False] == 0.0
    assert difference < 2.0 * math.exp(-OPAQUE_OD)
    assert images[True][:, 96, 3].max() < 1e-6 and images[True][:, 95, 3].max() > 0.999
