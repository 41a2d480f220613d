"""Bad input through the api functions and the operators: non-finite vertices, an empty mesh,
an open mesh as a volume, a particle system without particles, a deleted source, a scene without
a camera, a zero-size output. Each gives a message naming the problem; nothing is rendered,
nothing written, nothing changed, nothing crashes."""

import math
import re
import types

import bpy
import pytest

from impostor_clouds import api
from impostor_clouds.core.model import CloudError
from impostor_clouds.gpu_shaders.renderer import CloudRenderer
from impostor_clouds.operators.export_particles import IMPOSTOR_CLOUDS_OT_export_particles
from impostor_clouds.operators.make_cloud import IMPOSTOR_CLOUDS_OT_make_cloud
from impostor_clouds.operators.render_animation import IMPOSTOR_CLOUDS_OT_render_animation
from scene_builders import CUBE_VERTICES, add_camera, add_light, cube, emitter, mesh_object, render_size
from ui_harness import run

pytestmark = pytest.mark.usefixtures("addon")


@pytest.fixture
def renders(monkeypatch):
    """The frames the renderer was asked for (none, after bad input). The budget's once-a-session
    calibration (its own tiny frames) runs first, outside the count."""
    from impostor_clouds import budget
    budget.costs()
    calls = []
    original = CloudRenderer.render_texture

    def counting(self, *args, **kwargs):
        calls.append(args)
        return original(self, *args, **kwargs)

    monkeypatch.setattr(CloudRenderer, "render_texture", counting)
    return calls


def camera_and_sun():
    """A camera on -Y looking at the origin, a sun shining straight down, 32 x 32 renders."""
    add_camera((0.0, -7.0, 0.0), (math.pi / 2, 0.0, 0.0))
    add_light()
    render_size(32, 32)


def cloud_settings(obj):
    return {name: getattr(obj.impostor_cloud, name) for name in ("enabled", "source", "density", "block_radius")}


def execute_directly(operator_class, context, **properties):
    """(return value, reports) of the operator's execute, so the test sees its {'CANCELLED'}
    (through bpy.ops an ERROR report becomes a RuntimeError and hides the return value)."""
    reports = []

    class Fake(types.SimpleNamespace):
        # The operator's own methods (its mixins' too, e.g. FrameJob.run_job), bound to this one.
        def __getattr__(self, name):
            return getattr(operator_class, name).__get__(self)

    fake = Fake(report=lambda kind, message: reports.append((set(kind), message)), **properties)
    return operator_class.execute(fake, context), reports


def assert_cancelled_with(operator_class, obj, message, **properties):
    with bpy.context.temp_override(active_object=obj, object=obj, selected_objects=[obj] if obj else []):
        result, reports = execute_directly(operator_class, bpy.context, **properties)
    assert result == {"CANCELLED"}
    assert [kind for kind, _ in reports] == [{"ERROR"}]
    assert message in reports[0][1], reports[0][1]


def assert_render_animation_refused(output, message):
    """The poll refuses with ``message`` (the panel's button greys out), execute would too, and
    nothing is written to ``output``."""
    with pytest.raises(RuntimeError, match=message):
        bpy.ops.impostor_clouds.render_animation("EXEC_DEFAULT", directory=str(output))
    result, reports = execute_directly(IMPOSTOR_CLOUDS_OT_render_animation, bpy.context, directory=str(output),
                                       file_format="PNG", skip_existing=False)
    assert result == {"CANCELLED"} and message in reports[0][1]
    assert not output.exists()


def broken_cube(kind):
    """A mesh object that cannot be a volume cloud, and the words its message must contain."""
    if kind == "nan vertex":
        obj = cube("Broken")
        obj.data.vertices[3].co = (math.nan, 0.0, 1.0)
        return obj, "NaN or infinite vertex"
    if kind == "infinite vertex":
        obj = cube("Broken")
        obj.data.vertices[5].co = (1.0, math.inf, 1.0)
        return obj, "NaN or infinite vertex"
    if kind == "infinite scale":
        # Blender keeps the scale but clamps matrix_world to FLT_MAX: finite, absurdly large.
        obj = cube("Broken")
        obj.scale = (math.inf, 1.0, 1.0)
        return obj, "NaN or infinite vertex"
    if kind == "empty mesh":
        return mesh_object("Broken", [], []), "empty (no faces)"
    if kind == "loose vertices only":
        return mesh_object("Broken", CUBE_VERTICES, []), "empty (no faces)"
    if kind == "open mesh":
        return mesh_object("Broken", [(-1, -1, 0), (1, -1, 0), (1, 1, 0), (-1, 1, 0)], [(0, 1, 2, 3)]), "not closed"
    raise ValueError(kind)


VOLUME_CASES = ["nan vertex", "infinite vertex", "infinite scale", "empty mesh", "loose vertices only", "open mesh"]


@pytest.mark.parametrize("kind", VOLUME_CASES)
def test_a_bad_mesh_is_refused_by_the_api_and_changes_nothing(kind, renders):
    scene = bpy.context.scene
    camera_and_sun()
    obj, message = broken_cube(kind)
    bpy.context.view_layer.update()
    before = cloud_settings(obj)
    with pytest.raises(CloudError, match=re.escape(message)):
        api.create_cloud(obj, source="VOLUME", density=7.0)
    assert cloud_settings(obj) == before
    with pytest.raises(CloudError, match="no visible cloud"):
        api.render_frame(scene)
    assert renders == []


@pytest.mark.parametrize("kind", VOLUME_CASES)
def test_a_bad_mesh_is_reported_by_make_cloud_and_changes_nothing(kind, renders):
    obj, message = broken_cube(kind)
    bpy.context.view_layer.update()
    before = cloud_settings(obj)
    assert_cancelled_with(IMPOSTOR_CLOUDS_OT_make_cloud, obj, message)
    with pytest.raises(RuntimeError, match=re.escape(message)):
        run(bpy.ops.impostor_clouds.make_cloud, obj)
    assert cloud_settings(obj) == before
    assert renders == []


def test_a_particle_system_without_particles(renders, tmp_path):
    scene = bpy.context.scene
    camera_and_sun()
    obj = emitter(0)
    before = cloud_settings(obj)
    # The operator refuses it outright.
    assert_cancelled_with(IMPOSTOR_CLOUDS_OT_make_cloud, obj, "emits no particles")
    assert cloud_settings(obj) == before
    # The api may make it a cloud (particles may be born on a later frame), but no frame renders.
    api.create_cloud(obj)
    with pytest.raises(CloudError, match="no alive particles at frame 2"):
        api.render_frame(scene)
    with pytest.raises(CloudError, match="no alive particles"):
        api.expand_particles(obj)
    path = str(tmp_path / "particles.npz")
    assert_cancelled_with(IMPOSTOR_CLOUDS_OT_export_particles, obj, "no alive particles", filepath=path)
    assert list(tmp_path.iterdir()) == []
    assert renders == []


def test_a_deleted_source_renders_nothing_and_the_operators_say_what_to_select(renders, tmp_path):
    scene = bpy.context.scene
    camera_and_sun()
    obj = cube("Cloud")
    api.create_cloud(obj)
    bpy.data.objects.remove(obj)
    with pytest.raises(CloudError, match="no visible cloud"):
        api.render_frame(scene)
    # What a deleted active object leaves in the context: nothing.
    assert_cancelled_with(IMPOSTOR_CLOUDS_OT_make_cloud, None, "no active object")
    assert_cancelled_with(IMPOSTOR_CLOUDS_OT_export_particles, None, "no active object",
                          filepath=str(tmp_path / "particles.npz"))
    for operator in (bpy.ops.impostor_clouds.remove_cloud, bpy.ops.impostor_clouds.refresh_cloud):
        with pytest.raises(RuntimeError, match="no active object"):
            run(operator, None)
    assert list(tmp_path.iterdir()) == []
    assert renders == []


# A stale Python reference raised Blender's ReferenceError ("StructRNA ... has been removed").
@pytest.mark.parametrize("call", ["create_cloud", "expand_particles", "remove_cloud"])
def test_api_calls_on_a_deleted_object_raise_a_cloud_error(call):
    obj = cube("Cloud")
    api.create_cloud(obj)
    bpy.data.objects.remove(obj)
    with pytest.raises(CloudError, match="deleted"):
        getattr(api, call)(obj)


def test_a_scene_without_a_camera(renders, tmp_path):
    scene = bpy.context.scene
    camera_and_sun()
    api.create_cloud(cube("Cloud"))
    scene.camera = None
    with pytest.raises(CloudError, match="has no camera"):
        api.render_frame(scene)
    assert_render_animation_refused(tmp_path / "frames", "no camera")
    assert renders == []


@pytest.mark.parametrize("size", [(0, 32), (32, 0)])
def test_a_zero_size_output_through_the_api(size, renders):
    scene = bpy.context.scene
    camera_and_sun()
    api.create_cloud(cube("Cloud"))
    with pytest.raises(CloudError, match=f"size is {size[0]} x {size[1]}"):
        api.render_frame(scene, width=size[0], height=size[1])
    assert renders == []


def test_a_zero_size_scene_output(renders, tmp_path):
    scene = bpy.context.scene
    camera_and_sun()
    api.create_cloud(cube("Cloud"))
    # Blender's smallest resolution is 4 pixels; at 1 % that rounds to 0.
    scene.render.resolution_x = scene.render.resolution_y = 4
    scene.render.resolution_percentage = 1
    with pytest.raises(CloudError, match="size is 0 x 0"):
        api.render_frame(scene)
    assert_render_animation_refused(tmp_path / "frames", "output size is 0 x 0")
    assert renders == []


def test_render_animation_without_a_cloud_writes_nothing(renders, tmp_path):
    camera_and_sun()
    output = tmp_path / "frames"
    with pytest.raises(RuntimeError, match="no visible cloud"):
        bpy.ops.impostor_clouds.render_animation("EXEC_DEFAULT", directory=str(output))
    assert not output.exists()
    assert renders == []


@pytest.mark.parametrize("setting, value, message", [
    ("density", math.nan, "density is nan"),
    ("block_radius", math.inf, "block_radius is inf"),
    ("particle_radius", -1.0, "particle_radius is -1.0"),
    ("anisotropy", 1.0, "anisotropy is 1.0"),
])
def test_non_finite_or_out_of_range_settings_change_nothing(setting, value, message, renders):
    obj = cube("Cloud")
    before = cloud_settings(obj)
    with pytest.raises(CloudError, match=message):
        api.create_cloud(obj, **{setting: value})
    assert cloud_settings(obj) == before
    assert renders == []
