"""Depth impostors (architecture.md, Impostors): per prototype and world direction, an RGBA32F
image of the block's optical depth, front and back depth and coverage over [-E, E]^2.

Draws of the prototype's particles as instanced quads, each fragment the analytic chord of its
sphere at the texel centre in the prototype's particle profile (constant, or the smooth cubic of
core/optics.py), all by additive float blending (order independent): the optical depth, the
depth slices, and the front and back depths as smooth minimum and maximum (sums of
exponentials, DEPTH_SHARPNESS: Blender's gpu has no MIN/MAX blend, and the two depth-tested draws
this replaces cost twice the additive one). Every impostor of a call is a tile of one atlas
texture, and one instanced draw covers them all, each instance a particle in one tile, into
1 + depth_slices / 4 accumulation targets of the main tiles' layout (MRT), copied then into the
atlas's regions (the first resolved to depths by impostor_resolve.frag.glsl).

Depth slices (beyond the contract's texel, measured in docs/accuracy.md): ``depth_slices`` depths
across [-E, E] along the direction (DEPTH_SLICES, or the frame's core.model.DEPTH_DETAILS), each
holding the optical depth in front of it (additive, four to a tile). They give the block's real density profile along each texel's line where the contract
assumes it uniform over [front, back]; the gather places its light samples by it and the light
pass and gather take a block's own shadow from it. Layer l (1..depth_slices / 4) of tile t is
atlas tile ``t + l * layer_stride``: the atlas is 1 + depth_slices / 4 copies of the main tiles'
layout stacked in rows (layer_stride the tiles of one copy, its last row padded).
"""

from dataclasses import dataclass

import gpu
import numpy as np

from ..core.model import DEPTH_DETAILS, PARTICLE_PROFILES, CloudError, orthonormal_basis
from ..core.optics import SMOOTH_PEAK
from .textures import (ATLAS_TYPEDEF, MAX_COLOR_SLOTS, Atlas, InstanceData, TexelCopy, atlas_constants, quad_batch,
                       read_texture, shader_source)

# The smooth minimum's sharpness S: front = -ln(sum exp(-S z / E)) E / S (E the tile's extent),
# so |z| / E <= 1 and every sum stays below exp(S) n (float holds n up to 5e10 at S = 64). It lies
# at most ln(n) E / S in front of the nearest of n fragments (n at one depth; 0.011 E for two),
# exact for one (a flat block's particle). See docs/accuracy.md "Impostors' front and back".
DEPTH_SHARPNESS = 64.0
# Depth slices per impostor (a multiple of 4): the default detail's. The FINE detail's 16 halve
# the knot spacing (docs/accuracy.md "Depth detail"; 8 against 4 measured there too).
DEPTH_SLICES = DEPTH_DETAILS["STANDARD"].depth_slices
# The additive draw's targets: the optical depth and the layers (at most Blender's 6 colour slots).
MAX_DEPTH_SLICES = 4 * (MAX_COLOR_SLOTS - 1)
assert all(d.depth_slices % 4 == 0 and d.depth_slices <= MAX_DEPTH_SLICES for d in DEPTH_DETAILS.values())


def impostor_frame(prototype, direction):
    """World axes (u, v, d) of ``prototype``'s impostor for the world ``direction``: the local
    frame ``orthonormal_basis(R^T d)`` turned back to world by R (so the third axis is ``direction``)."""
    rotation = np.asarray(prototype.rotation, dtype=float)
    local = orthonormal_basis(rotation.T @ np.asarray(direction, dtype=float))
    return tuple(rotation @ axis for axis in local)


@dataclass
class Impostors:
    """Impostors of every prototype for a few directions, as tiles of one RGBA32F atlas texture.

    Tile ``d * prototype_count + p`` is prototype p seen along ``directions[d]``; its depth
    slice layer l (1..depth_slices / 4) is tile ``tile + l * layer_stride``. ``frames`` (D, P, 3, 3)
    the world (u, v, d) axes of each; ``extents`` (P,) the local extents E; ``depth_slices`` the
    knots of each texel's depth profile (the shaders that read them compile it in).
    """

    texture: object
    atlas: Atlas
    directions: np.ndarray
    frames: np.ndarray
    extents: np.ndarray
    resolution: int
    layer_stride: int
    depth_slices: int = DEPTH_SLICES

    @property
    def prototype_count(self):
        return len(self.extents)

    def tile(self, direction_index, prototype_index):
        return int(direction_index) * self.prototype_count + int(prototype_index)

    def frame_data(self):
        """InstanceData of (D * P) records [u.xyz, E], [v.xyz, 0] in tile order, for shaders
        that map world offsets into an impostor."""
        count = len(self.directions) * self.prototype_count
        records = np.zeros((count, 2, 4))
        records[:, 0, :3] = self.frames[:, :, 0].reshape(count, 3)
        records[:, 1, :3] = self.frames[:, :, 1].reshape(count, 3)
        records[:, 0, 3] = np.tile(self.extents, len(self.directions))
        return InstanceData(records)

    def read(self, direction_index, prototype_index):
        """(R, R, 4) float32 (od, front, back, covered) of one impostor, row 0 at v = -E."""
        return self.atlas.crop(read_texture(self.texture), self.tile(direction_index, prototype_index))

    def read_slices(self, direction_index, prototype_index):
        """(R, R, depth_slices) float32: the optical depth in front of local depth
        ``E (-1 + 2k / depth_slices)`` at index k - 1, row 0 at v = -E."""
        texels = read_texture(self.texture)
        tile = self.tile(direction_index, prototype_index)
        return np.concatenate([self.atlas.crop(texels, tile + layer * self.layer_stride)
                               for layer in range(1, self.depth_slices // 4 + 1)], axis=-1)


def check_depth_slices(depth_slices):
    """``depth_slices`` as an int; CloudError unless a multiple of 4 from 4 to MAX_DEPTH_SLICES."""
    if isinstance(depth_slices, bool) or int(depth_slices) != depth_slices \
            or not 4 <= depth_slices <= MAX_DEPTH_SLICES or depth_slices % 4:
        raise CloudError(f"impostor depth slices is {depth_slices}: give a multiple of 4 from 4 to "
                         f"{MAX_DEPTH_SLICES}")
    return int(depth_slices)


def _shader(depth_slices):
    """The impostor shader: one additive draw of the optical depth, the front and back depths'
    exponential sums and every depth slice layer, one target each."""
    interface = gpu.types.GPUStageInterfaceInfo("impostor_interface")
    interface.smooth("VEC2", "disc_offset")
    interface.flat("FLOAT", "particle_depth")
    interface.flat("FLOAT", "particle_radius")
    interface.flat("FLOAT", "particle_density")
    interface.flat("FLOAT", "particle_smooth")
    interface.flat("FLOAT", "extent")
    interface.flat("VEC4", "tile_rect")
    info = gpu.types.GPUShaderCreateInfo()
    info.typedef_source(ATLAS_TYPEDEF)
    atlas_constants(info, "atlas")
    info.push_constant("INT", "per_row")
    info.define("DEPTH_SLICES", str(depth_slices))
    info.define("DEPTH_SHARPNESS", repr(DEPTH_SHARPNESS))
    info.define("SMOOTH_PEAK", repr(float(SMOOTH_PEAK)))
    info.sampler(0, "FLOAT_2D", "particles")
    info.vertex_in(0, "VEC2", "corner")
    info.vertex_out(interface)
    info.fragment_out(0, "VEC4", "impostor_out")
    for layer in range(depth_slices // 4):
        info.fragment_out(1 + layer, "VEC4", f"layer{layer}_out")
    info.define("WRITE_LAYERS", " ".join(f"layer{layer}_out = slice_group_depth({layer}, front, half_chord);"
                                         for layer in range(depth_slices // 4)))
    info.vertex_source(shader_source("instance_fetch.glsl", "impostor_pass.vert.glsl"))
    info.fragment_source(shader_source("atlas.glsl", "slices.glsl", "impostor_pass.frag.glsl"))
    return gpu.shader.create_from_info(info)


def _tile_particles(prototypes, frames, extents):
    """InstanceData of every (tile, particle) pair in tile order: [u, v, d, radius] (the local
    particle in the tile's impostor axes), [density, smooth, tile, E]. One draw then covers every
    tile: about 10 % faster than a draw per tile on llvmpipe (docs/architecture.md "Impostors")."""
    records = []
    for d_index in range(frames.shape[0]):
        for p_index, prototype in enumerate(prototypes):
            # The particles are local: the tile's world axes turned into the prototype's frame.
            local = np.asarray(prototype.rotation, dtype=float).T @ np.asarray(frames[d_index, p_index]).T
            positions = np.asarray(prototype.positions, dtype=float).reshape(-1, 3)
            record = np.zeros((len(positions), 2, 4))
            record[:, 0, :3] = positions @ local
            record[:, 0, 3] = np.asarray(prototype.radii, dtype=float).reshape(-1)
            record[:, 1, 0] = np.asarray(prototype.densities, dtype=float).reshape(-1)
            record[:, 1, 1:] = float(prototype.profile == "SMOOTH"), d_index * len(prototypes) + p_index, \
                extents[p_index]
            records.append(record)
    return InstanceData(np.concatenate(records))


def check_prototypes(prototypes):
    """Raise CloudError unless every prototype has finite particles of positive radius. Rotated
    copies share their particle arrays (make_prototypes), which are checked once: the renderer
    and both impostor calls check every frame (16 prototypes checked one by one took 2.2 ms a
    call)."""
    if len(prototypes) == 0:
        raise CloudError("no prototypes given: build them with core.particles.make_prototypes(settings)")
    checked = set()
    for index, prototype in enumerate(prototypes):
        arrays = (prototype.positions, prototype.radii, prototype.densities)
        if tuple(map(id, arrays)) not in checked:
            _check_particles(index, *(np.asarray(a, dtype=float) for a in arrays))
            checked.add(tuple(map(id, arrays)))
        rotation = np.asarray(prototype.rotation, dtype=float)
        if rotation.shape != (3, 3) or not np.max(np.abs(rotation @ rotation.T - np.eye(3))) <= 1e-4:
            raise CloudError(f"prototype {index} rotation is not a 3x3 rotation matrix: give an orthonormal one")
        if prototype.profile not in PARTICLE_PROFILES:
            raise CloudError(f"prototype {index} profile is {prototype.profile!r}: use one of "
                             f"{', '.join(PARTICLE_PROFILES)}")


def _check_particles(index, positions, radii, densities):
    if positions.ndim != 2 or positions.shape[1] != 3 or len(positions) == 0 \
            or radii.shape != (len(positions),) or densities.shape != (len(positions),):
        raise CloudError(f"prototype {index} has positions {positions.shape}, radii {radii.shape}, "
                         f"densities {densities.shape}: give (b, 3), (b,), (b,) with b >= 1")
    if not (np.all(np.isfinite(positions)) and np.all(np.isfinite(radii) & (radii > 0))
            and np.all(np.isfinite(densities) & (densities >= 0))):
        raise CloudError(f"prototype {index} has non-finite particles, radii <= 0 or negative "
                         "densities: rebuild it with make_prototypes")


class ImpostorPass:
    """Renders Impostors; keeps its shaders, quad batch and atlas targets (per slot name)."""

    def __init__(self):
        self._shaders = {}    # depth slices -> the impostor shader
        self._batch = None
        self._copy = self._resolve = None
        # slot -> (key, atlas texture, its framebuffer, accumulation targets, their framebuffer)
        self._targets = {}

    def _prepare(self, depth_slices):
        if depth_slices not in self._shaders:
            self._shaders[depth_slices] = _shader(depth_slices)
        if self._batch is None:
            self._batch = quad_batch(self._shaders[depth_slices])
            self._copy = TexelCopy()
            self._resolve = TexelCopy(("instance_fetch.glsl", "impostor_resolve.frag.glsl"),
                                      (("INT", "per_row"), ("INT", "columns"), ("INT", "tile_texels"),
                                       ("FLOAT", "sharpness")),
                                      ("extents",))

    def _target(self, slot, atlas, layout, depth_slices):
        """(atlas texture, its framebuffer, the accumulation textures, their framebuffer). The
        textures are kept: a framebuffer does not hold its attachments alive."""
        key = (atlas.tile, atlas.count, layout.count, depth_slices)
        if slot not in self._targets or self._targets[slot][0] != key:
            texture = atlas.texture()
            framebuffer = gpu.types.GPUFrameBuffer(color_slots=(texture,))
            layers = tuple(layout.texture() for _ in range(1 + depth_slices // 4))
            self._targets[slot] = (key, texture, framebuffer, layers,
                                   gpu.types.GPUFrameBuffer(color_slots=layers))
        return self._targets[slot][1:]

    def render(self, prototypes, directions, resolution, slot="camera", depth_slices=DEPTH_SLICES):
        """Impostors of ``prototypes`` for the world ``directions`` (D, 3) at ``resolution``^2,
        with ``depth_slices`` knots of depth profile a texel.

        ``slot`` names the target kept for the next call (one per use, e.g. camera and lights):
        the Impostors returned stay valid until the next call for the same slot.
        """
        check_prototypes(prototypes)
        directions = np.asarray(directions, dtype=float).reshape(-1, 3)
        lengths = np.linalg.norm(directions, axis=1)
        if len(directions) == 0 or not np.all(np.isfinite(lengths) & (lengths > 0)):
            raise CloudError("impostor directions must be finite non-zero 3-vectors: check the lights and camera")
        directions = directions / lengths[:, None]
        resolution = int(resolution)
        if not 8 <= resolution <= 1024:
            raise CloudError(f"impostor resolution is {resolution}: set a whole number from 8 to 1024")
        depth_slices = check_depth_slices(depth_slices)
        # The main tiles' layout; the atlas stacks 1 + depth_slices / 4 copies of it in rows.
        layout = Atlas(resolution, len(directions) * len(prototypes))
        stride = layout.columns * layout.rows
        atlas = Atlas(resolution, (1 + depth_slices // 4) * stride, columns=layout.columns)
        self._prepare(depth_slices)
        texture, framebuffer, layers, layer_framebuffer = self._target(slot, atlas, layout, depth_slices)
        frames = np.array([[impostor_frame(p, d) for p in prototypes] for d in directions])
        extents = np.array([p.extent for p in prototypes])
        data = _tile_particles(prototypes, frames, extents)
        tile_extents = InstanceData(np.tile(extents, len(directions))[:, None, None] * np.ones((1, 1, 4)))
        with layer_framebuffer.bind():
            layer_framebuffer.clear(color=(0.0, 0.0, 0.0, 0.0))
            gpu.state.blend_set("ADDITIVE_PREMULT")
            self._draw(self._shaders[depth_slices], layout, data)
            gpu.state.blend_set("NONE")
        with framebuffer.bind():
            # The main tiles resolved to (od, front, back, coverage), the layers copied into their
            # regions: every texel of the atlas is written.
            self._resolve.copy(layers[0], (0, 0), (0, 0), layout.size, extents=tile_extents.texture,
                               per_row=tile_extents.per_row, columns=layout.columns, tile_texels=layout.tile,
                               sharpness=DEPTH_SHARPNESS)
            for layer, source in enumerate(layers[1:], start=1):
                self._copy.copy(source, (0, 0), (0, layer * layout.size[1]), layout.size)
        return Impostors(texture=texture, atlas=atlas, directions=directions, frames=frames, extents=extents,
                         resolution=resolution, layer_stride=stride, depth_slices=depth_slices)

    def _draw(self, shader, atlas, data):
        """One instanced draw of every (tile, particle) quad of ``data`` over ``atlas``'s tiles."""
        gpu.state.viewport_set(0, 0, *atlas.size)
        gpu.state.depth_test_set("NONE")
        shader.bind()
        atlas.set_constants(shader, "atlas")
        shader.uniform_int("per_row", data.per_row)
        shader.uniform_sampler("particles", data.texture)
        self._batch.draw_instanced(shader, instance_start=0, instance_count=data.count)

    def texture_bytes(self):
        """GPU memory of the targets kept between calls (atlases and the accumulation targets)."""
        return sum(texture.width * texture.height * 16 + sum(layer.width * layer.height * 16 for layer in layers)
                   for _, texture, _, layers, _ in self._targets.values())

    def free(self):
        self._shaders, self._batch, self._copy, self._resolve = {}, None, None, None
        self._targets = {}
