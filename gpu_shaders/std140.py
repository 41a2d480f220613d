"""numpy records laid out as a GLSL struct in a uniform block (std140, OpenGL 4.5 section 7.6.2.2),
made from the struct's own source, so that a pass fills its uniforms by the names its shader reads
and the layout is written once. No bpy, no gpu.
"""

import re

import numpy as np

# (base alignment, numpy format) of the basic types. mat4 is column-major: fill it with M.T.
_BASIC = {"float": (4, "<f4"), "int": (4, "<i4"), "vec2": (8, ("<f4", 2)), "ivec2": (8, ("<i4", 2)),
          "vec3": (16, ("<f4", 3)), "vec4": (16, ("<f4", 4)), "ivec4": (16, ("<i4", 4)),
          "mat4": (16, ("<f4", (4, 4)))}


def _round_up(value, alignment):
    return -(-value // alignment) * alignment


def struct_fields(source):
    """{struct name: [(type, field, array length or None)]} of the structs in GLSL ``source``."""
    source = re.sub(r"/\*.*?\*/", "", source, flags=re.S)
    structs = {}
    for name, body in re.findall(r"struct\s+(\w+)\s*\{(.*?)\};", source, flags=re.S):
        fields = []
        for declaration in filter(None, (part.strip() for part in body.split(";"))):
            kind, names = declaration.split(None, 1)
            for field in names.split(","):
                match = re.fullmatch(r"(\w+)(?:\[(\d+)\])?", field.strip())
                if kind not in _BASIC and kind not in structs or match is None:
                    raise ValueError(f"struct {name}: cannot lay out '{declaration}'")
                fields.append((kind, match.group(1), int(match.group(2)) if match.group(2) else None))
        structs[name] = fields
    return structs


def _layout(structs, name):
    """(base alignment, dtype, bytes std140 leaves as gaps) of struct ``name``."""
    names, formats, offsets = [], [], []
    offset, alignment, gaps = 0, 16, 0
    for kind, field, length in structs[name]:
        if kind in _BASIC:
            field_alignment, form = _BASIC[kind]
            size = np.dtype(form).itemsize
        else:
            field_alignment, form, inner_gaps = _layout(structs, kind)
            size, gaps = form.itemsize, gaps + inner_gaps * (length or 1)
        if length is not None:   # an array's elements are each rounded up to a vec4
            stride = _round_up(size, 16)
            element = np.dtype({"names": ["value"], "formats": [form], "offsets": [0], "itemsize": stride})
            form, field_alignment = (element if stride != size else form, length), 16
            gaps += (stride - size) * length
            size = stride * length
        gaps += _round_up(offset, field_alignment) - offset
        offset = _round_up(offset, field_alignment)
        names.append(field)
        formats.append(form)
        offsets.append(offset)
        offset += size
        alignment = max(alignment, field_alignment)
    itemsize = _round_up(offset, alignment)
    dtype = np.dtype({"names": names, "formats": formats, "offsets": offsets, "itemsize": itemsize})
    return alignment, dtype, gaps + itemsize - offset


def struct_dtype(source, name):
    """The numpy dtype of struct ``name`` in GLSL ``source``, each field at its std140 offset."""
    return _layout(struct_fields(source), name)[1]


def struct_gaps(source, name):
    """Bytes of struct ``name`` that std140 leaves unnamed (0 when it is padded by hand)."""
    return _layout(struct_fields(source), name)[2]
