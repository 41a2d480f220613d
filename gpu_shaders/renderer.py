"""CloudRenderer (architecture.md, Renderer): impostors, light slices and final gathering for one
frame, with per-pass timings. Inputs are checked first; a bad input raises CloudError before
anything is drawn."""

from dataclasses import dataclass, field
import time

import gpu
import numpy as np

from ..core.model import OCCLUSION_MODES, CloudError, _require_int
from ..core.rays import check_view
from ..core.reference_discrete import checked_lights
from .gather_pass import MAX_LIGHTS, GatherPass, camera_direction
from .impostor_pass import ImpostorPass, check_prototypes
from .light_pass import LightPass
from .textures import float_texture, read_texture, wait_for

# What the gather pass takes for "no surface" (finite: it goes through float arithmetic).
EMPTY_DEPTH = 1e30


@dataclass
class FrameResult:
    """``image`` (H, W, 4) float32 premultiplied RGBA, row 0 at the bottom (None from
    render_texture, which sets ``texture``: the renderer's RGBA32F target, valid until its next
    frame or free()); ``timings`` ms per pass; ``counters`` what ran."""

    image: np.ndarray
    timings: dict
    counters: dict
    texture: object = field(default=None)


def check_settings(settings):
    """Raise CloudError naming the first RenderSettings field out of range."""
    _require_int(settings.slices, "slices", 1, 64)
    _require_int(settings.impostor_resolution, "impostor_resolution", 8, 1024)
    _require_int(settings.light_resolution, "light_resolution", 8, 1024)
    if settings.occlusion_mode not in OCCLUSION_MODES:
        raise CloudError(f"occlusion_mode is {settings.occlusion_mode!r}: use one of {', '.join(OCCLUSION_MODES)}")


def check_blocks(blocks):
    """Raise CloudError unless ``blocks`` is a consistent BlockSet with finite values."""
    check_prototypes(blocks.prototypes)
    centers = np.asarray(blocks.centers, dtype=float)
    count = len(centers)
    if centers.shape != (count, 3) or not np.all(np.isfinite(centers)):
        raise CloudError("block centres must be a finite (M, 3) array: check the source mesh or particle positions")
    columns = {"scales": (count,), "prototype_ids": (count,), "density_scales": (count,),
               "albedo": (count, 3), "anisotropy": (count,)}
    for name, shape in columns.items():
        values = np.asarray(getattr(blocks, name), dtype=float)
        if values.shape != shape or not np.all(np.isfinite(values)):
            raise CloudError(f"blocks.{name} has shape {values.shape}, expected {shape} of finite values: "
                             "build the BlockSet with core.particles")
    if np.any(np.asarray(blocks.scales, dtype=float) <= 0):
        raise CloudError("block scales must be positive: check the object scale and block_radius")
    ids = np.asarray(blocks.prototype_ids)
    if count and (np.any(ids < 0) or np.any(ids >= len(blocks.prototypes)) or np.any(ids != np.round(ids))):
        raise CloudError(f"prototype ids must be whole numbers from 0 to {len(blocks.prototypes) - 1}")
    if np.any(np.asarray(blocks.density_scales, dtype=float) < 0):
        raise CloudError("block density scales must not be negative: check the density settings")
    if np.any(np.abs(np.asarray(blocks.anisotropy, dtype=float)) >= 1):
        raise CloudError("block anisotropy must lie strictly between -1 and 1: check the cloud settings")


def _scene_depth_texture(scene_depth, view):
    if isinstance(scene_depth, gpu.types.GPUTexture):
        if (scene_depth.width, scene_depth.height) != (view.width, view.height) or scene_depth.format != "R32F":
            raise CloudError(f"scene depth texture is {scene_depth.width}x{scene_depth.height} "
                             f"{scene_depth.format}: give an R32F texture of the view's size "
                             f"({view.width}x{view.height})")
        return scene_depth
    depth = np.asarray(scene_depth, dtype=np.float32)
    if depth.shape != (view.height, view.width):
        raise CloudError(f"scene depth has shape {depth.shape}: give an (H, W) = ({view.height}, {view.width}) "
                         "array of linear view depths (inf where empty)")
    if np.any(np.isnan(depth)):
        raise CloudError("scene depth contains NaN: give linear view depths, inf where there is no surface")
    return float_texture(np.minimum(depth, EMPTY_DEPTH)[..., None], format="R32F")


class CloudRenderer:
    """One frame = impostor pass (camera and each lit sun), light pass per lit sun, gather pass.

    Shaders, batches and targets are kept between frames (sized per resolution); ``free()``
    releases them. ``sync_timings`` waits for each pass to finish on the GPU before timing it.
    """

    def __init__(self, sync_timings=True):
        self.impostor_pass = ImpostorPass()
        self.light_pass = LightPass()
        self.gather_pass = GatherPass()
        self.sync_timings = sync_timings

    def render(self, blocks, lights, view, settings, scene_depth=None):
        """FrameResult with the image read back to numpy."""
        result = self.render_texture(blocks, lights, view, settings, scene_depth)
        start = time.perf_counter()
        result.image = read_texture(result.texture)
        result.timings["readback"] = (time.perf_counter() - start) * 1e3
        result.texture = None
        return result

    def render_texture(self, blocks, lights, view, settings, scene_depth=None):
        """FrameResult whose ``texture`` holds the image on the GPU (for the viewport).
        ``scene_depth``: None, an (H, W) array of linear view depth (inf where empty) or an R32F
        GPUTexture of it (1e30 where empty)."""
        check_blocks(blocks)
        checked = checked_lights(lights)
        check_view(view)
        check_settings(settings)
        if any(np.any(radiance < 0) for _, radiance in checked):
            raise CloudError("a sun's radiance is negative: give colour times strength of at least 0")
        lit = [light for light, (_, radiance) in zip(lights, checked) if np.any(radiance > 0)]
        lit_directions = [direction for direction, radiance in checked if np.any(radiance > 0)]
        if len(lit) > MAX_LIGHTS:
            raise CloudError(f"{len(lit)} sun lights with radiance: the cloud renderer takes at most "
                             f"{MAX_LIGHTS}; turn some off or merge them")
        timings, counters = {}, {"skipped_lights": len(lights) - len(lit)}
        state = (gpu.state.blend_get(), gpu.state.depth_test_get(), gpu.state.depth_mask_get())
        try:
            depth_texture = None
            if scene_depth is not None:
                start = time.perf_counter()
                depth_texture = _scene_depth_texture(scene_depth, view)
                timings["scene_depth"] = (time.perf_counter() - start) * 1e3
            texture = self._passes(blocks, lit, lit_directions, view, settings, depth_texture, timings, counters)
        finally:
            gpu.state.blend_set(state[0])
            gpu.state.depth_test_set(state[1])
            gpu.state.depth_mask_set(state[2])
            gpu.state.color_mask_set(True, True, True, True)
        return FrameResult(image=None, timings=timings, counters=counters, texture=texture)

    def _passes(self, blocks, lights, directions, view, settings, scene_depth, timings, counters):
        prototypes = blocks.prototypes
        extents = np.array([p.extent for p in prototypes])
        resolution = int(settings.impostor_resolution)

        start = time.perf_counter()
        camera = self.impostor_pass.render(prototypes, [camera_direction(blocks, extents, view)], resolution,
                                           slot="camera")
        light_impostors = self.impostor_pass.render(prototypes, directions, resolution, slot="lights") \
            if lights else None
        if self.sync_timings:
            wait_for(camera.texture)
        timings["impostor"] = (time.perf_counter() - start) * 1e3
        counters["impostors"] = len(prototypes) * (1 + len(lights))

        start = time.perf_counter()
        slices = None
        if lights and len(blocks):
            slices = self.light_pass.render(blocks, lights, light_impostors, settings.slices,
                                            settings.light_resolution)
            if self.sync_timings:
                wait_for(slices.banks[0])
        timings["light"] = (time.perf_counter() - start) * 1e3
        counters["light_passes"] = len(lights) * (slices.passes if slices else 0)

        start = time.perf_counter()
        texture, gather_counters = self.gather_pass.render(blocks, view, camera, light_impostors, slices,
                                                           settings, scene_depth)
        if self.sync_timings:
            wait_for(texture)
        timings["gather"] = (time.perf_counter() - start) * 1e3
        counters.update(gather_counters)
        return texture

    def texture_bytes(self):
        """GPU memory of the targets kept between frames (per-frame instance data not counted)."""
        return self.impostor_pass.texture_bytes() + self.light_pass.texture_bytes() + self.gather_pass.texture_bytes()

    def free(self):
        """Release every GPU resource the renderer holds (it rebuilds them on the next frame)."""
        self.impostor_pass.free()
        self.light_pass.free()
        self.gather_pass.free()
