"""Light slices (architecture.md, Light slices): per sun, the optical depth from the light down to
S depths across the cloud, four slices per RGBA32F texel, by splatting every block's
light-direction impostor with additive float blending (order independent). A block adds to a
slice its optical depth in front of it by the impostor's depth slices (its real density profile
along the light, docs/accuracy.md) rather than the contract's uniform fraction of [front, back].

Blender's GPUFrameBuffer takes at most 6 colour slots, so the slice groups (4 slices each) live
in up to 6 "bank" textures drawn together (MRT): group g of light l is bank ``g % 6``, tile
``l * passes + g // 6`` of the bank's atlas; one draw per light and pass fills 6 groups. The
drawn tiles are then copied into one "packed" atlas (group g of light l at tile
``l * passes * banks + g``), which the lookups read: a shader choosing among six bank samplers by
a per-fragment index fetched from all six on llvmpipe (light_slices.glsl).
"""

from dataclasses import dataclass, field

import gpu
import numpy as np

from ..core.model import CloudError, orthonormal_basis
from .std140 import struct_dtype
from .textures import (ATLAS_TYPEDEF, MAX_COLOR_SLOTS, Atlas, InstanceData, TexelCopy, quad_batch, read_texture,
                       shader_source, uniform_block)

# Slice sets the banks hold room for at least: a sun and the sky's three (core/sky.py, Blender's
# default file), so turning the world light on, or adding a second sun, keeps the slices drawn.
RESERVED_SETS = 4
# Light impostor texels per light-map texel across a block (light_impostor_resolution, VOLUME mode):
# at 1, 1.5 and 2 the error against the continuous reference stayed within 0.04 points of the
# settings' 64 on clouds of 200 to 1000 blocks (docs/accuracy.md "Light impostors at the light
# map's density"); the camera's impostors, read along each ray at the parts' own texels, lost
# 0.3 to 0.5 points when matched to the pixels, and keep the settings' resolution.
LIGHT_OVERSAMPLE = 1.0


@dataclass
class LightMap:
    """Where one light's slices lie: ``frame`` (u, v, d) rows, the square window
    ``(u0, v0, size)`` in (u, v), the depth range ``(z0, z1)`` along d, and ``radiance``; the
    gathers scale the optical depth by ``optical_depth_scale`` and the phase's g by
    ``anisotropy_scale`` (a sun 1 and 1, a sky light core.sky.SkyLight's). ``slice_set``: the
    slot of the slices it reads (its first bank tile is ``slice_set * passes``); ``reversed``: the
    light travels along -d of that set (``frame`` is the set's), so its optical depth is the
    column's total less the set's (core.sky.shared_slice_sets)."""

    direction: np.ndarray
    radiance: np.ndarray
    frame: np.ndarray
    window: tuple
    depth_range: tuple
    optical_depth_scale: float = 1.0
    anisotropy_scale: float = 1.0
    slice_set: int = 0
    reversed: bool = False
    # A sky light's delta-Eddington split (core.sky.SkyLight.split_anisotropy_scale): the VOLUME
    # gather's scale of g' instead of anisotropy_scale's of g; None: no split (suns, PAPER).
    split_anisotropy_scale: float = None


@dataclass
class LightSlices:
    """Every light's slices: ``banks`` (textures laid out by ``atlas``), ``maps`` (one LightMap per
    light, in the order of the light impostors' directions), ``slices`` S and ``resolution``;
    ``drawn`` the indices of the lights whose slices the call drew (the others kept theirs)."""

    banks: list
    atlas: Atlas
    maps: list
    slices: int
    resolution: int
    drawn: list = field(default_factory=list)
    packed: object = None
    packed_atlas: Atlas = None

    def first_tile(self, light_map):
        """The packed atlas tile of group 0 of ``light_map``'s slice set (group g at + g)."""
        return light_map.slice_set * self.passes * len(self.banks)

    @property
    def groups(self):
        return -(-self.slices // 4)

    @property
    def passes(self):
        return -(-self.groups // MAX_COLOR_SLOTS)

    def read(self, light_index):
        """(S, L, L) float32: slice k (1..S) of light ``light_index``'s set at index k - 1, row 0
        at v0 (a reversed light's: the set's own, not yet subtracted from the total)."""
        banks = [read_texture(bank) for bank in self.banks]
        first = self.maps[light_index].slice_set * self.passes
        groups = [self.atlas.crop(banks[group % MAX_COLOR_SLOTS], first + group // MAX_COLOR_SLOTS)
                  for group in range(self.groups)]
        stacked = np.concatenate([np.moveaxis(texels, -1, 0) for texels in groups])
        return stacked[:self.slices]


def light_map_bounds(blocks, extents, direction):
    """(frame (3, 3), window (u0, v0, size), (z0, z1)) of the light map for ``direction``: the
    square (u, v) window and depth range holding every block's sphere (centre +- s E)."""
    frame = np.array(orthonormal_basis(direction))
    centers = np.asarray(blocks.centers, dtype=float).reshape(-1, 3)
    radius = np.asarray(blocks.scales, dtype=float) * extents[np.asarray(blocks.prototype_ids, dtype=np.int64)]
    local = centers @ frame.T
    lo = np.min(local - radius[:, None], axis=0)
    hi = np.max(local + radius[:, None], axis=0)
    size = float(max(hi[0] - lo[0], hi[1] - lo[1]))
    middle = 0.5 * (lo + hi)
    return frame, (middle[0] - 0.5 * size, middle[1] - 0.5 * size, size), (float(lo[2]), float(hi[2]))


def light_impostor_resolution(blocks, extents, directions, light_resolution, window_scales, limit,
                              oversample=LIGHT_OVERSAMPLE):
    """The light impostors' resolution that the light maps of ``directions`` can use: a light map
    reads its impostors once a texel, bilinearly, so finer texels are drawn and never seen.
    ``oversample`` texels per light-map texel across the largest block (light_map_bounds's window
    over ``light_resolution`` texels, widened by the light's ``window_scales`` factor), rounded up
    to a multiple of 8, from 8 (ImpostorPass's least) to ``limit``."""
    radius = np.asarray(blocks.scales, dtype=float) * extents[np.asarray(blocks.prototype_ids, dtype=np.int64)]
    texels = 0.0
    for direction, scale in zip(directions, window_scales):
        _, (_, _, size), _ = light_map_bounds(blocks, extents, direction)
        texels = max(texels, 2.0 * float(np.max(radius)) * light_resolution / (size * float(scale)))
    return int(min(int(limit), max(8, 8 * int(np.ceil(float(oversample) * texels / 8.0)))))


# A light map's uniform record and its record slot's side, as the gathers, the shadow pass and the
# light pass read them (light_slices.glsl, light_sides.glsl, octaves.glsl); LIGHT_RECORD and
# LIGHT_SIDE are their numpy records.
LIGHT_TYPEDEF = """
struct LightRecord {
  vec3 u;                  /* the light map's frame: its window's axes u, v and the direction d */
  float u0;                /* the window's corner on u and v */
  vec3 v;
  float v0;
  vec3 d;
  float z0;                /* the slices' depth range along d */
  vec3 radiance;
  float z1;
  float window_size;       /* the window's side */
  float first_tile;        /* the packed atlas tile of the light's slice group 0 (group g at + g) */
  float optical_depth_scale;
  float anisotropy_scale;  /* of g; a split sky light's scale of g' (volume_integrate_pass.split_sky) */
};

struct LightSide {
  float slice_set;         /* the light impostors' direction index of the light's slices */
  float partner;           /* a reversed light's partner: the slot reading its set plain */
  float split;             /* 1: a split sky light (volume_integrate_pass.split_sky) */
  float pad;
};
"""

LIGHT_RECORD = struct_dtype(LIGHT_TYPEDEF, "LightRecord")
LIGHT_SIDE = struct_dtype(LIGHT_TYPEDEF, "LightSide")


def light_record(light_map, first_tile=0):
    """A LIGHT_RECORD of ``light_map`` whose slice group 0 is packed tile ``first_tile``."""
    record = np.zeros((), dtype=LIGHT_RECORD)
    record["u"], record["v"], record["d"] = light_map.frame
    record["u0"], record["v0"], record["window_size"] = light_map.window
    record["z0"], record["z1"] = light_map.depth_range
    record["radiance"] = light_map.radiance
    record["first_tile"] = first_tile
    record["optical_depth_scale"] = light_map.optical_depth_scale
    record["anisotropy_scale"] = light_map.anisotropy_scale
    return record


def _typedefs():
    return ATLAS_TYPEDEF + LIGHT_TYPEDEF + """
struct LightPassParams {
  LightRecord light;       /* the light map drawn: its frame, window and depth range */
  AtlasLayout impostor_atlas;
  int light_index;         /* the light map's index: its light impostors' direction */
  int prototype_count;
  int blocks_per_row;      /* instance_texel rows */
  int frames_per_row;
  int layer_stride;        /* depth slice layer stride of the light impostors */
  int slice_count;         /* S */
  ivec2 pad;
};
"""


_PARAMS = struct_dtype(_typedefs(), "LightPassParams")


def _shader(depth_slices):
    """The light pass's shader for impostors of ``depth_slices`` depth slices."""
    interface = gpu.types.GPUStageInterfaceInfo("light_interface")
    interface.smooth("VEC2", "impostor_uv")
    interface.flat("INT", "impostor_tile")
    interface.flat("FLOAT", "block_depth")
    interface.flat("FLOAT", "block_scale")
    interface.flat("FLOAT", "block_extent")
    interface.flat("FLOAT", "optical_depth_scale")
    info = gpu.types.GPUShaderCreateInfo()
    info.typedef_source(_typedefs())
    info.uniform_buf(0, "LightPassParams", "P")
    info.push_constant("INT", "group_base")
    info.define("DEPTH_SLICES", str(depth_slices))
    info.sampler(0, "FLOAT_2D", "blocks")
    info.sampler(1, "FLOAT_2D", "frames")
    info.sampler(2, "FLOAT_2D", "impostors")
    info.vertex_in(0, "VEC2", "corner")
    info.vertex_out(interface)
    for slot in range(MAX_COLOR_SLOTS):
        info.fragment_out(slot, "VEC4", f"slices{slot}")
    info.vertex_source(shader_source("instance_fetch.glsl", "light_pass.vert.glsl"))
    info.fragment_source(shader_source("atlas.glsl", "slices.glsl", "light_pass.frag.glsl"))
    return gpu.shader.create_from_info(info)


def light_slots(maps, count):
    """The record slot (of ``count``) of each LightMap in ``maps``: the plain ones 0, 1, ... in
    order, the reversed ones ``count - 1``, ``count - 2``, ... (light_sides.glsl: the gathers loop
    over each kind apart, with no per-light branch)."""
    plain = [index for index, light_map in enumerate(maps) if not light_map.reversed]
    reversed_ = [index for index, light_map in enumerate(maps) if light_map.reversed]
    if len(maps) > count:
        raise CloudError(f"{len(maps)} lights with radiance: the cloud renderer takes at most {count}")
    slots = dict(zip(plain, range(len(plain))))
    slots.update(zip(reversed_, range(count - 1, count - 1 - len(reversed_), -1)))
    return [slots[index] for index in range(len(maps))]


def light_sides(maps, count):
    """(count,) LIGHT_SIDE: per record slot its light's slice set (the light impostors' direction
    index) and a reversed light's partner (the slot reading that set plain)."""
    sides = np.zeros(count, dtype=LIGHT_SIDE)
    slots = light_slots(maps, count)
    plain = {light_map.slice_set: slot for light_map, slot in zip(maps, slots) if not light_map.reversed}
    for light_map, slot in zip(maps, slots):
        sides[slot]["slice_set"] = light_map.slice_set
        sides[slot]["partner"] = plain[light_map.slice_set] if light_map.reversed else slot
    return sides


def block_light_data(blocks):
    """InstanceData of per-block records [centre, scale], [optical depth scale, prototype id]."""
    count = len(blocks)
    records = np.zeros((count, 2, 4))
    records[:, 0, :3] = np.asarray(blocks.centers, dtype=float).reshape(-1, 3)
    records[:, 0, 3] = np.asarray(blocks.scales, dtype=float)
    records[:, 1, 0] = records[:, 0, 3] * np.asarray(blocks.density_scales, dtype=float)
    records[:, 1, 1] = np.asarray(blocks.prototype_ids, dtype=float)
    return InstanceData(records)


class LightPass:
    """Renders LightSlices; keeps its shader, batch and bank textures between calls, and which
    slices each slot holds: a light whose ``key`` matches its slot's keeps them undrawn."""

    def __init__(self):
        self._shaders = {}    # the light impostors' depth slices -> the shader
        self._batch = None
        self._banks = []
        self._framebuffer = None
        self._bank_key = None
        self._atlas = None
        self._slot_keys = {}
        self._packed = self._packed_atlas = self._packed_framebuffer = self._pack = None

    def _prepare(self, resolution, passes, sets, banks):
        """The bank atlas with room for ``sets`` slice sets of ``passes`` tiles (at least
        RESERVED_SETS), reallocated (every slot's slices dropped) only where the tile size or bank
        count changes or more tiles are needed than it holds: the sky's slots, after the suns',
        survive a frame without the sky."""
        tiles = sets * passes
        if self._pack is None:
            self._pack = TexelCopy()
        if self._bank_key != (resolution, banks) or self._atlas.count < tiles:
            self._atlas = Atlas(resolution, max(tiles, RESERVED_SETS * passes))
            self._banks = [self._atlas.texture() for _ in range(banks)]
            self._framebuffer = gpu.types.GPUFrameBuffer(color_slots=tuple(self._banks))
            self._packed_atlas = Atlas(resolution, banks * self._atlas.count)
            self._packed = self._packed_atlas.texture()
            self._packed_framebuffer = gpu.types.GPUFrameBuffer(color_slots=(self._packed,))
            self._bank_key = (resolution, banks)
            self._slot_keys = {}
        return self._atlas

    def _shader_for(self, depth_slices):
        if depth_slices not in self._shaders:
            self._shaders[depth_slices] = _shader(depth_slices)
        return self._shaders[depth_slices]

    def forget(self):
        """Drop what the slots hold: the next call draws every light."""
        self._slot_keys = {}

    def render(self, blocks, lights, light_impostors, slices, resolution, keys=None, window_scales=None):
        """LightSlices of ``blocks`` for ``lights`` (SunLight, non-zero radiance), splatting
        ``light_impostors`` (Impostors whose direction l is lights[l].direction). Light l takes
        slot l; ``keys`` (per light, core.reuse.light_slice_key, or None: draw all) say what its
        slices are made of: a light whose key its slot already holds is not drawn again.
        ``window_scales`` (per light, default 1): its window widened by that factor about its
        middle, so its blocks cover the middle 1 / scale of the tile, the texel density of a map
        1 / scale as wide (core.sky.SKY_LIGHT_MAP_SCALE). Valid until the next call."""
        slices, resolution = int(slices), int(resolution)
        if not 1 <= slices <= 64:
            raise CloudError(f"slices is {slices}: set a whole number from 1 to 64")
        if not 8 <= resolution <= 1024:
            raise CloudError(f"light resolution is {resolution}: set a whole number from 8 to 1024")
        if len(lights) != len(light_impostors.directions):
            raise CloudError(f"{len(lights)} lights but light impostors for {len(light_impostors.directions)} "
                             "directions: render one impostor direction per light")
        groups = -(-slices // 4)
        passes = -(-groups // MAX_COLOR_SLOTS)
        if not lights or len(blocks) == 0:
            return LightSlices(banks=[], atlas=Atlas(resolution, passes), maps=[], slices=slices,
                               resolution=resolution)
        atlas = self._prepare(resolution, passes, len(lights), min(groups, MAX_COLOR_SLOTS))
        result = LightSlices(banks=self._banks, atlas=atlas, maps=[], slices=slices, resolution=resolution,
                             packed=self._packed, packed_atlas=self._packed_atlas)
        for light_index, light in enumerate(lights):
            direction = light_impostors.directions[light_index]
            frame, window, depth_range = light_map_bounds(blocks, light_impostors.extents, direction)
            if window_scales is not None and window_scales[light_index] != 1.0:
                scale, (u0, v0, size) = float(window_scales[light_index]), window
                window = (u0 - 0.5 * (scale - 1.0) * size, v0 - 0.5 * (scale - 1.0) * size, scale * size)
            result.maps.append(LightMap(direction=direction, radiance=np.asarray(light.radiance, dtype=float),
                                        frame=frame, window=window, depth_range=depth_range, slice_set=light_index))
            slot_key = None if keys is None else (passes, slices, keys[light_index])
            if slot_key is None or self._slot_keys.get(light_index) != slot_key:
                result.drawn.append(light_index)
            if slot_key is None:
                self._slot_keys.pop(light_index, None)
            else:
                self._slot_keys[light_index] = slot_key
        if result.drawn:
            self._draw(blocks, result, light_impostors, passes)
            self._pack_tiles(result, passes)
        return result

    def _pack_tiles(self, result, passes):
        """Copy the tiles of the lights ``result.drawn`` from the banks into the packed atlas."""
        atlas, packed, tile = result.atlas, result.packed_atlas, result.resolution
        with self._packed_framebuffer.bind():
            gpu.state.depth_test_set("NONE")
            gpu.state.blend_set("NONE")
            for light_index in result.drawn:
                first = light_index * passes * len(self._banks)
                for group in range(result.groups):
                    source = atlas.origin(light_index * passes + group // MAX_COLOR_SLOTS)
                    target = packed.origin(first + group)
                    self._pack.copy(self._banks[group % MAX_COLOR_SLOTS], source, target, (tile, tile))

    def _clear_slots(self, atlas, slots, passes):
        """Zero the tiles of ``slots`` in every bank (scissored clears: the other slots keep theirs)."""
        gpu.state.scissor_test_set(True)
        for light_index in slots:
            for pass_index in range(passes):
                x, y = atlas.origin(light_index * passes + pass_index)
                gpu.state.scissor_set(x, y, atlas.tile, atlas.tile)
                self._framebuffer.clear(color=(0.0, 0.0, 0.0, 0.0))
        gpu.state.scissor_test_set(False)

    def _draw(self, blocks, result, light_impostors, passes):
        """Splat every block into the slots of the lights ``result.drawn``."""
        atlas, resolution, slices = result.atlas, result.resolution, result.slices
        block_data = block_light_data(blocks)
        frame_data = light_impostors.frame_data()
        shader = self._shader_for(light_impostors.depth_slices)
        if self._batch is None:   # made with the first shader the frames need: no other compiled for it
            self._batch = quad_batch(shader)
        with self._framebuffer.bind():
            self._clear_slots(atlas, result.drawn, passes)
            gpu.state.depth_test_set("NONE")
            gpu.state.blend_set("ADDITIVE_PREMULT")
            shader.bind()
            params = np.zeros((), dtype=_PARAMS)
            params["impostor_atlas"] = light_impostors.atlas.layout()
            params["prototype_count"] = light_impostors.prototype_count
            params["blocks_per_row"], params["frames_per_row"] = block_data.per_row, frame_data.per_row
            params["layer_stride"], params["slice_count"] = light_impostors.layer_stride, slices
            shader.uniform_sampler("blocks", block_data.texture)
            shader.uniform_sampler("frames", frame_data.texture)
            shader.uniform_sampler("impostors", light_impostors.texture)
            for light_index in result.drawn:
                params["light"] = light_record(result.maps[light_index])
                params["light_index"] = light_index
                block = uniform_block(params)   # kept while the draws read it: freed, it would read zeros
                shader.uniform_block("P", block)
                for pass_index in range(passes):
                    x, y = atlas.origin(light_index * passes + pass_index)
                    gpu.state.viewport_set(x, y, resolution, resolution)
                    shader.uniform_int("group_base", pass_index * MAX_COLOR_SLOTS)
                    self._batch.draw_instanced(shader, instance_start=0, instance_count=len(blocks))
            gpu.state.blend_set("NONE")

    def texture_bytes(self):
        """GPU memory of the bank textures and the packed atlas kept between calls."""
        packed = self._packed.width * self._packed.height * 16 if self._packed is not None else 0
        return sum(bank.width * bank.height * 16 for bank in self._banks) + packed

    def free(self):
        self._shaders = {}
        self._batch = self._framebuffer = self._atlas = None
        self._packed = self._packed_atlas = self._packed_framebuffer = self._pack = None
        self._banks = []
        self._bank_key = None
        self._slot_keys = {}
