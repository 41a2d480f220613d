"""VOLUME gather, part 1: froxel injection (architecture.md, "Volume gather").

Each block adds the optical depth its camera impostor's depth profile puts along each pixel's
ray into K camera-depth slices (froxels) spaced exponentially over the blocks' view-depth range,
four slices per full-resolution RGBA32F target, by additive blending: the sum over blocks is the
continuous medium's optical depth per froxel, whatever the blocks' order. One more target holds
the pixel's optical-depth-weighted albedo and anisotropy (sum od x albedo, sum od x g): per
pixel, not per froxel, so overlapping clouds of different albedo or g mix theirs along the ray
(docs/accuracy.md). The scene depth cuts each block's interval exactly at the surface. The grid
is at 1 / grid_scale of the image's resolution; below full resolution one more draw writes each
pixel's total optical depth at full resolution (the integration pass upsamples to it).

The vertex stage is the PAPER gather's (gather_pass.vert.glsl): the same block quads.
"""

from dataclasses import dataclass
import math

import gpu
import numpy as np

from ..core.culling import block_reach, block_spheres, spheres_in_frustum
from ..core.model import DEPTH_DETAILS, CloudError
from ..core.sorting import view_depths
from ..core.supersample import MAX_SUBPIXELS
from .gather_pass import BLOCK_TEXELS, block_gather_data, near_depth
from .std140 import struct_dtype
from .textures import (ATLAS_TYPEDEF, MAX_COLOR_SLOTS, fill_view, float_texture, full_screen_shader, quad_batch,
                       shader_source, uniform_block)

# Camera-depth slices K, the default depth detail's (core/model.py DEPTH_DETAILS). CPU emulation
# (bench/volume_design.py, docs/accuracy.md): on the 8000-particle cloud at 64x64, exponential
# spacing over the cloud's depth range with the light at both slice ends leaves 0.123 / 0.052 /
# 0.019 of the continuous reference at K = 16 / 32 / 64. Up to 40 the slice and material targets
# and the grid's total take two draws of Blender's 6 colour slots (the FINE detail's K).
VOLUME_SLICES = DEPTH_DETAILS["STANDARD"].volume_slices
MAX_VOLUME_SLICES = 40
# Camera impostor profiles along each ray (volume_pass.frag.glsl RayProfile), the default detail's.
RAY_PARTS = DEPTH_DETAILS["STANDARD"].ray_parts
SLICE_FORMAT = "RGBA32F"     # the froxel targets: float32 sums of many blocks' shares
# Image pixels per slice-grid texel along each axis (1: the grid at full resolution).
VOLUME_GRID_SCALE = 2
MAX_GRID_SCALE = 4
# Beyond this |g| the full-resolution grid is used: the HG lobe's relative slope 3 |g| / (1 - |g|)
# per radian near its peak is 27 at 0.9, about 7 % over a half-resolution texel at 512² and a 40
# degree view; the g = -0.99 stress case (tests/test_stress.py) was 13 % above its per-pixel bound.
PEAKED_ANISOTROPY = 0.9
# The reduced grid keeps at least this many texels across the image's shorter side. With one
# camera impostor profile per ray, 48 sufficed (from 96 px the half grid measured as good as the
# full one); with the ray profiles (RAY_PARTS) the injection's own error fell and the half grid's
# showed: at 96 px it is 0.052 / 0.175 / 0.120 / 0.087 from the continuous reference (bench sparse,
# dense, forward, contender clouds) against 0.031 / 0.114 / 0.076 / 0.044 for the full grid, at
# 192 px 0.037 / 0.130 / 0.082 / 0.056 against 0.033 / 0.114 / 0.074 / 0.045 (docs/accuracy.md
# "Ray profiles").
MIN_GRID_TEXELS = 96
# Above this many texels the grid's scale rises (to at most MAX_GRID_SCALE) until it holds no
# more: the grid's memory stays under EEVEE's default froxel grid at 1920x1080 (240 x 135 x 64 at
# about 40 bytes, 83 MB), where the half grid (960 x 540, 518400 texels) would equal it. A grid
# texel then covers 3 pixels of 1080 rows, 1/360 of the image, finer than the half grid of 512²
# (1/256) whose error docs/accuracy.md measures; the image's distance from the full grid's:
# bench/grid_memory.py, docs/benchmarks.md "Slice grid memory".
MAX_GRID_TEXELS = 262144
# Optical depth from which a pixel of a reduced grid counts as opaque (volume_opaque.frag.glsl):
# its alpha is then the grid's, within exp(-5) = 0.0067 of its own. At 5 (it was 10) the bench
# clouds' errors against the continuous reference moved by 0.01 point or less at 256², and the
# full-resolution draw skipped 48 % of the contender cloud's covered pixels at 512² against 24 %
# (docs/accuracy.md "Speed").
OPAQUE_OD = 5.0


@dataclass
class Froxels:
    """The injected slice grid: ``textures`` (K/4 slice targets, then the material target, all
    of ``grid`` size), ``slices`` K, ``near``/``far`` the view depths of the first and last slice
    boundaries (boundary k at near (far / near)^(k / K)); ``empty`` when no block lies in front of
    the camera; ``grid_scale`` image pixels per grid texel along each axis; ``optical_depth``
    (grid_scale > 1) the R32F full-resolution total optical depth, for alpha at full resolution
    (where the grid shows a pixel opaque, the grid's: VolumePass._mark_opaque)."""

    textures: list
    slices: int
    near: float
    far: float
    empty: bool
    grid_scale: int = 1
    grid: tuple = (1, 1)
    optical_depth: object = None

    @property
    def groups(self):
        return self.slices // 4

    def bounds(self):
        """(K + 1,) view depths of the slice boundaries (core.volume_emulation.slice_bounds)."""
        return self.near * (self.far / self.near) ** (np.arange(self.slices + 1) / self.slices)


def froxel_range(blocks, view, resolution):
    """(near, far) view depths holding the sphere of every block in the view frustum (near >=
    the near plane's depth); far <= near when there is none. Culling does not change it (the
    renderer passes every block), so it does not change the image either."""
    if len(blocks) == 0:
        return 1.0, 1.0
    centres, reach = block_spheres(blocks, resolution)
    framed = spheres_in_frustum(centres, reach, view)
    if not np.any(framed):
        return 1.0, 1.0
    depth = view_depths(centres[framed], view)
    # The medium of a block lies within s E of its centre, plus the bilinear impostor's half texel
    # diagonal (culling's reach adds the quad's corners too, which hold no medium); the tighter
    # range measured 0.052 against 0.069 for the reach at K = 32 (bench/volume_design.py).
    radii = reach[framed] / block_reach(resolution) * (1.0 + 2.0 * math.sqrt(2.0) / float(resolution))
    near = max(float(np.min(depth - radii)), near_depth(view), 1e-6)
    return near, float(np.max(depth + radii))


def grid_size(width, height, scale):
    """(width, height) of the slice grid: the image's divided by ``scale``, rounded up."""
    return -(-int(width) // scale), -(-int(height) // scale)


def check_grid_scale(scale, limit=MAX_GRID_SCALE):
    if isinstance(scale, bool) or int(scale) != scale or not 1 <= scale <= limit:
        raise CloudError(f"volume grid scale is {scale}: give a whole number from 1 to {limit}")
    return int(scale)


def grid_scale_for(blocks, view, scale, max_texels=MAX_GRID_TEXELS):
    """The slice grid's scale for ``blocks`` seen by ``view``: ``scale``, or 1 where the reduced
    grid would keep fewer than MIN_GRID_TEXELS across the image's shorter side, or where a cloud's
    phase function is so peaked (|g| above PEAKED_ANISOTROPY) that it changes across one grid
    texel (the upsample takes the grid texels' phase, not each pixel's own); then raised (to at
    most MAX_GRID_SCALE) while the grid holds more than ``max_texels`` texels (None: no cap)."""
    peaked = len(blocks) and float(np.max(np.abs(np.asarray(blocks.anisotropy, dtype=float)))) > PEAKED_ANISOTROPY
    small = min(int(view.width), int(view.height)) < MIN_GRID_TEXELS * scale
    scale = 1 if peaked or small else scale
    while max_texels is not None and scale < MAX_GRID_SCALE and \
            np.prod(grid_size(view.width, view.height, scale)) > max_texels:
        scale += 1
    return scale


def antialias_grid_scale(blocks, view, scale, subpixels):
    """The slice grid's scale that keeps the centre-sampled frame's colour grid (grid_scale_for of
    ``view``) in the frame of ``view`` supersampled ``subpixels`` times: ``subpixels`` times as
    many supersampled pixels per texel, the alpha still per sub-pixel (the full-resolution optical
    depth draw). Cheaper, but the aliasing is in the colour too (alpha saturates inside a cloud,
    the particles' edges show in its shading): on the sharp cloud of tests/test_antialias.py at 96
    and 128 px it removed 8 to 9 % of the aliasing share (in squares) against 150 % for the
    supersampled frame's own grid (docs/accuracy.md "Aliasing"). CloudRenderer's
    ``antialias_colour_grid`` option, off by default."""
    return grid_scale_for(blocks, view, scale) * int(subpixels)


def check_volume_slices(slices):
    if isinstance(slices, bool) or int(slices) != slices or not 4 <= slices <= MAX_VOLUME_SLICES or slices % 4:
        raise CloudError(f"volume slices is {slices}: give a multiple of 4 from 4 to {MAX_VOLUME_SLICES}")
    return int(slices)


def _typedefs():
    return ATLAS_TYPEDEF + """
struct VolumeParams {
  mat4 view_projection;
  mat4 inverse_view_projection;
  vec4 depth_row;          /* view depth = dot(depth_row, vec4(p, 1)) */
  vec2 target_size;        /* this draw's target: the slice grid, or the full-resolution optical depth */
  float froxel_slices;     /* K */
  float pad0;
  float froxel_near;       /* the froxels' depth range */
  float froxel_far;
  float grid_scale;        /* image pixels per texel of the target */
  float occlusion;         /* 1: cut at the scene depth */
  int blocks_per_row;      /* instance_texel rows */
  int camera_frames_per_row;
  int camera_layer_stride; /* depth slice layer stride of the camera impostors */
  int pad1;
  AtlasLayout camera_atlas;
};
"""


_PARAMS = struct_dtype(_typedefs(), "VolumeParams")


def _params(view, froxels, slices, occlusion, block_data, camera_frames, camera_impostors):
    """The frame's VolumeParams record but for each draw's own target_size and grid_scale."""
    params = np.zeros((), dtype=_PARAMS)
    fill_view(params, view)
    params["froxel_slices"], params["froxel_near"], params["froxel_far"] = slices, froxels.near, froxels.far
    params["occlusion"] = occlusion
    params["blocks_per_row"], params["camera_frames_per_row"] = block_data.per_row, camera_frames.per_row
    params["camera_layer_stride"] = camera_impostors.layer_stride
    params["camera_atlas"] = camera_impostors.atlas.layout()
    return params


def _shader(ray_parts, slices, depth_slices, first, count):
    """The injection shader of one draw: targets ``first`` .. ``first + count - 1`` (K/4 slice
    targets, then the material target K/4; K/4 + 1 the full-resolution total optical depth), for
    camera impostors of ``depth_slices``."""
    interface = gpu.types.GPUStageInterfaceInfo("volume_interface")
    interface.flat("INT", "block_index")
    # The block's record (gather_pass.vert.glsl BLOCK_RECORD_OUT): centre and scale; density
    # scale, prototype, self-shadow factor, camera tile; albedo and g; its camera impostor's frame.
    for name in ("block_centre", "block_extra_out", "block_material", "camera_frame_u", "camera_frame_v"):
        interface.flat("VEC4", name)
    info = gpu.types.GPUShaderCreateInfo()
    info.typedef_source(_typedefs())
    info.uniform_buf(0, "VolumeParams", "P")
    info.define("BLOCK_TEXELS", str(BLOCK_TEXELS))
    info.define("BLOCK_RECORD_OUT", "1")
    info.define("DEPTH_SLICES", str(depth_slices))
    info.define("RAY_PARTS", str(ray_parts))
    info.define("FROXEL_GROUPS", str(slices // 4))
    info.define("FIRST_TARGET", str(first))
    info.define("DRAW_TARGETS", str(count))
    slice_targets = max(0, min(count, slices // 4 - first))
    info.define("DRAW_SLICE_TARGETS", str(slice_targets))
    # The froxel boundaries the draw's slice targets need (at least 5: volume_pass.frag.glsl FROXEL_OUT).
    info.define("DRAW_BOUNDARIES", str(4 * max(slice_targets, 1) + 1))
    for slot, name in enumerate(("blocks", "camera_frames", "camera_impostors", "scene_depth")):
        info.sampler(slot, "FLOAT_2D", name)
    info.vertex_in(0, "VEC2", "corner")
    info.vertex_out(interface)
    for slot in range(count):
        info.fragment_out(slot, "VEC4", f"froxels{slot}")
    info.vertex_source(shader_source("instance_fetch.glsl", "gather_pass.vert.glsl"))
    info.fragment_source(shader_source("instance_fetch.glsl", "atlas.glsl", "slices.glsl", "block_ray.glsl",
                                       "volume_pass.frag.glsl"))
    return gpu.shader.create_from_info(info)


def _opaque_setup(info):
    info.define("OPAQUE_OD", repr(float(OPAQUE_OD)))
    info.push_constant("FLOAT", "grid_scale")
    info.push_constant("FLOAT", "froxel_far")
    info.push_constant("FLOAT", "cut_by_scene")   # 1: occlusion on (an INT push constant beside a FLOAT read wrong here)
    info.sampler(0, "FLOAT_2D", "grid_total")
    info.sampler(1, "FLOAT_2D", "scene_depth")
    info.depth_write("ANY")


def _opaque_shader():
    """The full-screen pass that marks the opaque pixels before the full-resolution draw."""
    return full_screen_shader("volume_opaque", "opaque_od", ("volume_opaque.frag.glsl",), _opaque_setup)


class VolumePass:
    """Injects blocks into a Froxels grid; keeps its shader, batch and targets between calls.
    ``slices``: K (a multiple of 4, at most MAX_VOLUME_SLICES) and ``ray_parts``, or None: the
    frame's depth detail's (core/model.py DEPTH_DETAILS); ``grid_scale``: image pixels per
    slice-grid texel along each axis (> 1: the blocks are drawn once more at full resolution for
    the total optical depth, so alpha keeps every pixel); ``skip_opaque``: that draw skips the
    pixels the grid's totals show opaque (False: the comparison of tests and bench)."""

    def __init__(self, slices=None, grid_scale=VOLUME_GRID_SCALE, ray_parts=None,
                 max_grid_texels=MAX_GRID_TEXELS, skip_opaque=True):
        self.slices = None if slices is None else check_volume_slices(slices)
        self.grid_scale = check_grid_scale(grid_scale)
        self.max_grid_texels = max_grid_texels
        self.ray_parts = None if ray_parts is None else int(ray_parts)
        self.skip_opaque = bool(skip_opaque)
        self._shaders, self._batch, self._placeholder = {}, None, None
        self._targets, self._framebuffers, self._key, self._optical_depth = [], [], None, None
        self._total = self._opaque_depth = self._opaque = None

    def _draw_shader(self, counts, first, count):
        """The shader of the draw into targets first .. first + count - 1 for ``counts`` (ray
        parts, K, depth slices), compiled once."""
        if (*counts, first, count) not in self._shaders:
            self._shaders[(*counts, first, count)] = _shader(*counts, first, count)
        return self._shaders[(*counts, first, count)]

    def _counts(self, detail, depth_slices):
        """(ray parts, K, depth slices) of a frame of DepthDetail ``detail`` whose camera impostors
        have ``depth_slices``: this pass's own slices and ray parts where it was given them."""
        return (self.ray_parts or detail.ray_parts, self.slices or detail.volume_slices, int(depth_slices))

    def _prepare(self, width, height, scale, counts):
        slices = counts[1]
        if self._batch is None:   # made with the first draw's shader: no variant compiled for it alone
            self._batch = quad_batch(self._draw_shader(counts, 0, min(MAX_COLOR_SLOTS, slices // 4 + 1)))
            self._placeholder = float_texture(np.full((1, 1, 1), 1e30), format="R32F")
        key = (width, height, slices, scale)
        if self._key != key:
            grid = grid_size(width, height, scale)
            groups = slices // 4 + 1
            self._targets = [gpu.types.GPUTexture(grid, format=SLICE_FORMAT) for _ in range(groups)]
            # The grid's total optical depth (target K/4 + 1) rides in the material target's draw
            # where that draw has a slot free (every K but 20); without it nothing is skipped.
            skips = self.skip_opaque and scale > 1 and groups % MAX_COLOR_SLOTS
            self._total = gpu.types.GPUTexture(grid, format="R32F") if skips else None
            slots = self._targets + ([self._total] if self._total is not None else [])
            self._slot_count = len(slots)
            self._framebuffers = [gpu.types.GPUFrameBuffer(color_slots=tuple(slots[i:i + MAX_COLOR_SLOTS]))
                                  for i in range(0, len(slots), MAX_COLOR_SLOTS)]
            self._optical_depth = gpu.types.GPUTexture((width, height), format="R32F") \
                if scale > 1 else None
            self._opaque_depth = gpu.types.GPUTexture((width, height), format="DEPTH_COMPONENT32F") \
                if self._total is not None else None
            if self._optical_depth is not None:
                self._framebuffers.append(gpu.types.GPUFrameBuffer(color_slots=(self._optical_depth,),
                                                                   depth_slot=self._opaque_depth))
            self._key = key

    def render(self, blocks, view, camera_impostors, depth_range, scene_depth=None, grid_scale=None,
               detail=DEPTH_DETAILS["STANDARD"]):
        """Froxels of ``blocks`` (valid until the next call) over ``depth_range`` (near, far:
        froxel_range); ``scene_depth`` an R32F GPUTexture of linear view depth (1e30 where
        empty) cutting the medium, or None. ``grid_scale`` replaces grid_scale_for's (an
        anti-aliased frame's: antialias_grid_scale); ``detail`` the frame's DepthDetail. Also
        returns the counters ``gather_blocks``, ``full_screen_blocks``, ``volume_draws`` and
        ``volume_grid_scale``."""
        width, height = int(view.width), int(view.height)
        scale = grid_scale_for(blocks, view, self.grid_scale, self.max_grid_texels) if grid_scale is None else \
            check_grid_scale(grid_scale, MAX_GRID_SCALE * MAX_SUBPIXELS)
        counts = self._counts(detail, camera_impostors.depth_slices)
        slices = counts[1]
        self._prepare(width, height, scale, counts)
        near, far = depth_range
        grid = grid_size(width, height, scale)
        froxels = Froxels(textures=self._targets, slices=slices, near=near, far=max(far, near * (1 + 1e-6)),
                          empty=not far > near, grid_scale=scale, grid=grid,
                          optical_depth=self._optical_depth)
        block_data, count, full_screen = block_gather_data(blocks, camera_impostors.extents, view,
                                                           camera_impostors.directions, False)
        for framebuffer in self._framebuffers:
            with framebuffer.bind():
                framebuffer.clear(color=(0.0, 0.0, 0.0, 0.0))
        counters = {"gather_blocks": count, "full_screen_blocks": full_screen, "volume_draws": 0,
                    "volume_grid_scale": scale}
        if froxels.empty or count == 0:
            froxels.empty = True
            return froxels, counters
        camera_frames = camera_impostors.frame_data()
        params = _params(view, froxels, slices, scene_depth is not None, block_data, camera_frames, camera_impostors)
        for index, framebuffer in enumerate(self._framebuffers):
            # The last framebuffer at grid scale > 1 is the full-resolution optical depth (target K/4 + 1).
            full = self._optical_depth is not None and index == len(self._framebuffers) - 1
            size, texel = ((width, height), 1) if full else (grid, scale)
            first = slices // 4 + 1 if full else index * MAX_COLOR_SLOTS
            targets = 1 if full else min(MAX_COLOR_SLOTS, self._slot_count - first)
            params["target_size"], params["grid_scale"] = size, texel
            textures = (block_data.texture, camera_frames.texture, camera_impostors.texture,
                        scene_depth if scene_depth is not None else self._placeholder)
            if full and self._total is not None:
                self._mark_opaque(framebuffer, size, scale, froxels.far, scene_depth)
            self._draw(framebuffer, self._draw_shader(counts, first, targets), size, uniform_block(params), textures, count,
                       depth_test="LESS" if full and self._total is not None else "NONE")
            counters["volume_draws"] += 1
        return froxels, counters

    def _draw(self, framebuffer, shader, size, params, textures, count, depth_test="NONE"):
        """One additive instanced draw of ``count`` block quads into ``framebuffer`` (``depth_test``
        LESS: not where _mark_opaque wrote depth 0)."""
        with framebuffer.bind():
            gpu.state.viewport_set(0, 0, size[0], size[1])
            gpu.state.depth_test_set(depth_test)
            gpu.state.depth_mask_set(False)
            gpu.state.blend_set("ADDITIVE_PREMULT")
            shader.bind()
            shader.uniform_block("P", params)
            for name, texture in zip(("blocks", "camera_frames", "camera_impostors", "scene_depth"), textures):
                shader.uniform_sampler(name, texture)
            self._batch.draw_instanced(shader, instance_start=0, instance_count=count)
            gpu.state.blend_set("NONE")
            gpu.state.depth_test_set("NONE")

    def _mark_opaque(self, framebuffer, size, scale, far, scene_depth):
        """Into the full-resolution optical depth ``framebuffer``: at the pixels that are opaque by
        the grid's totals (volume_opaque.frag.glsl) the grid's optical depth and depth 0, so that
        the block draw's depth test skips them before shading (a branch in the block shader
        skipped nothing on llvmpipe: every fragment ran the rest, and the test made the draw 2.4x
        slower)."""
        if self._opaque is None:
            self._opaque = _opaque_shader()
        with framebuffer.bind():
            framebuffer.clear(depth=1.0)
            gpu.state.viewport_set(0, 0, size[0], size[1])
            gpu.state.depth_test_set("ALWAYS")
            gpu.state.depth_mask_set(True)
            self._opaque.bind()
            self._opaque.uniform_float("grid_scale", float(scale))
            self._opaque.uniform_float("froxel_far", float(far))
            self._opaque.uniform_float("cut_by_scene", float(scene_depth is not None))
            self._opaque.uniform_sampler("grid_total", self._total)
            self._opaque.uniform_sampler("scene_depth", scene_depth if scene_depth is not None else self._placeholder)
            self._batch.draw(self._opaque)   # the block quad, (-1, -1) to (1, 1): the whole image
            gpu.state.depth_mask_set(False)
            gpu.state.depth_test_set("NONE")

    def texture_bytes(self):
        """GPU memory of the slice, material and optical depth targets kept between calls."""
        full = self._optical_depth.width * self._optical_depth.height * 4 if self._optical_depth is not None else 0
        total = self._total.width * self._total.height * 4 if self._total is not None else 0
        total += self._opaque_depth.width * self._opaque_depth.height * 4 if self._opaque_depth is not None else 0
        return sum(t.width * t.height * 16 for t in self._targets) + full + total

    def free(self):
        self._shaders, self._batch, self._placeholder = {}, None, None
        self._targets, self._framebuffers, self._key, self._optical_depth = [], [], None, None
        self._total = self._opaque_depth = self._opaque = None
