"""scripts/render_animation.py as users run it: a subprocess with the venv's python on a saved .blend."""

import math
import os
import subprocess
import sys

import bpy
import numpy as np
import pytest

from impostor_clouds import api, compositing
from scene_builders import add_camera, add_light, primitive_cube, render_size

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SCRIPT = os.path.join(REPO, "scripts", "render_animation.py")


def _save_scene(path, camera=True, cloud=True):
    """A swirling cube cloud, a box moving through it, a sun, 40x30 Workbench; saved to ``path``."""
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    scene.frame_start, scene.frame_end = 1, 3
    cloud_source = primitive_cube(size=1.6)
    if cloud:
        api.create_cloud(cloud_source, density=2.0, block_radius=0.5, particles_per_block=30,
                         swirl_speed=2.0, impostor_resolution=32, slices=4)
    box = primitive_cube(size=0.5)
    for frame, x in ((1, -1.5), (3, 1.5)):
        box.location = (x, 0.0, 0.0)
        box.keyframe_insert("location", frame=frame)
    add_light(name="sun", energy=4.0)
    if camera:
        add_camera((0.0, -6.0, 0.0), (math.pi / 2, 0.0, 0.0), name="camera")
    render_size(40, 30)
    scene.render.engine = "BLENDER_WORKBENCH"
    scene.render.dither_intensity = 0.0
    bpy.ops.wm.save_as_mainfile(filepath=str(path), check_existing=False)
    return str(path)


@pytest.fixture(scope="module")
def blends(addon, tmp_path_factory):
    """The test .blends; the add-on stays registered for the whole module."""
    folder = tmp_path_factory.mktemp("blends")
    return {
        "good": _save_scene(folder / "scene.blend"),
        "no camera": _save_scene(folder / "no_camera.blend", camera=False),
        "no cloud": _save_scene(folder / "no_cloud.blend", cloud=False),
    }


def _start(*arguments):
    return subprocess.Popen([sys.executable, SCRIPT, *map(str, arguments)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, cwd=REPO)


def _run(*arguments):
    process = _start(*arguments)
    out, err = process.communicate(timeout=300)
    assert process.returncode == 0, err
    return out


def _progress_lines(out):
    return [line for line in out.splitlines() if line.startswith("frame ")]


def test_cli_writes_png_and_exr_equal_to_render_frame(blends, tmp_path):
    output = tmp_path / "frames"
    out = _run(blends["good"], "--output", output, "--frames", "1-3", "--format", "both")
    lines = _progress_lines(out)
    assert len(lines) == 3 and all("ETA" in line for line in lines)
    assert sorted(os.listdir(output)) == [f"frame_000{f}.{e}" for f in (1, 2, 3) for e in ("exr", "png")]

    bpy.ops.wm.open_mainfile(filepath=blends["good"])
    scene = bpy.context.scene
    layers = {}
    for frame in (1, 3):
        scene.frame_set(frame)
        composite, info = api.render_frame(scene, with_scene=True)
        layers[frame] = compositing.read_exr_layers(str(output / f"frame_000{frame}.exr"))
        np.testing.assert_allclose(layers[frame]["composite"], composite, atol=1e-5)
        np.testing.assert_allclose(layers[frame]["cloud"], info["cloud"], atol=1e-5)
        np.testing.assert_array_equal(layers[frame]["depth"], info["scene_depth"])
        compositing.write_png(str(tmp_path / "expected.png"), composite, scene)
        theirs = compositing.read_image(str(output / f"frame_000{frame}.png"))
        assert np.abs(theirs - compositing.read_image(str(tmp_path / "expected.png"))).max() <= 1.5 / 255
    # The animation reached the files: the box moved, the cloud turned.
    assert not np.array_equal(layers[1]["depth"], layers[3]["depth"])
    assert np.abs(layers[1]["cloud"] - layers[3]["cloud"]).max() > 0.05
    assert layers[1]["cloud"][..., 3].max() > 0.5 and np.isfinite(layers[1]["depth"]).any()


def test_the_blender_dash_p_form_renders_the_open_blend(blends, tmp_path):
    """``blender -b scene.blend -P render_animation.py -- ...`` as Blender runs it: the .blend
    already open, the script run as __main__ with Blender's whole command line in sys.argv (no
    blender binary here: the wheel's python plays its part)."""
    output = tmp_path / "frames"
    argv = ["blender", "-b", blends["good"], "-P", SCRIPT, "--", "--output", str(output), "--frames", "2-3"]
    code = ("import runpy, sys, bpy; "
            f"bpy.ops.wm.open_mainfile(filepath={blends['good']!r}); "
            f"sys.argv = {argv!r}; runpy.run_path({SCRIPT!r}, run_name='__main__')")
    process = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO, timeout=300)
    assert process.returncode == 0, process.stderr
    assert sorted(os.listdir(output)) == ["frame_0002.png", "frame_0003.png"]
    assert len(_progress_lines(process.stdout)) == 2
    # The first progress line: the estimate (budget.animation_line).
    assert process.stdout.split("\nframe ")[0].splitlines()[-1].startswith("estimate: ")


def test_resume_renders_only_the_missing_frames(blends, tmp_path):
    output = tmp_path / "frames"
    _run(blends["good"], "--output", output, "--frames", "1-2")
    first = {name: os.stat(output / name).st_mtime_ns for name in os.listdir(output)}
    assert sorted(first) == ["frame_0001.png", "frame_0002.png"]
    lines = _progress_lines(_run(blends["good"], "--output", output, "--frames", "1-3", "--skip-existing"))
    assert ["kept" in line for line in lines] == [True, True, False]
    assert lines[2].startswith("frame    3")
    assert {name: os.stat(output / name).st_mtime_ns for name in first} == first
    assert sorted(os.listdir(output)) == ["frame_0001.png", "frame_0002.png", "frame_0003.png"]


def test_bad_invocations_exit_nonzero_with_a_message_and_write_nothing(blends, tmp_path):
    not_a_blend = tmp_path / "notes.blend"
    not_a_blend.write_text("not a blend file")
    a_file = tmp_path / "a_file"
    a_file.write_text("")
    output = tmp_path / "out"
    cases = {
        "missing .blend": ([tmp_path / "missing.blend", "--output", output], "no such .blend"),
        "not a .blend": ([not_a_blend, "--output", output], "cannot open it"),
        "no camera": ([blends["no camera"], "--output", output], "has no camera"),
        "no cloud": ([blends["no cloud"], "--output", output], "has no cloud"),
        "reversed frames": ([blends["good"], "--output", output, "--frames", "5-1"], "ends before it starts"),
        "not frames": ([blends["good"], "--output", output, "--frames", "a-b"], "not a frame range"),
        "unwritable output": ([blends["good"], "--output", a_file / "frames"], "is a file, not a folder"),
    }
    processes = {name: _start(*arguments) for name, (arguments, _) in cases.items()}   # in parallel
    for name, process in processes.items():
        _, err = process.communicate(timeout=300)
        assert process.returncode != 0, name
        assert cases[name][1] in err, (name, err)
    assert sorted(os.listdir(tmp_path)) == ["a_file", "notes.blend"]


def test_operator_renders_the_frame_range(blends, tmp_path):
    bpy.ops.wm.open_mainfile(filepath=blends["good"])
    output = tmp_path / "operator"
    assert bpy.ops.impostor_clouds.render_animation(directory=str(output), file_format="EXR") == {"FINISHED"}
    names = sorted(os.listdir(output))
    assert names == ["frame_0001.exr", "frame_0002.exr", "frame_0003.exr"]
    assert bpy.context.scene.frame_current == 1   # the scene's frame is put back
    written = {name: os.stat(output / name).st_mtime_ns for name in names}
    bpy.ops.impostor_clouds.render_animation(directory=str(output), file_format="EXR", skip_existing=True)
    assert {name: os.stat(output / name).st_mtime_ns for name in names} == written
    a_file = tmp_path / "a_file"
    a_file.write_text("")
    with pytest.raises(RuntimeError, match="cannot create the output folder"):
        bpy.ops.impostor_clouds.render_animation(directory=str(a_file / "frames"))
