"""Accumulation of jittered frames while the view is still (as EEVEE does): the running mean of
frames rendered with ``core.supersample.jittered_view(view, *offset)``, converging to the
pixel-averaged image; any change of the caller's key starts again.

For the viewport (viewport_draw._Accumulation, one frame per timer tick): ``offset = acc.offset(key)``,
render the cloud with ``jittered_view(view, *offset)``, ``acc.add(texture, key)``, draw
``acc.texture``; keep redrawing while ``acc.count < acc.samples``.
"""

import gpu

from ..core.supersample import jitter_offsets
from .textures import quad_batch, shader_source

# Jittered frames to converge (issue 14: 8 to 16, EEVEE's default viewport samples are 16).
DEFAULT_SAMPLES = 16


def _shader():
    info = gpu.types.GPUShaderCreateInfo()
    info.push_constant("FLOAT", "weight")   # 1 / k
    info.vertex_in(0, "VEC2", "corner")
    info.sampler(0, "FLOAT_2D", "previous")
    info.sampler(1, "FLOAT_2D", "frame")
    info.fragment_out(0, "VEC4", "color_out")
    info.vertex_source(shader_source("accumulate_pass.vert.glsl"))
    info.fragment_source(shader_source("accumulate_pass.frag.glsl"))
    return gpu.shader.create_from_info(info)


class FrameAccumulator:
    """Running mean of up to ``samples`` jittered RGBA32F frames in a ping-pong pair of targets."""

    def __init__(self, samples=DEFAULT_SAMPLES):
        self.samples = int(samples)
        self._offsets = jitter_offsets(self.samples)
        self._shader = self._batch = None
        self._targets = self._framebuffers = None
        self.key = None
        self.count = 0

    def reset(self):
        self.key, self.count = None, 0

    def offset(self, key):
        """The (dx, dy) pixel jitter of the next frame for ``key`` (the first after a change: 0, 0)."""
        if key != self.key or self.count == 0:
            return (0.0, 0.0)
        return tuple(self._offsets[(self.count - 1) % self.samples])

    @property
    def texture(self):
        """The mean so far (None before the first frame)."""
        return self._targets[(self.count - 1) % 2] if self.count else None

    def add(self, frame, key):
        """Add ``frame`` (a texture rendered at ``offset(key)``) and return the mean texture; a new
        ``key`` (view, scene or settings changed) or frame size starts a new mean."""
        size = (frame.width, frame.height)
        if self._targets is None or (self._targets[0].width, self._targets[0].height) != size:
            self._targets = [gpu.types.GPUTexture(size, format="RGBA32F") for _ in range(2)]
            self._framebuffers = [gpu.types.GPUFrameBuffer(color_slots=(t,)) for t in self._targets]
            self.count = 0
        if key != self.key:
            self.key, self.count = key, 0
        if self._shader is None:
            self._shader = _shader()
            self._batch = quad_batch(self._shader)
        target = self.count % 2
        with self._framebuffers[target].bind():
            gpu.state.viewport_set(0, 0, *size)
            gpu.state.depth_test_set("NONE")
            gpu.state.blend_set("NONE")
            self._shader.bind()
            self._shader.uniform_float("weight", 1.0 / (self.count + 1))
            self._shader.uniform_sampler("previous", self._targets[1 - target] if self.count else frame)
            self._shader.uniform_sampler("frame", frame)
            self._batch.draw(self._shader)
        self.count += 1
        return self.texture

    def free(self):
        self._shader = self._batch = self._targets = self._framebuffers = None
        self.reset()
