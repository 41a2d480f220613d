"""Clouds over Blender's own render: the scene image, the composite, and the image files.

The scene is rendered by the engine the user chose, with the cloud sources hidden; the cloud is
laid over it in premultiplied linear light, ``final = cloud + (1 - cloud alpha) * scene``.
PNG output goes through Blender's own colour management (a float image saved with the scene's
view transform, look, exposure, gamma, curves and dither); EXR output is linear, with the
composite, the cloud alone and the scene depth as separate layers. Every file is written to a
temporary name in its folder first and then renamed, so a killed render leaves no partial file.
"""

from contextlib import contextmanager
from dataclasses import replace
import os
import tempfile
import time

import bpy
import numpy as np

from .bundled import bundled_module
from .core.culling import frustum_planes
from .core.model import CloudError, orthonormal_basis
from .core.particles import translated_view
from .core.supersample import box_downsample, nearest_depth, supersampled_view
from .gpu_shaders.scene_depth_pass import SceneDepthPass
from .gpu_shaders.shadow_pass import ShadowPass, could_be_shadowed, depth_texture
from .scene_bridge import evaluated_depsgraph, scene_camera
from .scene_depth import opaque_triangles

# EXR layers beside the default (unnamed) composite RGBA.
EXR_CLOUD_LAYER = "cloud"
EXR_DEPTH_CHANNEL = "depth.Z"

_depth_pass = None  # one SceneDepthPass for every frame, so its targets are reused
_shadow_pass = None  # one ShadowPass for every frame (cloud shadows on the scene)
# A sun whose transmittance stays above this at every surface pixel casts no shadow worth a
# second render of the scene (1e-4 of its light: below an 8-bit step).
UNSHADOWED = 1.0 - 1e-4


def oiio():
    """OpenImageIO as bundled with Blender (on sys.path inside Blender, not in the bpy wheel)."""
    return bundled_module("OpenImageIO")


def remove_stale_partials(path):
    """Remove the temporary files ``atomic_output`` left for ``path`` in processes that were
    killed (their process id is gone); a live writer's file stays."""
    folder, name = os.path.split(os.path.abspath(path))
    prefix = f".{os.path.splitext(name)[0]}.partial-"
    for entry in os.listdir(folder) if os.path.isdir(folder) else ():
        if not entry.startswith(prefix):
            continue
        pid = entry[len(prefix):].split(".")[0]
        if pid.isdigit() and not _process_alive(int(pid)):
            os.remove(os.path.join(folder, entry))


def _process_alive(pid):
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


@contextmanager
def atomic_output(path):
    """Yield a temporary path in ``path``'s folder; on success it replaces ``path`` in one step."""
    folder, name = os.path.split(os.path.abspath(path))
    stem, extension = os.path.splitext(name)
    # The extension stays last: writers choose the format by it.
    temporary = os.path.join(folder, f".{stem}.partial-{os.getpid()}{extension}")
    try:
        yield temporary
        os.replace(temporary, path)
    finally:
        if os.path.exists(temporary):
            os.remove(temporary)


@contextmanager
def _temporarily(owner, **values):
    """Set RNA attributes of ``owner`` for the duration of the block, then restore them."""
    saved = {name: getattr(owner, name) for name in values}
    try:
        for name, value in values.items():
            setattr(owner, name, value)
        yield
    finally:
        # In the given order: an enum's items may depend on one before it (file_format on
        # media_type, color_depth on file_format).
        for name, value in saved.items():
            setattr(owner, name, value)


def _still_image(settings, **values):
    """Image settings for one still file, whatever the scene's output is (5.0 sorts formats by media type)."""
    media = {"media_type": "IMAGE"} if hasattr(settings, "media_type") else {}
    return _temporarily(settings, **media, **values)


def _exr_settings(scene):
    # Scene linear whatever the output's colour override; lossless.
    return _still_image(scene.render.image_settings, file_format="OPEN_EXR", color_mode="RGBA", color_depth="32",
                        exr_codec="ZIP", color_management="FOLLOW_SCENE")


def _png_settings(scene):
    return _still_image(scene.render.image_settings, file_format="PNG", color_mode="RGBA", color_depth="8")


def read_image(path):
    """(H, W, C) float32 pixels of an image file, row 0 at the bottom (GL order)."""
    buffer = oiio().ImageBuf(path)
    if buffer.has_error:
        raise CloudError(f"cannot read {path}: {buffer.geterror()}")
    return np.ascontiguousarray(np.asarray(buffer.get_pixels(oiio().FLOAT))[::-1], dtype=np.float32)


# Set while Blender's own render is running (native_render.py): the scene image is Blender's
# render itself and no second render may start, so ``render_scene`` gives a transparent image
# and ``render_triangles`` reads the evaluated depsgraph instead of rendering.
_inside_render = False
# Set while this module renders the scene itself: the native-render handlers leave it alone.
internal_render = False


@contextmanager
def inside_blenders_render():
    """The cloud layer computed during one of Blender's renders (see ``_inside_render``)."""
    global _inside_render
    _inside_render = True
    try:
        yield
    finally:
        _inside_render = False


def _own_render(scene):
    global internal_render
    internal_render = True
    try:
        bpy.ops.render.render(write_still=False, scene=scene.name)
    finally:
        internal_render = False


def read_render_result(scene):
    """Blender's Render Result as (H, W, 4) float32 premultiplied linear RGBA, row 0 at the bottom."""
    result = bpy.data.images["Render Result"]
    descriptor, path = tempfile.mkstemp(suffix=".exr")
    os.close(descriptor)
    try:
        with _exr_settings(scene):
            result.save_render(path, scene=scene)
        return read_image(path)
    finally:
        os.remove(path)


def render_scene(scene, hidden=(), camera=None):
    """The scene rendered by its own engine at its render size from ``camera`` (default the
    scene camera): (H, W, 4) float32 premultiplied linear RGBA, row 0 at the bottom. ``hidden``
    objects (the cloud sources) stay out of it."""
    if _inside_render:
        width, height = render_size(scene)
        return np.zeros((height, width, 4), dtype=np.float32)
    camera = scene_camera(scene, camera)
    hidden = [obj for obj in hidden if not obj.hide_render]
    try:
        for obj in hidden:
            obj.hide_render = True
        with _temporarily(scene, camera=camera):
            _own_render(scene)
    finally:
        for obj in hidden:
            obj.hide_render = False
    return read_render_result(scene)


class _RenderEvaluation(bpy.types.RenderEngine):
    """Renders nothing: it receives the scene as Blender's render evaluates it (render
    subdivision levels and particle amounts, render visibility) and runs one job on it."""

    # Measured: a 33-character id here was not taken as the render engine (another engine rendered, 130 s).
    bl_idname = "IMPOSTOR_CLOUDS_RENDER_GEOMETRY"
    bl_label = "Impostor Clouds scene evaluation"
    job = None
    outcome = None  # ("done", result) or ("error", exception), set by render()

    def render(self, depsgraph):
        cls = type(self)
        try:
            cls.outcome = ("done", cls.job(depsgraph))
        except Exception as error:  # noqa: BLE001 - raised again by in_render_depsgraph, outside Blender's loop
            cls.outcome = ("error", error)
        self.end_result(self.begin_result(0, 0, 1, 1))


def in_render_depsgraph(scene, job):
    """``job(depsgraph)`` run on ``scene`` as its render evaluates it (the active view layer),
    its result returned and its exception raised here; the depsgraph lives only during the job.
    Inside Blender's own render (native_render.py) no second render may start: the job runs on
    the evaluated depsgraph instead."""
    if _inside_render:
        return job(evaluated_depsgraph(scene))
    engine = _RenderEvaluation
    # Registered only for the call, so it never shows among the user's render engines.
    bpy.utils.register_class(engine)
    try:
        engine.job, engine.outcome = job, None
        with _temporarily(scene.render, engine=engine.bl_idname, use_single_layer=True):
            _own_render(scene)
        if engine.outcome is None:
            raise CloudError(f"scene {scene.name!r} rendered no view layer: enable its active view layer for rendering")
        kind, value = engine.outcome
        if kind == "error":
            raise value
        return value
    finally:
        engine.job = engine.outcome = None
        bpy.utils.unregister_class(engine)


def render_triangles(scene, exclude=(), region=None, origin=None):
    """(T, 3, 3) world triangles of what the scene's render shows (its active view layer),
    without the ``exclude`` objects and what they instance, and (given a ScreenRegion) without
    the objects whose bounding box cannot touch ``region``; relative to ``origin`` where given."""
    return in_render_depsgraph(scene, lambda depsgraph: opaque_triangles(depsgraph, exclude=exclude, region=region,
                                                                         origin=origin))


def occluder_triangles(depsgraph, view, clouds, region=None):
    """The triangles ``depth_of_occluders`` draws: what ``depsgraph`` shows but the ``clouds``
    (given ``region``, only what may touch it; None when the clouds are not in view at all),
    about the camera, where float32 keeps the precision of the visible scene wherever it is."""
    if region is not None and region.rectangle is None:
        return None
    return opaque_triangles(depsgraph, exclude=clouds, region=region, origin=view.camera_position)


def depth_of_occluders(triangles, view):
    """SceneDepth of ``occluder_triangles``, or None when there are none in view (view depths do
    not change under the translation to the camera)."""
    global _depth_pass
    if triangles is None:
        return None
    if _depth_pass is None:
        _depth_pass = SceneDepthPass()
    return _depth_pass.render(triangles, translated_view(view, view.camera_position))


def scene_depth(scene, view, clouds, region=None):
    """SceneDepth of everything the scene's render shows except the ``clouds``, or None when no
    opaque object overlaps the view. Given ``region`` (a ScreenRegion: where the clouds can be
    seen), only the objects whose bounding box may touch it, and None at once when the clouds
    are not in view at all. (api.render_frame takes the clouds and these triangles from one
    render depsgraph instead: in_render_depsgraph with occluder_triangles.)"""
    if region is not None and region.rectangle is None:
        return None
    triangles = in_render_depsgraph(scene, lambda depsgraph: occluder_triangles(depsgraph, view, clouds, region))
    return depth_of_occluders(triangles, view)


class ShadowRegion:
    """What a composite's scene depth must hold: the objects that may hide the clouds
    (``occlusion``, a ScreenRegion, or None for none) and, for cloud shadows, every object in
    view that may lie in a sun's shadow of the clouds: inside the prism the block spheres
    (``centres``, ``radii``) sweep along the sun, from their light-side bound on (what
    light_pass.light_map_bounds encloses). Used as a ScreenRegion by scene_depth.opaque_triangles."""

    def __init__(self, occlusion, view, centres, radii, directions):
        self.occlusion = occlusion
        self.planes = frustum_planes(view)
        centres, radii = np.asarray(centres, dtype=float).reshape(-1, 3), np.asarray(radii, dtype=float)
        self.prisms = []
        for direction in directions if len(centres) else ():
            frame = np.array(orthonormal_basis(direction))
            local = centres @ frame.T
            self.prisms.append((frame, (local - radii[:, None]).min(axis=0), (local + radii[:, None]).max(axis=0)))
        # Not None while anything can matter (occluder_triangles then draws what overlaps_boxes keeps).
        self.rectangle = (0, 0, view.width - 1, view.height - 1) if self.prisms else \
            None if occlusion is None else occlusion.rectangle

    def overlaps_boxes(self, corners):
        """(K,) bool: each box (K, C, 3 world corners) may hide the clouds or take their shadow in view."""
        corners = np.asarray(corners, dtype=float).reshape(len(corners), -1, 3)
        hit = np.zeros(len(corners), dtype=bool)
        if self.occlusion is not None and self.occlusion.rectangle is not None:
            hit |= self.occlusion.overlaps_boxes(corners)
        # In view unless wholly outside one frustum plane (conservative).
        side = corners @ self.planes[:, :3].T + self.planes[:, 3]
        in_view = ~np.any(np.all(side < 0.0, axis=1), axis=1)
        for frame, lo, hi in self.prisms:
            local = corners @ frame.T
            hit |= (in_view & np.all(local[..., :2].max(axis=1) >= lo[:2], axis=1)
                    & np.all(local[..., :2].min(axis=1) <= hi[:2], axis=1) & (local[..., 2].max(axis=1) > lo[2]))
        return hit


def sun_shadows(scene, renderer, depth, view, subpixels, sun_names):
    """The cloud shadows on ``scene`` of the frame ``renderer`` just rendered: ``(shadows,
    state)``, shadows a list of (sun name, (H, W) float32 transmittance at the surface, the mean
    over each pixel's surface sub-pixels, 1 where none) for each lit sun (``sun_names``, in the
    order of the frame's lights with radiance) that shadows a visible surface; state "ran" or
    "skipped" (no surface can be in a shadow: the cheap test of shadow_pass.could_be_shadowed,
    no pass drawn; or a Workbench scene, which the suns do not light). ``depth``: the frame's
    SceneDepth at ``subpixels`` times ``view``'s size, or None."""
    global _shadow_pass
    slices, origin = renderer.frame_light_slices()
    if depth is None or slices is None or scene.render.engine == "BLENDER_WORKBENCH":
        # Workbench lights by its studio light or matcap, never by the scene's suns.
        return [], "skipped"
    # The lit suns' maps come first (each map's bank tiles follow from its index, so the prefix
    # stands alone); the sky lights' maps after them cast no shadow: neither tested nor drawn.
    slices = replace(slices, maps=slices.maps[:len(sun_names)])
    fine = supersampled_view(view, subpixels)
    # Tested at the pixels' nearest surfaces (subpixels^2 times cheaper than every sub-pixel's;
    # a surface seen only in sub-pixels behind another's edge is not tested).
    candidates = could_be_shadowed(nearest_depth(depth.depth, subpixels), view, slices, origin)
    if not np.any(candidates):
        return [], "skipped"
    if _shadow_pass is None:
        _shadow_pass = ShadowPass()
    texture = depth.texture if depth.texture is not None else depth_texture(depth.depth)
    transmittance = _shadow_pass.render(texture, fine, slices, origin)
    surface = np.isfinite(depth.depth).astype(np.float32)
    covered = box_downsample(surface, subpixels)
    shadows = []
    for name, candidate, fine_t in zip(sun_names, candidates, transmittance):
        pixel_t = np.where(covered > 0, box_downsample(fine_t * surface, subpixels) / np.maximum(covered, 1e-30), 1.0)
        if candidate and pixel_t.min() < UNSHADOWED:
            shadows.append((name, np.clip(pixel_t, 0.0, 1.0).astype(np.float32)))
    return shadows, "ran"


def without_suns(scene, lit, shadows, clouds, camera=None):
    """``lit`` (the scene's render without the ``clouds``) with the cloud ``shadows``
    (sun_shadows): one more render of the scene per shadowing sun, without it, then
    shadowed_scene."""
    unlit = [render_scene(scene, hidden=[*clouds, bpy.data.objects[name]], camera=camera) for name, _ in shadows]
    return shadowed_scene(lit, unlit, shadows)


def shadowed_scene(lit, unlit_by_sun, shadows):
    """The scene's render ``lit`` (H, W, 4) with each shadowing sun's direct light scaled by its
    transmittance: lit + sum over suns of (T - 1) (lit - the render without that sun). Linear
    light makes this exact per sun; alpha is the same in every render and stays."""
    image = np.array(lit, dtype=np.float32, copy=True)
    for (name, transmittance), unlit in zip(shadows, unlit_by_sun):
        image[..., :3] += (transmittance - 1.0)[..., None] * (lit[..., :3] - unlit[..., :3])
    image[..., :3] = np.maximum(image[..., :3], 0.0)   # render noise in several suns' differences
    return image


def release_gpu():
    """Free the scene depth and shadow passes' GPU targets (the next frame makes new ones)."""
    global _depth_pass, _shadow_pass
    if _depth_pass is not None:
        _depth_pass.free()
        _depth_pass = None
    if _shadow_pass is not None:
        _shadow_pass.free()
        _shadow_pass = None


def render_size(scene):
    """(width, height) in pixels of the scene's render (resolution times percentage)."""
    # Blender truncates (BKE_render_resolution: x * percentage / 100 in integers): 135 at 50 % is 67.
    percent = scene.render.resolution_percentage
    return scene.render.resolution_x * percent // 100, scene.render.resolution_y * percent // 100


def check_scene_size(scene, width, height):
    """Raise CloudError unless ``width`` x ``height`` is the scene's render size."""
    if (width, height) != render_size(scene):
        raise CloudError(f"the image is {width} x {height} but the scene renders at "
                         f"{' x '.join(map(str, render_size(scene)))}: to composite over the scene, "
                         "leave width and height out (or set the scene's resolution)")


def over_scene(scene, camera, cloud, depth, clouds, transmittance=None, shadows=()):
    """The cloud image over the scene's own render: (composite, layers) with layers ``cloud``,
    ``scene_depth`` ((H, W), inf where empty) and ``timings`` (ms: ``scene_render``,
    ``shadow_render``, ``composite``); ``transmittance``: see composite. ``shadows`` (sun_shadows):
    the scene is rendered once more per shadowing sun, without it, for shadowed_scene."""
    start = time.perf_counter()
    background = render_scene(scene, hidden=clouds, camera=camera)
    rendered = time.perf_counter()
    if shadows and not _inside_render:   # inside, native_render.py renders them after Blender's render
        background = without_suns(scene, background, shadows, clouds, camera)
    shadowed = time.perf_counter()
    image = composite(cloud, background, transmittance)
    done = time.perf_counter()
    height, width = cloud.shape[:2]
    return image, {
        "cloud": cloud,
        "scene_depth": depth.depth if depth is not None else np.full((height, width), np.inf, dtype=np.float32),
        "timings": {"scene_render": (rendered - start) * 1e3, "shadow_render": (shadowed - rendered) * 1e3,
                    "composite": (done - shadowed) * 1e3},
    }


def composite(cloud, scene_image, transmittance=None):
    """Premultiplied ``cloud`` (H, W, 4) over ``scene_image`` (H, W, 4): cloud + (1 - alpha) * scene.

    ``transmittance`` (H, W), from an anti-aliased frame (FrameResult.transmittance): the cloud's
    transmittance over the part of each pixel where the opaque scene is. Where the scene's render
    leaves the pixel partly empty (film transparent at an object's edge) it weighs the scene
    instead of 1 - alpha: the object is seen through the cloud in front of it, not beside it."""
    cloud = np.asarray(cloud, dtype=np.float32)
    scene_image = np.asarray(scene_image, dtype=np.float32)
    if cloud.shape != scene_image.shape:
        raise CloudError(f"the cloud image is {cloud.shape[1]}x{cloud.shape[0]} but the scene render is "
                         f"{scene_image.shape[1]}x{scene_image.shape[0]}: render both at the scene's resolution")
    weight = 1.0 - cloud[..., 3]
    if transmittance is not None:
        # At most what the cloud leaves of the pixel, over the scene's coverage: the scene render's
        # own pixel filter need not cover the cloud's sub-pixels (a wider filter at an object's
        # edge), and the scene seen through the cloud cannot fill more than the cloud leaves. It
        # binds only there; the composite's alpha stays within 1.
        room = weight / np.maximum(scene_image[..., 3], np.float32(1e-12))
        seen = np.minimum(np.asarray(transmittance, dtype=np.float32), room)
        weight = np.where(scene_image[..., 3] < 1.0, seen, weight)
    return cloud + weight[..., None] * scene_image


def write_png(path, image, scene):
    """8-bit display-referred PNG of the premultiplied linear ``image`` (H, W, 4), colour-managed
    exactly as Blender saves a render of ``scene`` (view transform, look, exposure, dither)."""
    height, width = image.shape[:2]
    buffer = bpy.data.images.new("impostor_clouds_output", width, height, alpha=True, float_buffer=True)
    try:
        # Float image buffers hold premultiplied linear pixels, bottom row first, as ours do.
        buffer.pixels.foreach_set(np.ascontiguousarray(image, dtype=np.float32).ravel())
        with atomic_output(path) as temporary, _png_settings(scene):
            buffer.save_render(temporary, scene=scene)
    finally:
        bpy.data.images.remove(buffer)


def write_exr(path, composite_image, cloud, depth):
    """Linear float EXR: composite RGBA, cloud RGBA (layer ``cloud``) and scene depth (``depth.Z``,
    view depth, inf where no surface)."""
    io = oiio()
    height, width = composite_image.shape[:2]
    names = ["R", "G", "B", "A"] + [f"{EXR_CLOUD_LAYER}.{c}" for c in "RGBA"] + [EXR_DEPTH_CHANNEL]
    pixels = np.concatenate([composite_image, cloud, np.asarray(depth, dtype=np.float32)[..., None]], axis=2)
    spec = io.ImageSpec(width, height, len(names), io.FLOAT)
    spec.channelnames = tuple(names)
    spec.alpha_channel = 3
    spec.attribute("compression", "zip")
    # EXR rows run top-down.
    pixels = np.ascontiguousarray(pixels[::-1], dtype=np.float32)
    with atomic_output(path) as temporary:
        output = io.ImageOutput.create(temporary)
        if output is None or not output.open(temporary, spec) or not output.write_image(pixels):
            raise CloudError(f"cannot write {path}: {io.geterror()}")
        output.close()


def read_exr_layers(path):
    """The layers ``write_exr`` wrote: dict with ``composite`` and ``cloud`` (H, W, 4) and
    ``depth`` (H, W), row 0 at the bottom."""
    io = oiio()
    buffer = io.ImageBuf(path)
    names = list(buffer.spec().channelnames)
    pixels = read_image(path)

    def channels(wanted):
        return pixels[..., [names.index(name) for name in wanted]]

    return {
        "composite": channels(["R", "G", "B", "A"]),
        "cloud": channels([f"{EXR_CLOUD_LAYER}.{c}" for c in "RGBA"]),
        "depth": channels([EXR_DEPTH_CHANNEL])[..., 0],
    }
