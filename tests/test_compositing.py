"""Compositing and image output: Blender's own colour management, layered EXR, atomic files."""

import math
import os

import bpy
import numpy as np
import pytest

from impostor_clouds import compositing


def _raw_png(path):
    """The 8-bit values stored in a PNG (OIIO would otherwise premultiply on read)."""
    io = compositing.oiio()
    config = io.ImageSpec()
    config.attribute("oiio:UnassociatedAlpha", 1)
    return np.asarray(io.ImageBuf(path, 0, 0, config).get_pixels(io.UINT8)).astype(int)


def _lit_monkey_scene():
    scene = bpy.context.scene
    bpy.ops.mesh.primitive_monkey_add()
    camera = bpy.data.objects.new("camera", bpy.data.cameras.new("camera"))
    scene.collection.objects.link(camera)
    camera.location = (0.0, -3.5, 0.0)
    camera.rotation_euler = (math.pi / 2, 0.0, 0.0)
    scene.camera = camera
    scene.render.engine = "BLENDER_WORKBENCH"
    scene.display.shading.light = "STUDIO"
    scene.display.shading.color_type = "RANDOM"
    scene.render.resolution_x, scene.render.resolution_y = 64, 48
    scene.render.resolution_percentage = 100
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


def test_render_scene_hides_the_given_objects():
    scene = _lit_monkey_scene()
    monkey = bpy.data.objects["Suzanne"]
    assert compositing.render_scene(scene)[..., 3].max() > 0.9
    assert compositing.render_scene(scene, hidden=[monkey])[..., 3].max() == 0.0
    assert not monkey.hide_render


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
