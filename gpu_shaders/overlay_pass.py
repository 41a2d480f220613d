"""Overlay: a premultiplied RGBA texture laid over the bound framebuffer (the viewport's cloud)."""

import gpu

from .textures import quad_batch, shader_source


def _shader():
    interface = gpu.types.GPUStageInterfaceInfo("overlay_interface")
    interface.smooth("VEC2", "uv")
    info = gpu.types.GPUShaderCreateInfo()
    info.vertex_in(0, "VEC2", "corner")
    info.vertex_out(interface)
    info.sampler(0, "FLOAT_2D", "image")
    info.fragment_out(0, "VEC4", "color")
    info.vertex_source(shader_source("overlay_pass.vert.glsl"))
    info.fragment_source(shader_source("overlay_pass.frag.glsl"))
    return gpu.shader.create_from_info(info)


class OverlayPass:
    """Keeps its shader and quad between draws."""

    def __init__(self):
        self._shader = None
        self._batch = None

    def draw(self, texture):
        """Blend ``texture`` (premultiplied) over the whole bound viewport, no depth test."""
        if self._shader is None:
            self._shader = _shader()
            self._batch = quad_batch(self._shader)
        gpu.state.depth_test_set("NONE")
        gpu.state.depth_mask_set(False)
        gpu.state.blend_set("ALPHA_PREMULT")
        self._shader.bind()
        self._shader.uniform_sampler("image", texture)
        self._batch.draw(self._shader)
        gpu.state.blend_set("NONE")
