"""Final gathering (architecture.md, Final gathering): blocks back to front, one quad each
perpendicular to the camera impostor direction, equation 1 per fragment with the light slices'
attenuation, ALPHA_PREMULT blending into an RGBA32F target.
"""

import gpu
import numpy as np

from ..core.model import OCCLUSION_MODES, CloudError, orthonormal_basis
from ..core.octaves import MAX_OCTAVES, octaves_for
from ..core.optics import profile_self_shadow_factor
from ..core.rays import near_depth, view_depths
from ..core.sorting import back_to_front
from .impostor_pass import DEPTH_SLICES
from .light_pass import LIGHT_RECORD, LIGHT_TYPEDEF, light_record, light_sides, light_slots
from .std140 import struct_dtype
from .textures import (ATLAS_TYPEDEF, NO_ATLAS, InstanceData, fill_view, float_texture, quad_batch, shader_source,
                       uniform_block)

MAX_LIGHTS = 8
BLOCK_TEXELS = 4
# Light samples per fragment along the block's visible interval (see gather_pass.frag.glsl).
GATHER_SAMPLES = 4
# The multiple-scattering octaves both gathers read (octaves.glsl): core/octaves.Octaves' fields.
OCTAVE_TYPEDEF = """
struct OctaveParams {
  float count;             /* octaves n (1: single scattering) */
  float extinction;        /* a */
  float energy;            /* b */
  float anisotropy;        /* c */
  float build_up;          /* octaves i >= 1: strength p */
  float build_up_light;    /* rate k_l on the light's optical depth */
  float build_up_behind;   /* rate k_b on the optical depth behind */
  float pad;
  float similarity;        /* octaves i >= 1: s of 1 - s albedo |g|^m */
  float similarity_power;  /* m */
  float similar_phase;     /* 1: the g' phase */
  float view_similarity;   /* s_v */
};
"""
assert MAX_OCTAVES == 4, "octaves.glsl keeps one octave per vec4 component"
_OCCLUSION_CODES = {"DEPTH_IMPOSTOR": 1, "BILLBOARD": 2}
# Widest angle between the camera impostor direction and a ray through a block drawn as a quad;
# beyond it (and near the near plane) a block is drawn over the whole screen.
_MAX_QUAD_ANGLE = np.radians(60.0)


def camera_direction(blocks, extents, view):
    """The camera impostor direction: camera position toward the centre of the blocks' bounds
    (perspective), the camera forward (orthographic, or with the camera inside the bounds'
    sphere, where the centre may lie behind it and rays would meet the impostor edge-on)."""
    if not view.is_perspective or len(blocks) == 0:
        return view.forward
    radius = np.asarray(blocks.scales, dtype=float) * extents[np.asarray(blocks.prototype_ids, dtype=np.int64)]
    centers = np.asarray(blocks.centers, dtype=float).reshape(-1, 3)
    lo = np.min(centers - radius[:, None], axis=0)
    hi = np.max(centers + radius[:, None], axis=0)
    direction = 0.5 * (lo + hi) - view.camera_position
    length = np.linalg.norm(direction)
    return direction / length if length > 0.5 * np.linalg.norm(hi - lo) else view.forward


def camera_directions(blocks, extents, view, grid=1):
    """(grid^2, 3) camera impostor directions: a grid x grid fan about ``camera_direction``
    spanning the blocks' angular extent (perspective; one direction otherwise). Each block is
    gathered with the impostor of the direction nearest to its own (block_gather_data): the
    parallax of one direction for the whole cloud is the largest error left in perspective
    (docs/accuracy.md)."""
    middle = camera_direction(blocks, extents, view)
    if grid == 1 or not view.is_perspective or len(blocks) == 0:
        return middle[None, :]
    u, v, _ = orthonormal_basis(middle)
    to_centre = np.asarray(blocks.centers, dtype=float).reshape(-1, 3) - view.camera_position
    along = to_centre @ middle
    ahead = along > 1e-9
    if not np.any(ahead):
        return middle[None, :]
    # The fan's cells split the blocks' spread of tangents (centre offsets over their depth).
    spread = np.max(np.abs(to_centre[ahead] @ np.stack([u, v], axis=1) / along[ahead, None]))
    offsets = spread * ((2.0 * np.arange(grid) + 1.0) / grid - 1.0)
    x, y = np.meshgrid(offsets, offsets)
    fan = middle + x.reshape(-1, 1) * u + y.reshape(-1, 1) * v
    return fan / np.linalg.norm(fan, axis=1, keepdims=True)


def nearest_directions(blocks, view, directions):
    """(M,) index into ``directions`` (D, 3) of the one nearest to each block's view direction
    (from the camera to its centre; the camera forward when orthographic)."""
    directions = np.asarray(directions, dtype=float).reshape(-1, 3)
    if len(directions) == 1 or not view.is_perspective:
        return np.full(len(blocks), int(np.argmax(directions @ view.forward)), dtype=np.int64)
    to_centre = np.asarray(blocks.centers, dtype=float).reshape(-1, 3) - view.camera_position
    return np.argmax(to_centre @ directions.T, axis=1)


def quad_widening(blocks, extents, view, direction):
    """(M,) factor on each block's quad half-size so it holds every pixel whose ray meets the
    block's sphere (a ray at angle theta to ``direction``, (3,) or one per block (M, 3), meets
    the centre plane within s E / cos theta of the centre); inf where that angle passes
    _MAX_QUAD_ANGLE."""
    count = len(blocks)
    if not view.is_perspective:
        return np.ones(count)
    radius = np.asarray(blocks.scales, dtype=float) * extents[np.asarray(blocks.prototype_ids, dtype=np.int64)]
    to_centre = np.asarray(blocks.centers, dtype=float).reshape(-1, 3) - view.camera_position
    distance = np.linalg.norm(to_centre, axis=1)
    inside = distance <= radius
    safe = np.where(inside, 1.0, distance)
    along = np.einsum("ij,ij->i", to_centre, np.broadcast_to(direction, to_centre.shape))
    angle = np.arccos(np.clip(along / safe, -1.0, 1.0)) + np.arcsin(np.clip(radius / safe, 0.0, 1.0))
    with np.errstate(divide="ignore"):
        return np.where(inside | (angle >= _MAX_QUAD_ANGLE), np.inf, 1.0 / np.cos(np.minimum(angle, _MAX_QUAD_ANGLE)))


def block_gather_data(blocks, extents, view, directions, self_shadowing):
    """(InstanceData in back-to-front order, instance count drawn, blocks drawn full screen).

    ``directions`` (D, 3): the camera impostors' directions (tile d P + p is prototype p along
    directions[d]); each block takes the nearest (nearest_directions).
    Records: [centre, scale], [od scale, prototype, self-shadow factor, camera impostor tile],
    [albedo, anisotropy], [view depth of the centre, full-screen flag, quad widening, one particle]. Blocks
    wholly behind the near plane are left out.
    """
    prototypes = blocks.prototypes
    mean_optical_radius = np.array([np.mean(np.asarray(p.densities, float) * np.asarray(p.radii, float))
                                    for p in prototypes])
    single = np.array([len(p.radii) == 1 for p in prototypes])
    ids = np.asarray(blocks.prototype_ids, dtype=np.int64)
    scales = np.asarray(blocks.scales, dtype=float)
    density_scales = np.asarray(blocks.density_scales, dtype=float)
    optical_radius = scales * density_scales * mean_optical_radius[ids]
    radius = scales * extents[ids]
    directions = np.asarray(directions, dtype=float).reshape(-1, 3)
    nearest = nearest_directions(blocks, view, directions)
    widening = quad_widening(blocks, extents, view, directions[nearest])
    depth = view_depths(blocks.centers, view)
    near = near_depth(view)
    order = back_to_front(blocks.centers, view)
    order = order[depth[order] + radius[order] > near]
    count = len(order)
    # The quad's corners lie sqrt(2) widening s E from the centre: one behind the near plane
    # would be clipped away with pixels that still see the block.
    full_screen = depth[order] - np.sqrt(2.0) * widening[order] * radius[order] <= near
    records = np.zeros((max(count, 1), BLOCK_TEXELS, 4))
    records[:count, 0, :3] = np.asarray(blocks.centers, dtype=float).reshape(-1, 3)[order]
    records[:count, 0, 3] = scales[order]
    records[:count, 1, 0] = (scales * density_scales)[order]
    records[:count, 1, 1] = ids[order]
    smooth = np.array([p.profile == "SMOOTH" for p in prototypes])
    records[:count, 1, 2] = profile_self_shadow_factor(optical_radius[order], smooth[ids][order]) \
        if self_shadowing else 1.0
    records[:count, 1, 3] = (nearest * len(prototypes) + ids)[order]
    records[:count, 2, :3] = np.asarray(blocks.albedo, dtype=float).reshape(-1, 3)[order]
    records[:count, 2, 3] = np.asarray(blocks.anisotropy, dtype=float)[order]
    records[:count, 3, 0] = depth[order]
    records[:count, 3, 1] = full_screen
    records[:count, 3, 2] = np.where(full_screen, 1.0, widening[order])
    records[:count, 3, 3] = single[ids][order]
    return InstanceData(records), count, int(np.count_nonzero(full_screen))


# The light uniforms both gathers' parameter blocks end with, each light at its slot
# (light_pass.light_slots: the plain lights from slot 0 up, the reversed from MAX_LIGHTS - 1 down).
LIGHT_UNIFORMS = f"""  LightRecord lights[{MAX_LIGHTS}];
  OctaveParams octaves;
  LightSide light_sides[{MAX_LIGHTS}];
  float plain_lights;      /* lights read plain */
  float reversed_lights;   /* lights read reversed */
  vec2 pad_lights;
"""


def light_records(maps, light_slices):
    """(MAX_LIGHTS,) LIGHT_RECORD: the gathers' and the shadow pass's per-light uniform records
    (LIGHT_UNIFORMS ``lights``), each at its slot (light_pass.light_slots: the reversed lights last)."""
    lights = np.zeros(MAX_LIGHTS, dtype=LIGHT_RECORD)
    for index, light_map in zip(light_slots(maps, MAX_LIGHTS), maps):
        lights[index] = light_record(light_map, light_slices.first_tile(light_map))
    return lights


def fill_lights(params, maps, light_slices, octaves):
    """Fills the LIGHT_UNIFORMS fields of a gather's ``params`` record: the light records and
    sides of the frame's light ``maps`` and the multiple-scattering ``octaves``."""
    params["lights"] = light_records(maps, light_slices)
    params["light_sides"] = light_sides(maps, MAX_LIGHTS)
    reversed_ = sum(bool(light_map.reversed) for light_map in maps)
    params["plain_lights"], params["reversed_lights"] = len(maps) - reversed_, reversed_
    for name in params["octaves"].dtype.names:
        if name != "pad":
            params["octaves"][name] = getattr(octaves, name)


def define_lights(info, reversed_lights=False, octaves_behind=False):
    """The defines both gathers' shaders take for their lights: with ``reversed_lights`` the loop
    over reversed lights (light_sides.glsl), with ``octaves_behind`` the octaves' build-up behind
    the point (octaves.glsl), each compiled only into the variant for frames that have it (the
    loop costs even when empty)."""
    info.define("MAX_LIGHTS", str(MAX_LIGHTS))
    info.define("MAX_OCTAVES", str(MAX_OCTAVES))
    if reversed_lights:
        info.define("REVERSED_LIGHTS", "1")
    if octaves_behind:
        info.define("OCTAVES_BEHIND", "1")


def lights_variant(variants, make, maps, octaves, *counts):
    """The shader variant (define_lights) a frame's lights and octaves need with the compiled-in
    ``counts`` (the depth slices, the froxels), made by ``make(reversed_lights, octaves_behind,
    *counts)`` once and kept in ``variants``."""
    key = (any(light_map.reversed for light_map in maps), bool(maps) and octaves.needs_behind, *counts)
    if key not in variants:
        variants[key] = make(*key)
    return variants[key]


def _typedefs():
    return ATLAS_TYPEDEF + OCTAVE_TYPEDEF + LIGHT_TYPEDEF + f"""
struct GatherParams {{
  mat4 view_projection;
  mat4 inverse_view_projection;
  vec4 depth_row;          /* view depth = dot(depth_row, vec4(p, 1)) */
  vec2 image_size;         /* pixels */
  float light_slices;      /* S */
  float occlusion;         /* _OCCLUSION_CODES, 0 without */
  int blocks_per_row;      /* instance_texel rows */
  int camera_frames_per_row;
  int light_frames_per_row;
  int prototype_count;
  int camera_layer_stride; /* depth slice layer strides of the impostors */
  int light_layer_stride;
  ivec2 pad_strides;
  AtlasLayout camera_atlas;
  AtlasLayout light_atlas;
  AtlasLayout bank_atlas;  /* the packed light slice groups' (light_pass.py) */
{LIGHT_UNIFORMS}}};
"""


_PARAMS = struct_dtype(_typedefs(), "GatherParams")


def _shader(reversed_lights=False, octaves_behind=False, depth_slices=DEPTH_SLICES):
    """The pass's shader for impostors of ``depth_slices`` (the other arguments: define_lights)."""
    interface = gpu.types.GPUStageInterfaceInfo("gather_interface")
    interface.flat("INT", "block_index")
    info = gpu.types.GPUShaderCreateInfo()
    info.typedef_source(_typedefs())
    info.uniform_buf(0, "GatherParams", "P")
    info.define("BLOCK_TEXELS", str(BLOCK_TEXELS))
    define_lights(info, reversed_lights, octaves_behind)
    info.define("GATHER_SAMPLES", str(GATHER_SAMPLES))
    info.define("DEPTH_SLICES", str(depth_slices))
    samplers = ["blocks", "camera_frames", "camera_impostors", "light_frames", "light_impostors", "scene_depth"]
    samplers += ["light_banks"]
    for slot, name in enumerate(samplers):
        info.sampler(slot, "FLOAT_2D", name)
    info.vertex_in(0, "VEC2", "corner")
    info.vertex_out(interface)
    info.fragment_out(0, "VEC4", "gather_out")
    info.vertex_source(shader_source("instance_fetch.glsl", "gather_pass.vert.glsl"))
    info.fragment_source(shader_source("instance_fetch.glsl", "atlas.glsl", "slices.glsl", "block_ray.glsl",
                                              "light_slices.glsl", "light_sides.glsl", "octaves.glsl",
                                              "gather_pass.frag.glsl"))
    return gpu.shader.create_from_info(info)


def _params(view, maps, light_slices, settings, occlusion, block_data, camera_impostors, light_impostors,
            camera_frames, light_frames):
    """The frame's GatherParams record."""
    params = np.zeros((), dtype=_PARAMS)
    fill_view(params, view)
    params["image_size"] = (view.width, view.height)
    params["light_slices"], params["occlusion"] = light_slices.slices if maps else 1, occlusion
    params["blocks_per_row"], params["camera_frames_per_row"] = block_data.per_row, camera_frames.per_row
    params["light_frames_per_row"] = light_frames.per_row if maps else 1
    params["prototype_count"] = camera_impostors.prototype_count
    params["camera_layer_stride"] = camera_impostors.layer_stride
    params["light_layer_stride"] = light_impostors.layer_stride if maps else 1
    params["camera_atlas"] = camera_impostors.atlas.layout()
    params["light_atlas"] = light_impostors.atlas.layout() if maps else NO_ATLAS
    params["bank_atlas"] = light_slices.packed_atlas.layout() if maps else NO_ATLAS
    fill_lights(params, maps, light_slices, octaves_for(settings))
    return params


class GatherPass:
    """Composites the blocks into an RGBA32F image; keeps its shader, batch, target and
    placeholder textures (bound where a frame has no lights or no scene depth) between calls."""

    def __init__(self):
        self._variants = {}   # lights_variant's key -> the variant
        self._batch = None
        self._target = None
        self._framebuffer = None
        self._placeholders = None

    def _prepare(self, width, height):
        if self._placeholders is None:
            self._placeholders = {
                "rgba": float_texture(np.zeros((1, 1, 4))),
                "depth": float_texture(np.full((1, 1, 1), 1e30), format="R32F"),
            }
        if self._target is None or (self._target.width, self._target.height) != (width, height):
            self._target = gpu.types.GPUTexture((width, height), format="RGBA32F")
            self._framebuffer = gpu.types.GPUFrameBuffer(color_slots=(self._target,))

    def render(self, blocks, view, camera_impostors, light_impostors, light_slices, settings, scene_depth=None):
        """The RGBA32F texture (view.width x view.height) of ``blocks``; returns
        ``(texture, counters)``. ``camera_impostors``: Impostors for one or more camera
        impostor directions (camera_directions; each block takes the nearest);
        ``light_impostors``/``light_slices``: per light (may be None with no lights); ``scene_depth``: an R32F GPUTexture of linear view depth (1e30 where empty),
        used when ``settings.object_occlusion``."""
        if settings.occlusion_mode not in OCCLUSION_MODES:
            raise CloudError(f"occlusion_mode is {settings.occlusion_mode!r}: use one of {', '.join(OCCLUSION_MODES)}")
        maps = light_slices.maps if light_slices is not None else []
        if len(maps) > MAX_LIGHTS:
            raise CloudError(f"{len(maps)} sun lights with radiance: the cloud renderer takes at most "
                             f"{MAX_LIGHTS}; turn some off or merge them")
        width, height = int(view.width), int(view.height)
        self._prepare(width, height)
        block_data, count, full_screen = block_gather_data(
            blocks, camera_impostors.extents, view, camera_impostors.directions, settings.self_shadowing)
        camera_frames = camera_impostors.frame_data()
        light_frames = light_impostors.frame_data() if maps else None
        occlusion = _OCCLUSION_CODES[settings.occlusion_mode] if (
            scene_depth is not None and settings.object_occlusion) else 0
        params = uniform_block(_params(view, maps, light_slices, settings, occlusion, block_data, camera_impostors,
                                       light_impostors, camera_frames, light_frames))
        placeholders = self._placeholders
        shader = lights_variant(self._variants, _shader, maps, octaves_for(settings), camera_impostors.depth_slices)
        if self._batch is None:   # made with the first shader the frames need: no other compiled for it
            self._batch = quad_batch(shader)
        with self._framebuffer.bind():
            gpu.state.viewport_set(0, 0, width, height)
            self._framebuffer.clear(color=(0.0, 0.0, 0.0, 0.0))
            if count:
                gpu.state.depth_test_set("NONE")
                gpu.state.depth_mask_set(False)
                gpu.state.blend_set("ALPHA_PREMULT")
                shader.bind()
                shader.uniform_block("P", params)
                shader.uniform_sampler("blocks", block_data.texture)
                shader.uniform_sampler("camera_frames", camera_frames.texture)
                shader.uniform_sampler("camera_impostors", camera_impostors.texture)
                shader.uniform_sampler("light_frames", light_frames.texture if maps else placeholders["rgba"])
                shader.uniform_sampler("light_impostors", light_impostors.texture if maps else placeholders["rgba"])
                shader.uniform_sampler("scene_depth", scene_depth if occlusion else placeholders["depth"])
                shader.uniform_sampler("light_banks", light_slices.packed if maps else placeholders["rgba"])
                self._batch.draw_instanced(shader, instance_start=0, instance_count=count)
                gpu.state.blend_set("NONE")
        return self._target, {"gather_blocks": count, "full_screen_blocks": full_screen}

    def texture_bytes(self):
        """GPU memory of the image target kept between calls."""
        return self._target.width * self._target.height * 16 if self._target is not None else 0

    def free(self):
        self._batch = self._target = self._framebuffer = None
        self._variants = {}
        self._placeholders = None
