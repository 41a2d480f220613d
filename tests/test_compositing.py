"""Compositing and image output: Blender's own colour management, layered EXR, atomic files."""

import math
import os

import bpy
import numpy as np
import pytest

from impostor_clouds import compositing
from scene_builders import add_camera, add_light, primitive_cube, render_size


def _raw_png(path):
    """The 8-bit values stored in a PNG (OIIO would otherwise premultiply on read)."""
    io = compositing.oiio()
    config = io.ImageSpec()
    config.attribute("oiio:UnassociatedAlpha", 1)
    return np.asarray(io.ImageBuf(path, 0, 0, config).get_pixels(io.UINT8)).astype(int)


def _lit_monkey_scene():
    scene = bpy.context.scene
    bpy.ops.mesh.primitive_monkey_add()
    add_camera((0.0, -3.5, 0.0), (math.pi / 2, 0.0, 0.0), name="camera")
    scene.render.engine = "BLENDER_WORKBENCH"
    scene.display.shading.light = "STUDIO"
    scene.display.shading.color_type = "RANDOM"
    render_size(64, 48)
    scene.render.film_transparent = True   # anti-aliased edges: partial alpha, premultiplied
    scene.render.dither_intensity = 0.0    # Blender's dither is random: leave it out of the comparison
    return scene


@pytest.mark.parametrize("view_transform, look, exposure, gamma", [
    ("Standard", "None", 0.0, 1.0),
    ("Filmic", "None", 0.8, 1.0),
    ("AgX", "AgX - Punchy", -0.5, 1.3),
])
def test_png_equals_blenders_own_render_output(tmp_path, view_transform, look, exposure, gamma):
    scene = _lit_monkey_scene()
    scene.view_settings.view_transform = view_transform
    scene.view_settings.look = look
    scene.view_settings.exposure = exposure
    scene.view_settings.gamma = gamma
    scene.render.image_settings.file_format = "PNG"
    scene.render.image_settings.color_mode = "RGBA"
    scene.render.filepath = str(tmp_path / "blender.png")
    bpy.ops.render.render(write_still=True)
    linear = compositing.render_scene(scene)
    alpha = linear[..., 3]
    assert np.any((alpha > 0.05) & (alpha < 0.95)), "the test needs partly covered pixels"
    compositing.write_png(str(tmp_path / "ours.png"), linear, scene)
    theirs, ours = _raw_png(str(tmp_path / "blender.png")), _raw_png(str(tmp_path / "ours.png"))
    assert ours.shape == (48, 64, 4)
    assert theirs.std() > 10
    assert np.abs(ours - theirs).max() <= 1
    # The scene's image settings are left as they were.
    assert scene.render.image_settings.file_format == "PNG" and scene.render.image_settings.color_depth == "8"
    assert sorted(os.listdir(tmp_path)) == ["blender.png", "ours.png"]


@pytest.mark.parametrize("percent", [50, 33, 100])
def test_render_size_is_the_size_blender_renders(percent, tmp_path):
    """135 px at 50 % renders 67 px in Blender (integer truncation), not round()'s 68."""
    scene = bpy.context.scene
    if scene.camera is None:
        add_camera(location=(0.0, -5.0, 0.0), rotation=(math.pi / 2, 0.0, 0.0))
    render_size(240, 135)
    scene.render.resolution_percentage = percent
    scene.render.engine = "BLENDER_WORKBENCH"
    size = compositing.render_size(scene)
    assert size == (240 * percent // 100, 135 * percent // 100)
    path = str(tmp_path / "render_size.png")
    scene.render.filepath = path
    scene.render.image_settings.file_format = "PNG"
    bpy.ops.render.render(write_still=True)
    written = bpy.data.images.load(path)
    assert tuple(written.size) == size
    bpy.data.images.remove(written)


def test_render_scene_hides_the_given_objects():
    scene = _lit_monkey_scene()
    monkey = bpy.data.objects["Suzanne"]
    assert compositing.render_scene(scene)[..., 3].max() > 0.9
    assert compositing.render_scene(scene, hidden=[monkey])[..., 3].max() == 0.0
    assert not monkey.hide_render


def test_the_scenes_own_output_settings_neither_matter_nor_change(tmp_path):
    scene = _lit_monkey_scene()
    settings = scene.render.image_settings
    plain = compositing.render_scene(scene)
    if hasattr(settings, "media_type"):
        settings.media_type = "VIDEO"   # Blender 5.0 offers the still formats only for IMAGE
    settings.file_format = "FFMPEG"
    np.testing.assert_array_equal(compositing.render_scene(scene), plain)
    compositing.write_png(str(tmp_path / "frame.png"), plain, scene)
    assert settings.file_format == "FFMPEG"
    if hasattr(settings, "media_type"):
        settings.media_type = "IMAGE"
    settings.file_format, settings.color_depth, settings.exr_codec = "OPEN_EXR", "16", "DWAA"   # lossy halves
    np.testing.assert_array_equal(compositing.render_scene(scene), plain)
    assert (settings.file_format, settings.color_depth, settings.exr_codec) == ("OPEN_EXR", "16", "DWAA")


def test_exr_layers_round_trip_bottom_row_first(tmp_path):
    rng = np.random.default_rng(3)
    height, width = 12, 20
    cloud = rng.random((height, width, 4), dtype=np.float32) * 0.5
    composite = rng.random((height, width, 4), dtype=np.float32) * 8.0   # linear: beyond 1 is kept
    depth = rng.random((height, width), dtype=np.float32) * 100.0
    depth[:3] = np.inf
    path = str(tmp_path / "frame.exr")
    compositing.write_exr(path, composite, cloud, depth)
    layers = compositing.read_exr_layers(path)
    np.testing.assert_array_equal(layers["composite"], composite)
    np.testing.assert_array_equal(layers["cloud"], cloud)
    np.testing.assert_array_equal(layers["depth"], depth)
    io = compositing.oiio()
    spec = io.ImageBuf(path).spec()
    assert list(spec.channelnames) == ["R", "G", "B", "A", "cloud.R", "cloud.G", "cloud.B", "cloud.A", "depth.Z"]
    # EXR stores the top row first: our bottom rows (the inf ones) are the file's last.
    stored = np.asarray(io.ImageBuf(path).get_pixels(io.FLOAT))
    assert np.all(np.isinf(stored[-3:, :, 8])) and np.all(np.isfinite(stored[:-3, :, 8]))
    assert os.listdir(tmp_path) == ["frame.exr"]


def test_failed_write_leaves_no_file(tmp_path):
    path = tmp_path / "frame.exr"

    class Interrupted(Exception):
        pass

    with pytest.raises(Interrupted):
        with compositing.atomic_output(str(path)) as temporary:
            with open(temporary, "wb") as partial:
                partial.write(b"half a frame")
            raise Interrupted
    assert os.listdir(tmp_path) == []


def test_composite_is_cloud_over_scene():
    cloud = np.array([[[0.2, 0.3, 0.4, 0.5], [0.0, 0.0, 0.0, 0.0]]], dtype=np.float32)
    scene_image = np.array([[[1.0, 0.5, 0.25, 1.0], [0.6, 0.7, 0.8, 1.0]]], dtype=np.float32)
    np.testing.assert_allclose(compositing.composite(cloud, scene_image),
                               [[[0.7, 0.55, 0.525, 1.0], [0.6, 0.7, 0.8, 1.0]]], rtol=1e-6)
    with pytest.raises(compositing.CloudError, match="resolution"):
        compositing.composite(cloud, scene_image[:, :1])


def test_composite_through_the_transmittance_never_fills_more_than_the_cloud_leaves():
    """An object's edge pixel, 4 sub-pixels: the object (flat colour) in two, in front of the
    cloud; the cloud, opaque, in the other two. The sub-pixels' composites all have alpha 1.
    From the pixel means (cloud alpha 0.5, the cloud's transmittance over the object's sub-pixels
    1, the object's coverage 0.5) the composite is exactly their mean. A scene render whose own
    pixel filter gives the edge 0.6 (Blender's is 1.5 px wide) would make it 1.1 (test_fuzz found
    1.29 on an 8 x 8 frame: cloud alpha 0.50, transmittance 1, the scene's coverage 0.80); the
    scene's weight is held to what the cloud leaves, 0.5 / 0.6."""
    colour = np.array([0.2, 0.4, 0.6], dtype=np.float32)
    cloud_sub = np.array([[0.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0], [0.9, 0.8, 0.7, 1.0], [0.9, 0.8, 0.7, 1.0]],
                         dtype=np.float32)
    scene_sub = np.array([[*colour, 1.0], [*colour, 1.0], [0.0] * 4, [0.0] * 4], dtype=np.float32)
    truth = compositing.composite(cloud_sub[None], scene_sub[None]).mean(axis=1)[0]
    cloud = cloud_sub.mean(axis=0)[None, None]
    transmittance = np.ones((1, 1), dtype=np.float32)
    exact = compositing.composite(cloud, scene_sub.mean(axis=0)[None, None], transmittance)[0, 0]
    np.testing.assert_allclose(exact, truth, rtol=1e-6)
    assert truth[3] == 1.0
    wider = np.array([[[*(0.6 * colour), 0.6]]], dtype=np.float32)
    held = compositing.composite(cloud, wider, transmittance)[0, 0]
    np.testing.assert_allclose(held, [*(cloud[0, 0, :3] + 0.5 * colour), 1.0], rtol=1e-6)


# -- opaque objects in the cloud: the scene depth through the gather ---------------------------

from impostor_clouds import api  # noqa: E402
from impostor_clouds.core.model import CloudSettings, RenderSettings, SunLight  # noqa: E402
from impostor_clouds.core.particles import blocks_from_centers, expand_particles, make_prototypes  # noqa: E402
from impostor_clouds.core.reference_discrete import render_discrete  # noqa: E402
from impostor_clouds.gpu_shaders.renderer import CloudRenderer  # noqa: E402
from impostor_clouds.gpu_shaders.scene_depth_pass import SceneDepthPass  # noqa: E402
from impostor_clouds.scene_bridge import view_from_camera  # noqa: E402

SIZE = 64
SUN = SunLight(direction=np.array([0.0, 0.6, -0.8]), radiance=np.array([4.0, 4.0, 4.0]))


def _quad(a, b, c, d):
    return np.array([[a, b, c], [a, c, d]], dtype=np.float32)


# Through the block centre, tilted 45 degrees: nearer than the centre below the image's middle
# line, farther above it (camera at y = -5 looking along +Y, block centre at view depth 5).
TILTED = _quad((-4, -4, -4), (4, -4, -4), (4, 4, 4), (-4, 4, 4))
IN_FRONT = _quad((-4, -2, -4), (4, -2, -4), (4, -2, 4), (-4, -2, 4))   # view depth 3
BEHIND = _quad((-4, 3, -4), (4, 3, -4), (4, 3, 4), (-4, 3, 4))        # view depth 8


@pytest.fixture
def one_block():
    """One block of 150 particles at the origin and a 64x64 view of it from y = -5."""
    camera = add_camera((0.0, -5.0, 0.0), (math.pi / 2, 0.0, 0.0), name="camera")
    view = view_from_camera(bpy.context.scene, camera, SIZE, SIZE, bpy.context.evaluated_depsgraph_get())
    settings = CloudSettings(particles_per_block=150, block_radius=1.0, particle_radius=0.25, density=3.0,
                             distribution="UNIFORM", prototype_count=1, rotations_per_prototype=1,
                             radius_variation=0.2)
    blocks = blocks_from_centers(settings, make_prototypes(settings), [[0.0, 0.0, 0.0]])
    renderer = CloudRenderer()
    yield blocks, view, renderer
    renderer.free()


def _gpu(renderer, blocks, view, mode, depth=None):
    # The occlusion modes and the discrete reference are the paper's gather (VOLUME cuts exactly).
    settings = RenderSettings(slices=16, impostor_resolution=64, light_resolution=128, self_shadowing=False,
                              occlusion_mode=mode, gather_mode="PAPER")
    return renderer.render(blocks, [SUN], view, settings, scene_depth=depth).image


def test_quad_through_block_matches_the_discrete_reference(one_block):
    blocks, view, renderer = one_block
    depth = SceneDepthPass().render(TILTED, view).depth
    reference = render_discrete(expand_particles(blocks), [SUN], view, scene_depth=depth)
    ours = _gpu(renderer, blocks, view, "DEPTH_IMPOSTOR", depth)
    unoccluded = _gpu(renderer, blocks, view, "DEPTH_IMPOSTOR")
    error = np.abs(ours - reference)
    # Measured (bpy 4.5.17 and 5.3.1, llvmpipe): mean |alpha error| 0.0241, mean |rgb error| 0.0174;
    # without the scene depth the alpha error is 0.0713. Single silhouette pixels differ more
    # (bilinear impostors). Bounds: measured + 0.005.
    assert error[..., 3].mean() < 0.0241 + 0.005
    assert error[..., :3].mean() < 0.0174 + 0.005
    assert error[..., 3].mean() < 0.5 * np.abs(unoccluded - reference)[..., 3].mean()


def _line_steps(image, inside):
    """Mean |alpha step| between adjacent rows over columns inside the cloud: (at the line
    between rows 31 and 32, the mean at the four row pairs on either side)."""
    steps = np.abs(np.diff(image[..., 3], axis=0))

    def mean_step(row):
        return steps[row][inside[row] & inside[row + 1]].mean()

    return mean_step(31), np.mean([mean_step(row) for row in (27, 28, 29, 30, 32, 33, 34, 35)])


def test_billboards_jump_at_the_intersection_line_depth_impostors_do_not(one_block):
    blocks, view, renderer = one_block
    depth = SceneDepthPass().render(TILTED, view).depth
    inside = _gpu(renderer, blocks, view, "DEPTH_IMPOSTOR")[..., 3] > 0.5
    billboard_step, _ = _line_steps(_gpu(renderer, blocks, view, "BILLBOARD", depth), inside)
    impostor_step, impostor_elsewhere = _line_steps(_gpu(renderer, blocks, view, "DEPTH_IMPOSTOR", depth), inside)
    reference_step, _ = _line_steps(render_discrete(expand_particles(blocks), [SUN], view, scene_depth=depth), inside)
    # Measured: billboard 0.98, depth impostor 0.007 (0.013 at the rows beside it), reference 0.012.
    assert billboard_step > 0.5
    assert billboard_step > 20 * impostor_step
    assert impostor_step < 2 * impostor_elsewhere
    assert reference_step < 0.05


@pytest.mark.parametrize("mode", ["DEPTH_IMPOSTOR", "BILLBOARD"])
def test_object_in_front_hides_the_cloud_and_one_behind_leaves_it_whole(one_block, mode):
    blocks, view, renderer = one_block
    depth_pass = SceneDepthPass()
    free = _gpu(renderer, blocks, view, mode)
    assert free[..., 3].max() > 0.9
    assert _gpu(renderer, blocks, view, mode, depth_pass.render(IN_FRONT, view).depth).max() == 0.0
    np.testing.assert_allclose(_gpu(renderer, blocks, view, mode, depth_pass.render(BEHIND, view).texture),
                               free, atol=1e-6)


def _flat_scene_with_cloud(wall_y):
    """A cube cloud at the origin, a flat-coloured wall at ``wall_y``, a sun and a camera at
    y = -6, Workbench with flat single-colour shading (the wall renders as one linear colour)."""
    scene = bpy.context.scene
    api.create_cloud(primitive_cube(size=1.6), density=2.0, block_radius=0.5, particles_per_block=40)
    bpy.ops.mesh.primitive_plane_add(size=12.0, location=(0.0, wall_y, 0.0), rotation=(math.pi / 2, 0.0, 0.0))
    add_light(name="sun", energy=3.0)
    add_camera((0.0, -6.0, 0.0), (math.pi / 2, 0.0, 0.0), name="camera")
    render_size(48, 32)
    scene.render.engine = "BLENDER_WORKBENCH"
    scene.display.shading.light = "FLAT"
    scene.display.shading.color_type = "SINGLE"
    scene.display.shading.single_color = (0.2, 0.5, 0.8)
    scene.display.render_aa = "OFF"   # anti-aliasing accumulates in half floats: 1 becomes 0.998
    return scene


# Workbench renders into half floats: the wall's linear colour as it comes out.
WALL = np.array([0.2, 0.5, 0.8, 1.0], dtype=np.float16).astype(np.float32)


def test_composite_dims_an_object_behind_by_the_cloud_transmittance(addon):
    scene = _flat_scene_with_cloud(wall_y=3.0)
    composite, info = api.render_frame(scene, with_scene=True)
    cloud_alone, _ = api.render_frame(scene)
    np.testing.assert_allclose(info["cloud"], cloud_alone, atol=1e-6)   # nothing cut away
    alpha = info["cloud"][..., 3:4]
    assert alpha.max() > 0.5 and alpha.min() == 0.0
    np.testing.assert_allclose(composite, info["cloud"] + (1.0 - alpha) * WALL, atol=2e-6)
    assert np.allclose(info["scene_depth"], 9.0, rtol=1e-5)


def test_composite_of_an_object_in_front_is_the_scene_alone(addon):
    scene = _flat_scene_with_cloud(wall_y=-3.0)
    composite, info = api.render_frame(scene, with_scene=True)
    assert info["cloud"].max() == 0.0
    np.testing.assert_allclose(composite, np.broadcast_to(WALL, composite.shape), atol=2e-6)


def test_with_scene_needs_the_scene_render_size(addon):
    scene = _flat_scene_with_cloud(wall_y=3.0)
    with pytest.raises(compositing.CloudError, match="renders at 48 x 32"):
        api.render_frame(scene, width=40, height=32, with_scene=True)
