"""The look presets (core/looks.py): per-cloud settings only, scaled to the cloud, applied through
the properties (only what changed is invalidated), by the API, the operator and the panel; and
each look changes the image the way its name says, on the scene of scripts/look_images.py."""

import importlib.util
import os

import bpy
import numpy as np
import pytest

from impostor_clouds import api, scene_bridge
from impostor_clouds.bench import cycles_reference
from impostor_clouds.core.looks import DENSITIES, LENGTHS, LOOKS, look_settings
from impostor_clouds.core.model import (BLOCK_GEOMETRY, INVALIDATES, PER_INSTANCE, PROTOTYPE_IMPOSTORS, CloudError,
                                        CloudSettings, SceneSettings)
from impostor_clouds.ui import panels, preferences
from scene_builders import cube
from ui_harness import draw_panel, run

pytestmark = pytest.mark.usefixtures("addon")

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
QUALITY = {name for preset in preferences.QUALITY_PRESETS.values() for name in preset}


def _script(name):
    spec = importlib.util.spec_from_file_location(name, os.path.join(REPO, "scripts", f"{name}.py"))
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.parametrize("name", sorted(LOOKS))
def test_each_look_sets_only_per_cloud_fields_and_validates(name):
    settings = LOOKS[name].settings
    assert set(settings) <= set(CloudSettings.names()) and not set(settings) & set(SceneSettings.names())
    # Neither the fill (the cost: block radius, seed) nor the quality presets' fields.
    assert not {key for key in settings if INVALIDATES[key] == BLOCK_GEOMETRY} and not set(settings) & QUALITY
    for current in (CloudSettings(), CloudSettings(block_radius=3.0, particles_per_block=40)):
        new = current.with_changes(**look_settings(name, current)).validated()
        assert new.block_radius == current.block_radius and new.particles_per_block == current.particles_per_block


@pytest.mark.parametrize("name", sorted(LOOKS))
def test_a_look_keeps_a_blocks_optical_depth_and_shape_on_any_cloud(name):
    reference = look_settings(name, CloudSettings())
    other = CloudSettings(block_radius=2.0, particles_per_block=50)
    scaled = look_settings(name, other)
    for key in LENGTHS:
        assert scaled[key] / other.block_radius == pytest.approx(reference[key] / CloudSettings().block_radius)
    for key in DENSITIES:
        # optical depth of a block ~ particles x (r / R)^3 x density x R
        def depth(values, cloud):
            return cloud.particles_per_block * (values["particle_radius"] / cloud.block_radius) ** 3 \
                * values[key] * cloud.block_radius
        assert depth(scaled, other) == pytest.approx(depth(reference, CloudSettings()))
    assert {key: value for key, value in scaled.items() if key not in LENGTHS + DENSITIES} == \
        {key: value for key, value in reference.items() if key not in LENGTHS + DENSITIES}


def test_a_bad_look_name_changes_nothing_and_names_the_looks():
    obj = api.create_cloud(cube())
    before = obj.impostor_cloud.to_settings()
    with pytest.raises(CloudError) as error:
        api.apply_look(obj, "CUMULONIMBUS")
    assert "CUMULONIMBUS" in str(error.value) and all(name in str(error.value) for name in LOOKS)
    assert obj.impostor_cloud.to_settings() == before
    plain = cube("Plain")
    with pytest.raises(CloudError, match="not a cloud"):
        api.apply_look(plain, "CUMULUS")
    assert not plain.impostor_cloud.enabled and plain.impostor_cloud.distribution == CloudSettings().distribution


def test_a_look_sets_its_settings_and_invalidates_only_what_changed(monkeypatch):
    obj = api.create_cloud(cube(), block_radius=0.4, particles_per_block=100)
    invalidated = []
    original = scene_bridge.invalidate
    monkeypatch.setattr(scene_bridge, "invalidate", lambda o, what: (invalidated.append(what), original(o, what)))
    changed = api.apply_look(obj, "FOG_BANK")
    expected = look_settings("FOG_BANK", CloudSettings(block_radius=0.4, particles_per_block=100))
    settings = obj.impostor_cloud.to_settings()
    for key, value in expected.items():
        assert getattr(settings, key) == (value if isinstance(value, str) else pytest.approx(value, rel=1e-6))
    assert set(changed) == {key for key in expected if getattr(CloudSettings(), key) != expected[key]} - {"block_radius"}
    assert set(invalidated) == {INVALIDATES[key] for key in changed} == {PROTOTYPE_IMPOSTORS, PER_INSTANCE}
    invalidated.clear()
    assert api.apply_look(obj, "FOG_BANK") == () and invalidated == []     # nothing differs: nothing redone
    obj.impostor_cloud.density *= 2.0
    invalidated.clear()
    assert api.apply_look(obj, "FOG_BANK") == ("density",) and invalidated == [PER_INSTANCE]


def test_the_operator_applies_a_look_to_the_active_cloud_and_undoes():
    obj = api.create_cloud(cube())
    with bpy.context.temp_override(active_object=None, object=None, selected_objects=[]):
        assert not bpy.ops.impostor_clouds.apply_look.poll()
    plain = cube("Plain")
    with bpy.context.temp_override(active_object=plain, object=plain, selected_objects=[plain]):
        assert not bpy.ops.impostor_clouds.apply_look.poll()
    bpy.ops.ed.undo_push(message="cloud")
    assert run(bpy.ops.impostor_clouds.apply_look, obj, undo=True, look="SMOKE_PLUME") == {"FINISHED"}
    settings = bpy.data.objects["Cube"].impostor_cloud.to_settings()
    assert settings.distribution == "CLUMPED"
    assert settings.albedo == pytest.approx(LOOKS["SMOKE_PLUME"].settings["albedo"], rel=1e-6)
    assert bpy.ops.ed.undo() == {"FINISHED"}
    assert bpy.data.objects["Cube"].impostor_cloud.to_settings().albedo == pytest.approx(CloudSettings().albedo)


def test_the_shading_panel_has_a_button_for_each_look():
    obj = api.create_cloud(cube())
    polled, log = draw_panel(panels.IMPOSTOR_CLOUDS_PT_shading, obj)
    assert polled
    assert [name for kind, name, _ in log if kind == "operator"] == ["impostor_clouds.apply_look"] * len(LOOKS)
    assert [name for kind, name, _ in log if kind == "prop"] == list(panels.IMPOSTOR_CLOUDS_PT_shading.properties)


def _measures(image):
    """Of the cloud's pixels (alpha over 0.02): their share of the image, the peak alpha, the share
    of them in the soft edge (alpha 0.1 to 0.9), the mean alpha and the mean unpremultiplied grey."""
    alpha = image[..., 3]
    covered = alpha > 0.02
    grey = (image[..., :3][covered] / alpha[covered][:, None]).mean()
    soft = ((alpha > 0.1) & (alpha < 0.9)).sum() / covered.sum()
    return {"covered": covered.mean(), "peak": alpha.max(), "soft": soft, "alpha": alpha[covered].mean(),
            "grey": grey}


@pytest.fixture(scope="module")
def look_measures(addon):
    """Each look rendered at 96x72 on scripts/look_images.py's cloud, camera and sun."""
    script = _script("look_images")
    measures = {}
    for name in LOOKS:
        scene, obj = script.cloud_scene(api, cycles_reference, 96, 72)
        api.apply_look(obj, name)
        image, _ = api.render_frame(scene, width=96, height=72, allow_large=True)
        assert np.all(np.isfinite(image))
        measures[name] = _measures(image)
    return measures


def test_each_look_changes_the_image_the_way_its_name_says(look_measures):
    # Measured here at 96x72 (llvmpipe, bpy 4.5; the same to 0.01 at 160x120 and in Cycles 4.5 of the
    # same medium, scripts/look_images.py --cycles): cumulus peak 1.00, soft 0.23, alpha 0.83,
    # grey 0.23; fog bank peak 0.90, soft 0.83; smoke plume grey 0.11; wispy alpha 0.51.
    # Each bound leaves at least a third of the measured gap.
    cumulus, fog, smoke, wispy = (look_measures[name] for name in ("CUMULUS", "FOG_BANK", "SMOKE_PLUME", "WISPY"))
    assert cumulus["peak"] > 0.99                        # an opaque core
    assert fog["peak"] < 0.97                            # a fog bank is seen through everywhere
    assert fog["soft"] > cumulus["soft"] + 0.3           # and its edge is softer
    assert fog["soft"] > 2.0 * cumulus["soft"]
    assert smoke["grey"] < 0.7 * cumulus["grey"]         # smoke is darker than a white cloud
    assert wispy["alpha"] < cumulus["alpha"] - 0.1       # wisps are thinner than a cumulus
    assert all(m["covered"] > 0.1 for m in look_measures.values())   # every look still covers the cloud's shape
