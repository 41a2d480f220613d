"""CloudRenderer (architecture.md, Renderer): impostors, light slices and final gathering for one
frame, with per-pass timings. Inputs are checked first; a bad input raises CloudError before
anything is drawn."""

from dataclasses import dataclass, field, replace
import time

import gpu
import numpy as np

from ..core.culling import block_spheres, occluded_spheres, spheres_in_frustum, subset_blocks
from ..core.model import (DEPTH_DETAILS, GATHER_MODES, MAX_LIGHT_SLICES, MIN_LIGHT_SLICES, OCCLUSION_MODES,
                          CloudError, require_depth_detail, require_int, require_light_slices)
from ..core.octaves import octaves_for
from ..core.optics import checked_lights
from ..core.particles import recentred
from ..core.rays import check_view
from ..core.sky import SKY_LIGHT_MAP_SCALE, SkyLight, light_terms, shared_slice_sets
from ..core.slice_count import AUTO_SLICES, automatic_slices
from ..core.supersample import MAX_SUBPIXELS, supersampled_depth, supersampled_view
from ..core.reuse import (CAMERA_TOLERANCE, LIGHT_TOLERANCE, directions_within, light_blocks_key,
                          light_slice_key, prototypes_key)
from .downsample_pass import DownsamplePass
from .gather_pass import MAX_LIGHTS, GatherPass, camera_directions
from .impostor_pass import ImpostorPass, check_prototypes
from .light_pass import LIGHT_OVERSAMPLE, LightPass, light_impostor_resolution
from .scene_depth_pass import EMPTY_DEPTH, SceneDepth
from .textures import float_texture, read_texture, wait_for
from .volume_integrate_pass import VolumeIntegratePass
from .volume_pass import VolumePass, antialias_grid_scale, froxel_range


@dataclass
class FrameResult:
    """``image`` (H, W, 4) float32 premultiplied RGBA, row 0 at the bottom (None from
    render_texture, which sets ``texture``: the renderer's RGBA32F target, valid until its next
    frame or free()); ``timings`` ms per pass; ``counters`` what ran. ``transmittance``, with
    anti-aliasing and a scene depth: (H, W) float32 (from render_texture an R32F texture), the
    cloud's mean transmittance over the sub-pixels where the opaque scene is, what
    compositing.composite weighs the scene's render by; None otherwise (then 1 - alpha)."""

    image: np.ndarray
    timings: dict
    counters: dict
    texture: object = field(default=None)
    transmittance: object = field(default=None)


def check_settings(settings):
    """Raise CloudError naming the first RenderSettings field out of range (``slices``: 8 to 64,
    or AUTO_SLICES for the automatic count of core/slice_count.py)."""
    if settings.slices != AUTO_SLICES:
        if isinstance(settings.slices, str):
            raise CloudError(f"slices is {settings.slices!r}: set a whole number from {MIN_LIGHT_SLICES} to "
                             f"{MAX_LIGHT_SLICES}, or {AUTO_SLICES!r}")
        require_light_slices(settings.slices)
    require_int(settings.impostor_resolution, "impostor_resolution", 8, 1024)
    require_int(settings.impostor_views, "impostor_views", 1, 4)
    require_int(settings.light_resolution, "light_resolution", 8, 1024)
    require_int(settings.antialias, "antialias", 1, MAX_SUBPIXELS)
    if settings.occlusion_mode not in OCCLUSION_MODES:
        raise CloudError(f"occlusion_mode is {settings.occlusion_mode!r}: use one of {', '.join(OCCLUSION_MODES)}")
    if settings.gather_mode not in GATHER_MODES:
        raise CloudError(f"gather_mode is {settings.gather_mode!r}: use one of {', '.join(GATHER_MODES)}")
    require_depth_detail(settings.depth_detail)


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


def _scene_depth_inputs(scene_depth, view):
    """(R32F GPUTexture for the gather or None, (H, W) float32 CPU depth or None) of a
    ``scene_depth`` argument; CloudError for a wrong size or format. An array is uploaded here."""
    if scene_depth is None:
        return None, None
    texture, depth = (scene_depth.texture, scene_depth.depth) if isinstance(scene_depth, SceneDepth) else \
        (scene_depth, None) if isinstance(scene_depth, gpu.types.GPUTexture) else (None, scene_depth)
    if texture is not None and ((texture.width, texture.height) != (view.width, view.height)
                                or texture.format != "R32F"):
        raise CloudError(f"scene depth texture is {texture.width}x{texture.height} "
                         f"{texture.format}: give an R32F texture of the view's size "
                         f"({view.width}x{view.height})")
    if depth is not None:
        depth = np.asarray(depth, dtype=np.float32)
        if depth.shape != (view.height, view.width):
            raise CloudError(f"scene depth has shape {depth.shape}: give an (H, W) = ({view.height}, {view.width}) "
                             "array of linear view depths (inf where empty)")
        if np.any(np.isnan(depth)):
            raise CloudError("scene depth contains NaN: give linear view depths, inf where there is no surface")
        if texture is None:
            texture = float_texture(np.minimum(depth, EMPTY_DEPTH)[..., None], format="R32F")
    return texture, depth


def _supersampled_scene_depth(scene_depth, view, subpixels):
    """The scene depth of ``supersampled_view(view, subpixels)``: a SceneDepth, or a GPUTexture or
    SceneDepth already of that size as given; one of the view's own size is repeated per sub-pixel."""
    if scene_depth is None:
        return None
    size = (view.width * subpixels, view.height * subpixels)
    texture = scene_depth.texture if isinstance(scene_depth, SceneDepth) else scene_depth
    if isinstance(texture, gpu.types.GPUTexture) and (texture.width, texture.height) == size:
        return scene_depth
    if isinstance(scene_depth, (SceneDepth, gpu.types.GPUTexture)):
        texture, depth = _scene_depth_inputs(scene_depth, view)   # checked at the view's size
        if depth is None:
            depth = read_texture(texture, channels=1)[..., 0]
            depth[depth >= 0.5 * EMPTY_DEPTH] = np.inf
        scene_depth = depth
    texture, depth = _scene_depth_inputs(supersampled_depth(scene_depth, view, subpixels),
                                         supersampled_view(view, subpixels))
    return SceneDepth(depth=depth, texture=texture)


def _light_map(light_set, light, reversed_):
    """The LightMap a gather reads for ``light``: its slice set's (``light_set``), with the light's
    own radiance and scales; ``reversed_``: it travels against the set's direction."""
    scale, anisotropy = light_terms(light)
    direction = -light_set.direction if reversed_ else light_set.direction
    return replace(light_set, direction=direction, radiance=np.asarray(light.radiance, dtype=float),
                   optical_depth_scale=scale, anisotropy_scale=anisotropy, reversed=bool(reversed_),
                   split_anisotropy_scale=getattr(light, "split_anisotropy_scale", None))


class _Kept:
    """An earlier frame's result of one pass and what it was made from (``key``: everything but
    the directions; ``directions`` those it was made for; ``version`` bumped per new result,
    for the passes that depend on it)."""

    def __init__(self):
        self.key = self.directions = self.value = None
        self.version = 0

    def matches(self, key, directions=(), tolerance=0.0):
        return self.value is not None and self.key == key and directions_within(self.directions, directions,
                                                                                 tolerance)

    def keep(self, key, value, directions=()):
        self.key, self.directions, self.value = key, np.array(directions, dtype=float), value
        self.version += 1


class CloudRenderer:
    """One frame = impostor pass (camera and each lit sun), light pass per lit sun, gather pass.

    Shaders, batches and targets are kept between frames (sized per resolution); ``free()``
    releases them. ``sync_timings`` waits for each pass to finish on the GPU before timing it.

    Work that a frame would repeat is reused (core/reuse.py): impostors while the direction has
    turned less than ``camera_tolerance`` / ``light_tolerance`` radians and the prototypes and
    resolution are the same, light slices (each light's set on its own: a turned sun does not
    redraw the sky's) while that light's impostors, the blocks and the quality settings are.
    ``reuse=False`` recomputes everything every frame; ``forget()`` drops what is kept once. ``culling`` leaves out of the gather the blocks outside the view frustum and,
    given a scene depth on the CPU, those wholly behind opaque surfaces (core/culling.py: the
    image is the same).
    """

    def __init__(self, sync_timings=True, reuse=True, culling=True, camera_tolerance=CAMERA_TOLERANCE,
                 light_tolerance=LIGHT_TOLERANCE, antialias_colour_grid=False):
        self.impostor_pass = ImpostorPass()
        self.light_pass = LightPass()
        self.gather_pass = GatherPass()
        self.downsample_pass = DownsamplePass()
        self.volume_pass = VolumePass()
        self.volume_integrate_pass = VolumeIntegratePass()
        self.sync_timings = sync_timings
        self.reuse = reuse
        self.culling = culling
        self.camera_tolerance = float(camera_tolerance)
        self.light_tolerance = float(light_tolerance)
        # True: anti-aliased VOLUME frames keep the centre-sampled frame's colour grid (cheaper, but
        # loses most of the anti-aliasing's gain: volume_pass.antialias_grid_scale); False (default):
        # the supersampled frame's own grid.
        self.antialias_colour_grid = bool(antialias_colour_grid)
        self._camera, self._light_impostors = _Kept(), _Kept()
        self._frame_slices, self._frame_light = None, (None, np.zeros(3))
        # False: every sky light its own slice set (the unshared baseline; bench/sky_validation.py).
        self._share_sky_slices = True
        # The sky's light maps' window scale (core.sky.SKY_LIGHT_MAP_SCALE; others: measurements).
        self._sky_map_scale = SKY_LIGHT_MAP_SCALE
        self._auto_slices = (None, 0)     # (blocks and directions key, the automatic slice count)
        # VOLUME mode's light impostor texels per light-map texel (light_pass.light_impostor_resolution);
        # None: the settings' impostor_resolution, as in PAPER mode (the measurements' baseline).
        self.light_impostor_oversample = LIGHT_OVERSAMPLE

    def frame_light_slices(self):
        """(LightSlices or None, origin (3,)) of the last frame: its light slices (one LightMap per
        lit light, in the order of the lights given; None without a lit light or a block), valid
        until the next frame or free(), in the world translated so ``origin`` is its origin
        (core.particles.recentred)."""
        return self._frame_light

    def forget(self):
        """Drop every kept result (the next frame recomputes all passes; GPU targets stay)."""
        self._camera, self._light_impostors = _Kept(), _Kept()
        self.light_pass.forget()

    def render(self, blocks, lights, view, settings, scene_depth=None):
        """FrameResult with the image read back to numpy."""
        result = self.render_texture(blocks, lights, view, settings, scene_depth)
        start = time.perf_counter()
        result.image = read_texture(result.texture)
        if result.transmittance is not None:
            result.transmittance = read_texture(result.transmittance, channels=1)[..., 0]
        result.timings["readback"] = (time.perf_counter() - start) * 1e3
        result.texture = None
        return result

    def render_texture(self, blocks, lights, view, settings, scene_depth=None):
        """FrameResult whose ``texture`` holds the image on the GPU (for the viewport); see _frame.
        ``settings.antialias`` n > 1: the frame rendered at n times the width and height (the scene
        depth too: give it at that size for sub-pixel object edges, else each pixel's is repeated)
        and box-filtered by the downsample pass; counters ``antialias`` n, timings ``downsample``."""
        check_settings(settings)
        subpixels = int(settings.antialias)
        if subpixels == 1:
            result = self._frame(blocks, lights, view, settings, scene_depth)
            result.counters["antialias"] = 1
            return result
        check_view(view)
        depth = _supersampled_scene_depth(scene_depth, view, subpixels)
        grid_scale = None
        if self.antialias_colour_grid:
            check_blocks(blocks)   # before grid_scale_for reads them
            grid_scale = antialias_grid_scale(blocks, view, self.volume_pass.grid_scale, subpixels)
        result = self._frame(blocks, lights, supersampled_view(view, subpixels), settings, depth, grid_scale)
        start = time.perf_counter()
        depth_texture = depth.texture if isinstance(depth, SceneDepth) else depth
        result.texture, transmittance = self.downsample_pass.render(result.texture, subpixels, depth_texture)
        result.transmittance = transmittance if depth is not None else None
        if self.sync_timings:
            wait_for(result.texture)
        result.timings["downsample"] = (time.perf_counter() - start) * 1e3
        result.counters["antialias"] = subpixels
        return result

    def _frame(self, blocks, lights, view, settings, scene_depth=None, grid_scale=None):
        """FrameResult of one frame at the view's own size, ``texture`` on the GPU (``grid_scale``:
        the VOLUME slice grid's, None for VolumePass's own choice).
        ``scene_depth``: None, an (H, W) array of linear view depth (inf where empty), an R32F
        GPUTexture of it (1e30 where empty) or a SceneDepth (both; only a depth on the CPU lets
        occluded blocks be culled).

        ``counters``: ``impostor`` (camera) and ``light_impostor``, ``light``: "ran", "reused"
        or "none" (no lit sun or no block); ``impostors`` rendered this frame; ``light_passes``
        draws of the light pass this frame, ``sky_light_passes`` those for the sky's slice sets
        and ``light_sets`` the sets (opposite sky lights share one: core.sky.shared_slice_sets;
        each set is drawn again only where its own inputs changed); ``skipped_lights`` suns of
        zero radiance;
        ``slices`` used (0 without a light pass); ``blocks_culled_frustum``,
        ``blocks_culled_occluded``; the gather's ``gather_blocks`` and ``full_screen_blocks``;
        ``gather_mode``, and in VOLUME mode ``volume_slices`` K, ``volume_draws`` and
        ``volume_grid_scale``. Timings: the gather's ms are the VOLUME injection and integration
        together."""
        check_blocks(blocks)
        checked = checked_lights(lights)
        check_view(view)
        check_settings(settings)
        # float32 shader arithmetic on numbers of the cloud's size, wherever it is in the world.
        blocks, view, origin = recentred(blocks, view)
        if any(np.any(radiance < 0) for _, radiance in checked):
            raise CloudError("a sun's radiance is negative: give colour times strength of at least 0")
        lit = [light for light, (_, radiance) in zip(lights, checked) if np.any(radiance > 0)]
        lit_directions = [direction for direction, radiance in checked if np.any(radiance > 0)]
        if len(lit) > MAX_LIGHTS:
            raise CloudError(f"{len(lit)} sun lights with radiance: the cloud renderer takes at most "
                             f"{MAX_LIGHTS}; turn some off or merge them")
        timings, counters = {}, {"skipped_lights": len(lights) - len(lit)}
        start = time.perf_counter()
        depth_texture, depth_map = _scene_depth_inputs(scene_depth, view)
        if scene_depth is not None:
            timings["scene_depth"] = (time.perf_counter() - start) * 1e3
        state = (gpu.state.blend_get(), gpu.state.depth_test_get(), gpu.state.depth_mask_get())
        try:
            texture = self._passes(blocks, lit, lit_directions, view, settings, depth_texture, depth_map,
                                   timings, counters, grid_scale)
            self._frame_light = (self._frame_slices if counters["light"] != "none" else None, origin)
        finally:
            gpu.state.blend_set(state[0])
            gpu.state.depth_test_set(state[1])
            gpu.state.depth_mask_set(state[2])
            gpu.state.color_mask_set(True, True, True, True)
        return FrameResult(image=None, timings=timings, counters=counters, texture=texture)

    def _impostors(self, kept, prototypes, directions, resolution, slot, tolerance, key):
        """(Impostors, "ran" or "reused"); ``key`` ends with the impostors' depth slices."""
        if self.reuse and kept.matches(key, directions, tolerance):
            return kept.value, "reused"
        kept.keep(key, self.impostor_pass.render(prototypes, directions, resolution, slot=slot,
                                                 depth_slices=key[-1]), directions)
        return kept.value, "ran"

    def _passes(self, blocks, lights, directions, view, settings, scene_depth, depth_map, timings, counters,
                grid_scale=None):
        prototypes = blocks.prototypes
        extents = np.array([p.extent for p in prototypes])
        resolution = int(settings.impostor_resolution)
        depth_slices = DEPTH_DETAILS[settings.depth_detail].depth_slices
        key = (prototypes_key(prototypes), resolution, depth_slices)

        start = time.perf_counter()
        camera, counters["impostor"] = self._impostors(self._camera, prototypes,
                                                       camera_directions(blocks, extents, view,
                                                                         settings.impostor_views), resolution,
                                                       "camera", self.camera_tolerance, key)
        # Opposite sky lights share one slice set (core/sky.py): impostors and slices per set.
        sources, sides = shared_slice_sets(lights, directions, self._share_sky_slices)
        light_resolution = self._light_impostor_resolution(blocks, extents, [lights[i] for i in sources],
                                                           [directions[i] for i in sources], settings)
        light_key = (key[0], light_resolution, depth_slices)
        light_impostors, counters["light_impostor"] = self._impostors(
            self._light_impostors, prototypes, [directions[i] for i in sources], light_resolution, "lights",
            self.light_tolerance, light_key) if lights else (None, "none")
        counters["light_impostor_resolution"] = light_resolution if lights else 0
        if self.sync_timings and "ran" in (counters["impostor"], counters["light_impostor"]):
            wait_for(camera.texture)
        timings["impostor"] = (time.perf_counter() - start) * 1e3
        counters["impostors"] = len(prototypes) * ((counters["impostor"] == "ran")
                                                   + len(sources) * (counters["light_impostor"] == "ran"))

        start = time.perf_counter()
        slices, counters["light"], counters["light_sets"] = None, "none", len(sources)
        counters["light_passes"] = counters["sky_light_passes"] = 0
        if lights and len(blocks):
            slices = self._light_slices(blocks, [lights[i] for i in sources], light_impostors, settings, light_key,
                                        counters)
            slices = replace(slices, maps=[_light_map(slices.maps[light_set], light, reversed_)
                                           for light, (light_set, reversed_) in zip(lights, sides)])
        self._frame_slices = slices
        timings["light"] = (time.perf_counter() - start) * 1e3
        counters["slices"] = slices.slices if slices is not None else 0

        start = time.perf_counter()
        seen = self._seen_blocks(blocks, view, settings, depth_map, counters)
        if settings.gather_mode == "VOLUME":
            depth_range = froxel_range(blocks, view, settings.impostor_resolution)
            texture, gather_counters = self._volume(seen, view, camera, slices, settings, scene_depth, depth_range,
                                                    grid_scale)
        else:
            texture, gather_counters = self.gather_pass.render(seen, view, camera, light_impostors, slices,
                                                               settings, scene_depth)
        counters["gather_mode"] = settings.gather_mode
        if self.sync_timings:
            wait_for(texture)
        timings["gather"] = (time.perf_counter() - start) * 1e3
        counters.update(gather_counters)
        return texture

    def _light_impostor_resolution(self, blocks, extents, lights, directions, settings):
        """The light impostors' resolution: in VOLUME mode, where only the light maps read them, what
        the light maps can use (light_pass.light_impostor_resolution, at most the settings'); in
        PAPER mode the settings', as the paper (its gather also reads a block's own share of the
        slices from them at its camera samples)."""
        resolution = int(settings.impostor_resolution)
        oversample = self.light_impostor_oversample
        if settings.gather_mode != "VOLUME" or not lights or len(blocks) == 0 or oversample is None:
            return resolution
        scales = [self._sky_map_scale if isinstance(light, SkyLight) else 1.0 for light in lights]
        return light_impostor_resolution(blocks, extents, directions, int(settings.light_resolution), scales,
                                         resolution, oversample)

    def _light_slices(self, blocks, lights, light_impostors, settings, impostors_key, counters):
        """The slice sets of ``lights`` (one per light impostor direction): each drawn again only
        where its own key (core.reuse.light_slice_key) changed; counters ``light`` ("ran" where
        any was drawn, else "reused"), ``light_passes`` and of them ``sky_light_passes``."""
        blocks_key = light_blocks_key(blocks)
        count = settings.slices
        if count == AUTO_SLICES:    # kept: a still frame does not estimate the thickness again
            # The prototypes too: the thickness is their particles' densities and radii (a cloud's
            # density changes them, not the instances).
            auto_key = (blocks_key, repr(impostors_key), np.asarray(light_impostors.directions, dtype=float).tobytes())
            if self._auto_slices[0] != auto_key:
                self._auto_slices = (auto_key, automatic_slices(blocks, light_impostors.directions))
            count = self._auto_slices[1]
        scales = [self._sky_map_scale if isinstance(light, SkyLight) else 1.0 for light in lights]
        keys = [light_slice_key(direction, impostors_key, blocks_key, count, settings.light_resolution, scale)
                for direction, scale in zip(light_impostors.directions, scales)] if self.reuse else None
        slices = self.light_pass.render(blocks, lights, light_impostors, count, settings.light_resolution, keys,
                                        scales)
        counters["light"] = "ran" if slices.drawn else "reused"
        counters["light_passes"] = len(slices.drawn) * slices.passes
        counters["sky_light_passes"] = slices.passes * sum(isinstance(lights[i], SkyLight) for i in slices.drawn)
        if self.sync_timings and slices.drawn:
            wait_for(slices.banks[0])
        return slices

    def _seen_blocks(self, blocks, view, settings, depth_map, counters):
        """The blocks the gather needs: without those outside the frustum and (with a CPU scene
        depth and object occlusion on) those wholly behind opaque surfaces."""
        counters["blocks_culled_frustum"] = counters["blocks_culled_occluded"] = 0
        if not self.culling or len(blocks) == 0:
            return blocks
        centres, radii = block_spheres(blocks, settings.impostor_resolution)
        keep = spheres_in_frustum(centres, radii, view)
        counters["blocks_culled_frustum"] = int(np.count_nonzero(~keep))
        if depth_map is not None and settings.object_occlusion and np.any(keep):
            hidden = np.zeros(len(keep), dtype=bool)
            hidden[keep] = occluded_spheres(centres[keep], radii[keep], view, depth_map)
            counters["blocks_culled_occluded"] = int(np.count_nonzero(hidden))
            keep &= ~hidden
        return blocks if np.all(keep) else subset_blocks(blocks, keep)

    def _volume(self, blocks, view, camera, slices, settings, scene_depth, depth_range, grid_scale=None):
        """(texture, counters) of the VOLUME gather: froxel injection over ``depth_range``, then
        integration. The scene depth cuts the medium (either occlusion mode) when object
        occlusion is on."""
        cut = scene_depth if settings.object_occlusion else None
        froxels, counters = self.volume_pass.render(blocks, view, camera, depth_range, cut, grid_scale,
                                                    DEPTH_DETAILS[settings.depth_detail])
        counters["volume_slices"] = froxels.slices
        return self.volume_integrate_pass.render(froxels, view, slices, cut, octaves_for(settings)), counters

    def _passes_held(self):
        return (self.impostor_pass, self.light_pass, self.gather_pass, self.downsample_pass, self.volume_pass,
                self.volume_integrate_pass)

    def texture_bytes(self):
        """GPU memory of the targets kept between frames (per-frame instance data not counted)."""
        return sum(part.texture_bytes() for part in self._passes_held())

    def free(self):
        """Release every GPU resource the renderer holds (it rebuilds them on the next frame)."""
        for part in self._passes_held():
            part.free()
        self.forget()
        self._frame_slices, self._frame_light = None, (None, np.zeros(3))
