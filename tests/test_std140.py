"""gpu_shaders/std140.py, the uniform blocks' numpy records made from their GLSL structs, and the
passes' blocks. A shader reads its uniforms by name, so a layout that differs from the GLSL
compiler's, or a struct with a gap std140 fills in unseen, compiles and reads wrong numbers: the
layout rules are checked on structs worked out by hand from the OpenGL 4.5 std140 rules, every
pass's struct is padded by hand, and a frame uploads each block at its struct's size."""

import numpy as np
import pytest

from impostor_clouds.core.model import RenderSettings, SunLight
from impostor_clouds.core.sky import sky_lights
from impostor_clouds.gpu_shaders import (gather_pass, light_pass, shadow_pass, textures, volume_integrate_pass,
                                         volume_pass)
from impostor_clouds.gpu_shaders.renderer import CloudRenderer
from impostor_clouds.gpu_shaders.shadow_pass import ShadowPass, depth_texture
from impostor_clouds.gpu_shaders.std140 import struct_dtype, struct_fields, struct_gaps
from render_inputs import SUN, cloud_blocks, plane_depth, view_of

_HAND_WORKED = """
struct A { float x; vec3 y; vec2 z; float w[2]; };
struct B { vec3 c; float d; A a; ivec2 e; mat4 m; };"""


def _offsets(dtype):
    return {name: dtype.fields[name][1] for name in dtype.names}


def test_the_layout_rules_on_structs_worked_out_by_hand():
    """A: x 0; y (vec3, aligned 16) 16; z (vec2, aligned 8) 32; w (an array: each element a vec4
    row) 48 and 64; size 80, gaps 12 + 4 + 8 + 2 x 12. B: c 0, d 12, a (a struct, aligned 16) 16,
    e 96, m (aligned 16) 112; size 176, gaps A's 48 and 8 before m."""
    a, b = struct_dtype(_HAND_WORKED, "A"), struct_dtype(_HAND_WORKED, "B")
    assert _offsets(a) == {"x": 0, "y": 16, "z": 32, "w": 48} and a.itemsize == 80
    assert a.fields["w"][0].shape == (2,) and a.fields["w"][0].base.itemsize == 16
    assert _offsets(b) == {"c": 0, "d": 12, "a": 16, "e": 96, "m": 112} and b.itemsize == 176
    assert (struct_gaps(_HAND_WORKED, "A"), struct_gaps(_HAND_WORKED, "B")) == (48, 56)
    record = np.zeros((), dtype=b)
    record["d"], record["a"]["z"] = 2.5, (3.0, 4.0)
    raw = np.frombuffer(record.tobytes(), dtype="<f4")
    assert raw[3] == 2.5 and raw[(16 + 32) // 4:(16 + 40) // 4].tolist() == [3.0, 4.0]


def test_the_light_record_is_laid_out_as_the_shaders_read_it():
    """Each vec3 shares its row with the float after it; the four scalars fill the fifth row."""
    assert _offsets(light_pass.LIGHT_RECORD) == {
        "u": 0, "u0": 12, "v": 16, "v0": 28, "d": 32, "z0": 44, "radiance": 48, "z1": 60, "window_size": 64,
        "first_tile": 68, "optical_depth_scale": 72, "anisotropy_scale": 76}
    assert light_pass.LIGHT_RECORD.itemsize == 80 and light_pass.LIGHT_SIDE.itemsize == 16


def test_an_unknown_type_is_refused_by_name():
    with pytest.raises(ValueError, match="struct C: cannot lay out 'dvec3 q'"):
        struct_fields("struct C { float p; dvec3 q; };")


_PARAMS = {gather_pass: "GatherParams", light_pass: "LightPassParams", shadow_pass: "ShadowParams",
           volume_integrate_pass: "IntegrateParams", volume_pass: "VolumeParams"}


@pytest.mark.parametrize("module", list(_PARAMS), ids=lambda module: module.__name__.rsplit(".", 1)[-1])
def test_every_struct_is_padded_by_hand(module):
    """No gap that std140 fills unseen: a scalar dropped from a struct would hide in one."""
    source = module._typedefs()
    for name in struct_fields(source):
        assert struct_gaps(source, name) == 0, name


@pytest.fixture
def uploads(monkeypatch):
    """{pass module: [copies of the records it uploaded]}, recorded while the test runs."""
    records = {}
    for module in _PARAMS:
        def recording(record, module=module):
            records.setdefault(module, []).append(np.array(record, copy=True))
            return textures.uniform_block(record)
        monkeypatch.setattr(module, "uniform_block", recording)
    return records


def _leaves(record, path=""):
    """(field path, values) of every named field of ``record`` but its pads, arrays flattened."""
    for name in record.dtype.names:
        if name.startswith("pad"):
            continue
        value = record[name]
        if value.dtype.names:
            yield from _leaves(value, f"{path}{name}.")
        else:
            yield path + name, np.asarray(value, dtype=float).ravel()


# Fields 0 in test_every_field_the_shaders_read_is_filled's frame, and why.
_ZERO_IN_THIS_FRAME = {
    "ShadowParams.first_light",                 # one draw holds all the suns (SUNS_PER_DRAW)
    "LightPassParams.light.first_tile",         # the light pass reads no packed tile: it draws them
    *(f"{struct}.octaves.{name}" for struct in ("GatherParams", "IntegrateParams")
      for name in ("similarity", "similar_phase")),   # 0 in the fitted octaves (core/octaves.py FITTED)
    "GatherParams.octaves.view_similarity",     # 0 in the PAPER gather's (FITTED_WITHOUT_VIEW)
    "GatherParams.light_sides.split",           # the sky's split is the VOLUME integration's alone
}


@pytest.mark.parametrize("gather_mode", ["VOLUME", "PAPER"])
def test_every_field_the_shaders_read_is_filled(uploads, gather_mode):
    """A frame of each gather at 200 px (the VOLUME slice grid halved) with two suns, the sky
    (three of its six lights read reversed), multiple scattering and a plane through the cloud,
    then the shadow pass: every block is its struct's size, finite, and every field of it holds a
    value other than 0 in some upload (a field a pass forgot to fill stays 0), but for those 0 by
    this frame (_ZERO_IN_THIS_FRAME)."""
    view = view_of("PERSP", 200)
    lights = [SUN, SunLight(np.array([-0.3, 0.9, 0.3]) / np.linalg.norm([-0.3, 0.9, 0.3]), np.array([1.0, 1.5, 2.0]))]
    renderer = CloudRenderer(reuse=False)
    depth, _ = plane_depth(view, -0.2)
    image = renderer.render(cloud_blocks(), lights + list(sky_lights(np.array([0.2, 0.3, 0.5])))[:6], view,
                            RenderSettings(gather_mode=gather_mode, multiple_scattering=True), scene_depth=depth).image
    assert image[..., 3].max() > 0.5
    slices, origin = renderer.frame_light_slices()
    ShadowPass().render(depth_texture(depth), view, slices, origin)
    drawn = {light_pass, shadow_pass} | ({gather_pass} if gather_mode == "PAPER" else {volume_pass, volume_integrate_pass})
    assert set(uploads) == drawn
    unfilled = set()
    for module in drawn:
        assert {record.nbytes for record in uploads[module]} == {
            struct_dtype(module._typedefs(), _PARAMS[module]).itemsize}, module.__name__
        for record in uploads[module]:
            assert all(np.all(np.isfinite(values)) for _, values in _leaves(record))
        filled = {path for record in uploads[module] for path, values in _leaves(record) if np.any(values != 0)}
        unfilled |= {f"{_PARAMS[module]}.{path}" for path, _ in _leaves(uploads[module][0])} - {
            f"{_PARAMS[module]}.{path}" for path in filled}
    assert unfilled <= _ZERO_IN_THIS_FRAME, unfilled
