"""scripts/make_demo.py (make demo) as a user runs it, at a tiny size: a fresh subprocess writes
the frames, the contact sheet and the .blend; the saved scene holds the cumulus (a flat base,
lobes over it, the CUMULUS look), the world colour, the sun and the aeroplane flying through;
Cycles renders the ground under it, and the cloud's shadow darkens the ground (only through the
composite: the cloud's source mesh is invisible to Cycles)."""

import os
import subprocess
import sys

import bpy
import _cycles  # after bpy: Cycles' build options
import numpy as np
import pytest

from impostor_clouds import api, compositing
from impostor_clouds.core.looks import LOOKS

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SCRIPT = os.path.join(REPO, "scripts", "make_demo.py")

pytestmark = pytest.mark.usefixtures("addon")


@pytest.fixture(scope="module")
def demo(addon, tmp_path_factory):
    """The demo's frames 24 and 25 (the aeroplane inside the cloud) at 40 % (96x54): its output
    folder. (Two frames: the second reuses the first's impostors and light slices, as the demo does.)"""
    folder = tmp_path_factory.mktemp("demo")
    completed = subprocess.run([sys.executable, SCRIPT, "--output", str(folder), "--frames", "24-25",
                                "--resolution-percent", "40"], capture_output=True, text=True, cwd=REPO, timeout=600)
    assert completed.returncode == 0, completed.stderr[-3000:]
    assert "2 frames in" in completed.stdout
    return folder


def test_the_demo_writes_its_frames_sheet_and_scene(demo):
    assert sorted(os.listdir(demo)) == ["contact_sheet.png", "frame_0024.png", "frame_0025.png", "scene.blend"]
    frame = compositing.read_image(str(demo / "frame_0024.png"))
    assert frame.shape[:2] == (54, 96)         # 40 % of 240x135
    sheet = compositing.read_image(str(demo / "contact_sheet.png"))
    assert sheet.shape[:2] == (54, 4 * 96)     # frame 24 alone, in a row of four


def test_the_frame_shows_a_white_grey_cloud_in_the_sky(demo):
    frame = compositing.read_image(str(demo / "frame_0024.png"))[..., :3]
    sky = frame[-3:, :5].mean(axis=(0, 1))     # the top left corner (row 0 at the bottom)
    assert sky[2] > sky[0] + 0.1               # blue sky there
    middle = frame[32:38, 32:64]               # the cloud's opaque middle, below the aeroplane
    grey = np.abs(middle - middle.mean(axis=2, keepdims=True)).max(axis=2)
    assert np.mean(grey < 0.05) > 0.8          # a grey-white cloud, not the sky's blue
    # White: measured 0.758 (bpy 4.5.17 and 5.3.1; the sky's corner 0.675), margin 15 %.
    assert middle.mean() > 0.758 * 0.85


def test_the_saved_scene_is_a_cumulus_with_an_aeroplane_flying_through(demo):
    bpy.ops.wm.open_mainfile(filepath=str(demo / "scene.blend"))
    scene = bpy.context.scene
    cloud = bpy.data.objects["Cloud"]
    assert cloud.impostor_cloud.enabled and cloud.impostor_cloud.source == "VOLUME"
    look = LOOKS["CUMULUS"].settings
    assert cloud.impostor_cloud.distribution == look["distribution"]
    assert cloud.impostor_cloud.albedo[:] == pytest.approx(look["albedo"], rel=1e-6)
    points = np.array([cloud.matrix_world @ v.co for v in cloud.data.vertices])
    base, top = points[:, 2].min(), points[:, 2].max()
    flat = points[np.abs(points[:, 2] - base) < 1e-4]
    width = np.ptp(points[:, 0])
    assert np.ptp(flat[:, 0]) > 0.6 * width     # a flat base most of the cloud's width
    assert top - base > 0.4 * width              # heaped lobes on it
    sky = scene.world.color[:]
    assert sky[2] > sky[0] > 0.1                  # a blue sky lights the cloud
    tree = scene.world.node_tree      # a new world has nodes in Blender 5, none in 4.5
    backgrounds = [node for node in tree.nodes if node.type == "BACKGROUND"] if tree else []
    assert (tree is None or backgrounds) and \
        all(node.inputs["Color"].default_value[:3] == pytest.approx(sky) for node in backgrounds)
    assert [obj.data.type for obj in scene.objects if obj.type == "LIGHT"] == ["SUN"]
    plane = bpy.data.objects["Aeroplane"]
    low, high = points.min(axis=0), points.max(axis=0)
    inside = []
    for frame in (scene.frame_start, (scene.frame_start + scene.frame_end) // 2, scene.frame_end):
        scene.frame_set(frame)
        where = np.array(plane.location)
        inside.append(bool(np.all(low < where) and np.all(where < high)))
    assert inside == [False, True, False]       # flies in and out


# Measured at 96x54, frame 24 (bpy 4.5.17 and 5.3.1 alike): 144 ground pixels with the sun's
# transmittance below SHADOWED (1854 lit); their mean display value over the lit ground's is 0.411
# in the PNG (0.178 in linear light: the sky alone lights them). Margin 15 % either way: Cycles'
# noise (1 to 256 samples, denoised) moved the ratio by under 0.5 % (docs/benchmarks.md "The demo"); a
# ground the cloud does not shadow reads 1, a ground shadowed twice (the source mesh in Cycles
# too) darker still. In Cycles' own render the same pixels are 0.987 of the lit ones (bound 0.05).
SHADOWED = 0.2
SHADOW_PIXELS = 144
SHADOW_RATIO_PNG = 0.411
SHADOW_RATIO_LINEAR = 0.178
RATIO_MARGIN = 0.15
BARE_RATIO_TOLERANCE = 0.05


def _frame_24(demo):
    """The saved scene opened at the test's size (40 %), at frame 24 (each test starts from an empty file)."""
    bpy.ops.wm.open_mainfile(filepath=str(demo / "scene.blend"))
    scene = bpy.context.scene
    scene.render.resolution_percentage = 40
    scene.frame_set(24)
    return scene


@pytest.fixture(scope="module")
def shadowed_frame(demo):
    """The saved scene's frame 24 rendered again here as the demo renders it: (PNG frame (H, W, 3)
    the demo wrote, the composite, info, the ground's shadowed and lit pixel masks)."""
    scene = _frame_24(demo)
    image, info = api.render_frame(scene, with_scene=True, depth_layer=False, allow_large=True)
    assert info["counters"]["shadows"] == "ran" and list(info["shadows"]) == ["Sun"]
    transmittance = info["shadows"]["Sun"]
    ground = np.isfinite(info["scene_depth"]) & (info["cloud"][..., 3] < 0.01)   # no cloud in front
    shadowed, lit = ground & (transmittance < SHADOWED), ground & (transmittance > compositing.UNSHADOWED)
    frame = compositing.read_image(str(demo / "frame_0024.png"))[..., :3]
    return frame, image, info, shadowed, lit


def _ratio(image, shadowed, lit):
    brightness = image[..., :3].mean(axis=2)
    return brightness[shadowed].mean() / brightness[lit].mean()


def test_the_cloud_shadows_the_ground(shadowed_frame):
    frame, image, info, shadowed, lit = shadowed_frame
    assert np.all(np.isfinite(image))
    assert shadowed.sum() >= 0.8 * SHADOW_PIXELS and lit.sum() > 4 * shadowed.sum()
    png, linear = _ratio(frame, shadowed, lit), _ratio(image, shadowed, lit)
    assert SHADOW_RATIO_PNG * (1 - RATIO_MARGIN) < png < SHADOW_RATIO_PNG * (1 + RATIO_MARGIN)
    assert SHADOW_RATIO_LINEAR * (1 - RATIO_MARGIN) < linear < SHADOW_RATIO_LINEAR * (1 + RATIO_MARGIN)


def test_the_cloud_source_is_not_in_cycles_render_so_it_shadows_once(demo, shadowed_frame):
    """Cycles' own render holds no cloud and no shadow of it (the composite adds the shadow):
    the source is invisible to every ray, as Make Cloud leaves it, and the ground where the
    composite shadows it is as bright as the lit ground in Cycles' render."""
    frame, image, info, shadowed, lit = shadowed_frame
    scene = _frame_24(demo)
    cloud = bpy.data.objects["Cloud"]
    assert scene.render.engine == "CYCLES" and not cloud.hide_render
    # Denoised at few samples where the build has OpenImageDenoise (both wheels do).
    assert scene.cycles.use_denoising == _cycles.with_openimagedenoise and \
        scene.cycles.samples == (8 if _cycles.with_openimagedenoise else 32)
    assert not (cloud.visible_camera or cloud.visible_shadow or cloud.visible_diffuse)
    plane = bpy.data.objects["Aeroplane"]   # out of both: its own shadow falls inside the cloud's
    shown, hidden = compositing.render_scene(scene, hidden=[plane]), compositing.render_scene(scene, hidden=[cloud, plane])
    assert np.abs(shown - hidden).max() < 1e-6
    assert _ratio(shown, shadowed, lit) == pytest.approx(1.0, abs=BARE_RATIO_TOLERANCE)
