"""The scripting API: the functions the operators use, for scripts and the benchmark.

    import impostor_clouds.api as clouds      # installed: bl_ext.<repo>.impostor_clouds.api
    clouds.create_cloud(bpy.data.objects["Cube"], density=4.0)
    image, info = clouds.render_frame(bpy.context.scene, width=256, height=256)

Every function raises ``CloudError`` (a ValueError) with a message naming the problem and the
fix, and then has changed nothing.
"""

import time

import bpy
import numpy as np

from . import budget, compositing, properties, scene_bridge
from .core import particles
from .core.culling import ScreenRegion, block_spheres
from .core.model import CloudError
from .gpu_shaders.renderer import CloudRenderer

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
    VOLUME. ``settings``: any ``CloudSettings`` fields, e.g. ``density=4.0``. A VOLUME cloud is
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
    return obj


def _plain(value):
    return tuple(value) if hasattr(value, "__len__") and not isinstance(value, str) else value


def remove_cloud(obj):
    """Make ``obj`` an ordinary object again: its cloud settings go back to the defaults."""
    _alive(obj).property_unset("impostor_cloud")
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


def expand_particles(obj):
    """The world particles of cloud ``obj`` at the current frame: dict of ``positions (N,3)``,
    ``radii (N,)``, ``densities (N,)``, ``albedo (N,3)``, ``anisotropy (N,)`` (float64),
    N = particles_per_block x blocks."""
    return particles.expand_particles(scene_bridge.block_set(_cloud(obj), bpy.context.evaluated_depsgraph_get()))


def render_frame(scene, camera=None, width=None, height=None, with_scene=False, depth_layer=True, reuse=True,
                 allow_large=False):
    """Render every visible cloud of ``scene`` from ``camera`` (default the scene camera).

    Size: the scene's resolution times its percentage unless ``width`` and ``height`` are
    given. Returns ``(image, info)``: image ``(H, W, 4)`` float32 premultiplied linear RGBA,
    background 0, row 0 at the bottom; info ``timings`` (ms: ``blocks`` for gathering the scene
    data, then the renderer's per pass), ``counters`` (the renderer's, see
    CloudRenderer.render_texture, and ``scene_depth``: "off", "ran" or "skipped"), ``clouds``
    (names), ``blocks``, ``particles``, ``lights``, ``width``, ``height``.

    ``with_scene``: the clouds over the scene rendered by its own engine (cloud sources left
    out), opaque objects occluding the clouds; only at the scene's render size. The image is
    then the composite; info adds ``cloud`` (the clouds alone) and ``scene_depth`` ((H, W)
    linear view depth, inf where empty), and ``scene_depth``, ``scene_render``, ``composite`` timings.
    ``depth_layer=False``: the scene depth is only wanted for the clouds (no EXR depth layer), so
    only objects whose bounding box can touch the clouds' screen rectangle and depth range are
    drawn, none at all when no object can ("skipped"); ``info["scene_depth"]`` then holds only those.

    ``reuse=False`` recomputes every pass of the renderer (impostors, light slices) instead of
    reusing what an earlier frame left that is still valid: the full cost of a frame.

    A frame (with the build of clouds not built yet) over the preferred particle or time budget
    raises CloudError naming the counts and the fix, unless ``allow_large=True``.
    """
    camera = scene.camera if camera is None else _alive(camera, "camera")
    if camera is None:
        raise CloudError(f"scene {scene.name!r} has no camera: add one and make it the active camera")
    percent = scene.render.resolution_percentage / 100.0
    width = round(scene.render.resolution_x * percent) if width is None else int(width)
    height = round(scene.render.resolution_y * percent) if height is None else int(height)
    if width < 1 or height < 1:
        raise CloudError(f"the image size is {width} x {height}: set a resolution of at least 1 x 1")
    if with_scene:
        compositing.check_scene_size(scene, width, height)
    start = time.perf_counter()
    depsgraph = scene_bridge.evaluated_depsgraph(scene)
    clouds = scene_bridge.cloud_objects(scene, depsgraph.view_layer)
    if not clouds:
        raise CloudError(f"scene {scene.name!r} has no visible cloud: make an object a cloud (create_cloud)")
    view = scene_bridge.view_from_camera(scene, camera, width, height, depsgraph)
    budget.check(scene, depsgraph, clouds, width, height, view, allow_large)
    blocks = scene_bridge.merged_block_set(clouds, depsgraph)
    lights = scene_bridge.sun_lights(scene, depsgraph)
    settings = scene_bridge.render_settings(scene, clouds)
    bridge_ms = (time.perf_counter() - start) * 1000.0
    # with_scene (compositing.py): scene depth for object occlusion, Blender's own render underneath.
    depth, depth_ms = None, 0.0
    if with_scene and (depth_layer or settings.object_occlusion):
        depth_start = time.perf_counter()
        region = None if depth_layer else ScreenRegion.of_spheres(*block_spheres(blocks, settings.impostor_resolution), view)
        depth = compositing.scene_depth(scene, view, clouds, region)
        depth_ms = (time.perf_counter() - depth_start) * 1000.0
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
        "width": width,
        "height": height,
    }
    if with_scene:
        image, layers = compositing.over_scene(scene, camera, result.image, depth, clouds)
        info["timings"].update(layers.pop("timings"), scene_depth=depth_ms)
        info.update(layers)
        return image, info
    return result.image, info
