"""The scripting API: the functions the operators use, for scripts and the benchmark.

    import impostor_clouds.api as clouds      # installed: bl_ext.<repo>.impostor_clouds.api
    clouds.create_cloud(bpy.data.objects["Cube"], density=4.0)
    clouds.set_render_settings(bpy.context.scene, self_shadowing=True)   # every cloud of the frame
    image, info = clouds.render_frame(bpy.context.scene, width=256, height=256)

Every function raises ``CloudError`` (a ValueError) with a message naming the problem and the
fix, and then has changed nothing. Nothing has to be called first: a function that draws starts
Blender's GPU backend itself when Blender runs in background mode (``gpu_start.py``).
"""

from dataclasses import replace
import time

import bpy
import numpy as np

from . import bake_volume as _bake_volume, budget, compositing, gpu_start, properties, scene_bridge, source_display
from .core import looks, particles
from .core.culling import ScreenRegion, block_spheres
from .core.model import CloudError, SceneSettings
from .core.supersample import check_subpixels, nearest_depth, supersampled_view
from .gpu_shaders.renderer import CloudRenderer
from .gpu_shaders.scene_depth_pass import SceneDepth

# Final renders sample each pixel axis this many times unless the scene says otherwise
# (docs/accuracy.md "Aliasing": measured on llvmpipe against the pixel-averaged continuous
# reference); the viewport keeps RenderSettings' 1.
FINAL_ANTIALIAS = SceneSettings().final_antialias

_renderer = None  # one CloudRenderer for every frame, so its GPU resources and caches are reused


def _shared_renderer():
    global _renderer
    if _renderer is None:
        _renderer = CloudRenderer()
    return _renderer


def release_gpu():
    """Free the shared renderer's GPU resources (the next render_frame makes a new one)."""
    global _renderer
    if _renderer is not None:
        _renderer.free()
        _renderer = None
    compositing.release_gpu()  # with_scene (compositing.py): the scene depth targets


def _alive(obj, what="object"):
    """``obj``, or CloudError when the Blender data behind this Python reference was deleted."""
    try:
        obj.name
    except ReferenceError:
        raise CloudError(f"the {what} was deleted: pass one that is still in the file "
                         "(for example bpy.data.objects[name])") from None
    return obj


def create_cloud(obj, source=None, allow_large=False, build=True, **settings):
    """Make ``obj`` a cloud source and return it.

    ``source``: "VOLUME" (fill the closed mesh) or "PARTICLES" (one block per particle of its
    first particle system); by default PARTICLES when the object has a particle system, else
    VOLUME. ``settings``: any ``CloudSettings`` fields, e.g. ``density=4.0`` (the frame-wide
    ones, such as ``self_shadowing``, are the scene's: ``set_render_settings``). A VOLUME cloud is
    built once here, so an open or empty mesh is reported now, not at the first render.
    A cloud over the preferred particle budget, or whose build would take longer than the time
    budget (budget.py), raises CloudError naming its counts and the setting that would fix it,
    unless ``allow_large=True``. ``build=False``
    leaves the build to the first render (Make Cloud builds it in steps, cancellably).
    """
    names = [item[0] for item in properties.SOURCES]
    _alive(obj)
    if source is None:
        source = "PARTICLES" if len(obj.particle_systems) else "VOLUME"
    if source not in names:
        raise CloudError(f"source is {source!r}: use one of {', '.join(names)}")
    if source == "PARTICLES" and len(obj.particle_systems) == 0:
        raise CloudError(f"{obj.name!r} has no particle system: add one, or use source='VOLUME' on a closed mesh")
    if source == "VOLUME" and obj.type != "MESH":
        raise CloudError(f"{obj.name!r} is a {obj.type.lower()}, not a mesh: a VOLUME cloud needs a closed mesh")
    budget.check(bpy.context.scene, bpy.context.evaluated_depsgraph_get(), [obj], allow_large=allow_large,
                 settings=properties.settings_from_object(obj).with_changes(**settings).validated(), source=source,
                 frame=False)
    group = obj.impostor_cloud
    group.to_settings().with_changes(**settings)   # a scene or unknown setting: CloudError, nothing changed
    before = {name: _plain(getattr(group, name)) for name in ("enabled", "source", *settings)}
    properties.apply_settings(obj, **settings)   # validates everything before changing anything
    group.source = source
    group.enabled = True
    if source == "VOLUME" and build:
        try:
            scene_bridge.block_set(obj, bpy.context.evaluated_depsgraph_get())
        except CloudError:
            for name, value in before.items():
                setattr(group, name, value)
            raise
    source_display.hide_source(obj)   # wire, invisible to renders (restored by remove_cloud)
    return obj


def set_render_settings(scene, **settings):
    """Set the frame-wide settings of ``scene`` that every cloud in it shares (``SceneSettings``:
    ``auto_slices``, ``slices``, ``light_resolution``, ``self_shadowing``,
    ``multiple_scattering``, ``scattering_octaves``, ``object_occlusion``, ``occlusion_mode``) and return them all as a
    ``SceneSettings``. All are validated before any is set."""
    return properties.apply_scene_settings(_alive(scene, "scene"), **settings)


def _plain(value):
    return tuple(value) if hasattr(value, "__len__") and not isinstance(value, str) else value


def remove_cloud(obj):
    """Make ``obj`` an ordinary object again: its cloud settings go back to the defaults, its
    display and ray visibility to what they were before create_cloud."""
    _alive(obj).property_unset("impostor_cloud")
    source_display.restore_source(obj)
    scene_bridge.invalidate(obj, scene_bridge.BLOCKS)


def _cloud(obj):
    if not _alive(obj).impostor_cloud.enabled:
        raise CloudError(f"{obj.name!r} is not a cloud: make it one first (create_cloud)")
    return obj


def refresh_cloud(obj, allow_large=False):
    """Rebuild cloud ``obj``'s blocks from its current mesh or particles (after editing them);
    returns the number of blocks. Over the particle budget or a build over the time budget:
    CloudError unless ``allow_large=True``."""
    budget.check(bpy.context.scene, bpy.context.evaluated_depsgraph_get(), [_cloud(obj)], allow_large=allow_large,
                 settings=obj.impostor_cloud.to_settings().validated(), frame=False)
    scene_bridge.invalidate(obj, scene_bridge.BLOCKS)
    return len(scene_bridge.block_set(obj, bpy.context.evaluated_depsgraph_get()))


def apply_look(obj, name):
    """Give cloud ``obj`` the look ``name`` (core/looks.py: "CUMULUS", "FOG_BANK", "SMOKE_PLUME",
    "WISPY"): its shading and particle settings, scaled to the cloud's block radius and particles
    per block. Only the settings that differ are set, so only what they invalidate is redone.
    Returns the names of the settings it changed. An unknown look: CloudError naming the looks,
    nothing changed."""
    group = _cloud(obj).impostor_cloud
    values = looks.look_settings(name, group.to_settings())
    changed = {key: value for key, value in values.items() if not _same(getattr(group, key), value)}
    properties.apply_settings(obj, **changed)
    return tuple(changed)


def _same(stored, value):
    """Whether a property already holds ``value`` (floats as stored, in single precision)."""
    if isinstance(value, str):
        return stored == value
    return bool(np.all(np.float32(_plain(stored)) == np.float32(value)))


def expand_particles(obj):
    """The world particles of cloud ``obj`` at the current frame: dict of ``positions (N,3)``,
    ``radii (N,)``, ``densities (N,)``, ``albedo (N,3)``, ``anisotropy (N,)`` (float64),
    N = particles_per_block x blocks."""
    return particles.expand_particles(scene_bridge.block_set(_cloud(obj), bpy.context.evaluated_depsgraph_get()))


def bake_volume(obj, folder, voxel_size, frames=None):
    """Bake cloud ``obj``'s summed particle density into OpenVDB files in ``folder``, one per
    frame (``frames``, default the current one), and add a Volume object with a matching
    Principled Volume. Returns ``(volume object, {frame: grid integral})``; see bake_volume.py."""
    scene = bpy.context.scene
    frames = [scene.frame_current] if frames is None else frames
    return _bake_volume.bake(scene, _cloud(obj), bpy.path.abspath(str(folder)), voxel_size, frames)


def _frame_inputs(scene, camera, width, height, depsgraph, depth_layer, antialias, allow_large):
    """What one frame renders, read from ``depsgraph``: dict of ``clouds``, ``view``, ``blocks``,
    ``lights``, ``settings`` and ``occluders`` (compositing.occluder_triangles, or None: not
    wanted, ``depth_layer`` None, or not in view) with ``occluders_ms``; the settings carry
    ``antialias``. Over the preferred budgets (budget.py) a CloudError, unless ``allow_large``."""
    clouds = scene_bridge.cloud_objects(scene, depsgraph.view_layer)
    if not clouds:
        raise CloudError(f"scene {scene.name!r} has no visible cloud: make an object a cloud (create_cloud)")
    view = scene_bridge.view_from_camera(scene, camera, width, height, depsgraph)
    # The estimate before any block is built, at the size the gather really draws.
    budget.check(scene, depsgraph, clouds, width * antialias, height * antialias, supersampled_view(view, antialias),
                 allow_large)
    blocks = scene_bridge.merged_block_set(clouds, depsgraph)
    settings = replace(scene_bridge.render_settings(scene, clouds), antialias=antialias)
    suns = scene_bridge.sun_lights(scene, depsgraph)
    # The suns that can cast the clouds' shadow on the scene: those with radiance (the sky lights of
    # frame_lights come after the suns and cast none).
    casting = [np.any(np.asarray(light.radiance) > 0) for light in suns]
    frame = {"clouds": clouds, "view": view, "blocks": blocks, "lights": scene_bridge.frame_lights(scene, depsgraph),
             "settings": settings, "occluders": None, "occluders_ms": 0.0,
             "shadow_suns": [name for name, cast in zip(scene_bridge.sun_light_names(depsgraph), casting) if cast]}
    if depth_layer is not None and (depth_layer or settings.object_occlusion or frame["shadow_suns"]):
        start = time.perf_counter()
        region = None
        if not depth_layer:
            spheres = block_spheres(blocks, settings.impostor_resolution)
            occlusion = ScreenRegion.of_spheres(*spheres, view) if settings.object_occlusion else None
            region = compositing.ShadowRegion(occlusion, view, *spheres,
                                              [light.direction for light, cast in zip(suns, casting) if cast])
        frame["occluders"] = compositing.occluder_triangles(depsgraph, view, clouds, region)
        frame["occluders_ms"] = (time.perf_counter() - start) * 1000.0
    return frame


def render_frame(scene, camera=None, width=None, height=None, with_scene=False, depth_layer=True, reuse=True,
                 antialias=None, allow_large=False):
    """Render every visible cloud of ``scene`` from ``camera`` (default the scene camera).

    Size: the scene's resolution times its percentage unless ``width`` and ``height`` are
    given. Returns ``(image, info)``: image ``(H, W, 4)`` float32 premultiplied linear RGBA,
    background 0, row 0 at the bottom; info ``timings`` (ms: ``blocks`` for gathering the scene
    data, then the renderer's per pass), ``counters`` (the renderer's, see
    CloudRenderer.render_texture, and ``scene_depth``: "off", "ran" or "skipped"), ``clouds``
    (names), ``blocks``, ``particles``, ``lights``, ``render_settings`` (the frame's RenderSettings:
    the scene's settings and the highest impostor quality of its clouds), ``width``, ``height``.

    ``with_scene``: the clouds over the scene rendered by its own engine (cloud sources left
    out), opaque objects occluding the clouds; only at the scene's render size. The image is
    then the composite; info adds ``cloud`` (the clouds alone), ``transmittance`` (see
    compositing.composite; None without anti-aliasing) and ``scene_depth`` ((H, W) linear view
    depth, inf where empty), and ``scene_depth``, ``scene_render``, ``composite`` timings.
    Cloud shadows: where a sun with light is blocked by a cloud, its light on the scene's
    surfaces is scaled by the cloud's transmittance there (gpu_shaders/shadow_pass.py), one more
    scene render per shadowing sun, without it (compositing.shadowed_scene); info ``shadows``
    ({sun name: (H, W) transmittance}), counters ``shadows`` ("ran", or "skipped": no surface
    can be in a shadow, or Workbench, which the suns do not light) and ``shadow_renders``,
    timings ``shadow`` (the test and the pass) and ``shadow_render``.
    ``depth_layer=False``: the scene depth is only wanted for the clouds (no EXR depth layer), so
    only objects whose bounding box can touch the clouds' screen rectangle and depth range are
    drawn, none at all when no object can ("skipped"), and those in view that can be in a cloud's
    shadow (compositing.ShadowRegion); ``info["scene_depth"]`` then holds only those.

    ``reuse=False`` recomputes every pass of the renderer (impostors, light slices) instead of
    reusing what an earlier frame left that is still valid: the full cost of a frame.

    ``antialias`` n (1 to 8; default the scene's Final Anti-Aliasing, ``final_antialias``, 2 unless
    changed): n x n samples per pixel, box-filtered, as Cycles averages over the pixel; the scene
    depth is drawn at n times the size, so object edges inside the cloud composite without a ring
    (info ``scene_depth``: the nearest of each pixel's samples).

    A frame (with the build of clouds not built yet) over the preferred particle or time budget
    raises CloudError naming the counts and the fix, unless ``allow_large=True``.
    """
    antialias = check_subpixels(scene.impostor_clouds.final_antialias if antialias is None else antialias,
                                "antialias")
    camera = scene_bridge.scene_camera(scene, None if camera is None else _alive(camera, "camera"))
    scene_width, scene_height = compositing.render_size(scene)
    width = scene_width if width is None else int(width)
    height = scene_height if height is None else int(height)
    if width < 1 or height < 1:
        raise CloudError(f"the image size is {width} x {height}: set a resolution of at least 1 x 1")
    if with_scene:
        compositing.check_scene_size(scene, width, height)
    gpu_start.ensure_gpu()   # background mode (blender -b, the bpy wheel) has no GPU until started
    start = time.perf_counter()
    if with_scene:
        # Clouds and occluders from the one depsgraph the render evaluates (render particle
        # amounts and visibility), the one Blender's own render underneath them sees too.
        frame = compositing.in_render_depsgraph(
            scene, lambda depsgraph: _frame_inputs(scene, camera, width, height, depsgraph, depth_layer, antialias,
                                             allow_large))
    else:
        frame = _frame_inputs(scene, camera, width, height, scene_bridge.evaluated_depsgraph(scene), None, antialias,
                              allow_large)
    clouds, view, blocks, lights, settings = (frame[key] for key in ("clouds", "view", "blocks", "lights", "settings"))
    bridge_ms = (time.perf_counter() - start) * 1000.0 - frame["occluders_ms"]
    depth_start = time.perf_counter()
    # Drawn at the anti-aliased size: object edges inside the cloud cut each sub-pixel.
    depth = compositing.depth_of_occluders(frame["occluders"], supersampled_view(view, antialias))
    depth_ms = (time.perf_counter() - depth_start) * 1000.0 + frame["occluders_ms"]
    renderer = _shared_renderer()
    if not reuse:
        renderer.forget()
    result = renderer.render(blocks, lights, view, settings, scene_depth=depth)
    info = {
        "timings": {"blocks": bridge_ms, **result.timings},
        "counters": {**result.counters,
                     "scene_depth": "off" if not with_scene else "ran" if depth is not None else "skipped"},
        "clouds": [obj.name for obj in clouds],
        "blocks": len(blocks),
        "particles": int(np.array([len(p.radii) for p in blocks.prototypes])[blocks.prototype_ids].sum()),
        "lights": len(lights),
        "render_settings": settings,
        "width": width,
        "height": height,
    }
    if with_scene:
        return _over_scene(scene, camera, renderer, frame, depth, result, info, depth_ms)
    return result.image, info


def _over_scene(scene, camera, renderer, frame, depth, result, info, depth_ms):
    """render_frame's ``(image, info)`` with the scene: the clouds' shadows on it, then the
    clouds composited over its render (``info`` completed in place)."""
    view, antialias = frame["view"], frame["settings"].antialias
    shadow_start = time.perf_counter()
    shadows, info["counters"]["shadows"] = compositing.sun_shadows(scene, renderer, depth, view, antialias,
                                                                   frame["shadow_suns"])
    info["timings"]["shadow"] = (time.perf_counter() - shadow_start) * 1000.0
    info["counters"]["shadow_renders"] = len(shadows)
    pixel_depth = None if depth is None else SceneDepth(nearest_depth(depth.depth, antialias), None)
    image, layers = compositing.over_scene(scene, camera, result.image, pixel_depth, frame["clouds"],
                                           transmittance=result.transmittance, shadows=shadows)
    info["timings"].update(layers.pop("timings"), scene_depth=depth_ms)
    info.update(layers, transmittance=result.transmittance,
                shadows={name: transmittance for name, transmittance in shadows})
    return image, info
