"""Blender's own renders with the clouds: ``bpy.ops.render.render(animation=True)`` and
``write_still=True`` in a fresh process (as ``blender -b scene.blend -a`` / ``-f N`` run them,
the add-on enabled), equal to scripts/render_animation.py's frames; F12's image; the option off."""

import json
import math
import os
import subprocess
import sys

import bpy
import numpy as np
import pytest

from impostor_clouds import api, compositing
from impostor_clouds.bench import cloud_shadows
from scene_builders import add_camera, add_light, primitive_cube, render_size

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SCRIPT = os.path.join(REPO, "scripts", "render_animation.py")
PKGROOT = os.path.join(REPO, ".pytest_pkgroot")


def _save_scene(path, engine, native=True):
    """A swirling cube cloud, a box moving through it, a sun, 40x30 PNG RGBA 8-bit; frames 1-3."""
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    scene.frame_start, scene.frame_end = 1, 3
    api.create_cloud(primitive_cube(size=1.6), density=2.0, block_radius=0.5, particles_per_block=30,
                     swirl_speed=2.0, impostor_resolution=32)
    api.set_render_settings(scene, auto_slices=False, slices=8)
    box = primitive_cube(size=0.5)
    for frame, x in ((1, -1.5), (3, 1.5)):
        box.location = (x, 0.0, 0.0)
        box.keyframe_insert("location", frame=frame)
    add_light(name="sun", energy=4.0)
    add_camera((0.0, -6.0, 0.0), (math.pi / 2, 0.0, 0.0), name="camera")
    render_size(40, 30)
    scene.render.engine = engine
    scene.cycles.samples = 2
    scene.cycles.use_denoising = False
    scene.render.dither_intensity = 0.0
    settings = scene.render.image_settings
    settings.file_format, settings.color_mode, settings.color_depth = "PNG", "RGBA", "8"
    scene.impostor_clouds.native_renders = native
    bpy.ops.wm.save_as_mainfile(filepath=str(path), check_existing=False)
    return str(path)


def _blender(blend, code, temp=None):
    """A fresh process with the add-on enabled, the .blend opened, then ``code`` (a render call);
    ``temp`` its temporary folder (TMPDIR), else the inherited one."""
    program = (f"import sys, os; sys.path.insert(0, {PKGROOT!r}); import bpy, impostor_clouds; "
               f"impostor_clouds.register(); bpy.ops.wm.open_mainfile(filepath={blend!r}); {code}; "
               "sys.stdout.flush(); os._exit(0)")
    env = dict(os.environ, TMPDIR=str(temp)) if temp is not None else None
    process = subprocess.run([sys.executable, "-c", program], capture_output=True, text=True, cwd=REPO, timeout=600,
                             env=env)
    assert process.returncode == 0, process.stderr[-3000:]
    return process.stdout


def _script_frames(blend, output, frames):
    process = subprocess.run([sys.executable, SCRIPT, blend, "--output", str(output), "--frames", frames],
                             capture_output=True, text=True, cwd=REPO, timeout=600)
    assert process.returncode == 0, process.stderr[-3000:]


def _same_png(ours, theirs):
    a, b = compositing.read_image(str(ours)), compositing.read_image(str(theirs))
    assert a.shape == b.shape
    assert np.abs(a - b).max() <= 1.5 / 255, np.abs(a - b).max()


@pytest.fixture(scope="module")
def blends(addon, tmp_path_factory):
    folder = tmp_path_factory.mktemp("native")
    return {"cycles": _save_scene(folder / "cycles.blend", "CYCLES"),
            "workbench": _save_scene(folder / "workbench.blend", "BLENDER_WORKBENCH"),
            "off": _save_scene(folder / "off.blend", "BLENDER_WORKBENCH", native=False)}


def _script_exr(blend, output, frames):
    process = subprocess.run([sys.executable, SCRIPT, blend, "--output", str(output), "--frames", frames,
                              "--format", "exr"], capture_output=True, text=True, cwd=REPO, timeout=600)
    assert process.returncode == 0, process.stderr[-3000:]


_EXR_OUTPUT = ("settings = bpy.context.scene.render.image_settings; settings.file_format = 'OPEN_EXR'; "
               "settings.color_depth = '32'; ")


def test_an_exr_animation_render_composites_every_frame_like_the_script(blends, tmp_path):
    """Cycles (``blender -b cycles.blend -a``, EXR output), Shadows in Blender's Renders off: every
    frame gets its clouds; not their shadows on the box (no second render between an animation's
    frames: native_render.py), which the script's frames have, and it says so."""
    native = tmp_path / "native"
    out = _blender(blends["cycles"], _EXR_OUTPUT + "bpy.context.scene.impostor_clouds.native_shadows = False; "
                                                   f"bpy.context.scene.render.filepath = {str(native) + '/frame_'!r}; "
                                                   "bpy.ops.render.render(animation=True)")
    assert "frames have no cloud shadows on the scene" in out
    script = tmp_path / "script"
    _script_exr(blends["cycles"], script, "1-3")
    assert sorted(os.listdir(native)) == sorted(os.listdir(script)) == [f"frame_000{f}.exr" for f in (1, 2, 3)]
    shadowed = 0
    for frame in (1, 2, 3):
        ours = compositing.read_image(str(native / f"frame_000{frame}.exr"))[..., :4]
        theirs = compositing.read_exr_layers(str(script / f"frame_000{frame}.exr"))
        assert theirs["cloud"][..., 3].max() > 0.5
        same = np.all(np.abs(theirs["composite"] - ours) <= 1e-5, axis=2)
        assert same.mean() > 0.9   # the shadows: pixels of the box, darker in the script's frame
        np.testing.assert_array_less(theirs["composite"][~same][..., :3].sum(axis=1),
                                     ours[~same][..., :3].sum(axis=1))
        shadowed += int(np.count_nonzero(~same))
    assert shadowed > 0


def test_a_png_animation_keeps_blenders_frames_and_says_why(blends, tmp_path):
    native = tmp_path / "native"
    out = _blender(blends["cycles"], f"bpy.context.scene.render.filepath = {str(native) + '/frame_'!r}; "
                                     "bpy.ops.render.render(animation=True)")
    assert "animation frames get clouds only as OpenEXR" in out
    alone = tmp_path / "alone"
    _blender(blends["cycles"], "bpy.context.scene.impostor_clouds.native_renders = False; "
                               f"bpy.context.scene.render.filepath = {str(alone) + '/frame_'!r}; "
                               "bpy.ops.render.render(animation=True)")
    for frame in (1, 3):
        name = f"frame_000{frame}.png"
        np.testing.assert_array_equal(compositing.read_image(str(native / name)),
                                      compositing.read_image(str(alone / name)))


@pytest.mark.parametrize("engine", ["workbench", "cycles"])
def test_a_still_render_matches_the_scripts_frame(blends, tmp_path, engine):
    """``blender -b scene.blend -f 2`` (one job, one frame): composited, like the script's PNG."""
    still = tmp_path / "still.png"
    _blender(blends[engine], f"bpy.context.scene.frame_set(2); bpy.context.scene.render.filepath = {str(still)!r}; "
                             "bpy.ops.render.render(write_still=True)")
    script = tmp_path / "script"
    _script_frames(blends[engine], script, "2-2")
    _same_png(still, script / "frame_0002.png")


def test_a_gpu_engine_animation_composites_its_first_frame_and_says_what_it_skipped(blends, tmp_path):
    native = tmp_path / "native"
    output = f"bpy.context.scene.render.filepath = {str(native) + '/frame_'!r}; "
    out = _blender(blends["workbench"], _EXR_OUTPUT + output + "bpy.ops.render.render(animation=True)")
    assert "frame 2 has no clouds" in out and "frame 3 has no clouds" in out and "frame 1 has" not in out
    assert sorted(os.listdir(native)) == [f"frame_000{f}.exr" for f in (1, 2, 3)]   # all whole, none lost
    script = tmp_path / "script"
    _script_exr(blends["workbench"], script, "1-1")
    np.testing.assert_allclose(compositing.read_image(str(native / "frame_0001.exr"))[..., :4],
                               compositing.read_exr_layers(str(script / "frame_0001.exr"))["composite"], atol=1e-5)


def test_f12_puts_the_composite_in_an_image_and_the_option_turns_it_off(blends, tmp_path):
    bpy.ops.wm.open_mainfile(filepath=blends["workbench"])
    scene = bpy.context.scene
    bpy.ops.render.render()
    image = bpy.data.images["Impostor Clouds Render"]
    pixels = np.empty(40 * 30 * 4, dtype=np.float32)
    image.pixels.foreach_get(pixels)
    expected, _ = api.render_frame(scene, with_scene=True, depth_layer=False)
    np.testing.assert_allclose(pixels.reshape(30, 40, 4), expected, atol=2e-3)
    assert not bpy.data.objects["Cube"].hide_render   # the source is shown again after the frame
    off = tmp_path / "off.png"
    _blender(blends["off"], f"bpy.context.scene.render.filepath = {str(off)!r}; "
                            "bpy.ops.render.render(write_still=True)")
    alone = compositing.read_image(str(off))
    script = tmp_path / "script"
    _script_frames(blends["off"], script, "1-1")
    # Off: Blender's frame alone. Workbench ignores ray visibility, so the source cube is in it,
    # opaque where the clouds would be; the script's frame has the clouds there.
    assert alone[12:18, 17:23, 3].min() > 0.99
    assert np.abs(alone - compositing.read_image(str(script / "frame_0001.png"))).max() > 0.2


def test_the_interfaces_f12_composite_is_made_from_blenders_render_result(blends):
    """What the one-shot timer runs after F12 in the interface (here called directly: the
    wheel has no interface, so no Image Editor is opened)."""
    from impostor_clouds import native_render
    bpy.ops.wm.open_mainfile(filepath=blends["cycles"])
    scene = bpy.context.scene
    scene.impostor_clouds.native_renders = False   # Blender's render alone, as in the interface
    bpy.ops.render.render()
    scene.impostor_clouds.native_renders = True
    assert native_render.show_after_render(scene) is None   # a one-shot timer
    image = bpy.data.images["Impostor Clouds Render"]
    pixels = np.empty(40 * 30 * 4, dtype=np.float32)
    image.pixels.foreach_get(pixels)
    expected, info = api.render_frame(scene, with_scene=True, depth_layer=False)
    assert info["cloud"][..., 3].max() > 0.5
    np.testing.assert_allclose(pixels.reshape(30, 40, 4), expected, atol=2e-3)


def _shadow_shot(path, samples):
    """bench/cloud_shadows.py's stored shot (a plane under the cube cloud, one sun, Cycles) as an
    OpenEXR animation of frames 1-3, the cloud 0.6 m further along +x at frame 2, still from there
    to frame 3; saved to ``path``.
    Returns (scene, the stored Cycles truth of frame 1's medium over the plane)."""
    bpy.ops.wm.read_factory_settings(use_empty=True)
    stored = np.load(cloud_shadows.STORED)
    scene = cloud_shadows.product_scene(json.loads(str(stored["shot"])), samples=samples)
    scene.frame_start, scene.frame_end = 1, 3
    cloud = bpy.data.objects["Cloud"]
    for frame, x in ((1, 0.0), (2, 0.6), (3, 0.6)):
        cloud.location.x = x
        cloud.keyframe_insert("location", frame=frame)
    settings = scene.render.image_settings
    settings.file_format, settings.color_mode, settings.color_depth = "OPEN_EXR", "RGBA", "32"
    scene.frame_set(1)
    bpy.ops.wm.save_as_mainfile(filepath=str(path), check_existing=False)
    return scene, stored["cycles"]


def _caster_folders(root):
    return {name for name in os.listdir(root) if name.startswith("impostor_clouds_shadows_")}


_DATA_NAMES = ("names = lambda: [sorted(c.keys()) for c in (bpy.data.objects, bpy.data.volumes, bpy.data.materials)]; "
               "before = names(); ")


def test_an_exr_animation_casts_the_clouds_shadows_like_cycles(addon, tmp_path):
    """``blender -b shot.blend -a`` (Cycles, OpenEXR): each frame's shadow is cast by Blender's
    render (a shadow caster per cloud, its density baked in render_pre) and the clouds laid over it
    without darkening the plane again. Frame 1's shadowed plane pixels (not seen through the cloud)
    against the stored Cycles render of the same medium: measured mean relative error 3.7 % (4.5.17,
    32 samples, and 5.3.1), the mean 2.9 % / 2.4 % darker, the one-frame job (``-f 1``) the
    same; with the plane darkened twice (the caster's shadow times T again) it would be 47 %.
    Bounds: the issue's 5 %; 4 % for the mean. Frame 2's shadow moved with the cloud, frame 3's
    stayed. Nothing of the casters stays: not in the file saved after the jobs, not on disk."""
    scene, truth = _shadow_shot(tmp_path / "shot.blend", samples=32)
    # The job's own temporary folder: a suite running beside this one (4.5 and 5.3 at once) makes
    # caster folders of its own in the shared one.
    temp = tmp_path / "tmp"
    temp.mkdir()
    native, saved, still = tmp_path / "native", tmp_path / "after.blend", tmp_path / "still.exr"
    out = _blender(str(tmp_path / "shot.blend"),
                   _DATA_NAMES + f"bpy.context.scene.render.filepath = {str(native) + '/frame_'!r}; "
                   "bpy.ops.render.render(animation=True); print('same data', names() == before); "
                   f"bpy.context.scene.render.filepath = {str(still)!r}; bpy.ops.render.render(write_still=True); "
                   f"print('same data', names() == before); bpy.ops.wm.save_as_mainfile(filepath={str(saved)!r})",
                   temp=temp)
    assert "no cloud shadows" not in out and out.count("same data True") == 2
    assert _caster_folders(temp) == set()
    columns = []
    for frame in (1, 2):
        scene.frame_set(frame)
        ours, info = cloud_shadows.render_ours(scene)
        image = compositing.read_image(str(native / f"frame_000{frame}.exr"))[..., :4]
        np.testing.assert_allclose(image[..., 3], ours[..., 3], atol=1e-4)   # the clouds are laid on
        assert info["cloud"][..., 3].max() > 0.5
        plane = np.isfinite(info["scene_depth"]) & (info["cloud"][..., 3] < cloud_shadows.CLOUD_ALPHA)
        lit = image[plane & (next(iter(info["shadows"].values())) == 1.0)][:, :3].mean()
        shadowed = plane & (image[..., :3].mean(axis=2) < 0.9 * lit)
        assert shadowed.sum() > 150
        columns.append(np.argwhere(shadowed)[:, 1].mean())
        if frame == 1:   # and the one-frame job (-f 1), whose composite comes in render_complete
            for written in (image, compositing.read_image(str(still))[..., :4]):
                errors = cloud_shadows.shadow_errors(written, info, truth)
                assert errors["pixels"] > 150
                assert errors["mean_rel"] < 0.05, errors
                assert abs(errors["ratio_of_means"]) < 0.04, errors
    assert columns[1] > columns[0] + 1   # the shadow moves with the cloud (+x: right)
    # Frame 3's cloud is frame 2's (its caster file reused): the same frame.
    np.testing.assert_array_equal(compositing.read_image(str(native / "frame_0003.exr")),
                                  compositing.read_image(str(native / "frame_0002.exr")))
    bpy.ops.wm.open_mainfile(filepath=str(saved))
    assert len(bpy.data.volumes) == 0 and not [obj for obj in bpy.data.objects if "Shadow Caster" in obj.name]


def test_no_shadow_caster_without_a_sun_or_in_workbench(blends, tmp_path):
    """Bad input gives a message and Blender's frames, no crash, nothing left: Workbench (lit by its
    studio light) and a Cycles scene with no sun."""
    native = tmp_path / "workbench"
    out = _blender(blends["workbench"], _EXR_OUTPUT + _DATA_NAMES +
                   f"bpy.context.scene.render.filepath = {str(native) + '/frame_'!r}; "
                   "bpy.ops.render.render(animation=True); print('same data', names() == before)")
    assert "no cloud shadows on the scene: Workbench lights the scene by its studio light" in out
    assert "same data True" in out and len(os.listdir(native)) == 3
    native = tmp_path / "sunless"
    out = _blender(blends["cycles"], _EXR_OUTPUT + "bpy.data.objects.remove(bpy.data.objects['sun']); " + _DATA_NAMES +
                   f"bpy.context.scene.render.filepath = {str(native) + '/frame_'!r}; "
                   "bpy.ops.render.render(animation=True); print('same data', names() == before)")
    assert "no visible Sun lamp lights the scene; add one" in out
    assert "same data True" in out and len(os.listdir(native)) == 3
