"""scripts/make_demo.py (make demo) as a user runs it, at a tiny size: a fresh subprocess writes
the frames, the contact sheet and the .blend; the saved scene holds the cumulus (a flat base,
lobes over it, the CUMULUS look), the world colour, the sun and the aeroplane flying through."""

import os
import subprocess
import sys

import bpy
import numpy as np
import pytest

from impostor_clouds import compositing
from impostor_clouds.core.looks import LOOKS

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SCRIPT = os.path.join(REPO, "scripts", "make_demo.py")

pytestmark = pytest.mark.usefixtures("addon")


@pytest.fixture(scope="module")
def demo(addon, tmp_path_factory):
    """The demo's frames 24 and 25 (the aeroplane inside the cloud) at 40 % (96x54; at 50 % compositing.render_size rounds 67.5 up where Blender truncates): its output folder."""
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
    middle = frame[27:40, 40:56]               # the cloud's lower middle, above the horizon
    grey = np.abs(middle - middle.mean(axis=2, keepdims=True)).max(axis=2)
    assert np.mean(grey < 0.05) > 0.8          # a grey-white cloud, not the sky's blue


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
