"""Downsample: the box filter of a supersampled gather (core/supersample.py, RenderSettings.antialias).

Each output pixel is the mean of its n x n block of the supersampled RGBA32F image; beside it an R32F
``transmittance``: the cloud's mean transmittance over the sub-pixels where the scene depth has an
opaque surface. An object edge crossing the pixel is then seen through the cloud that is in front
of it, not through the cloud beside it (compositing.composite: no dark or light ring).
"""

import gpu
import numpy as np

from .scene_depth_pass import EMPTY_DEPTH
from .textures import float_texture, quad_batch, shader_source


def _shader():
    info = gpu.types.GPUShaderCreateInfo()
    info.define("EMPTY_DEPTH", f"{EMPTY_DEPTH:.1e}")
    # FLOATs: INT push constants beside the two samplers read back wrong here (llvmpipe, bpy 5.3.1).
    info.push_constant("FLOAT", "subpixels")         # n
    info.push_constant("FLOAT", "has_scene_depth")   # 1 with a scene depth
    info.vertex_in(0, "VEC2", "corner")
    info.sampler(0, "FLOAT_2D", "image")
    info.sampler(1, "FLOAT_2D", "scene_depth")
    info.fragment_out(0, "VEC4", "color_out")
    info.fragment_out(1, "FLOAT", "transmittance_out")
    info.vertex_source(shader_source("downsample_pass.vert.glsl"))
    info.fragment_source(shader_source("downsample_pass.frag.glsl"))
    return gpu.shader.create_from_info(info)


class DownsamplePass:
    """Keeps its shader, quad and low-resolution targets between frames."""

    def __init__(self):
        self._shader = self._batch = self._placeholder = None
        self._size = None
        self._color = self._transmittance = self._framebuffer = None

    def _prepare(self, width, height):
        if self._shader is None:
            self._shader = _shader()
            self._batch = quad_batch(self._shader)
            self._placeholder = float_texture(np.full((1, 1, 1), EMPTY_DEPTH), format="R32F")
        if self._size != (width, height):
            self._color = gpu.types.GPUTexture((width, height), format="RGBA32F")
            self._transmittance = gpu.types.GPUTexture((width, height), format="R32F")
            self._framebuffer = gpu.types.GPUFrameBuffer(color_slots=(self._color, self._transmittance))
            self._size = (width, height)

    def render(self, image, subpixels, scene_depth=None):
        """(RGBA32F mean image, R32F transmittance) textures of ``image`` (a texture of n times the
        size, n = ``subpixels``); ``scene_depth``: the R32F depth of the supersampled view or None."""
        width, height = image.width // subpixels, image.height // subpixels
        self._prepare(width, height)
        with self._framebuffer.bind():
            gpu.state.viewport_set(0, 0, width, height)
            gpu.state.depth_test_set("NONE")
            gpu.state.depth_mask_set(False)
            gpu.state.blend_set("NONE")
            self._shader.bind()
            self._shader.uniform_float("subpixels", float(subpixels))
            self._shader.uniform_float("has_scene_depth", float(scene_depth is not None))
            self._shader.uniform_sampler("image", image)
            self._shader.uniform_sampler("scene_depth", scene_depth if scene_depth is not None else self._placeholder)
            self._batch.draw(self._shader)
        return self._color, self._transmittance

    def texture_bytes(self):
        return self._size[0] * self._size[1] * 20 if self._size else 0

    def free(self):
        self.__init__()
