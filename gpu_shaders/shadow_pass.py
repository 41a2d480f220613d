"""Cloud shadows on the scene (README "Rendering", docs/benchmarks.md "Cloud shadows"): per pixel
the cloud's transmittance toward each lit sun at the visible opaque surface, one full-screen pass.

The scene depth (scene_depth_pass.py: linear view depth per pixel) and the camera's inverse
matrices give the surface's world position; the frame's light slices (light_pass.py, read by
light_slices.glsl as the gathers do) give the optical depth from the sun down to it: 0 outside
the light map's window or before its first slice, the full optical depth where the point is
beyond the last. Output: exp(-optical depth), four suns per RGBA32F draw; 1 where no surface.

``could_be_shadowed`` is the cheap CPU test that lets a composite skip the pass and the scene's
second render: no surface pixel lies in a light map's window behind its first slice.
"""

import gpu
import numpy as np

from ..core.model import CloudError
from ..core.particles import translated_view
from ..core.rays import camera_rays, ray_t_from_view_depth, view_projection
from .gather_pass import MAX_LIGHTS, light_records
from .light_pass import LIGHT_TYPEDEF
from .scene_depth_pass import EMPTY_DEPTH
from .std140 import struct_dtype
from .textures import ATLAS_TYPEDEF, fill_view, float_texture, full_screen_shader, quad_batch, read_texture, uniform_block

SUNS_PER_DRAW = 4


def _typedefs():
    return ATLAS_TYPEDEF + LIGHT_TYPEDEF + f"""
struct ShadowParams {{
  mat4 inverse_view_projection;
  vec4 depth_row;          /* view depth = dot(depth_row, vec4(p, 1)) */
  vec2 image_size;         /* pixels */
  float light_count;
  float first_light;       /* of this draw */
  float light_slices;      /* S */
  float pad0, pad1, pad2;
  AtlasLayout bank_atlas;  /* the packed light slice groups' (light_pass.py) */
  LightRecord lights[{MAX_LIGHTS}];
}};
"""


def _setup(info):
    info.typedef_source(_typedefs())
    info.uniform_buf(0, "ShadowParams", "P")
    info.sampler(0, "FLOAT_2D", "scene_depth")
    info.sampler(1, "FLOAT_2D", "light_banks")


def _shader():
    return full_screen_shader("shadow", "shadow_out", ("atlas.glsl", "block_ray.glsl", "light_slices.glsl",
                                                       "shadow_pass.frag.glsl"), _setup)


def surface_points(depth, view):
    """((K, 3) world positions of the K surface pixels of a view depth map (H, W) of ``view``,
    (H, W) mask of those pixels (depth finite)). Each pixel centre's NDC with the NDC depth of
    its view depth, unprojected once (Blender's perspective and orthographic matrices, shifted
    or not, give clip z and w from the view z alone)."""
    depth = np.asarray(depth, dtype=float)
    seen = np.isfinite(depth)
    projection = np.asarray(view.projection_matrix, dtype=float)
    if np.any(projection[2:, :2] != 0.0):   # not a camera projection: along the camera rays
        origins, directions = camera_rays(view)
        t = ray_t_from_view_depth(view, np.where(seen, depth, np.inf))
        return (origins + np.where(seen, t, 0.0)[..., None] * directions)[seen], seen
    ys, xs = np.nonzero(seen)
    z = -depth[seen]
    ndc = np.stack([2.0 * (xs + 0.5) / view.width - 1.0, 2.0 * (ys + 0.5) / view.height - 1.0,
                    (projection[2, 2] * z + projection[2, 3]) / (projection[3, 2] * z + projection[3, 3]),
                    np.ones(len(z))], axis=-1)
    world = ndc @ np.linalg.inv(view_projection(view)).T
    return world[:, :3] / world[:, 3:4], seen


def could_be_shadowed(depth, view, light_slices, origin):
    """(L,) bool per light map of ``light_slices`` (whose world is translated by ``origin``,
    CloudRenderer.frame_light_slices): whether any surface pixel of ``depth`` (H, W view depth,
    inf where empty) lies inside its window and behind its first slice, where the cloud may
    shadow it."""
    if light_slices is None or not light_slices.maps or depth is None:
        return np.zeros(0 if light_slices is None else len(light_slices.maps), dtype=bool)
    points, _ = surface_points(depth, view)
    points = points - np.asarray(origin, dtype=float)
    result = []
    for light_map in light_slices.maps:
        local = points @ np.asarray(light_map.frame, dtype=float).T
        u0, v0, size = light_map.window
        inside = ((local[:, 0] >= u0) & (local[:, 0] <= u0 + size) & (local[:, 1] >= v0)
                  & (local[:, 1] <= v0 + size) & (local[:, 2] > light_map.depth_range[0]))
        result.append(bool(np.any(inside)))
    return np.array(result, dtype=bool)


_PARAMS = struct_dtype(_typedefs(), "ShadowParams")


def _params(local_view, light_slices):
    """The ShadowParams record of ``local_view`` (the view in the slices' recentred world) but for
    each draw's first_light."""
    params = np.zeros((), dtype=_PARAMS)
    fill_view(params, local_view)
    params["image_size"] = (local_view.width, local_view.height)
    params["light_count"], params["light_slices"] = len(light_slices.maps), light_slices.slices
    params["bank_atlas"] = light_slices.packed_atlas.layout()
    params["lights"] = light_records(light_slices.maps, light_slices)
    return params


class ShadowPass:
    """Renders the suns' transmittance at the scene's surfaces; keeps its shader and target."""

    def __init__(self):
        self._shader = self._batch = None
        self._target = self._framebuffer = None

    def _prepare(self, width, height):
        if self._shader is None:
            self._shader = _shader()
            self._batch = quad_batch(self._shader)
        if self._target is None or (self._target.width, self._target.height) != (width, height):
            self._target = gpu.types.GPUTexture((width, height), format="RGBA32F")
            self._framebuffer = gpu.types.GPUFrameBuffer(color_slots=(self._target,))

    def render(self, depth_texture, view, light_slices, origin):
        """(L, H, W) float32 transmittance toward each of the L light maps of ``light_slices``
        (in the world translated by ``origin``) at the surfaces of ``depth_texture`` (R32F view
        depth of ``view``'s size, EMPTY_DEPTH where none: 1 there)."""
        width, height = int(view.width), int(view.height)
        if (depth_texture.width, depth_texture.height) != (width, height) or depth_texture.format != "R32F":
            raise CloudError(f"scene depth texture is {depth_texture.width}x{depth_texture.height} "
                             f"{depth_texture.format}: give an R32F texture of the view's size ({width}x{height})")
        maps = light_slices.maps
        if len(maps) > MAX_LIGHTS:
            raise CloudError(f"{len(maps)} sun lights with radiance: the cloud renderer takes at most {MAX_LIGHTS}")
        if not maps:
            return np.ones((0, height, width), dtype=np.float32)
        self._prepare(width, height)
        # The slices' world: float32 arithmetic on numbers about the cloud's size (recentred).
        params = _params(translated_view(view, origin), light_slices)
        shader = self._shader
        layers = []
        state = (gpu.state.blend_get(), gpu.state.depth_test_get())
        try:
            gpu.state.depth_test_set("NONE")
            gpu.state.blend_set("NONE")
            for first in range(0, len(maps), SUNS_PER_DRAW):
                params["first_light"] = first
                block = uniform_block(params)
                with self._framebuffer.bind():
                    gpu.state.viewport_set(0, 0, width, height)
                    shader.bind()
                    shader.uniform_block("P", block)
                    shader.uniform_sampler("scene_depth", depth_texture)
                    shader.uniform_sampler("light_banks", light_slices.packed)
                    self._batch.draw(shader)
                texels = read_texture(self._target)
                layers += [texels[..., c] for c in range(min(SUNS_PER_DRAW, len(maps) - first))]
        finally:
            gpu.state.blend_set(state[0])
            gpu.state.depth_test_set(state[1])
        return np.stack(layers).astype(np.float32)

    def texture_bytes(self):
        return 0 if self._target is None else self._target.width * self._target.height * 16

    def free(self):
        self._shader = self._batch = None
        self._target = self._framebuffer = None


def depth_texture(depth):
    """An R32F texture of a view depth map (H, W), EMPTY_DEPTH where inf."""
    return float_texture(np.minimum(np.asarray(depth, dtype=np.float32), EMPTY_DEPTH)[..., None], format="R32F")
