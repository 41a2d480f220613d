"""The operators an artist uses: make, remove, refresh, export; their user errors; undo."""

import os

import bpy
import numpy as np
import pytest

from impostor_clouds import api, scene_bridge
from impostor_clouds.core.model import CloudSettings, SceneSettings
from impostor_clouds.operators import export_particles, make_cloud, refresh_cloud, remove_cloud
from impostor_clouds.properties import IMPOSTOR_CLOUDS_PG_cloud
from scene_builders import CUBE_FACES, CUBE_VERTICES, cube, emitter, mesh_object
from ui_harness import run

pytestmark = pytest.mark.usefixtures("addon")


def test_make_cloud_fills_a_closed_mesh_with_defaults_sized_to_it():
    obj = cube()
    assert run(bpy.ops.impostor_clouds.make_cloud, obj) == {"FINISHED"}
    cloud = obj.impostor_cloud
    assert cloud.enabled and cloud.source == "VOLUME"
    # 4 blocks across the 2-unit cube: the CloudSettings defaults, which look like a cloud.
    defaults = CloudSettings()
    assert cloud.block_radius == pytest.approx(0.5)
    assert cloud.particle_radius == pytest.approx(defaults.particle_radius)
    assert cloud.density == pytest.approx(defaults.density)
    blocks = scene_bridge.block_set(obj, bpy.context.evaluated_depsgraph_get())
    assert 8 <= len(blocks) <= 200


def test_make_cloud_keeps_the_look_when_the_object_is_bigger():
    small, big = cube("Small"), cube("Big")
    big.scale = (10.0, 10.0, 10.0)
    bpy.context.view_layer.update()
    for obj in (small, big):
        assert run(bpy.ops.impostor_clouds.make_cloud, obj) == {"FINISHED"}
    # Ten times the size: ten times the blocks' and particles' radii, a tenth of the density,
    # so the optical depth through the cloud (density x length) stays the same.
    assert big.impostor_cloud.block_radius == pytest.approx(10 * small.impostor_cloud.block_radius)
    assert big.impostor_cloud.particle_radius == pytest.approx(10 * small.impostor_cloud.particle_radius)
    assert big.impostor_cloud.density == pytest.approx(small.impostor_cloud.density / 10)


def test_make_cloud_uses_one_block_per_particle_of_a_particle_system():
    obj = emitter(30)
    assert run(bpy.ops.impostor_clouds.make_cloud, obj) == {"FINISHED"}
    assert obj.impostor_cloud.source == "PARTICLES"
    blocks = scene_bridge.block_set(obj, bpy.context.evaluated_depsgraph_get())
    assert len(blocks) == 30


@pytest.mark.parametrize("case, message", [
    ("nothing", "no active object"),
    ("empty", "not a mesh"),
    ("open", "clos"),
    ("no_particles", "no particles"),
    ("twice", "already a cloud"),
])
def test_make_cloud_reports_user_errors_and_changes_nothing(case, message):
    if case == "nothing":
        obj = None
    elif case == "empty":
        obj = bpy.data.objects.new("Empty", None)
        bpy.context.scene.collection.objects.link(obj)
    elif case == "open":
        obj = mesh_object("Plane", [(-1, -1, 0), (1, -1, 0), (1, 1, 0), (-1, 1, 0)], [(0, 1, 2, 3)])
    elif case == "no_particles":
        obj = emitter(0)
    else:
        obj = cube()
        run(bpy.ops.impostor_clouds.make_cloud, obj)
        obj.impostor_cloud.density = 7.0
    before = None if obj is None else {name: getattr(obj.impostor_cloud, name) for name in ("enabled", "source", "density")}
    # An operator's ERROR report reaches a Python caller as a RuntimeError with its message
    # (in the UI it is the red report in the status bar, no traceback).
    with pytest.raises(RuntimeError, match=message):
        run(bpy.ops.impostor_clouds.make_cloud, obj)
    if obj is not None:
        assert {name: getattr(obj.impostor_cloud, name) for name in before} == before


def test_remove_cloud_makes_an_ordinary_object_again():
    obj = cube()
    run(bpy.ops.impostor_clouds.make_cloud, obj)
    assert run(bpy.ops.impostor_clouds.remove_cloud, obj) == {"FINISHED"}
    assert not obj.impostor_cloud.enabled
    assert obj.impostor_cloud.block_radius == CloudSettings().block_radius
    assert scene_bridge.cloud_objects(bpy.context.scene) == []
    with pytest.raises(RuntimeError, match="not a cloud"):
        run(bpy.ops.impostor_clouds.remove_cloud, obj)
    with pytest.raises(RuntimeError, match="no active object"):
        run(bpy.ops.impostor_clouds.remove_cloud, None)


def test_refresh_rebuilds_the_blocks_from_the_edited_mesh():
    obj = cube()
    run(bpy.ops.impostor_clouds.make_cloud, obj)
    before = len(scene_bridge.block_set(obj, bpy.context.evaluated_depsgraph_get()))
    for vertex in obj.data.vertices:
        vertex.co *= 2.0
    obj.data.update()
    assert run(bpy.ops.impostor_clouds.refresh_cloud, obj) == {"FINISHED"}
    after = len(scene_bridge.block_set(obj, bpy.context.evaluated_depsgraph_get()))
    assert after > 4 * before
    # Cut the mesh open: the refresh reports it and the cloud stays a cloud.
    obj.data.clear_geometry()
    obj.data.from_pydata(CUBE_VERTICES, [], CUBE_FACES[:-1])
    with pytest.raises(RuntimeError, match="clos"):
        run(bpy.ops.impostor_clouds.refresh_cloud, obj)
    assert obj.impostor_cloud.enabled


def test_export_writes_the_world_particles_of_the_frame(tmp_path):
    obj = cube()
    run(bpy.ops.impostor_clouds.make_cloud, obj)
    obj.location = (3.0, 0.0, 0.0)
    bpy.context.view_layer.update()
    path = tmp_path / "cloud.npz"
    assert run(bpy.ops.impostor_clouds.export_particles, obj, filepath=str(path)) == {"FINISHED"}
    assert os.listdir(tmp_path) == ["cloud.npz"]   # written atomically: no temporary left over
    with np.load(path) as data:
        written = {name: data[name] for name in data.files}
    expected = api.expand_particles(obj)
    assert set(written) == set(export_particles.EXPORTED)
    for name in export_particles.EXPORTED:
        np.testing.assert_array_equal(written[name], expected[name])
    n = len(written["radii"])
    assert n == obj.impostor_cloud.particles_per_block * len(scene_bridge.block_set(obj, bpy.context.evaluated_depsgraph_get()))
    assert written["positions"].shape == (n, 3) and written["albedo"].shape == (n, 3)
    # World space: the particles moved with the object.
    assert abs(written["positions"][:, 0].mean() - 3.0) < 0.3


def test_export_reports_a_missing_folder_and_a_non_cloud(tmp_path):
    obj = cube()
    with pytest.raises(RuntimeError, match="not a cloud"):
        run(bpy.ops.impostor_clouds.export_particles, obj, filepath=str(tmp_path / "a.npz"))
    run(bpy.ops.impostor_clouds.make_cloud, obj)
    with pytest.raises(RuntimeError, match="does not exist"):
        run(bpy.ops.impostor_clouds.export_particles, obj, filepath=str(tmp_path / "missing" / "a.npz"))
    assert os.listdir(tmp_path) == []


def test_an_interrupted_export_keeps_the_old_file(tmp_path, monkeypatch):
    path = tmp_path / "cloud.npz"
    path.write_bytes(b"old")

    def fail(stream, **arrays):
        stream.write(b"partial")
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(export_particles.np, "savez", fail)
    obj = cube()
    run(bpy.ops.impostor_clouds.make_cloud, obj)
    with pytest.raises(RuntimeError, match="No space left"):
        run(bpy.ops.impostor_clouds.export_particles, obj, filepath=str(path))
    assert path.read_bytes() == b"old" and os.listdir(tmp_path) == ["cloud.npz"]


def test_operators_that_change_data_can_be_undone():
    for operator in (make_cloud.IMPOSTOR_CLOUDS_OT_make_cloud, remove_cloud.IMPOSTOR_CLOUDS_OT_remove_cloud):
        assert operator.bl_options >= {"REGISTER", "UNDO"}
    for operator in (refresh_cloud.IMPOSTOR_CLOUDS_OT_refresh_cloud, export_particles.IMPOSTOR_CLOUDS_OT_export_particles):
        assert "UNDO" not in operator.bl_options
    obj = cube()
    bpy.ops.ed.undo_push(message="cube")
    run(bpy.ops.impostor_clouds.make_cloud, obj, undo=True)
    assert bpy.data.objects["Cube"].impostor_cloud.enabled
    assert bpy.ops.ed.undo() == {"FINISHED"}
    restored = bpy.data.objects["Cube"]   # undo replaces the data: look the object up again
    assert not restored.impostor_cloud.enabled
    assert restored.impostor_cloud.block_radius == CloudSettings().block_radius
    assert bpy.ops.ed.redo() == {"FINISHED"}
    assert bpy.data.objects["Cube"].impostor_cloud.enabled


def test_property_ranges_admit_only_valid_settings():
    obj = cube()
    group = obj.impostor_cloud
    rna = IMPOSTOR_CLOUDS_PG_cloud.bl_rna.properties
    for name in CloudSettings.names():
        prop = rna[name]
        if prop.type not in {"INT", "FLOAT"} or prop.array_length:
            continue
        for bound in (prop.hard_min, prop.hard_max):
            setattr(group, name, bound)
            group.to_settings().validated()
        # Blender clamps what is typed beyond the range, so a bad value never reaches the renderer.
        setattr(group, name, prop.hard_max)
        assert getattr(group, name) == pytest.approx(prop.hard_max)
    scene_group = bpy.context.scene.impostor_clouds
    scene_group.slices = 1000
    assert scene_group.slices == SceneSettings().with_changes(slices=64).validated().slices
