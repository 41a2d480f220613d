"""Scene depth: opaque world triangles drawn with the camera's matrices into a linear view depth map.

The depth test runs on a DEPTH_COMPONENT32F target; the colour target (R32F) keeps the nearest
surface's linear view depth ``-(V p).z``, which is what the gather compares against. Empty pixels
hold ``EMPTY_DEPTH`` on the GPU and ``inf`` in the array handed back.
"""

from dataclasses import dataclass

import gpu
import numpy as np
from gpu_extras.batch import batch_for_shader

from ..core.rays import view_projection as view_projection_of
from .textures import read_texture, shader_source

# Far enough that no block interval reaches it, small enough to stay finite in float32 arithmetic.
EMPTY_DEPTH = 1e30


@dataclass
class SceneDepth:
    """The nearest opaque surface per pixel: ``depth`` (H, W) float32 view depth, inf where none,
    row 0 at the bottom; ``texture`` the same as an R32F GPU texture with EMPTY_DEPTH where none."""

    depth: np.ndarray
    texture: object


def _shader():
    interface = gpu.types.GPUStageInterfaceInfo("scene_depth_interface")
    interface.smooth("FLOAT", "view_depth")
    info = gpu.types.GPUShaderCreateInfo()
    info.push_constant("MAT4", "view_projection")
    info.push_constant("VEC4", "depth_row")
    info.vertex_in(0, "VEC3", "position")
    info.vertex_out(interface)
    info.fragment_out(0, "FLOAT", "depth_out")
    info.vertex_source(shader_source("scene_depth_pass.vert.glsl"))
    info.fragment_source(shader_source("scene_depth_pass.frag.glsl"))
    return gpu.shader.create_from_info(info)


def triangles_in_view(triangles, view):
    """The triangles (T, 3, 3) not entirely outside one clip plane of ``view`` (conservative)."""
    triangles = np.asarray(triangles, dtype=np.float64).reshape(-1, 3, 3)
    if len(triangles) == 0:
        return triangles
    view_projection = view_projection_of(view)
    clip = triangles @ view_projection[:3, :3].T + view_projection[:3, 3]
    clip_w = triangles @ view_projection[3, :3] + view_projection[3, 3]
    outside = np.zeros(len(triangles), dtype=bool)
    for axis in range(3):
        outside |= np.all(clip[:, :, axis] < -clip_w, axis=1)
        outside |= np.all(clip[:, :, axis] > clip_w, axis=1)
    return triangles[~outside]


class SceneDepthPass:
    """Draws world triangles into a linear view depth map; keeps its targets between frames."""

    def __init__(self):
        self._shader = None
        self._size = None
        self._color = None
        self._depth = None
        self._framebuffer = None

    def _targets(self, width, height):
        if self._size != (width, height):
            self._color = gpu.types.GPUTexture((width, height), format="R32F")
            self._depth = gpu.types.GPUTexture((width, height), format="DEPTH_COMPONENT32F")
            self._framebuffer = gpu.types.GPUFrameBuffer(color_slots=(self._color,), depth_slot=self._depth)
            self._size = (width, height)
        return self._framebuffer

    def render(self, triangles, view):
        """SceneDepth of the world ``triangles`` (T, 3, 3) seen by ``view``, or None when no
        triangle overlaps the view (the caller then renders the cloud without occlusion)."""
        visible = triangles_in_view(triangles, view)
        if len(visible) == 0:
            return None
        if self._shader is None:
            self._shader = _shader()
        width, height = int(view.width), int(view.height)
        framebuffer = self._targets(width, height)
        view_matrix = np.asarray(view.view_matrix, dtype=float)
        view_projection = view_projection_of(view)
        positions = np.ascontiguousarray(visible.reshape(-1, 3), dtype=np.float32)
        batch = batch_for_shader(self._shader, "TRIS", {"position": positions})
        with framebuffer.bind():
            gpu.state.viewport_set(0, 0, width, height)
            framebuffer.clear(color=(EMPTY_DEPTH, 0.0, 0.0, 0.0), depth=1.0)
            gpu.state.depth_test_set("LESS")
            gpu.state.depth_mask_set(True)
            gpu.state.face_culling_set("NONE")
            gpu.state.blend_set("NONE")
            self._shader.bind()
            # Flattened column-major as GLSL expects a mat4 uniform.
            self._shader.uniform_float("view_projection", view_projection.T.astype(np.float32).ravel())
            self._shader.uniform_float("depth_row", (-view_matrix[2]).astype(np.float32))
            batch.draw(self._shader)
            gpu.state.depth_test_set("NONE")
            gpu.state.depth_mask_set(False)
        depth = read_texture(self._color, channels=1)[..., 0]
        depth[depth >= EMPTY_DEPTH * 0.5] = np.inf
        return SceneDepth(depth=depth, texture=self._color)

    def free(self):
        self._shader = self._color = self._depth = self._framebuffer = None
        self._size = None
