"""Make Cloud and Refresh Cloud in steps (operators/modal_steps.py): progress, Esc cancels and
leaves the object as it was, the stepped fill gives the same blocks."""

from types import SimpleNamespace

import bpy
import numpy as np
import pytest

from impostor_clouds import api, scene_bridge
from impostor_clouds.core import volume_fill
from impostor_clouds.operators import make_cloud, modal_steps, refresh_cloud
from impostor_clouds.operators.modal_steps import modal_step
from scene_builders import cube

pytestmark = pytest.mark.usefixtures("addon")

ESC, TIMER = SimpleNamespace(type="ESC"), SimpleNamespace(type="TIMER")


@pytest.fixture
def small_steps(monkeypatch):
    """Fill steps of 10 grid points and one step per timer tick, so a small mesh takes many ticks."""
    monkeypatch.setattr(volume_fill, "FILL_STEP_POINTS", 10)
    monkeypatch.setattr(modal_steps, "TICK_SECONDS", 0.0)


def fake_operator():
    reports = []
    return SimpleNamespace(report=lambda kind, message: reports.append((set(kind), message)), allow_large=False,
                           _timer=None, reports=reports)


def started(module, obj):
    """(fake operator holding the job, context override) as Make/Refresh Cloud's execute starts it."""
    operator = fake_operator()
    with bpy.context.temp_override(active_object=obj, object=obj, selected_objects=[obj]):
        operator._job = module._make_job(operator, bpy.context)
    return operator


def step(module, operator, obj, event):
    with bpy.context.temp_override(active_object=obj, object=obj, selected_objects=[obj]):
        return modal_step(operator, bpy.context, event, module._finished)


def snapshot(obj):
    return make_cloud._snapshot(obj.impostor_cloud)


def test_the_stepped_fill_gives_the_same_centres_and_its_progress():
    vertices = np.array([(x, y, z) for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=float)
    faces = np.array([(0, 1, 3), (0, 3, 2), (4, 6, 7), (4, 7, 5), (0, 4, 5), (0, 5, 1), (2, 3, 7), (2, 7, 6),
                      (0, 2, 6), (0, 6, 4), (1, 5, 7), (1, 7, 3)])
    steps = volume_fill.fill_steps(vertices, faces, 0.2, seed=3, points_per_step=37)
    progress = []
    while True:
        try:
            progress.append(next(steps))
        except StopIteration as done:
            centers = done.value
            break
    assert len(progress) == -(-10 ** 3 // 37) and progress == sorted(progress) and progress[-1] == 1.0
    np.testing.assert_array_equal(centers, volume_fill.fill_mesh_volume(vertices, faces, 0.2, seed=3))


def test_esc_during_make_cloud_leaves_the_object_as_it_was(small_steps, capsys):
    obj = cube()
    obj.impostor_cloud.density = 7.0                     # a value set before, kept after the cancel
    before = snapshot(obj)
    operator = started(make_cloud, obj)
    for _ in range(3):                                   # the prototypes, then part of the fill
        assert step(make_cloud, operator, obj, TIMER) == {"RUNNING_MODAL"}
    assert 0.0 < operator._job.progress < 1.0 and obj.impostor_cloud.enabled
    assert step(make_cloud, operator, obj, ESC) == {"CANCELLED"}
    assert snapshot(obj) == before and not obj.impostor_cloud.enabled
    assert scene_bridge._cache_key(obj) not in scene_bridge._cache
    assert any(kind == {"WARNING"} and "cancelled" in message for kind, message in operator.reports)
    assert "Make Cloud 'Cube':" in capsys.readouterr().out   # the progress line


def test_make_cloud_in_steps_builds_what_the_api_builds(small_steps, capsys):
    obj = cube()
    operator = started(make_cloud, obj)
    events = 0
    while (result := step(make_cloud, operator, obj, TIMER)) == {"RUNNING_MODAL"}:
        events += 1
    assert result == {"FINISHED"} and events > 3        # many ticks, each about 50 ms at most
    assert "100 %" in capsys.readouterr().out
    blocks = scene_bridge.block_set(obj, bpy.context.evaluated_depsgraph_get())
    other = cube("Other")
    api.create_cloud(other, **make_cloud.initial_settings(other, bpy.context))
    np.testing.assert_array_equal(blocks.centers, scene_bridge.block_set(other, bpy.context.evaluated_depsgraph_get()).centers)


def test_esc_during_refresh_keeps_the_blocks_it_had(small_steps):
    obj = cube()
    api.create_cloud(obj, block_radius=0.4)
    depsgraph = bpy.context.evaluated_depsgraph_get()
    old = scene_bridge.block_set(obj, depsgraph)
    for vertex in obj.data.vertices:
        vertex.co *= 1.5                                 # edited: a refresh would fill more
    operator = started(refresh_cloud, obj)
    assert step(refresh_cloud, operator, obj, TIMER) == {"RUNNING_MODAL"}
    assert step(refresh_cloud, operator, obj, ESC) == {"CANCELLED"}
    entry = scene_bridge._cache[scene_bridge._cache_key(obj)]
    assert entry.blocks is old                           # the old blocks, untouched
    operator = started(refresh_cloud, obj)
    while step(refresh_cloud, operator, obj, TIMER) == {"RUNNING_MODAL"}:
        pass
    assert len(scene_bridge.block_set(obj, bpy.context.evaluated_depsgraph_get())) > 2 * len(old)
    assert any("blocks" in message for _, message in operator.reports)
