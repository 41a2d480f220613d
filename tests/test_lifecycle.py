"""A hostile lifecycle: register and unregister 20 times, a new file and an opened file while
clouds are drawn, undo and redo around making a cloud, and a 200-frame render that must hold no
more GPU resources at the end than after warming up."""

import gc

import bpy
import gpu
import numpy as np
import pytest

import impostor_clouds
from impostor_clouds import api, handlers, viewport_draw
from impostor_clouds.core.model import CloudError
from scene_builders import cube_cloud_scene
from ui_harness import camera_view, draw_offscreen, run

GPU_TYPES = tuple(getattr(gpu.types, name) for name in (
    "GPUTexture", "GPUFrameBuffer", "GPUOffScreen", "GPUBatch", "GPUVertBuf", "GPUIndexBuf",
    "GPUShader", "GPUUniformBuf") if hasattr(gpu.types, name))


def live_gpu_objects():
    """{type name: count} of the gpu.types objects alive in Python (textures, framebuffers,
    batches, buffers, shaders): what the add-on holds on to, plus this test's own."""
    gc.collect()
    # gpu.types objects are not tracked by gc themselves (no references of their own, except
    # batches): find them as the referents of the tracked containers that hold them.
    found = {}
    for holder in gc.get_objects():
        for obj in gc.get_referents(holder):
            if isinstance(obj, GPU_TYPES):
                found[id(obj)] = type(obj).__name__
    counts = dict.fromkeys((t.__name__ for t in GPU_TYPES), 0)
    for name in found.values():
        counts[name] += 1
    return counts


def our_app_handlers():
    """(list name, function) of every handler of this package in any bpy.app.handlers list
    (Blender adds its own to some lists on each factory reset; those are not ours to count)."""
    found = []
    for name in dir(bpy.app.handlers):
        functions = getattr(bpy.app.handlers, name)
        if isinstance(functions, list):
            found += [(name, f) for f in functions if getattr(f, "__module__", "").startswith("impostor_clouds")]
    return found


def cloud_scene(density=2.0, swirl_speed=0.0, size=64):
    """A cube cloud, a sun, a camera looking at it; Workbench (fast) as the scene's engine."""
    return cube_cloud_scene(size, density=density, swirl_speed=swirl_speed, particles_per_block=40,
                            prototype_count=2, rotations_per_prototype=2, impostor_resolution=32)


def draw(scene=None, view=None):
    """(image, drawn) of the viewport path into an offscreen, seen by ``view`` (default: the
    scene camera's)."""
    scene = scene or bpy.context.scene
    if view is None:
        view, depsgraph = camera_view(scene)
    else:
        depsgraph = bpy.context.evaluated_depsgraph_get()
    return draw_offscreen(scene, view, depsgraph, view_id="lifecycle")


# First in the module: it runs before the tests below register the add-on (conftest's ``addon``).
@pytest.mark.slow   # 15.3 s measured in a full run on 2 shared cores
def test_register_and_unregister_twenty_times_leaves_nothing_behind():
    gpu_before = None
    for cycle in range(20):
        impostor_clouds.register()
        assert handlers.draw_handler_installed()
        assert len(handlers.installed_app_handlers()) == len(our_app_handlers()) == 9   # 4 + the render handlers (native_render.py)
        if cycle % 5 == 0:   # now and then with a cloud drawn and rendered, so there is something to free
            bpy.ops.wm.read_factory_settings(use_empty=True)
            scene = cloud_scene()
            assert draw(scene)[1]
            api.render_frame(scene)
        handle = handlers._draw_handle
        impostor_clouds.unregister()
        assert not handlers.draw_handler_installed()
        assert handlers.installed_app_handlers() == []
        assert our_app_handlers() == []
        # Blender no longer knows the draw handler: removing it again is an error.
        with pytest.raises(ValueError):
            bpy.types.SpaceView3D.draw_handler_remove(handle, "WINDOW")
        assert not hasattr(bpy.types.Object, "impostor_cloud") and not hasattr(bpy.types.Scene, "impostor_clouds")
        assert not hasattr(bpy.types, "IMPOSTOR_CLOUDS_OT_make_cloud")
        assert not viewport_draw._views and api._renderer is None
        gpu_now = live_gpu_objects()
        gpu_before = gpu_before or gpu_now
        assert gpu_now == gpu_before, f"cycle {cycle}: GPU objects {gpu_before} -> {gpu_now}"


def test_file_new_and_file_open_while_clouds_are_drawn(addon, tmp_path):
    scene = cloud_scene(density=2.0)
    view, _ = camera_view(scene)
    saved, drawn = draw(scene)
    assert drawn and saved[..., 3].max() > 0.3
    path = str(tmp_path / "cloud.blend")
    bpy.ops.wm.save_as_mainfile(filepath=path)
    # The same objects, unsaved and thicker: a cache keyed by name alone would show this later.
    bpy.data.objects["Cloud"].impostor_cloud.density = 8.0
    thicker, _ = draw(scene)
    assert np.abs(thicker - saved).max() > 0.05
    for load in range(3):
        old_cloud = bpy.data.objects["Cloud"]
        bpy.ops.wm.read_homefile(use_empty=True)                 # File > New
        assert handlers.draw_handler_installed()
        assert not viewport_draw._views and api._renderer is None
        with pytest.raises(ReferenceError):
            old_cloud.name                                       # the old file's objects are gone ...
        image, drawn = draw(view=view)                           # ... and nothing refers to them
        assert not drawn and not image.any()
        bpy.ops.wm.open_mainfile(filepath=path)                  # File > Open
        assert handlers.draw_handler_installed()
        image, drawn = draw()
        assert drawn
        np.testing.assert_allclose(image, saved, atol=1e-6)      # the saved file's cloud, not the edit
        rendered, _ = api.render_frame(bpy.context.scene)
        assert rendered[..., 3].max() > 0.3
        bpy.data.objects["Cloud"].impostor_cloud.density = 8.0   # edited again before the next load


def test_undo_and_redo_around_making_a_cloud(addon):
    scene = cloud_scene()
    api.remove_cloud(bpy.data.objects["Cloud"])
    bpy.ops.ed.undo_push(message="scene without a cloud")
    # As a button calls it: EXEC_DEFAULT with an undo step.
    assert run(bpy.ops.impostor_clouds.make_cloud, bpy.data.objects["Cloud"], undo=True) == {"FINISHED"}
    made, _ = api.render_frame(bpy.context.scene)
    drawn_made, drawn = draw()
    assert drawn and made[..., 3].max() > 0.3
    for _ in range(3):
        assert bpy.ops.ed.undo() == {"FINISHED"}
        # Undo replaces the data: look everything up again.
        assert not bpy.data.objects["Cloud"].impostor_cloud.enabled
        with pytest.raises(CloudError, match="no visible cloud"):
            api.render_frame(bpy.context.scene)
        image, drawn = draw()
        assert not drawn and not image.any()
        assert bpy.ops.ed.redo() == {"FINISHED"}
        assert bpy.data.objects["Cloud"].impostor_cloud.enabled
        again, _ = api.render_frame(bpy.context.scene)
        np.testing.assert_array_equal(again, made)
        image, drawn = draw()
        assert drawn
        np.testing.assert_array_equal(image, drawn_made)


def test_undo_of_a_setting_redraws_the_old_cloud(addon):
    scene = cloud_scene(density=2.0)
    bpy.ops.ed.undo_push(message="density 2")
    before, _ = draw(scene)
    bpy.data.objects["Cloud"].impostor_cloud.density = 8.0
    bpy.ops.ed.undo_push(message="density 8")
    after, _ = draw(bpy.context.scene)
    assert np.abs(after - before).max() > 0.05
    assert bpy.ops.ed.undo() == {"FINISHED"}
    assert bpy.data.objects["Cloud"].impostor_cloud.density == pytest.approx(2.0)
    undone, _ = draw(bpy.context.scene)
    np.testing.assert_allclose(undone, before, atol=1e-6)
    assert bpy.ops.ed.redo() == {"FINISHED"}
    redone, _ = draw(bpy.context.scene)
    np.testing.assert_allclose(redone, after, atol=1e-6)


@pytest.mark.slow   # 9 s measured
def test_two_hundred_frames_hold_no_more_gpu_resources(addon):
    scene = cloud_scene(density=2.0, swirl_speed=1.0, size=32)
    # The sun turns too, so every frame needs new impostors and light slices.
    sun = bpy.data.objects["Sun"]
    sun.keyframe_insert("rotation_euler", frame=1)
    sun.rotation_euler.x += 1.0
    sun.keyframe_insert("rotation_euler", frame=200)
    scene.frame_start, scene.frame_end = 1, 200
    counts, held, images = {}, {}, []
    for frame in range(1, 201):
        scene.frame_set(frame)
        image, info = api.render_frame(scene)
        assert np.all(np.isfinite(image)) and image[..., 3].max() > 0.1
        if frame % 20 == 0:
            images.append(image)
            counts[frame] = live_gpu_objects()
            held[frame] = api._renderer.texture_bytes()
    assert not np.array_equal(images[0], images[-1])   # it did animate
    print("live GPU objects", counts[20], "texture bytes", held[20])
    # Flat after warm-up: the same live objects and GPU memory at frame 40 and at frame 200.
    assert all(counts[frame] == counts[40] for frame in counts if frame >= 40), counts
    assert all(held[frame] == held[40] for frame in held if frame >= 40), held
