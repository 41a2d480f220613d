"""Blender scene -> core data: the camera's View, the suns, and each cloud object's BlockSet.

Built blocks are cached per object. The cache entry holds the validated settings, the
prototypes and (for a mesh volume) the fill; it is rebuilt when the settings or the source
change (the property update callbacks also drop it through ``invalidate``), and the fill
again when the mesh or the object's scale changes. Moving or turning the object, the frame
(particles, swirl) only re-place the cached prototypes, which is cheap. When nothing at all
changed, ``block_set`` returns the very same BlockSet object, so the renderer may reuse its work.
"""

from dataclasses import dataclass

import bpy
import numpy as np

from .core.culling import subset_blocks
from .core.model import BlockSet, CloudError, RenderSettings, SunLight, View
from .core.slice_count import AUTO_SLICES
from .core.particles import blocks_from_centers, make_prototypes, merge_block_sets, swirl
from .core.volume_fill import fill_steps, run_steps
from .scene_depth import evaluated_mesh_arrays

# What a settings change invalidates (see ``invalidate``).
BLOCKS = "BLOCKS"   # the blocks themselves: rebuild them
RENDER = "RENDER"   # only the image: re-render with the same blocks
# The CloudSettings fields that do not enter the BlockSet (their properties tag RENDER).
RENDER_ONLY = ("slices", "auto_slices", "impostor_resolution", "impostor_views", "self_shadowing", "multiple_scattering",
               "object_occlusion", "occlusion_mode")


@dataclass
class _Built:
    geometry: tuple         # the settings the blocks depend on (see ``_geometry``)
    settings: object        # the validated CloudSettings the prototypes were made from
    source: str
    prototypes: list
    fill_inputs: tuple = ((), (), None)  # (local vertices, triangles, frame matrix) of the fill
    fill_centers: np.ndarray = None
    placed_inputs: tuple = ()
    blocks: BlockSet = None


@dataclass
class _Merged:
    parts: tuple = ()
    blocks: BlockSet = None


_cache = {}                 # (object name, object pointer) -> _Built
_merged = _Merged()
_generation = 0             # bumped on every invalidation: "something changed, draw again"
_ALIVE = bpy.types.Particle.bl_rna.properties["alive_state"].enum_items["ALIVE"].value


def _cache_key(obj):
    # The pointer tells apart a new object that reuses a deleted one's name (and a reloaded file).
    return (obj.name_full, obj.original.as_pointer())


def invalidate(obj, what):
    """A setting of ``obj`` changed: ``BLOCKS`` drops its built blocks, ``RENDER`` only asks
    for a new image (``obj`` may then be any ID, e.g. the scene). Both bump ``generation()``."""
    global _generation
    if what not in (BLOCKS, RENDER):
        raise ValueError(f"invalidate what={what!r}: use scene_bridge.BLOCKS or scene_bridge.RENDER")
    if what == BLOCKS:
        _cache.pop(_cache_key(obj), None)
    _generation += 1


def invalidate_all():
    """Drop every cached BlockSet (a new file was loaded, the add-on is going away)."""
    global _generation, _merged
    _cache.clear()
    _merged = _Merged()
    _generation += 1


def generation():
    """A counter that changes whenever a cloud setting changed since it was last read."""
    return _generation


def _default_view_layer(scene):
    return bpy.context.view_layer if bpy.context.scene == scene else scene.view_layers[0]


def evaluated_depsgraph(scene, view_layer=None):
    """The evaluated (viewport) depsgraph of ``scene``'s ``view_layer`` (default: the context's
    for the context scene, else the first), made up to date; works for any scene of the file."""
    view_layer = view_layer or _default_view_layer(scene)
    with bpy.context.temp_override(scene=scene, view_layer=view_layer):
        return bpy.context.evaluated_depsgraph_get()


# -- camera and lights -------------------------------------------------------------------------

def view_from_camera(scene, camera_obj, width, height, depsgraph):
    """The View of ``camera_obj`` for a ``width`` x ``height`` image (the scene's pixel aspect)."""
    if camera_obj is None or camera_obj.type != "CAMERA":
        name = "nothing" if camera_obj is None else f"{camera_obj.name!r} ({camera_obj.type.lower()})"
        raise CloudError(f"the camera is {name}: give a camera object")
    if int(width) < 1 or int(height) < 1:
        raise CloudError(f"the image size is {width} x {height}: give at least 1 x 1 pixels")
    camera = camera_obj.evaluated_get(depsgraph)
    projection = camera.calc_matrix_camera(depsgraph, x=int(width), y=int(height),
                                           scale_x=scene.render.pixel_aspect_x,
                                           scale_y=scene.render.pixel_aspect_y)
    return View(view_matrix=np.array(camera.matrix_world.inverted(), dtype=float),
                projection_matrix=np.array(projection, dtype=float), width=int(width), height=int(height))


def _visible(obj, view_layer, for_viewport):
    """In the view layer (its collection not excluded) and shown: the eye and monitor toggles
    for the viewport, the camera toggle (``hide_render``) for a render."""
    if obj.name not in view_layer.objects:
        return False
    return obj.visible_get(view_layer=view_layer) if for_viewport else not obj.hide_render


def sun_lights(scene, depsgraph, for_viewport=False):
    """Every visible SUN of the depsgraph's view layer, by name: direction the lamp's -Z,
    radiance colour x strength."""
    lights = []
    for obj in sorted(depsgraph.view_layer.objects, key=lambda o: o.name):
        if obj.type != "LIGHT" or obj.data.type != "SUN" or not _visible(obj, depsgraph.view_layer, for_viewport):
            continue
        lamp = obj.evaluated_get(depsgraph)
        direction = -np.array(lamp.matrix_world, dtype=float)[:3, 2]
        length = np.linalg.norm(direction)
        if not (np.isfinite(length) and length > 0):
            raise CloudError(f"sun {obj.name!r} has no direction (its Z scale is zero or not finite): "
                             "give it a non-zero scale")
        lights.append(SunLight(direction=direction / length,
                               radiance=np.array(lamp.data.color, dtype=float) * float(lamp.data.energy)))
    return lights


# -- clouds ------------------------------------------------------------------------------------

def cloud_objects(scene, view_layer=None, for_viewport=False):
    """The scene's visible cloud sources (``impostor_cloud.enabled``), by name.

    ``view_layer`` defaults to the context's when ``scene`` is the context scene, else the first."""
    view_layer = view_layer or _default_view_layer(scene)
    return [obj for obj in sorted(view_layer.objects, key=lambda o: o.name)
            if obj.impostor_cloud.enabled and _visible(obj, view_layer, for_viewport)]


def render_settings(scene, clouds):
    """One RenderSettings for several clouds: automatic slices when every cloud asks for them,
    else the largest explicit slice count; the largest impostor resolution (no cloud looks worse
    than it asked for); the switches (self-shadowing, multiple
    scattering, object occlusion and its mode) are frame-wide passes, taken from the first
    cloud (by name); the light map resolution from the scene."""
    settings = [obj.impostor_cloud.to_settings().validated() for obj in clouds]
    if not settings:
        raise CloudError("there is no cloud: make an object a cloud first (Make Cloud)")
    first = settings[0]
    return RenderSettings(
        slices=AUTO_SLICES if all(s.auto_slices for s in settings)
        else max(s.slices for s in settings if not s.auto_slices),
        impostor_resolution=max(s.impostor_resolution for s in settings),
        impostor_views=max(s.impostor_views for s in settings),
        light_resolution=int(scene.impostor_clouds.light_resolution),
        self_shadowing=first.self_shadowing,
        multiple_scattering=first.multiple_scattering,
        object_occlusion=first.object_occlusion,
        occlusion_mode=first.occlusion_mode,
    )


def _volume_centers(obj, obj_eval, entry, matrix, rotation):
    """World block centres filling the object's mesh (``_volume_center_steps`` run to its end)."""
    return run_steps(_volume_center_steps(obj, obj_eval, entry, matrix, rotation))


def _volume_center_steps(obj, obj_eval, entry, matrix, rotation):
    """World block centres filling the object's mesh, in steps (yields the fill's progress).

    The fill runs in the object's ROTATION frame (world axes turned with the object, scale and
    modifiers applied): the spacing stays exactly block_radius in world units even under
    non-uniform scale, and the lattice turns and moves rigidly with the object instead of
    reshuffling under a world-aligned grid. Moving or rotating the object therefore never refills.
    """
    if obj.type != "MESH":
        raise CloudError(f"{obj.name!r} is a {obj.type.lower()}, not a mesh: a Mesh Volume cloud needs "
                         "a closed mesh (or give the object a particle system and use Particles)")
    vertices, triangles = evaluated_mesh_arrays(obj_eval)
    vertices = vertices.astype(float)
    if len(vertices) == 0 or len(triangles) == 0:
        raise CloudError(f"the mesh of {obj.name!r} is empty (no faces): give it a closed mesh, "
                         "or use a particle system as the source")
    # world = R @ (frame point) + t, so frame point = R^T (M3 @ local): the object's scale and shear.
    frame = rotation.T @ matrix[:3, :3]
    # Rotating the object moves this frame matrix only by rounding: compare it with a tolerance.
    if not (_same_arrays(entry.fill_inputs[:2], (vertices, triangles))
            and np.allclose(entry.fill_inputs[2], frame, rtol=0.0, atol=1e-6 * np.abs(frame).max())):
        entry.fill_centers = yield from fill_steps(vertices @ frame.T, triangles, entry.settings.block_radius,
                                                   entry.settings.seed)
        entry.fill_inputs = (vertices, triangles, frame)
    if len(entry.fill_centers) == 0:
        raise CloudError(f"the mesh of {obj.name!r} is thinner than a block: no block centre lies "
                         "inside it; lower block_radius or thicken the mesh")
    return matrix[:3, 3] + entry.fill_centers @ rotation.T


def _particle_arrays(obj, obj_eval, settings, scene):
    """(locations (N,3) world, scales (N,), alive (N,) bool) of the first particle system."""
    if len(obj_eval.particle_systems) == 0:
        raise CloudError(f"{obj.name!r} has no particle system: add one, or use Mesh Volume on a closed mesh")
    system = obj_eval.particle_systems[0]
    particles = system.particles
    n = len(particles)
    locations = np.empty(n * 3, dtype=np.float32)
    sizes = np.empty(n, dtype=np.float32)
    states = np.empty(n, dtype=np.int32)
    particles.foreach_get("location", locations)
    particles.foreach_get("size", sizes)
    particles.foreach_get("alive_state", states)
    alive = states == _ALIVE
    if not np.any(alive):
        raise CloudError(f"the particle system of {obj.name!r} has no alive particles at frame "
                         f"{scene.frame_current}: move to a frame inside its emission and lifetime, "
                         "or raise the particle count")
    scales = settings.block_radius * sizes.astype(float) / float(system.settings.particle_size)
    return locations.reshape(-1, 3).astype(float), scales, alive


def _same_arrays(a, b):
    """Whether two tuples of arrays (or plain values) are equal item by item."""
    def same(x, y):
        if isinstance(x, np.ndarray) or isinstance(y, np.ndarray):
            return isinstance(x, np.ndarray) and isinstance(y, np.ndarray) and x.shape == y.shape \
                and np.array_equal(x, y)
        return x == y
    return len(a) == len(b) and all(same(x, y) for x, y in zip(a, b))


def _geometry(settings):
    return tuple((name, getattr(settings, name)) for name in settings.names() if name not in RENDER_ONLY)


def _entry(obj, fresh=False):
    """The cache entry for ``obj``'s current settings: the cached one while they match (unless
    ``fresh``), else a new one with its prototypes (not yet in the cache)."""
    group = obj.impostor_cloud
    try:
        settings = group.to_settings().validated()
    except CloudError as error:
        raise CloudError(f"cloud {obj.name!r}: {error}") from None
    entry = _cache.get(_cache_key(obj))
    geometry = _geometry(settings)
    if fresh or entry is None or entry.geometry != geometry or entry.source != group.source:
        entry = _Built(geometry=geometry, settings=settings, source=group.source, prototypes=make_prototypes(settings))
    return entry


def build_steps(obj, depsgraph, fresh=False, announce=True):
    """The slow part of ``block_set`` in steps (a generator yielding its progress, 0 to 1): the
    prototypes and, for a Mesh Volume, the fill. Only when it ends is the result put in the
    cache (``block_set`` then only places the blocks), so stopping early changes nothing.
    ``fresh``: rebuild even what is cached (Refresh Cloud); ``announce``: bump ``generation()``
    when the entry is new (the viewport's own refinement does not, or it would restart itself)."""
    new = fresh or _cache_key(obj) not in _cache
    entry = _entry(obj, fresh)
    new = new or _cache.get(_cache_key(obj)) is not entry
    yield 0.0
    if obj.impostor_cloud.source == "VOLUME":
        obj_eval = obj.evaluated_get(depsgraph)
        matrix = np.array(obj_eval.matrix_world, dtype=float)
        rotation = np.array(obj_eval.matrix_world.to_quaternion().to_matrix(), dtype=float)
        yield from _volume_center_steps(obj, obj_eval, entry, matrix, rotation)
    _cache[_cache_key(obj)] = entry
    if new and announce:
        invalidate(obj, RENDER)   # a new generation: the viewport draws the new blocks
    yield 1.0


def block_set(obj, depsgraph):
    """The world BlockSet of one cloud source at the depsgraph's frame (CloudError naming the
    object when it cannot be a cloud).

    VOLUME: blocks filling the evaluated mesh (see ``_volume_centers``), turned with the object.
    PARTICLES: one block per ALIVE particle of the first particle system, at the particle,
    of world radius ``block_radius * size / particle_size``; each particle keeps its prototype
    while it lives (prototypes are drawn over every particle, then the dead ones dropped).
    Either way the prototypes turn with the object's rotation (for particles: the emitter's).
    Swirl: the whole cloud turned by ``swirl_speed * time`` (time = frame / fps) about the
    object's local Z axis through its origin.
    """
    group = obj.impostor_cloud
    entry = _cache[_cache_key(obj)] = _entry(obj)
    settings = entry.settings
    obj_eval = obj.evaluated_get(depsgraph)
    matrix = np.array(obj_eval.matrix_world, dtype=float)
    rotation = np.array(obj_eval.matrix_world.to_quaternion().to_matrix(), dtype=float)
    scene = depsgraph.scene
    time = scene.frame_float * scene.render.fps_base / scene.render.fps
    angle = float(settings.swirl_speed) * time
    try:
        if group.source == "VOLUME":
            centers, scales, alive = _volume_centers(obj, obj_eval, entry, matrix, rotation), None, None
        else:
            centers, scales, alive = _particle_arrays(obj, obj_eval, settings, scene)
        placed_inputs = (centers, scales, alive, rotation, matrix, angle)
        if entry.blocks is not None and _same_arrays(entry.placed_inputs, placed_inputs):
            return entry.blocks
        if alive is None:
            blocks = blocks_from_centers(settings, entry.prototypes, centers, object_rotation=rotation)
        else:
            # Dead particles get a harmless placeholder so prototype ids follow particle indices.
            placed = np.where(alive[:, None], centers, 0.0)
            blocks = subset_blocks(blocks_from_centers(settings, entry.prototypes, placed,
                                                 np.where(alive, scales, settings.block_radius),
                                                 object_rotation=rotation), alive)
        if angle != 0.0:
            blocks = swirl(blocks, matrix[:3, 3], matrix[:3, 2], angle)
    except CloudError as error:
        message = str(error)
        raise CloudError(message if obj.name in message else f"cloud {obj.name!r}: {message}") from None
    entry.placed_inputs, entry.blocks = placed_inputs, blocks
    return blocks


def merged_block_set(clouds, depsgraph):
    """Every cloud's BlockSet in one (the same object again while no cloud's blocks changed)."""
    global _merged
    if not clouds:
        raise CloudError("there is no cloud: make an object a cloud first (Make Cloud)")
    parts = tuple(block_set(obj, depsgraph) for obj in clouds)
    if len(parts) != len(_merged.parts) or any(a is not b for a, b in zip(parts, _merged.parts)):
        _merged = _Merged(parts=parts, blocks=parts[0] if len(parts) == 1 else merge_block_sets(parts))
    return _merged.blocks
