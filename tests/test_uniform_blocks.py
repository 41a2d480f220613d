"""The passes' uniform blocks (textures.uniform_block) against their GLSL structs. The shaders
read their uniforms by name, so a field added or dropped on one side only compiles and reads
wrong numbers. So: every struct is padded by hand (std140 adds no gap of its own, so that a
dropped scalar cannot hide in one), every block a frame uploads has exactly its struct's size,
and the numpy records (LIGHT_RECORD, LIGHT_SIDE) put each field at the offset std140 gives it."""

import re

import numpy as np
import pytest

from impostor_clouds.core.model import RenderSettings, SunLight
from impostor_clouds.gpu_shaders import (gather_pass, light_pass, shadow_pass, textures, volume_integrate_pass,
                                         volume_pass)
from impostor_clouds.gpu_shaders.renderer import CloudRenderer
from impostor_clouds.gpu_shaders.shadow_pass import ShadowPass, depth_texture
from render_inputs import SUN, cloud_blocks, view_of

# std140 (OpenGL 4.5 section 7.6.2.2): (base alignment, size) of the basic types.
_BASIC = {"float": (4, 4), "int": (4, 4), "vec2": (8, 8), "ivec2": (8, 8), "vec3": (16, 12),
          "vec4": (16, 16), "ivec4": (16, 16), "mat4": (16, 64)}


def _round_up(value, alignment):
    return -(-value // alignment) * alignment


def _structs(source):
    """{struct name: [(type, field name, array length or None)]} of the GLSL ``source``."""
    source = re.sub(r"/\*.*?\*/", "", source, flags=re.S)
    structs = {}
    for name, body in re.findall(r"struct\s+(\w+)\s*\{(.*?)\};", source, flags=re.S):
        fields = []
        for declaration in filter(None, (line.strip() for line in body.split(";"))):
            kind, names = declaration.split(None, 1)
            for field in names.split(","):
                match = re.fullmatch(r"(\w+)(?:\[(\d+)\])?", field.strip())
                fields.append((kind, match.group(1), int(match.group(2)) if match.group(2) else None))
        structs[name] = fields
    return structs


def std140_layout(structs, name):
    """(alignment, size, {field: offset}, bytes of gaps std140 leaves) of struct ``name``."""
    offset, alignment, offsets, gaps = 0, 16, {}, 0
    for kind, field, length in structs[name]:
        if kind in _BASIC:
            field_alignment, size = _BASIC[kind]
        else:
            field_alignment, size, _, inner_gaps = std140_layout(structs, kind)
            gaps += inner_gaps * (length or 1)
        if length is not None:   # arrays: each element's stride rounded up to a vec4
            field_alignment = 16
            gaps += (_round_up(size, 16) - size) * length
            size = _round_up(size, 16) * length
        gaps += _round_up(offset, field_alignment) - offset
        offset = _round_up(offset, field_alignment)
        offsets[field] = offset
        offset += size
        alignment = max(alignment, field_alignment)
    return alignment, _round_up(offset, alignment), offsets, gaps + _round_up(offset, alignment) - offset


def test_the_layout_rules_on_known_structs():
    """The calculator itself, on layouts worked out by hand from the std140 rules."""
    structs = _structs("""
struct A { float x; vec3 y; vec2 z; float w[2]; };
struct B { vec3 c; float d; A a; ivec2 e; };""")
    assert std140_layout(structs, "A") == (16, 80, {"x": 0, "y": 16, "z": 32, "w": 48}, 12 + 4 + 8 + 2 * 12)
    assert std140_layout(structs, "B") == (16, 112, {"c": 0, "d": 12, "a": 16, "e": 96}, 48 + 8)


def test_the_light_records_match_their_structs():
    structs = _structs(textures.ATLAS_TYPEDEF + light_pass.LIGHT_TYPEDEF)
    for dtype, name in ((light_pass.LIGHT_RECORD, "LightRecord"), (light_pass.LIGHT_SIDE, "LightSide")):
        _, size, offsets, _ = std140_layout(structs, name)
        assert dtype.itemsize == size
        assert {field: dtype.fields[field][1] for field in dtype.names} == offsets
    _, size, offsets, _ = std140_layout(_structs(gather_pass.OCTAVE_TYPEDEF), "OctaveParams")
    assert size == 3 * 16 and list(offsets) == ["count", "extinction", "energy", "anisotropy", "build_up",
                                                 "build_up_light", "build_up_behind", "pad", "similarity",
                                                 "similarity_power", "similar_phase", "view_similarity"]


_PARAMS = {gather_pass: "GatherParams", light_pass: "LightPassParams", shadow_pass: "ShadowParams",
           volume_integrate_pass: "IntegrateParams", volume_pass: "VolumeParams"}


@pytest.mark.parametrize("module", list(_PARAMS), ids=lambda module: module.__name__.rsplit(".", 1)[-1])
def test_every_struct_is_padded_by_hand(module):
    structs = _structs(module._typedefs())
    for name in structs:
        assert std140_layout(structs, name)[3] == 0, name


@pytest.fixture
def uploads(monkeypatch):
    """{pass module: set of uniform block sizes it uploaded}, recorded while the test runs."""
    sizes = {}
    for module in _PARAMS:
        def recording(*values, module=module):
            block = textures.uniform_block(*values)
            sizes.setdefault(module, set()).add(sum(_value_bytes(value) for value in values))
            return block
        monkeypatch.setattr(module, "uniform_block", recording)
    return sizes


def _value_bytes(value):
    value = np.asarray(value)
    return value.dtype.itemsize * value.size if value.dtype.names else 4 * value.size


@pytest.mark.parametrize("gather_mode", ["VOLUME", "PAPER"])
def test_every_uploaded_block_is_its_structs_size(uploads, gather_mode):
    """A frame of each gather with two suns and multiple scattering at 200 px (the VOLUME slice
    grid halved), then the shadow pass on its light slices."""
    back = SunLight(np.array([-0.3, 0.9, 0.3]) / np.linalg.norm([-0.3, 0.9, 0.3]), np.array([1.0, 1.5, 2.0]))
    view = view_of("PERSP", 200)
    renderer = CloudRenderer(reuse=False)
    image = renderer.render(cloud_blocks(), [SUN, back], view,
                            RenderSettings(gather_mode=gather_mode, multiple_scattering=True)).image
    assert image[..., 3].max() > 0.5
    slices, origin = renderer.frame_light_slices()
    ShadowPass().render(depth_texture(np.full((200, 200), 4.0, dtype=np.float32)), view, slices, origin)
    drawn = {light_pass, shadow_pass} | ({gather_pass} if gather_mode == "PAPER" else {volume_pass, volume_integrate_pass})
    assert set(uploads) == drawn
    for module in drawn:
        assert uploads[module] == {std140_layout(_structs(module._typedefs()), _PARAMS[module])[1]}, module.__name__
