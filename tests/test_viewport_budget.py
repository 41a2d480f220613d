"""The viewport's frame budget (viewport_draw.py): slider drags never block a draw beyond it, work
over it is refined in timer ticks (coarse image first), an edit restarts the refinement, a cloud
over the particle or time budget waits for Build Anyway; the final image is render_frame's."""

import time

import bpy
import numpy as np
import pytest

from impostor_clouds import api, budget, handlers, scene_bridge, viewport_draw
from impostor_clouds.core.model import View
from impostor_clouds.gpu_shaders.renderer import CloudRenderer
from scene_builders import cube_cloud_scene
from ui_harness import camera_view, draw_offscreen, run

pytestmark = pytest.mark.usefixtures("addon")

SIZE = 256
PARTICLE_BUDGET, _, FRAME_BUDGET = viewport_draw.budgets()   # the preferences' defaults: 2 million, 100 ms
# A draw may exceed the budget by the estimate's error (within 2x, test_cost.py) and this shared
# machine's load: every draw is held to twice the budget.
DRAW_LIMIT = 2.0 * FRAME_BUDGET
# The default cube cloud takes about 1.7 s a frame at 256 x 256 on llvmpipe, near the default time
# budget (2 s): the tests raise it so the states between the frame and time budgets are refined.
TIME_BUDGET = 60.0


@pytest.fixture(autouse=True)
def time_budget(monkeypatch):
    set_budgets(monkeypatch, PARTICLE_BUDGET, TIME_BUDGET, FRAME_BUDGET)


def set_budgets(monkeypatch, particles, seconds, frame):
    """The preferences' budgets as both readers see them: budget.py the particle and time budgets,
    viewport_draw the frame budget (each imports ui.preferences.budgets itself, so patching one
    leaves the other at the preferences': the draw then judged by the real 100 ms)."""
    budgets = lambda context=None: (particles, seconds, frame)   # noqa: E731
    monkeypatch.setattr(budget, "budgets", budgets)
    monkeypatch.setattr(viewport_draw, "budgets", budgets)


def cloud_scene(size, **settings):
    """The 2-unit cube cloud (50 particles per block, one rotation per prototype, so the sequence's
    last states render in seconds), a sun, a camera on -Y; ``size`` x ``size``."""
    scene = cube_cloud_scene(size, particles_per_block=50, rotations_per_prototype=1, **settings)
    bpy.context.view_layer.update()
    return scene


@pytest.fixture
def scene():
    return cloud_scene(128)


def timed_draw(scene):
    view, depsgraph = camera_view(scene)
    start = time.perf_counter()
    image, drawn = draw_offscreen(scene, view, depsgraph, occluders=False, settle=False)
    return image, drawn, time.perf_counter() - start


def finish_refining(limit=50):
    """Run the timer's ticks until no view refines (what Blender's event loop does); their times."""
    ticks = []
    while viewport_draw.refining():
        assert len(ticks) < limit, "the refinement never ends"
        start = time.perf_counter()
        viewport_draw.refine_tick()
        ticks.append(time.perf_counter() - start)
    return ticks


def test_slider_drags_never_block_a_draw_beyond_the_budget_and_the_image_converges():
    scene = cloud_scene(SIZE)
    cloud = bpy.data.objects["Cloud"].impostor_cloud
    # block radius down to its soft minimum and back, prototypes and impostor resolution up to theirs
    changes = [("block_radius", r) for r in (0.4, 0.3, 0.2, 0.14, 0.1, 0.07, 0.05, 0.03, 0.01, 0.5)]
    changes += [("prototype_count", n) for n in (6, 10, 16)]
    changes += [("impostor_resolution", r) for r in (96, 160, 256)]
    draws, ticks, refused = [], [], []
    timed_draw(scene)
    finish_refining()                                    # calibrated
    # Once through the sequence unmeasured: llvmpipe compiles a shader's machine code for each new
    # draw state at its first draw (a draw of this sequence took 1.2 s with an empty Mesa shader
    # cache), which no frame budget can foresee; the budget holds for the draws after.
    initial = {name: getattr(cloud, name) for name, _ in changes}
    for name, value in changes:
        setattr(cloud, name, value)
        timed_draw(scene)
        viewport_draw.refine_tick()
    for name, value in initial.items():
        setattr(cloud, name, value)
    timed_draw(scene)
    finish_refining()
    for name, value in changes:
        setattr(cloud, name, value)
        image, drawn, seconds = timed_draw(scene)
        draws.append((name, value, seconds, viewport_draw.runtime["refining"]))
        if "Cloud" in viewport_draw.runtime["over_budget"]:
            refused.append(value)
        start = time.perf_counter()
        viewport_draw.refine_tick()                      # one tick of the timer between drags
        ticks.append(time.perf_counter() - start)
    print("\ndraw s (setting, value, seconds, refining):", [(n, v, round(s, 3), r) for n, v, s, r in draws])
    print("tick s:", [round(t, 3) for t in ticks])
    assert max(seconds for _, _, seconds, _ in draws) < DRAW_LIMIT, draws
    assert 0.01 in refused and 0.4 not in refused        # 8 million blocks wait for a confirmation
    assert any(refining for *_, refining in draws)       # work over the budget went to the ticks
    print("refinement to the last state, tick s:", [round(t, 3) for t in finish_refining()])
    image, drawn, _ = timed_draw(scene)
    assert drawn and not viewport_draw.runtime["refining"]
    reference, _ = api.render_frame(scene, allow_large=True, antialias=1)   # the viewport samples pixel centres
    assert reference[..., 3].max() > 0.5
    np.testing.assert_allclose(image, reference, atol=2e-3)


def test_over_the_budget_a_draw_shows_the_last_image_then_a_coarse_one_then_the_full_one(scene, monkeypatch):
    first, drawn, _ = timed_draw(scene)
    finish_refining()
    first, drawn, _ = timed_draw(scene)
    assert drawn
    cloud = bpy.data.objects["Cloud"].impostor_cloud
    cloud.block_radius = 0.2                             # about 1,000 blocks: seconds on llvmpipe
    kept, drawn, seconds = timed_draw(scene)
    assert seconds < DRAW_LIMIT and viewport_draw.runtime["refining"]
    np.testing.assert_array_equal(kept, first)           # the last finished image, unchanged
    assert handlers.refine_timer_installed()
    steps = []
    while viewport_draw.refining():
        viewport_draw.refine_tick()
        image, _, _ = timed_draw(scene)
        steps.append(((viewport_draw.runtime["blocks"], viewport_draw.runtime["particles"]), image,
                      dict(viewport_draw.runtime["counters"])))
    coarse_blocks, coarse, _ = steps[-4]
    full_blocks, full, counters = steps[-1]
    # The full image's last tick is its gather alone: impostors and light slices were made before.
    assert counters["impostor"] == counters["light"] == "reused"
    for _, kept, _ in steps[-3:-1]:
        np.testing.assert_array_equal(kept, coarse)      # meanwhile the coarse image stays up
    # The coarse cloud is cheaper: fewer particles (fewer per block, or fewer, larger blocks).
    assert full_blocks[0] == len(scene_bridge.block_set(bpy.data.objects["Cloud"], bpy.context.evaluated_depsgraph_get()))
    assert coarse_blocks[0] <= full_blocks[0] and coarse_blocks[1] < full_blocks[1]
    # The coarse cloud has the full one's coverage and brightness, roughly.
    assert abs(coarse[..., 3].mean() - full[..., 3].mean()) < 0.25 * full[..., 3].mean()
    reference, _ = api.render_frame(scene, allow_large=True, antialias=1)   # the viewport samples pixel centres
    np.testing.assert_allclose(full, reference, atol=2e-3)


def test_an_edit_during_refinement_restarts_it_and_nothing_is_computed_for_the_stale_state(scene, monkeypatch):
    timed_draw(scene)
    finish_refining()
    calls = []
    original = CloudRenderer.render_texture

    def counting(self, blocks, *args, **kwargs):
        calls.append(bpy.data.objects["Cloud"].impostor_cloud.density)
        return original(self, blocks, *args, **kwargs)

    monkeypatch.setattr(CloudRenderer, "render_texture", counting)
    cloud = bpy.data.objects["Cloud"].impostor_cloud
    cloud.block_radius = 0.2
    timed_draw(scene)
    viewport_draw.refine_tick()                          # the blocks
    cloud.density = 3.0                                  # an edit before the coarse image
    viewport_draw.refine_tick()                          # stale: dropped, nothing rendered
    assert calls == [] and not viewport_draw.refining()
    timed_draw(scene)                                    # the next draw starts again
    finish_refining()
    assert calls and set(calls) == {3.0}
    image, _, _ = timed_draw(scene)
    reference, _ = api.render_frame(scene, allow_large=True, antialias=1)   # the viewport samples pixel centres
    np.testing.assert_allclose(image, reference, atol=2e-3)


def test_a_cloud_over_the_budget_is_not_built_until_build_anyway(scene):
    obj = bpy.data.objects["Cloud"]
    obj.impostor_cloud.block_radius = 0.02               # a million blocks in the 2-unit cube
    _, drawn, seconds = timed_draw(scene)
    assert not drawn and seconds < DRAW_LIMIT
    assert viewport_draw.runtime["over_budget"] == ["Cloud"]
    message = viewport_draw.runtime["errors"]["Cloud"]
    assert "particles" in message and "raise block_radius to" in message and "Build Anyway" in message
    assert not budget.built([obj], bpy.context.evaluated_depsgraph_get())   # nothing was built
    obj.impostor_cloud.block_radius = 0.25
    _, drawn, _ = timed_draw(scene)
    finish_refining()
    assert viewport_draw.runtime["over_budget"] == []


def test_the_refinement_timer_is_removed_on_file_load_and_unregister(scene):
    bpy.data.objects["Cloud"].impostor_cloud.block_radius = 0.2
    timed_draw(scene)
    assert handlers.refine_timer_installed()
    bpy.ops.wm.read_factory_settings(use_empty=True)
    assert not handlers.refine_timer_installed() and not viewport_draw.refining()


def test_orbiting_a_built_cloud_over_the_budget_draws_a_live_coarse_image(scene):
    bpy.data.objects["Cloud"].impostor_cloud.block_radius = 0.2
    timed_draw(scene)
    finish_refining()
    view, depsgraph = camera_view(scene)
    full, _ = draw_offscreen(scene, view, depsgraph, occluders=False, settle=False)
    blocks = viewport_draw.runtime["blocks"]
    turned = view.view_matrix.copy()
    turned[0, 3] += 0.3                                  # the camera moved: a new image is needed
    start = time.perf_counter()
    coarse, drawn = draw_offscreen(scene, View(turned, view.projection_matrix, view.width, view.height), depsgraph,
                                   occluders=False, settle=False)
    seconds = time.perf_counter() - start
    assert drawn and seconds < DRAW_LIMIT and viewport_draw.runtime["refining"]
    assert viewport_draw.runtime["blocks"] < blocks or viewport_draw.runtime["particles"] < blocks * 50
    assert np.abs(coarse - full).max() > 0.05            # the moved view, coarse, not the old image


def test_build_anyway_draws_a_cloud_over_the_budget_until_its_settings_change(scene, monkeypatch):
    set_budgets(monkeypatch, 5000, TIME_BUDGET, FRAME_BUDGET)
    obj = bpy.data.objects["Cloud"]
    obj.impostor_cloud.block_radius = 0.3                # about 300 blocks of 50: over 5,000 particles
    _, drawn, _ = timed_draw(scene)
    assert not drawn and viewport_draw.runtime["over_budget"] == ["Cloud"]
    assert run(bpy.ops.impostor_clouds.build_anyway, obj) == {"FINISHED"}
    timed_draw(scene)
    finish_refining()
    image, drawn, _ = timed_draw(scene)
    assert drawn and viewport_draw.runtime["over_budget"] == [] and image[..., 3].max() > 0.3
    obj.impostor_cloud.block_radius = 0.25               # another over-budget state: asked again
    _, drawn, _ = timed_draw(scene)
    assert viewport_draw.runtime["over_budget"] == ["Cloud"]


def test_an_edited_mesh_is_refilled_by_the_refinement_not_in_the_draw(scene, monkeypatch):
    """A mesh edit makes the fill stale (scene_bridge.is_built): the draw then leaves the refill to
    the refinement's steps instead of refilling inside the draw."""
    timed_draw(scene)
    finish_refining()
    obj = bpy.data.objects["Cloud"]
    depsgraph = bpy.context.evaluated_depsgraph_get()
    assert scene_bridge.is_built(obj, depsgraph)
    for vertex in obj.data.vertices:                     # three times the volume: a new fill
        vertex.co *= 1.45
    obj.data.update()
    bpy.context.view_layer.update()
    depsgraph = bpy.context.evaluated_depsgraph_get()
    assert not scene_bridge.is_built(obj, depsgraph)
    fills = []
    original = scene_bridge.fill_steps
    monkeypatch.setattr(scene_bridge, "fill_steps", lambda *args: fills.append(1) or (yield from original(*args)))
    set_budgets(monkeypatch, PARTICLE_BUDGET, TIME_BUDGET, 1e-6)
    viewport_draw.scene_changed()
    _, _, seconds = timed_draw(scene)
    assert fills == [] and viewport_draw.runtime["refining"]     # nothing refilled in the draw
    finish_refining()
    assert fills == [1] and scene_bridge.is_built(obj, bpy.context.evaluated_depsgraph_get())
