"""Small helpers every GPU pass shares: float textures in and out, per-instance data textures,
uniform blocks and shader sources read from the .glsl files beside the passes."""

from pathlib import Path

import gpu
import numpy as np

_HERE = Path(__file__).resolve().parent

# Widest instance-data texture row; rows wrap beyond it (GL 4.5 guarantees 16384).
_MAX_ROW_TEXELS = 4096


def shader_source(*filenames):
    """The text of the GLSL files ``filenames`` in gpu_shaders/, joined in order (shared
    snippets first, then the pass's own stage source)."""
    return "\n".join((_HERE / name).read_text() for name in filenames)


def float_texture(array, format="RGBA32F"):
    """A GPUTexture holding ``array`` (H, W, C) or (layers, H, W, C) float32; row 0 is the bottom.

    The gpu.types.Buffer aliases a C-contiguous copy, so the data goes up in one piece
    (a multi-dimensional Buffer would expose Fortran strides instead).
    """
    data = np.ascontiguousarray(array, dtype=np.float32)
    buffer = gpu.types.Buffer("FLOAT", data.size, data.reshape(-1))
    if data.ndim == 4:
        layers, height, width = data.shape[:3]
        return gpu.types.GPUTexture((width, height), layers=layers, format=format, data=buffer)
    height, width = data.shape[:2]
    return gpu.types.GPUTexture((width, height), format=format, data=buffer)


def read_texture(texture, layer=None):
    """(H, W, 4) float32 of an RGBA float texture (or one ``layer`` of an array texture)."""
    width, height = texture.width, texture.height
    if layer is None:
        buffer = texture.read()
    else:
        # texture.read() returns layer 0 only; a framebuffer on the layer reads any of them.
        framebuffer = gpu.types.GPUFrameBuffer(color_slots=({"texture": texture, "layer": int(layer)},))
        with framebuffer.bind():
            buffer = framebuffer.read_color(0, 0, width, height, 4, 0, "FLOAT")
    buffer.dimensions = width * height * 4
    return np.array(buffer, dtype=np.float32).reshape(height, width, 4)


class InstanceData:
    """Per-instance vec4 records in an RGBA32F texture, fetched in GLSL by instance index
    (Python batches have no per-instance attribute divisor).

    ``records`` (N, K, 4): K texels per instance; ``per_row`` instances share one texture row.
    GLSL: ``instance_texel(data, per_row, K, instance, k)`` from instance_fetch.glsl.
    """

    def __init__(self, records):
        records = np.asarray(records, dtype=np.float32)
        count, texels = records.shape[:2]
        self.count = count
        self.texels = texels
        self.per_row = max(1, min(count, _MAX_ROW_TEXELS // texels))
        rows = -(-count // self.per_row)
        padded = np.zeros((rows * self.per_row, texels, 4), dtype=np.float32)
        padded[:count] = records
        self.texture = float_texture(padded.reshape(rows, self.per_row * texels, 4))


def uniform_block(*values):
    """A GPUUniformBuf of vec4s, ivec4s and mat4s, in order (std140 needs no padding for those).

    Each value is a 4-vector, an (n, 4) array of vec4s, or a (4, 4) matrix (numpy row-major;
    GLSL mat4 is column-major, hence the transpose); int32 arrays go up as ivec4, anything
    else as float.
    """
    parts = []
    for value in values:
        value = np.asarray(value)
        if value.size % 4:
            raise ValueError("uniform block values must be whole vec4s")
        if value.shape == (4, 4):
            value = value.T
        dtype = np.int32 if value.dtype == np.int32 else np.float32
        parts.append(np.ascontiguousarray(value, dtype=dtype).tobytes())
    return gpu.types.GPUUniformBuf(b"".join(parts))


def vec4(xyz, w=0.0):
    """A 4-vector from a 3-vector and a fourth component."""
    return np.append(np.asarray(xyz, dtype=np.float64).reshape(3), float(w))


def wait_for(texture, layer=None):
    """Return once the GPU has finished drawing into ``texture`` (or its ``layer`` for an array
    texture) by reading one texel back, so a pass's wall-clock time covers its GPU work."""
    slot = texture if layer is None else {"texture": texture, "layer": int(layer)}
    framebuffer = gpu.types.GPUFrameBuffer(color_slots=(slot,))
    with framebuffer.bind():
        framebuffer.read_color(0, 0, 1, 1, 4, 0, "FLOAT")
