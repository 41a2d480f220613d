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
                         swirl_speed=2.0, impostor_resolution=32)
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


@pytest.mark.slow   # 17 s measured: a fresh Blender per invocation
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


def _pixels(folder):
    return {name: compositing.read_image(str(folder / name)) for name in sorted(os.listdir(folder))}


def test_frame_step_and_disjoint_ranges_give_the_frames_of_one_whole_run(blends, tmp_path):
    whole, split = tmp_path / "whole", tmp_path / "split"
    # Two "farm workers" over disjoint ranges into one folder, at once.
    workers = [_start(blends["good"], "--output", split, "--frames", frames) for frames in ("1-1", "2-3")]
    _run(blends["good"], "--output", whole, "--frames", "1-3")
    for process in workers:
        assert process.wait(timeout=300) == 0
    ours, theirs = _pixels(whole), _pixels(split)
    assert sorted(ours) == sorted(theirs) == ["frame_0001.png", "frame_0002.png", "frame_0003.png"]
    for name in ours:
        np.testing.assert_array_equal(ours[name], theirs[name])
    stepped = tmp_path / "stepped"
    _run(blends["good"], "--output", stepped, "--frame-step", "2")
    assert sorted(os.listdir(stepped)) == ["frame_0001.png", "frame_0003.png"]
    np.testing.assert_array_equal(_pixels(stepped)["frame_0003.png"], ours["frame_0003.png"])


def test_a_killed_run_leaves_no_partial_frame_and_skip_existing_finishes_it(blends, tmp_path):
    output = tmp_path / "frames"
    process = _start(blends["good"], "--output", output, "--frames", "1-3", "--format", "both")
    for line in process.stdout:
        if line.startswith("frame    1"):
            process.kill()   # frame 2 is being rendered or written
            break
    process.wait(timeout=60)
    assert process.returncode != 0
    names = os.listdir(output)
    assert {"frame_0001.png", "frame_0001.exr"} <= set(names) and "frame_0003.png" not in names
    for name in (n for n in names if not n.startswith(".")):
        compositing.read_image(str(output / name))   # every frame file there is whole
    lines = _progress_lines(_run(blends["good"], "--output", output, "--frames", "1-3", "--format", "both",
                                 "--skip-existing"))
    assert "kept" in lines[0] and "kept" not in lines[2]
    assert sorted(os.listdir(output)) == [f"frame_000{f}.{e}" for f in (1, 2, 3) for e in ("exr", "png")]
    whole = tmp_path / "whole"
    _run(blends["good"], "--output", whole, "--frames", "1-3")
    for frame in (1, 2, 3):
        name = f"frame_000{frame}.png"
        np.testing.assert_array_equal(compositing.read_image(str(output / name)),
                                      compositing.read_image(str(whole / name)))


def test_a_collection_disabled_in_renders_hides_its_cloud(addon):
    from scene_builders import cube_cloud_scene
    scene = cube_cloud_scene(16)
    cloud = bpy.data.objects["Cloud"]
    group = bpy.data.collections.new("Clouds")
    scene.collection.children.link(group)
    inner = bpy.data.collections.new("Inner")
    group.children.link(inner)
    inner.objects.link(cloud)
    scene.collection.objects.unlink(cloud)
    assert api.render_frame(scene)[1]["clouds"] == ["Cloud"]
    group.hide_render = True   # the parent's "Disable in Renders" hides what is inside
    with pytest.raises(api.CloudError, match="no visible cloud"):
        api.render_frame(scene)
    scene.collection.objects.link(cloud)   # also in a rendered collection: shown
    assert api.render_frame(scene)[1]["clouds"] == ["Cloud"]


class _Event:
    def __init__(self, kind, value="NOTHING"):
        self.type, self.value = kind, value


class _WindowManager:
    def __init__(self):
        self.progress = []

    def progress_begin(self, low, high):
        self.progress.append(("begin", high))

    def progress_update(self, value):
        self.progress.append(("update", value))

    def progress_end(self):
        self.progress.append(("end",))

    def modal_handler_add(self, operator):
        self.handler = operator

    def event_timer_add(self, seconds, window=None):
        return "timer"

    def event_timer_remove(self, timer):
        self.removed = timer


def test_the_modal_job_cancels_after_the_current_frame_and_the_panel_says_so(blends, tmp_path, monkeypatch):
    """The modal path as a window drives it (no window in the wheel: events are made here)."""
    from impostor_clouds.operators import frame_job, render_animation
    from impostor_clouds.ui.render_panel import IMPOSTOR_CLOUDS_PT_render
    from types import SimpleNamespace
    from ui_harness import draw_panel, labels
    bpy.ops.wm.open_mainfile(filepath=blends["good"])
    monkeypatch.setattr(frame_job, "interactive", lambda context: True)

    class Job(frame_job.FrameJob):
        job_label = "Render Cloud Animation"
        job_start = render_animation.IMPOSTOR_CLOUDS_OT_render_animation.job_start
        job_frame = render_animation.IMPOSTOR_CLOUDS_OT_render_animation.job_frame
        job_end = render_animation.IMPOSTOR_CLOUDS_OT_render_animation.job_end
        directory, file_format, skip_existing = str(tmp_path / "modal"), "PNG", False

        def report(self, kinds, message):
            self.reported = (kinds, message)

    window_manager = _WindowManager()
    context = SimpleNamespace(scene=bpy.context.scene, window=object(), window_manager=window_manager)
    job = Job()
    assert job.run_job(context) == {"RUNNING_MODAL"} and window_manager.handler is job
    assert job.modal(context, _Event("MOUSEMOVE")) == {"PASS_THROUGH"}
    assert job.modal(context, _Event("TIMER")) == {"RUNNING_MODAL"}     # frame 1 rendered
    assert job.modal(context, _Event("ESC", "PRESS")) == {"CANCELLED"}  # stops before frame 2
    assert os.listdir(tmp_path / "modal") == ["frame_0001.png"]
    assert window_manager.removed == "timer" and window_manager.progress[-1] == ("end",)
    assert ("update", 1) in window_manager.progress and job.reported[0] == {"WARNING"}
    assert "stopped after frame 1" in job.reported[1] and bpy.context.scene.frame_current == 1
    shown, log = draw_panel(IMPOSTOR_CLOUDS_PT_render, None)
    assert "1/3 frames, cancelled" in labels(log)
