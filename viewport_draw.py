"""The clouds in the 3D viewport: rendered with the region's own view and projection, softly
occluded by the other objects of the view, and laid over it as one premultiplied quad.

``draw_clouds`` is the whole path and needs no viewport: it draws into whatever framebuffer is
bound (a region's in ``draw_callback``, a GPUOffScreen in tests). The scene depth is drawn from
the evaluated objects without the cloud sources (``occluder_depth``), not read from the
framebuffer, where a cloud's own source would hide it. Each view keeps its own renderer and last image; the image is
re-rendered only when its key (view, projection, size, settings and scene generations, frame)
changes, otherwise the quad is drawn again from the kept texture; the renderer itself then
reuses the impostors and light slices that are still valid. The depth is drawn only when
an object's bounding box can touch the clouds' screen rectangle and depth range.
"""

from collections import OrderedDict
import traceback

import bpy
import gpu
import numpy as np

from . import scene_bridge
from .core.culling import ScreenRegion, block_spheres
from .core.model import CloudError, View
from .gpu_shaders.overlay_pass import OverlayPass
from .gpu_shaders.renderer import CloudRenderer
from .gpu_shaders.scene_depth_pass import SceneDepthPass
from .scene_depth import opaque_triangles, touches_region
from .ui.preferences import impostor_cache_size

# Rendered too, with every engine (Workbench, EEVEE, Cycles): the occluders' depth is drawn by
# ``occluder_depth``, not read from what the engine left in the framebuffer.
SHADINGS = {"SOLID", "MATERIAL", "RENDERED"}

# What the Statistics panel shows: the last viewport frame rendered.
# ``errors``: by cloud object name, why it could not be built; ``error``: why the whole frame failed;
# ``counters``: the renderer's (which passes ran or were reused, blocks culled) and ``scene_depth``
# ("off", "ran" or "skipped").
runtime = {}


def _reset_runtime(**values):
    runtime.update({"clouds": [], "blocks": 0, "particles": 0, "timings": {}, "counters": {}, "errors": {},
                    "error": ""}, **values)


_reset_runtime()


class _ViewState:
    def __init__(self):
        self.renderer = CloudRenderer()
        self.key = None
        self.texture = None


_views = OrderedDict()       # view id -> _ViewState
_scene_generation = 0        # bumped by handlers on every depsgraph update that matters
_overlay = None              # OverlayPass, made at the first draw
_last_failure = None         # the last unexpected error printed (printed once, not per redraw)


def scene_changed():
    """Something the clouds depend on changed (an object, a light, a mesh): render again."""
    global _scene_generation
    _scene_generation += 1


def linear_depth(window_depth, projection_matrix):
    """View depth ``-(V p).z`` (H, W) float32 of window depths in [0, 1] drawn with
    ``projection_matrix``; ``inf`` where nothing was drawn (depth 1)."""
    p = np.asarray(projection_matrix, dtype=np.float64)
    ndc = 2.0 * np.asarray(window_depth, dtype=np.float64) - 1.0
    # ndc = (P22 z + P23) / (P32 z + P33), solved for the view-space z; holds for perspective
    # and orthographic projections, with or without lens shift.
    z = (p[2, 3] - ndc * p[3, 3]) / (ndc * p[3, 2] - p[2, 2])
    depth = (-z).astype(np.float32)
    depth[np.asarray(window_depth) >= 1.0] = np.inf
    return depth


def framebuffer_scene_depth(view):
    """Linear view depth (H, W) of the bound framebuffer's depth buffer (what the viewport drew
    so far), inf where it is empty; None when nothing at all was drawn."""
    framebuffer = gpu.state.active_framebuffer_get()
    buffer = framebuffer.read_depth(0, 0, view.width, view.height)
    buffer.dimensions = view.width * view.height
    depth = linear_depth(np.asarray(buffer, dtype=np.float32).reshape(view.height, view.width),
                         view.projection_matrix)
    return depth if np.any(np.isfinite(depth)) else None


_occluder_pass = None        # SceneDepthPass for occluder_depth, made at its first use
_occluders = (None, None)    # (key, triangles): the occluders until the scene or the frame changes


def occluder_depth(depsgraph, view, clouds, region):
    """The source-occlusion rule: the scene depth of what the viewport shows except the clouds'
    own sources (and what they instance), drawn here from the evaluated triangles. The
    framebuffer's depth cannot be used: a source drawn as wire, bounds or (set back by the user)
    solid is in it, and would hide its own cloud. The triangles are kept while only the view
    changes (orbiting re-draws them, it does not read the meshes again); ``region`` is not
    used for them, so that they stay valid for any view."""
    global _occluder_pass, _occluders
    if _occluder_pass is None:
        _occluder_pass = SceneDepthPass()
    key = (_scene_generation, scene_bridge.generation(), depsgraph.scene_eval.frame_float,
           tuple(obj.name for obj in clouds))
    if _occluders[0] != key:
        _occluders = (key, opaque_triangles(depsgraph, exclude=clouds))
    return _occluder_pass.render(_occluders[1], view)


def _view_state(view_id):
    """The view's kept state, most recent last; the least recently drawn views beyond the
    preferred cache size give their impostors, targets and image back."""
    state = _views.pop(view_id, None) or _ViewState()
    _views[view_id] = state
    while len(_views) > impostor_cache_size():
        _, oldest = _views.popitem(last=False)
        oldest.renderer.free()
    return state


def _renderable_clouds(clouds, depsgraph, errors):
    """The clouds whose blocks build, each failure's message kept in ``errors`` by object name."""
    good = []
    for obj in clouds:
        try:
            scene_bridge.block_set(obj, depsgraph)
            good.append(obj)
        except CloudError as error:
            errors[obj.name] = str(error)
    return good


def _render(state, scene, depsgraph, view, clouds):
    errors = {}
    clouds = _renderable_clouds(clouds, depsgraph, errors)
    _reset_runtime(clouds=[obj.name for obj in clouds], errors=errors)
    if not clouds:
        return None
    settings = scene_bridge.render_settings(scene, clouds)
    blocks = scene_bridge.merged_block_set(clouds, depsgraph)
    scene_depth, depth_state = None, "off"
    viewport = gpu.state.viewport_get()
    try:
        if settings.object_occlusion:
            region = ScreenRegion.of_spheres(*block_spheres(blocks, settings.impostor_resolution), view)
            if region.rectangle is not None and touches_region(depsgraph, region, exclude=clouds):
                scene_depth = occluder_depth(depsgraph, view, clouds, region)
            depth_state = "ran" if scene_depth is not None else "skipped"
        lights = scene_bridge.sun_lights(scene, depsgraph, for_viewport=True)
        result = state.renderer.render_texture(blocks, lights, view, settings, scene_depth=scene_depth)
    finally:
        gpu.state.viewport_set(*viewport)
    per_prototype = np.array([len(p.radii) for p in blocks.prototypes])
    runtime.update(blocks=len(blocks), particles=int(per_prototype[blocks.prototype_ids].sum()),
                   timings=dict(result.timings), counters={**result.counters, "scene_depth": depth_state})
    return result.texture


def draw_clouds(scene, depsgraph, view, view_layer=None, view_id="offscreen"):
    """Draw ``scene``'s clouds visible in the viewport as seen by ``view`` over the bound
    framebuffer (its size must be the view's), occluded by the other objects of the view.
    ``view_id`` names the view whose renderer and last image are kept. Returns whether
    anything was drawn; a cloud that cannot be built is skipped and its message kept in
    ``runtime["errors"]``."""
    global _overlay
    clouds = scene_bridge.cloud_objects(scene, view_layer or depsgraph.view_layer, for_viewport=True)
    if not clouds:
        state = _views.pop(view_id, None)
        if state is not None:
            state.renderer.free()
        _reset_runtime()
        return False
    state = _view_state(view_id)
    key = (view.view_matrix.tobytes(), view.projection_matrix.tobytes(), view.width, view.height,
           scene_bridge.generation(), _scene_generation, scene.frame_float, tuple(obj.name for obj in clouds))
    if key != state.key:
        # Set first: a frame that fails is not retried on every redraw, only when something changes.
        state.key, state.texture = key, None
        state.texture = _render(state, scene, depsgraph, view, clouds)
    if state.texture is None:
        return False
    if _overlay is None:
        _overlay = OverlayPass()
    _overlay.draw(state.texture)
    return True


def tag_viewports(context=None):
    """Ask every 3D viewport of every window to redraw (none in background mode)."""
    window_manager = getattr(context or bpy.context, "window_manager", None)
    for window in window_manager.windows if window_manager else ():
        for area in window.screen.areas:
            if area.type == "VIEW_3D":
                area.tag_redraw()


def draw_callback():
    """The SpaceView3D POST_VIEW handler: the region's clouds in Solid, Material and Rendered shading."""
    global _last_failure
    context = bpy.context
    space, region, region_3d = context.space_data, context.region, context.region_data
    if space is None or region_3d is None or space.shading.type not in SHADINGS:
        return
    try:
        view = View(view_matrix=np.array(region_3d.view_matrix, dtype=np.float64),
                    projection_matrix=np.array(region_3d.window_matrix, dtype=np.float64),
                    width=region.width, height=region.height)
        draw_clouds(context.scene, context.evaluated_depsgraph_get(), view, context.view_layer,
                    view_id=region.as_pointer())
    except (CloudError, ReferenceError) as error:
        # A scene the user is still setting up (a sun with zero scale, an object being deleted):
        # say it in the panel, not a traceback on every redraw.
        runtime["error"] = str(error)
    except Exception as error:  # noqa: BLE001 - a draw callback must never flood the console
        failure = f"{type(error).__name__}: {error}"
        if failure != _last_failure:
            _last_failure = failure
            traceback.print_exc()


def free():
    """Give back every GPU resource the viewport drawing holds (renderers, kept images, shader)."""
    global _overlay, _last_failure, _occluder_pass, _occluders
    if _occluder_pass is not None:
        _occluder_pass.free()
        _occluder_pass = None
    _occluders = (None, None)
    for state in _views.values():
        state.renderer.free()
    _views.clear()
    _overlay = None
    _last_failure = None
    _reset_runtime()
