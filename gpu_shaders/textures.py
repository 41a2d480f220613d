"""Small helpers every GPU pass shares: float textures in and out, per-instance data textures,
uniform blocks and shader sources read from the .glsl files beside the passes."""

from pathlib import Path

import gpu
from gpu_extras.batch import batch_for_shader
import numpy as np

from ..core.model import CloudError
from ..core.rays import view_projection

_HERE = Path(__file__).resolve().parent
# GL 4.5 guarantees 16384 texels per side.
_MAX_TEXTURE_SIZE = 16384

# Blender's GPUFrameBuffer takes at most this many colour slots.
MAX_COLOR_SLOTS = 6

# Widest instance-data texture row; rows wrap beyond it.
_MAX_ROW_TEXELS = 4096


def shader_source(*filenames):
    """The text of the GLSL files ``filenames`` in gpu_shaders/, joined in order (shared
    snippets first, then the pass's own stage source)."""
    return "\n".join((_HERE / name).read_text() for name in filenames)


def full_screen_shader(name, output, fragment_sources, setup):
    """The shader of a full-screen pass (quad_batch's corners drawn as they are, ``unused_uv``
    their position): ``setup(info)`` adds the pass's own typedefs, uniforms, samplers and
    defines; one VEC4 output ``output``; the fragment stage the GLSL files ``fragment_sources``."""
    interface = gpu.types.GPUStageInterfaceInfo(f"{name}_interface")
    interface.smooth("VEC2", "unused_uv")
    info = gpu.types.GPUShaderCreateInfo()
    setup(info)
    info.vertex_in(0, "VEC2", "corner")
    info.vertex_out(interface)
    info.fragment_out(0, "VEC4", output)
    info.vertex_source("void main() { unused_uv = corner; gl_Position = vec4(corner, 0.0, 1.0); }")
    info.fragment_source(shader_source(*fragment_sources))
    return gpu.shader.create_from_info(info)


class TexelCopy:
    """Copies rectangles of texels between textures of one format into the bound framebuffer: no
    filtering, no blending. ``fragment``: the copy's fragment sources (texel_copy.frag.glsl, or
    a copy that also converts each texel: impostor_resolve.frag.glsl), ``constants`` its push
    constants as (type, name) pairs and ``samplers`` its other samplers' names, all given to
    copy() by name."""

    def __init__(self, fragment=("texel_copy.frag.glsl",), constants=(), samplers=()):
        interface = gpu.types.GPUStageInterfaceInfo("texel_copy_interface")
        interface.smooth("VEC2", "uv")
        info = gpu.types.GPUShaderCreateInfo()
        info.push_constant("IVEC2", "shift")
        self._ints = set()
        for kind, name in constants:
            info.push_constant(kind, name)
            if kind == "INT":
                self._ints.add(name)
        for slot, name in enumerate(("source",) + tuple(samplers)):
            info.sampler(slot, "FLOAT_2D", name)
        info.vertex_in(0, "VEC2", "corner")
        info.vertex_out(interface)
        info.fragment_out(0, "VEC4", "color")
        info.vertex_source(shader_source("overlay_pass.vert.glsl"))
        info.fragment_source(shader_source(*fragment))
        self.shader = gpu.shader.create_from_info(info)
        self.batch = quad_batch(self.shader)

    def copy(self, source, source_origin, target_origin, size, **inputs):
        """The ``size`` (w, h) texels of ``source`` from ``source_origin`` (x, y) into the bound
        framebuffer at ``target_origin`` (leaves that viewport set); ``inputs`` the constants'
        values and the samplers' textures."""
        gpu.state.viewport_set(int(target_origin[0]), int(target_origin[1]), int(size[0]), int(size[1]))
        self.shader.bind()
        self.shader.uniform_int("shift", (int(source_origin[0] - target_origin[0]),
                                          int(source_origin[1] - target_origin[1])))
        self.shader.uniform_sampler("source", source)
        for name, value in inputs.items():
            if isinstance(value, gpu.types.GPUTexture):
                self.shader.uniform_sampler(name, value)
            elif name in self._ints:
                self.shader.uniform_int(name, int(value))
            else:
                self.shader.uniform_float(name, float(value))
        self.batch.draw(self.shader)


def quad_batch(shader):
    """The quad with ``corner`` attributes (-1, -1) to (1, 1) as a TRI_STRIP batch of ``shader``
    (instanced once per block or particle by the passes)."""
    corners = np.array([(-1, -1), (1, -1), (-1, 1), (1, 1)], dtype=np.float32)
    return batch_for_shader(shader, "TRI_STRIP", {"corner": corners})


def float_texture(array, format="RGBA32F"):
    """A 2D GPUTexture holding ``array`` (H, W, C) float32; row 0 is the bottom.

    The gpu.types.Buffer aliases a C-contiguous copy, so the data goes up in one piece
    (a multi-dimensional Buffer would expose Fortran strides instead).
    """
    data = np.ascontiguousarray(array, dtype=np.float32)
    buffer = gpu.types.Buffer("FLOAT", data.size, data.reshape(-1))
    height, width = data.shape[:2]
    return gpu.types.GPUTexture((width, height), format=format, data=buffer)


def read_texture(texture, channels=4):
    """(H, W, channels) float32 of a float texture (RGBA: 4, R32F: 1), row 0 at the bottom."""
    buffer = texture.read()
    buffer.dimensions = texture.width * texture.height * channels
    return np.array(buffer, dtype=np.float32).reshape(texture.height, texture.width, channels)


# An Atlas's layout in GLSL (atlas.glsl): a uniform block field filled with Atlas.layout(), or
# three push constants (atlas_constants).
ATLAS_TYPEDEF = """
struct AtlasLayout {
  float columns;           /* tiles to a row */
  float tile_texels;       /* a tile's side */
  vec2 size;               /* the texture's width and height */
};
"""
# The layout of a pass's atlas uniform when it has none to read (no lights): no lookup divides by 0.
NO_ATLAS = (1.0, 1.0, (1.0, 1.0))


class Atlas:
    """``count`` square tiles of ``tile`` texels side by side in one 2D texture, row by row
    (``columns`` to a row, by default about the square root of ``count``).

    Used instead of array textures: Blender 4.5's GPUFrameBuffer cannot attach one layer of an
    array texture. GLSL: ``atlas_coord(atlas, tile, uv)`` from atlas.glsl with ``layout()`` as its
    AtlasLayout (ATLAS_TYPEDEF).
    """

    def __init__(self, tile, count, columns=None):
        self.tile = int(tile)
        self.count = int(count)
        self.columns = int(columns) if columns else max(1, int(np.ceil(np.sqrt(self.count))))
        self.size = (self.columns * self.tile, self.rows * self.tile)
        if max(self.size) > _MAX_TEXTURE_SIZE:
            raise CloudError(f"{self.count} tiles of {self.tile} texels need a {self.size[0]}x{self.size[1]} "
                             "texture: lower the impostor or light resolution, or use fewer prototypes")

    def origin(self, index):
        """(x, y) texel of tile ``index``'s lower-left corner."""
        return (index % self.columns) * self.tile, (index // self.columns) * self.tile

    @property
    def rows(self):
        return max(1, -(-self.count // self.columns))

    def crop(self, image, index):
        x, y = self.origin(index)
        return image[y:y + self.tile, x:x + self.tile]

    def layout(self):
        """The AtlasLayout (ATLAS_TYPEDEF) fields: columns, tile texels, size."""
        return float(self.columns), float(self.tile), (float(self.size[0]), float(self.size[1]))

    def set_constants(self, shader, prefix):
        """Sets the push constants ``prefix``_columns, _tile_texels and _size (atlas_constants)."""
        for name, value in zip(("columns", "tile_texels", "size"), self.layout()):
            shader.uniform_float(f"{prefix}_{name}", value)

    def texture(self):
        return gpu.types.GPUTexture(self.size, format="RGBA32F")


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


def atlas_constants(info, prefix):
    """Declares an AtlasLayout's push constants ``prefix``_columns, _tile_texels and _size
    (Atlas.set_constants); the shader makes its AtlasLayout of them."""
    info.push_constant("FLOAT", f"{prefix}_columns")
    info.push_constant("FLOAT", f"{prefix}_tile_texels")
    info.push_constant("VEC2", f"{prefix}_size")


def uniform_block(record):
    """A GPUUniformBuf of ``record``: a struct record of std140.struct_dtype, filled by field name."""
    return gpu.types.GPUUniformBuf(np.ascontiguousarray(record).tobytes())


def fill_view(params, view):
    """Fills a pass's record with ``view``'s camera: ``view_projection`` where its struct has one,
    ``inverse_view_projection``, and ``depth_row`` (view depth = dot(depth_row, vec4(p, 1)))."""
    matrix = view_projection(view)
    if "view_projection" in params.dtype.names:
        params["view_projection"] = matrix.T   # GLSL mat4 is column-major
    params["inverse_view_projection"] = np.linalg.inv(matrix).T
    params["depth_row"] = -np.asarray(view.view_matrix, dtype=float)[2]


def wait_for(texture):
    """Return once the GPU has finished drawing into ``texture`` by reading one texel back, so
    a pass's wall-clock time covers its GPU work."""
    framebuffer = gpu.types.GPUFrameBuffer(color_slots=(texture,))
    with framebuffer.bind():
        framebuffer.read_color(0, 0, 1, 1, 4, 0, "FLOAT")
