"""Bake to Volume: the grid keeps the particles' mass, the files, the Volume object and its
material, a frame range as a sequence, bad input, and Cycles rendering the bake like the
continuous reference."""

import os

import bpy
import numpy as np
import pytest

from impostor_clouds import api, bake_volume, scene_bridge
from impostor_clouds.core import voxelize
from impostor_clouds.core.model import CloudError
from impostor_clouds.core.reference_continuous import render_continuous
from scene_builders import add_camera, add_light, cube, render_size
from ui_harness import run

pytestmark = pytest.mark.usefixtures("addon")


def _cloud(**settings):
    obj = cube("Cloud")
    obj.scale = (0.6, 0.6, 0.6)
    bpy.context.view_layer.update()
    values = dict(block_radius=0.3, particles_per_block=20, particle_radius=0.1, density=3.0,
                  albedo=(0.9, 0.8, 0.7), anisotropy=0.3, impostor_resolution=32)
    values.update(settings)
    return api.create_cloud(obj, **values)


def _mass(particles):
    return float(np.sum(particles["densities"] * 4.0 / 3.0 * np.pi * particles["radii"] ** 3))


def test_the_grid_integral_is_the_particles_sum_of_tau_times_volume(tmp_path):
    obj = _cloud()
    particles = bake_volume.cloud_particles(obj)
    for voxel_size in (0.01, 0.04, 0.3):   # finer than, about, and coarser than the particles
        grid, origin = voxelize.voxelise(particles["positions"], particles["radii"], particles["densities"],
                                         voxel_size)
        assert grid.sum(dtype=np.float64) * voxel_size ** 3 == pytest.approx(_mass(particles), rel=0.01)
        assert np.all(grid[0] == 0) and np.all(grid[-1] == 0)   # padded: zero outside the cloud
    volume, integrals = api.bake_volume(obj, tmp_path, 0.04)
    frame = bpy.context.scene.frame_current
    path = bake_volume.frame_path(str(tmp_path), obj.name, frame)
    assert integrals[frame] == pytest.approx(_mass(particles), rel=0.01)
    # What the file holds is the grid: same values, same placement.
    stored, stored_origin, stored_size = bake_volume.read_vdb(path)
    assert stored_size == pytest.approx(0.04)
    assert stored.sum(dtype=np.float64) * 0.04 ** 3 == pytest.approx(_mass(particles), rel=1e-5)
    expected, expected_origin = voxelize.voxelise(particles["positions"], particles["radii"],
                                                  particles["densities"], 0.04)
    offset = np.round((stored_origin - expected_origin) / 0.04).astype(int)
    np.testing.assert_allclose(stored_origin, expected_origin + offset * 0.04, atol=1e-5)
    window = expected[offset[0]:offset[0] + stored.shape[0], offset[1]:offset[1] + stored.shape[1],
                      offset[2]:offset[2] + stored.shape[2]]
    np.testing.assert_array_equal(stored, window)
    assert not [name for name in os.listdir(tmp_path) if "partial" in name]


def test_the_estimate_bounds_the_voxels_and_the_file(tmp_path):
    obj = _cloud()
    particles = bake_volume.cloud_particles(obj)
    cost = bake_volume.bake_estimate(particles, 0.02)
    grid, _ = voxelize.voxelise(particles["positions"], particles["radii"], particles["densities"], 0.02)
    assert cost["voxels"] == grid.size and cost["shape"] == grid.shape
    assert np.count_nonzero(grid) <= cost["active_voxels"]
    api.bake_volume(obj, tmp_path, 0.02)
    size = os.path.getsize(bake_volume.frame_path(str(tmp_path), obj.name, bpy.context.scene.frame_current))
    # Measured: the file is about a third of the upper bound shown before baking.
    assert 0.05 * cost["file_bytes"] < size <= 1.2 * cost["file_bytes"]


def test_the_operator_adds_a_volume_object_with_the_clouds_optics(tmp_path):
    obj = _cloud()
    assert run(bpy.ops.impostor_clouds.bake_volume, obj, directory=str(tmp_path) + "/",
               voxel_size=0.05) == {"FINISHED"}
    volume = bpy.data.objects["Cloud Volume"]
    assert volume.type == "VOLUME" and volume.name in bpy.context.scene.objects
    assert os.path.isfile(bpy.path.abspath(volume.data.filepath))
    shader = volume.data.materials[0].node_tree.nodes["Principled Volume"]
    assert tuple(shader.inputs["Color"].default_value)[:3] == pytest.approx((0.9, 0.8, 0.7))
    assert shader.inputs["Anisotropy"].default_value == pytest.approx(0.3)
    assert shader.inputs["Density Attribute"].default_value == "density"
    assert tuple(shader.inputs["Absorption Color"].default_value)[:3] == (0.0, 0.0, 0.0)
    volume.data.grids.load()
    assert [grid.name for grid in volume.data.grids] == ["density"]


def test_a_frame_range_bakes_a_sequence_that_follows_the_frames(tmp_path):
    obj = _cloud(swirl_speed=3.0)
    scene = bpy.context.scene
    scene.frame_start, scene.frame_end = 3, 5
    scene.frame_set(4)
    assert run(bpy.ops.impostor_clouds.bake_volume, obj, directory=str(tmp_path) + "/", voxel_size=0.05,
               frame_range=True) == {"FINISHED"}
    assert scene.frame_current == 4
    files = sorted(os.listdir(tmp_path))
    assert files == [f"Cloud_{f:04d}.vdb" for f in (3, 4, 5)]
    grids = [bake_volume.read_vdb(tmp_path / name)[0] for name in files]
    assert grids[0].shape != grids[2].shape or np.abs(grids[0] - grids[2]).max() > 0.1   # it swirled
    volume = bpy.data.objects["Cloud Volume"]
    assert volume.data.is_sequence and volume.data.frame_start == 3 and volume.data.frame_duration == 3
    for frame in (3, 5, 6):
        scene.frame_set(frame)
        grids = volume.evaluated_get(bpy.context.evaluated_depsgraph_get()).data.grids
        grids.load()
        # Blender's own sequence lookup finds the file of that frame; none after the range (CLIP).
        expected = f"Cloud_{frame:04d}.vdb" if frame <= 5 else ""
        assert os.path.basename(grids.frame_filepath) == expected


@pytest.mark.parametrize("voxel_size, message", [(-1.0, "positive"), (1e-5, "use a voxel size of")])
def test_a_bad_voxel_size_is_reported_and_nothing_is_written(tmp_path, voxel_size, message):
    obj = _cloud()
    folder = tmp_path / "never"
    with pytest.raises(CloudError, match=message):
        api.bake_volume(obj, folder, voxel_size)
    assert not folder.exists() and "Cloud Volume" not in bpy.data.objects


def _relative_rmse(image, reference, channels, covered):
    return float(np.sqrt(np.mean((image[covered][..., channels] - reference[covered][..., channels]) ** 2))
                 / np.mean(reference[covered][..., channels]))


def test_cycles_renders_the_bake_like_the_continuous_reference(tmp_path):
    """Single scattering, 128 samples, 32x32. Measured (bpy 4.5.17 and 5.3.1): alpha relative
    RMSE 3.8 %, colour 9 to 11 % (Cycles' noise at 128 samples), mean colour within 4 %; the
    grid placed half a voxel off gave 7.1 % alpha (the bound below fails it)."""
    from impostor_clouds import compositing
    size = 32
    obj = _cloud()
    scene = bpy.context.scene
    add_camera((0.0, -4.0, 0.0), (np.pi / 2, 0.0, 0.0))
    add_light(rotation=(0.6, 0.2, 0.3), energy=3.0)
    render_size(size, size)
    particles = bake_volume.cloud_particles(obj)
    api.bake_volume(obj, tmp_path, obj.impostor_cloud.particle_radius / 4)
    depsgraph = bpy.context.evaluated_depsgraph_get()
    # Cycles averages over each pixel: the reference at twice the size, box-filtered.
    view = scene_bridge.view_from_camera(scene, scene.camera, 2 * size, 2 * size, depsgraph)
    reference = render_continuous(particles, scene_bridge.sun_lights(scene, depsgraph), view)
    reference = reference.reshape(size, 2, size, 2, 4).mean(axis=(1, 3))
    scene.render.engine = "CYCLES"
    cycles = scene.cycles
    cycles.device, cycles.samples, cycles.seed = "CPU", 128, 1
    cycles.use_denoising = cycles.use_adaptive_sampling = False
    cycles.volume_bounces, cycles.filter_width = 0, 0.01
    scene.render.film_transparent = True
    image = compositing.render_scene(scene, hidden=[obj])   # the Volume object alone
    covered = reference[..., 3] > 0.01
    assert covered.sum() > 100
    assert _relative_rmse(image, reference, 3, covered) < 0.055
    assert _relative_rmse(image, reference, slice(0, 3), covered) < 0.14
    np.testing.assert_allclose(image[..., :3].mean(axis=(0, 1)), reference[..., :3].mean(axis=(0, 1)), rtol=0.06)


def test_the_dialog_shows_the_voxel_count_and_file_size_before_baking():
    from types import SimpleNamespace
    from impostor_clouds.operators.bake_volume import IMPOSTOR_CLOUDS_OT_bake_volume as Bake
    from ui_harness import CheckingLayout, labels
    obj = _cloud()
    log = []
    dialog = SimpleNamespace(layout=CheckingLayout(log), directory="//volumes/", voxel_size=0.0, frame_range=True,
                             _particles=bake_volume.cloud_particles(obj),
                             bl_rna=bpy.ops.impostor_clouds.bake_volume.get_rna_type())
    dialog._voxel_size = lambda cloud: Bake._voxel_size(dialog, cloud)
    with bpy.context.temp_override(active_object=obj, object=obj):
        Bake.draw(dialog, bpy.context)
    cost = bake_volume.bake_estimate(dialog._particles, obj.impostor_cloud.particle_radius / 4)
    text = labels(log)
    frames = bpy.context.scene.frame_end - bpy.context.scene.frame_start + 1
    assert f"{cost['voxels']:,} voxels per frame" in text and f"({frames} frame(s))" in text
    assert [name for kind, name, _ in log if kind == "prop"] == ["directory", "voxel_size", "frame_range"]


def test_a_shadow_caster_is_seen_by_shadow_rays_only_and_leaves_nothing_when_removed(tmp_path):
    """native_render's shadow caster: Cycles' camera sees through it (its clouds are drawn by the
    add-on) where the baked Volume object of the same file is seen; removed, no datablock stays."""
    from impostor_clouds import compositing
    obj = _cloud()
    scene = bpy.context.scene
    frame = scene.frame_current
    add_camera((0.0, -4.0, 0.0), (np.pi / 2, 0.0, 0.0))
    add_light(rotation=(0.6, 0.2, 0.3), energy=3.0)
    render_size(16, 16)
    scene.render.engine, scene.cycles.samples, scene.render.film_transparent = "CYCLES", 4, True
    before = [sorted(data.keys()) for data in (bpy.data.objects, bpy.data.volumes, bpy.data.materials)]
    caster = bake_volume.shadow_caster(obj, str(tmp_path), [frame])
    voxel_size = bake_volume.default_voxel_size(obj, bake_volume.SHADOW_VOXELS_PER_PARTICLE_RADIUS)
    assert voxel_size == pytest.approx(obj.impostor_cloud.particle_radius / 2)
    bake_volume.bake_current_frame(scene, obj, frame, str(tmp_path), voxel_size)
    assert caster.name == "Cloud Shadow Caster" and caster.visible_shadow and not caster.visible_camera
    assert compositing.render_scene(scene, hidden=[obj])[..., 3].max() == 0.0
    seen = bake_volume.volume_object(obj, bake_volume.frame_path(str(tmp_path), obj.name, frame), [frame])
    assert compositing.render_scene(scene, hidden=[obj, caster])[..., 3].max() > 0.3
    for made in (caster, seen):
        bake_volume.remove_volume_object(made)
    assert [sorted(data.keys()) for data in (bpy.data.objects, bpy.data.volumes, bpy.data.materials)] == before
