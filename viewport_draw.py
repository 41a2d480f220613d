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

The frame budget (ui/preferences.py, 100 ms): before a new image, the cost of building the
clouds and rendering it is estimated (budget.py). Within the budget it is rendered in the draw.
Over it, the draw shows a coarse image when one fits the budget and its blocks are built (else
the last finished image stays) and starts a refinement that
``refine_tick`` (a timer, handlers.py) runs one step per tick: the blocks, then a coarse image
(core/coarse.py, sized to the frame budget), then the full one (its camera impostors, its light
impostors and slices, its gather: a tick each); the Statistics panel says
"Refining" meanwhile. An edit or a view change drops the refinement before its next step and the
next draw starts a new one. A cloud over the particle or time budget is not built at all until
confirmed (Build Anyway); its message is kept in ``runtime["errors"]``.
"""

from collections import OrderedDict
from dataclasses import replace
import traceback

import bpy
import gpu
import numpy as np

from . import budget, scene_bridge
from .core import cost
from .core.coarse import Level
from .core.culling import ScreenRegion, block_spheres
from .core.model import CloudError, View
from .core.sky import slice_set_count
from .core.supersample import jittered_view
from .gpu_shaders.accumulate_pass import FrameAccumulator
from .gpu_shaders.overlay_pass import OverlayPass
from .gpu_shaders.renderer import CloudRenderer
from .gpu_shaders.scene_depth_pass import SceneDepth, SceneDepthPass
from .scene_depth import opaque_triangles, touches_region
from .ui.preferences import budgets, impostor_cache_size

# Rendered too, with every engine (Workbench, EEVEE, Cycles): the occluders' depth is drawn by
# ``occluder_depth``, not read from what the engine left in the framebuffer.
SHADINGS = {"SOLID", "MATERIAL", "RENDERED"}

# What the Statistics panel shows: the last viewport frame rendered.
# ``errors``: by cloud object name, why it could not be built; ``error``: why the whole frame failed;
# ``counters``: the renderer's (which passes ran or were reused, blocks culled) and ``scene_depth``
# ("off", "ran" or "skipped"); ``refining``: a coarse or older image is shown while the full one is
# made; ``estimate``: the core.cost Estimate of the last new image; ``over_budget``: the names of
# the clouds left out until confirmed.
runtime = {}


def _reset_runtime(**values):
    runtime.update({"clouds": [], "blocks": 0, "particles": 0, "timings": {}, "counters": {}, "errors": {},
                    "error": "", "refining": False, "estimate": None, "over_budget": []}, **values)


_reset_runtime()


class _ViewState:
    def __init__(self):
        self.renderer = CloudRenderer()
        self.coarse = None       # a second CloudRenderer for coarse images (the full one keeps its reuse)
        self.key = None
        self.texture = None      # what is drawn: the last finished image, full or coarse
        self.job = None          # the _Refinement toward ``key``, if any
        self.accumulator = None  # FrameAccumulator of the still view's jittered frames, made at first use
        self.accumulation = None # the _Accumulation toward ``key``'s anti-aliased image, if any

    def free(self):
        self.job = self.accumulation = None
        for renderer in (self.renderer, self.coarse):
            if renderer is not None:
                renderer.free()
        if self.accumulator is not None:
            self.accumulator.free()
            self.accumulator = None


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
        oldest.free()
    return state


def _within_budget(scene, depsgraph, view, clouds, errors):
    """The clouds within the particle and time budgets (or confirmed with Build Anyway); each one
    left out has its message in ``errors``."""
    good = []
    for obj in clouds:
        try:
            if not budget.confirmed(obj):
                budget.check(scene, depsgraph, [obj], view.width, view.height, view, measure=False)
            good.append(obj)
        except CloudError as error:
            errors[obj.name] = f"{error} (or Build Anyway in the Source panel)"
    return good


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


def _scene_depth(depsgraph, view, clouds, settings, blocks=None):
    """(scene depth or None, "off"/"ran"/"skipped"): ``occluder_depth``, with ``blocks`` only
    when an object can touch them."""
    if not settings.object_occlusion:
        return None, "off"
    depth = None
    if blocks is None:
        depth = occluder_depth(depsgraph, view, clouds, None)
    else:
        region = ScreenRegion.of_spheres(*block_spheres(blocks, settings.impostor_resolution), view)
        if region.rectangle is not None and touches_region(depsgraph, region, exclude=clouds):
            depth = occluder_depth(depsgraph, view, clouds, region)
    return depth, "ran" if depth is not None else "skipped"


def _frame(renderer, scene, depsgraph, view, blocks, settings, depth, lit=True):
    """Render ``blocks`` into ``renderer``'s texture (``lit`` False: without the suns); the
    Statistics panel's numbers updated."""
    scene_depth, depth_state = depth
    lights = scene_bridge.frame_lights(scene, depsgraph, for_viewport=True) if lit else []
    viewport = gpu.state.viewport_get()
    try:
        result = renderer.render_texture(blocks, lights, view, settings, scene_depth=scene_depth)
    finally:
        gpu.state.viewport_set(*viewport)
    per_prototype = np.array([len(p.radii) for p in blocks.prototypes])
    runtime.update(blocks=len(blocks), particles=int(per_prototype[blocks.prototype_ids].sum()),
                   timings=dict(result.timings), counters={**result.counters, "scene_depth": depth_state})
    return result.texture


def _render(state, scene, depsgraph, view, clouds, errors):
    clouds = _renderable_clouds(clouds, depsgraph, errors)
    runtime.update(clouds=[obj.name for obj in clouds], errors=errors)
    if not clouds:
        return None
    settings = scene_bridge.render_settings(scene, clouds)
    blocks = scene_bridge.merged_block_set(clouds, depsgraph)
    return _frame(state.renderer, scene, depsgraph, view, blocks, settings,
                  _scene_depth(depsgraph, view, clouds, settings, blocks))


class _Refinement:
    """The steps toward one view's image over the frame budget, one per ``refine_tick``: the
    blocks of each cloud (the fill in steps), a coarse image, the full image's camera impostors,
    its light impostors and slices, its gather. Stale (and dropped) as soon as a cloud
    setting or the scene changes; a view change replaces it at the next draw."""

    def __init__(self, state, scene, view_layer, view, clouds, depth):
        self.state, self.scene, self.view_layer, self.view = state, scene, view_layer, view
        self.names = [obj.name for obj in clouds]
        self.depth = depth
        self.generations = (scene_bridge.generation(), _scene_generation, scene.frame_float)
        self.coarse_drawn = False   # the draw already made the coarse image
        self.steps = self._steps()

    def stale(self):
        return self.generations != (scene_bridge.generation(), _scene_generation, self.scene.frame_float)

    def _depsgraph(self):
        return scene_bridge.evaluated_depsgraph(self.scene, self.view_layer)

    def _clouds(self):
        objects = self.scene.objects
        return [objects[name] for name in self.names if name in objects]

    def _steps(self):
        if not budget.calibrated():
            budget.costs()                       # once per session, about a second
            yield "calibrate"
        errors = dict(runtime["errors"])
        for obj in self._clouds():
            try:
                # The prototypes and the fill, a few tens of ms a tick (core/volume_fill.fill_steps).
                for _ in scene_bridge.build_steps(obj, self._depsgraph(), announce=False):
                    yield "build"
            except CloudError as error:
                errors[obj.name] = str(error)
            _renderable_clouds([obj], self._depsgraph(), errors)   # placed (or why it cannot be)
            yield "build"
        depsgraph = self._depsgraph()
        clouds = [obj for obj in self._clouds() if obj.name not in errors]
        runtime.update(clouds=[obj.name for obj in clouds], errors=errors)
        if not clouds:
            self.state.texture = None
            return
        settings = scene_bridge.render_settings(self.scene, clouds)
        blocks = scene_bridge.merged_block_set(clouds, depsgraph)
        level, _ = _coarse_level(blocks, settings, self.scene, depsgraph, self.view)
        if level is not None and not self.coarse_drawn:
            if self.state.coarse is None:
                self.state.coarse = CloudRenderer()
            view = level.view(self.view)
            self.state.texture = _frame(self.state.coarse, self.scene, depsgraph, view, level.blocks(blocks),
                                        level.settings(settings), _coarse_depth(self.depth, view))
            yield "coarse"
            depsgraph = self._depsgraph()
            blocks = scene_bridge.merged_block_set(clouds, depsgraph)
        # The camera impostors, then the light impostors and slices, through a one-pixel view (the
        # renderer keeps them: they do not depend on the image size); the full image's tick is then
        # only the gather.
        pixel = replace(self.view, width=1, height=1)
        for lit in (False, True):
            _frame(self.state.renderer, self.scene, depsgraph, pixel, blocks, settings, (None, "off"), lit)
            yield "prepare"
        depsgraph = self._depsgraph()
        blocks = scene_bridge.merged_block_set(clouds, depsgraph)
        self.state.texture = _frame(self.state.renderer, self.scene, depsgraph, self.view, blocks, settings,
                                    self.depth)
        yield "full"


class _Accumulation:
    """While the view stays still after its full image: one jittered frame per ``refine_tick``
    (core.supersample.jittered_view, Halton offsets), averaged with the ones before it into the
    drawn image (gpu_shaders/accumulate_pass.py), as EEVEE's viewport does: the image converges
    to the pixel-averaged one in ``samples`` frames (docs/accuracy.md, "Aliasing"). Only the
    gather runs again (the renderer reuses impostors and light slices). A change of the view's
    key drops it; so does any cloud or scene change (stale)."""

    def __init__(self, state, scene, view_layer, view, names):
        self.state, self.scene, self.view_layer, self.view, self.names = state, scene, view_layer, view, names
        self.key = state.key
        self.generations = (scene_bridge.generation(), _scene_generation, scene.frame_float)
        self.steps = self._steps()

    def stale(self):
        return self.key != self.state.key or \
            self.generations != (scene_bridge.generation(), _scene_generation, self.scene.frame_float)

    def _steps(self):
        state = self.state
        if state.accumulator is None:
            state.accumulator = FrameAccumulator()
        accumulator = state.accumulator
        state.texture = accumulator.add(state.texture, self.key)   # the unjittered image: frame 1
        yield "accumulate"
        while accumulator.count < accumulator.samples:
            depsgraph = scene_bridge.evaluated_depsgraph(self.scene, self.view_layer)
            clouds = [self.scene.objects[name] for name in self.names if name in self.scene.objects]
            settings = scene_bridge.render_settings(self.scene, clouds)
            blocks = scene_bridge.merged_block_set(clouds, depsgraph)
            view = jittered_view(self.view, *accumulator.offset(self.key))
            frame = _frame(state.renderer, self.scene, depsgraph, view, blocks, settings,
                           _scene_depth(depsgraph, view, clouds, settings, blocks))
            state.texture = accumulator.add(frame, self.key)
            yield "accumulate"


def _start_accumulation(state, scene, view_layer, view):
    """Accumulate the view's finished full image (the timer then runs its frames)."""
    if state.texture is None or not runtime["clouds"]:
        return
    state.accumulation = _Accumulation(state, scene, view_layer, view, list(runtime["clouds"]))
    from . import handlers   # here: handlers imports this module
    handlers.start_refining()


# Coarse images tried (core/coarse.py), the finest first.
_COARSE_FACTORS = (0.5, 0.25, 0.125, 0.0625, 0.03125, 0.015625)


def _coarse_level(blocks, settings, scene, depsgraph, view, measure=True):
    """(Level, fits): the finest coarse Level whose image fits the frame budget (None when the
    full one does), else the coarsest and False."""
    _, _, frame_budget = budgets()
    lights = max(1, slice_set_count(scene_bridge.frame_lights(scene, depsgraph, for_viewport=True)))
    center = np.asarray(blocks.centers, dtype=float).reshape(-1, 3).mean(axis=0) if len(blocks) else np.zeros(3)
    for level in (None, *map(Level, _COARSE_FACTORS)):
        coarse_view = view if level is None else level.view(view)
        workload = cost.blocks_workload(blocks if level is None else level.blocks(blocks))
        features = cost.frame_features([workload], settings if level is None else level.settings(settings), lights,
                                       coarse_view.width, coarse_view.height,
                                       budget.pixels_per_unit(coarse_view, center))
        if cost.seconds(features, budget.costs(measure)) <= frame_budget:
            return level, True
    return level, False


def _coarse_depth(depth, view):
    """The scene depth (array, state) at a coarse view's size: every k-th pixel."""
    scene_depth, state = depth
    if scene_depth is None:
        return depth
    full = scene_depth.depth if isinstance(scene_depth, SceneDepth) else scene_depth
    step = max(1, round(full.shape[1] / view.width))
    small = full[::step, ::step][:view.height, :view.width]
    return (small, state) if small.shape == (view.height, view.width) else (None, "skipped")


def _new_image(state, scene, depsgraph, view, view_layer, clouds):
    """Render the view's image now when it fits the frame budget, else start its refinement
    (the last image stays drawn meanwhile)."""
    errors = {}
    within = _within_budget(scene, depsgraph, view, clouds, errors)
    _reset_runtime(clouds=[obj.name for obj in within], errors=errors,
                   over_budget=[obj.name for obj in clouds if obj not in within])
    if not within:
        state.texture = None
        return
    estimate = budget.estimate(scene, depsgraph, within, view.width, view.height, view, measure=False)
    runtime["estimate"] = estimate
    built = budget.built(within, depsgraph)
    now = estimate.frame_seconds + (0.0 if built else estimate.build_seconds)
    if now <= budgets()[2]:   # before the calibration, with the stand-in costs
        state.texture = None    # first: a frame that fails is not retried on every redraw
        state.texture = _render(state, scene, depsgraph, view, within, errors)
        return
    settings = scene_bridge.render_settings(scene, within)
    # The depth is read now (the framebuffer is the viewport's only in the draw): built blocks
    # tell whether an object can touch them, otherwise it is read anyway.
    blocks = None
    if built:
        # Built, but placed again: a mesh edited into an invalid one fails here, kept per cloud.
        within = _renderable_clouds(within, depsgraph, errors)
        if not within:
            state.texture = None
            return
        blocks = scene_bridge.merged_block_set(within, depsgraph)
    state.job = _Refinement(state, scene, view_layer or depsgraph.view_layer, view, within,
                            _scene_depth(depsgraph, view, within, settings, blocks))
    if blocks is not None:
        _coarse_now(state, scene, depsgraph, view, blocks, settings)
    runtime["refining"] = True
    from . import handlers   # here: handlers imports this module
    handlers.start_refining()


def _coarse_now(state, scene, depsgraph, view, blocks, settings):
    """The coarse image in the draw itself when it fits the frame budget (a camera orbit then
    shows a live coarse cloud, as Blender's own viewports do)."""
    level, fits = _coarse_level(blocks, settings, scene, depsgraph, view, measure=False)
    if level is None or not fits:
        return
    if state.coarse is None:
        state.coarse = CloudRenderer()
    coarse_view = level.view(view)
    state.texture = _frame(state.coarse, scene, depsgraph, coarse_view, level.blocks(blocks),
                           level.settings(settings), _coarse_depth(state.job.depth, coarse_view))
    state.job.coarse_drawn = True


def refine_tick():
    """One step of every view's refinement, or else of its accumulation; the seconds until the
    next tick, or None when no view has any left (the bpy.app.timers function handlers.py
    registers)."""
    for state in list(_views.values()):
        if state.job is not None:
            _refinement_step(state)
        elif state.accumulation is not None:
            _accumulation_step(state)
        else:
            continue
        tag_viewports()
    runtime["refining"] = refining()
    return 0.0 if runtime["refining"] or accumulating() else None


def _refinement_step(state):
    job = state.job
    try:
        if job.stale():
            state.job = None
        elif next(job.steps) == "full":
            state.job = None
            _start_accumulation(state, job.scene, job.view_layer, job.view)
    except StopIteration:
        state.job = None
    except (CloudError, ReferenceError) as error:
        state.job = None
        runtime["error"] = str(error)
    except Exception:  # noqa: BLE001 - a bug: printed once, the timer goes on for the other views
        state.job = None
        traceback.print_exc()


def _accumulation_step(state):
    accumulation = state.accumulation
    try:
        if accumulation.stale():
            state.accumulation = None
        else:
            next(accumulation.steps)
    except (StopIteration, CloudError, ReferenceError):
        state.accumulation = None      # converged, or the scene changed under it: the image stays
    except Exception:  # noqa: BLE001 - a bug: printed once, the timer goes on for the other views
        state.accumulation = None
        traceback.print_exc()


def refining():
    """Whether any view is still refining its image."""
    return any(state.job is not None for state in _views.values())


def accumulating():
    """Whether any still view is still adding jittered frames to its image."""
    return any(state.accumulation is not None for state in _views.values())


def draw_clouds(scene, depsgraph, view, view_layer=None, view_id="offscreen"):
    """Draw ``scene``'s clouds visible in the viewport as seen by ``view`` over the bound
    framebuffer (its size must be the view's), occluded by the other objects of the view.
    ``view_id`` names the view whose renderer and last image are kept. Returns whether
    anything was drawn; a cloud that cannot be built is skipped and its message kept in
    ``runtime["errors"]``. Work over the frame budget is left to ``refine_tick``."""
    global _overlay
    clouds = scene_bridge.cloud_objects(scene, view_layer or depsgraph.view_layer, for_viewport=True)
    if not clouds:
        state = _views.pop(view_id, None)
        if state is not None:
            state.free()
        _reset_runtime()
        return False
    state = _view_state(view_id)
    key = (view.view_matrix.tobytes(), view.projection_matrix.tobytes(), view.width, view.height,
           scene_bridge.generation(), _scene_generation, scene.frame_float, tuple(obj.name for obj in clouds))
    if key != state.key:
        state.key, state.job, state.accumulation = key, None, None
        _new_image(state, scene, depsgraph, view, view_layer, clouds)
        if state.job is None:
            _start_accumulation(state, scene, view_layer or depsgraph.view_layer, view)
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
        state.free()
    _views.clear()
    _overlay = None
    _last_failure = None
    _reset_runtime()
