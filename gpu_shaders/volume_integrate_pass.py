"""VOLUME gather, part 2: the front-to-back integration of the froxels (architecture.md,
"Volume gather"), one full-screen pass.

Per pixel, slice by slice from the camera: the slice's optical depth od (volume_pass.py), the
light's optical depth at both ends of the slice's part of the ray (the light slices at those
world positions), taken linear between them and integrated exactly with the slice's view
transmittance, times the transmittance in front of the slice. The scene depth ends the last
slice at the surface. Albedo and anisotropy are the pixel's optical-depth-weighted means; HG
phase per light, or with multiple scattering the octaves' (core/octaves.py: each octave scales the
same looked-up light optical depths). The sky's delta-Eddington split (core/sky.py, ``split_sky``):
split sky lights take 1 - f with g' = g / (1 + g), and where no scene surface is behind, the
world's forward delta W f albedo x the ray's transport of its total optical depth is added.
Output: premultiplied RGBA (alpha 1 - exp(-sum od)).
"""

import gpu
import numpy as np

from ..core.model import CloudError
from ..core.octaves import SINGLE
from ..core.sky import forward_radiance
from .gather_pass import LIGHT_UNIFORMS, MAX_LIGHTS, OCTAVE_TYPEDEF, define_lights, fill_lights, lights_variant
from .light_pass import LIGHT_TYPEDEF, light_slots
from .scene_depth_pass import EMPTY_DEPTH
from .std140 import struct_dtype
from .textures import ATLAS_TYPEDEF, NO_ATLAS, fill_view, float_texture, full_screen_shader, quad_batch, uniform_block
from .volume_pass import VOLUME_SLICES


def _typedefs():
    return ATLAS_TYPEDEF + OCTAVE_TYPEDEF + LIGHT_TYPEDEF + f"""
struct IntegrateParams {{
  mat4 inverse_view_projection;
  vec4 depth_row;          /* view depth = dot(depth_row, vec4(p, 1)) */
  vec2 grid_size;          /* the slice grid's texels: the target's pixels */
  float froxel_slices;     /* K */
  float pad0;
  float froxel_near;       /* the froxels' depth range */
  float froxel_far;
  float light_slices;      /* S */
  float occlusion;         /* 1: cut at the scene depth */
  AtlasLayout bank_atlas;  /* the packed light slice groups' (light_pass.py) */
  vec3 forward_radiance;   /* the split sky's world radiance W (core/sky.py forward_radiance) */
  float grid_scale;        /* image pixels per slice-grid texel */
{LIGHT_UNIFORMS}}};
"""


def _shader(reversed_lights=False, octaves_behind=False, slices=VOLUME_SLICES):
    """The pass's shader for K = ``slices`` froxels (the other arguments: gather_pass.define_lights)."""
    def setup(info):
        _setup(info, reversed_lights, octaves_behind, slices)
    return full_screen_shader("volume_integrate", "volume_out", (
        "atlas.glsl", "block_ray.glsl", "light_slices.glsl", "light_sides.glsl", "octaves.glsl", "opacity.glsl",
        "volume_integrate_pass.frag.glsl"), setup)


def _setup(info, reversed_lights, octaves_behind, slices):
    info.typedef_source(_typedefs())
    info.uniform_buf(0, "IntegrateParams", "P")
    define_lights(info, reversed_lights, octaves_behind)
    info.define("VOLUME_SLICES", str(slices))
    info.define("FROXEL_CASES", " ".join(f"case {k}: return texelFetch(froxels{k}, pixel, 0);"
                                         for k in range(slices // 4)))
    info.define("OPEN_SCENE_DEPTH", f"{0.5 * EMPTY_DEPTH:.1e}")   # no surface behind: the world is seen
    samplers = [f"froxels{k}" for k in range(slices // 4)] + ["material", "scene_depth"]
    samplers += ["light_banks"]
    for slot, name in enumerate(samplers):
        info.sampler(slot, "FLOAT_2D", name)


_PARAMS = struct_dtype(_typedefs(), "IntegrateParams")


def _upsample_setup(info):
    info.push_constant("VEC2", "grid_size")     # the slice grid's texels
    info.push_constant("FLOAT", "grid_scale")   # image pixels per texel
    info.sampler(0, "FLOAT_2D", "grid_image")
    info.sampler(1, "FLOAT_2D", "optical_depth")


def _upsample_shader():
    return full_screen_shader("volume_upsample", "upsampled", ("opacity.glsl", "volume_upsample.frag.glsl"),
                              _upsample_setup)


def split_sky(maps, records, sides):
    """The delta-Eddington split of the sky lights (core/sky.py) into the light records and sides
    (gather_pass.light_records, light_pass.light_sides), in place: a split light's
    anisotropy_scale is its split_anisotropy_scale (the scale of g'), its side's split 1."""
    for slot, light_map in zip(light_slots(maps, MAX_LIGHTS), maps):
        if light_map.split_anisotropy_scale is not None:
            records[slot]["anisotropy_scale"] = light_map.split_anisotropy_scale
            sides[slot]["split"] = 1.0


def _params(froxels, view, maps, light_slices, occlusion, octaves):
    """The frame's IntegrateParams record."""
    params = np.zeros((), dtype=_PARAMS)
    fill_view(params, view)
    params["grid_size"], params["grid_scale"], params["froxel_slices"] = froxels.grid, froxels.grid_scale, froxels.slices
    params["froxel_near"], params["froxel_far"] = froxels.near, froxels.far
    params["light_slices"], params["occlusion"] = light_slices.slices if maps else 1, occlusion
    params["bank_atlas"] = light_slices.packed_atlas.layout() if maps else NO_ATLAS
    params["forward_radiance"] = forward_radiance(maps)
    fill_lights(params, maps, light_slices, octaves)
    split_sky(maps, params["lights"], params["light_sides"])
    return params


class VolumeIntegratePass:
    """Integrates Froxels into an RGBA32F image; keeps its shader, batch and target."""

    def __init__(self):
        self._upsample = self._batch = self._placeholders = None
        self._variants = {}   # gather_pass.lights_variant's key -> the variant
        self._target = self._framebuffer = self._grid_target = self._grid_framebuffer = None

    def _prepare(self, width, height, grid):
        if self._upsample is None:
            self._upsample = _upsample_shader()
            self._batch = quad_batch(self._upsample)   # the full-screen quad of both shaders
            self._placeholders = {"rgba": float_texture(np.zeros((1, 1, 4))),
                                  "depth": float_texture(np.full((1, 1, 1), 1e30), format="R32F")}
        if self._target is None or (self._target.width, self._target.height) != (width, height):
            self._target = gpu.types.GPUTexture((width, height), format="RGBA32F")
            self._framebuffer = gpu.types.GPUFrameBuffer(color_slots=(self._target,))
        if grid == (width, height):
            self._grid_target, self._grid_framebuffer = self._target, self._framebuffer
        elif self._grid_target in (None, self._target) or (self._grid_target.width, self._grid_target.height) != grid:
            self._grid_target = gpu.types.GPUTexture(grid, format="RGBA32F")
            self._grid_framebuffer = gpu.types.GPUFrameBuffer(color_slots=(self._grid_target,))

    def render(self, froxels, view, light_slices, scene_depth=None, octaves=SINGLE):
        """The RGBA32F texture of the integrated froxels; ``light_slices`` may be None (no lit
        sun: the image has alpha only); ``scene_depth`` the R32F texture the injection used;
        ``octaves`` the multiple scattering (core/octaves.py; SINGLE: single scattering)."""
        maps = light_slices.maps if light_slices is not None else []
        if len(maps) > MAX_LIGHTS:
            raise CloudError(f"{len(maps)} sun lights with radiance: the cloud renderer takes at most "
                             f"{MAX_LIGHTS}; turn some off or merge them")
        width, height = int(view.width), int(view.height)
        self._prepare(width, height, tuple(froxels.grid))
        for framebuffer in {id(f): f for f in (self._framebuffer, self._grid_framebuffer)}.values():
            with framebuffer.bind():
                framebuffer.clear(color=(0.0, 0.0, 0.0, 0.0))
        if froxels.empty:
            return self._target
        with self._grid_framebuffer.bind():
            gpu.state.viewport_set(0, 0, froxels.grid[0], froxels.grid[1])
            self._integrate(froxels, view, maps, light_slices, scene_depth, octaves)
        if froxels.grid_scale > 1:
            with self._framebuffer.bind():
                gpu.state.viewport_set(0, 0, width, height)
                self._upsample.bind()
                self._upsample.uniform_float("grid_size", tuple(float(n) for n in froxels.grid))
                self._upsample.uniform_float("grid_scale", float(froxels.grid_scale))
                self._upsample.uniform_sampler("grid_image", self._grid_target)
                self._upsample.uniform_sampler("optical_depth", froxels.optical_depth)
                self._batch.draw(self._upsample)
        return self._target

    def _integrate(self, froxels, view, maps, light_slices, scene_depth, octaves):
        """Draw the integration into the bound (grid-sized) framebuffer."""
        params = uniform_block(_params(froxels, view, maps, light_slices, scene_depth is not None, octaves))
        gpu.state.depth_test_set("NONE")
        gpu.state.blend_set("NONE")
        shader = lights_variant(self._variants, _shader, maps, octaves, froxels.slices)
        shader.bind()
        shader.uniform_block("P", params)
        for k in range(froxels.groups):
            shader.uniform_sampler(f"froxels{k}", froxels.textures[k])
        shader.uniform_sampler("material", froxels.textures[froxels.groups])
        shader.uniform_sampler("scene_depth", scene_depth if scene_depth is not None else self._placeholders["depth"])
        shader.uniform_sampler("light_banks", light_slices.packed if maps else self._placeholders["rgba"])
        self._batch.draw(shader)

    def texture_bytes(self):
        """GPU memory of the image (and the reduced grid's image) kept between calls."""
        targets = {id(t): t for t in (self._target, self._grid_target) if t is not None}.values()
        return sum(t.width * t.height * 16 for t in targets)

    def free(self):
        self._upsample = self._batch = self._placeholders = None
        self._variants = {}   # gather_pass.lights_variant's key -> the variant
        self._target = self._framebuffer = self._grid_target = self._grid_framebuffer = None
