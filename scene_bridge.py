"""Blender scene -> core data: the camera's View, the suns, and each cloud object's BlockSet.

Built blocks are cached per object, in the layers of ``core.model.INVALIDATES``: a change of a
BLOCK_GEOMETRY setting (or of the source) drops the whole entry; of a prototype setting, only the
prototypes (the mesh fill stays); of a PER_INSTANCE setting (density, albedo, anisotropy, swirl)
only the per-block values are placed again on the same prototypes, so the renderer keeps their
impostors. Prototypes are made at unit density and the cloud's density is carried in
``BlockSet.density_scales``. The fill is redone when the mesh or the object's scale changes;
moving or turning the object and the frame (particles, swirl) only re-place the cached
prototypes. When nothing at all changed, ``block_set`` returns the very same BlockSet object, so
the renderer may reuse its work.
"""

from dataclasses import dataclass, fields, replace

import bpy
import numpy as np

from .core.culling import subset_blocks
from .core.model import (BLOCK_GEOMETRY, INVALIDATES, INVALIDATION_CLASSES, PER_INSTANCE, PROTOTYPE_IMPOSTORS,
                         BlockSet, CloudError, CloudSettings, RenderSettings, SceneSettings, SunLight, View)
from .core import sky
from .core.slice_count import AUTO_SLICES
from .core.particles import blocks_from_centers, make_prototypes, merge_block_sets, swirl
from .core.volume_fill import fill_steps, run_steps
from .gpu_shaders.gather_pass import MAX_LIGHTS
from .scene_depth import evaluated_mesh_arrays

# What a settings change invalidates (see ``invalidate``): a class of core.model.INVALIDATES, or
BLOCKS = "BLOCKS"   # the blocks themselves, whatever the settings say (mesh edited, cloud removed)
RENDER = "RENDER"   # only the image: re-render with the same blocks
_RENDER_FIELDS = tuple(f.name for f in fields(RenderSettings))
# The CloudSettings fields that do not enter the BlockSet (only the renderer reads them).
RENDER_ONLY = tuple(name for name in CloudSettings.names() if name in _RENDER_FIELDS)
# The fields each cached layer is made from (the table minus what only the renderer reads).
_GEOMETRY_FIELDS = tuple(name for name in CloudSettings.names() if INVALIDATES[name] == BLOCK_GEOMETRY)
_PROTOTYPE_FIELDS = tuple(name for name in CloudSettings.names()
                          if INVALIDATES[name] == PROTOTYPE_IMPOSTORS and name not in RENDER_ONLY)
_INSTANCE_FIELDS = tuple(name for name in CloudSettings.names() if INVALIDATES[name] == PER_INSTANCE)


@dataclass
class _Built:
    geometry: tuple         # the source and the BLOCK_GEOMETRY settings (see ``_values``)
    settings: object        # the validated CloudSettings the entry was made from
    prototype_inputs: tuple = None  # the prototype settings ``prototypes`` were made from
    prototypes: list = None
    fill_inputs: tuple = ((), (), None)  # (local vertices, triangles, frame matrix) of the fill
    fill_centers: np.ndarray = None
    placed_inputs: tuple = ()
    placed: BlockSet = None  # the blocks placed on the prototypes, before per-instance values
    instance_inputs: tuple = ()   # (object matrix, swirl angle, the PER_INSTANCE settings)
    blocks_placed: BlockSet = None   # the ``placed`` that ``blocks`` were made from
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
    """A setting of ``obj`` changed: ``what`` is its class in ``core.model.INVALIDATES`` (the
    property update callbacks pass it) or ``BLOCKS`` / ``RENDER``. ``BLOCKS`` and BLOCK_GEOMETRY
    drop the object's built blocks; the other classes keep them (``block_set`` rebuilds only the
    layer whose settings differ), and ``obj`` may then be any ID, e.g. the scene. All bump
    ``generation()``."""
    global _generation
    if what not in (BLOCKS, RENDER, *INVALIDATION_CLASSES):
        raise ValueError(f"invalidate what={what!r}: use scene_bridge.BLOCKS, scene_bridge.RENDER or a "
                         "class of core.model.INVALIDATES")
    if what in (BLOCKS, BLOCK_GEOMETRY):
        _cache.pop(_cache_key(obj), None)
    _generation += 1


def built_layers(obj):
    """What the cache holds for ``obj`` (None when nothing): the objects of each layer, ``entry``,
    ``fill`` (mesh fill centres), ``prototypes``, ``placed`` and ``blocks``; the same object
    again means that layer was kept."""
    entry = _cache.get(_cache_key(obj))
    if entry is None:
        return None
    return {"entry": entry, "fill": entry.fill_centers, "prototypes": entry.prototypes, "placed": entry.placed,
            "blocks": entry.blocks}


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

def scene_camera(scene, camera=None):
    """``camera``, else the scene's active camera; CloudError when there is none (the one check)."""
    camera = camera or scene.camera
    if camera is None:
        raise CloudError(f"scene {scene.name!r} has no camera: add one and make it the active camera")
    return camera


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
    # Inverted in float64: mathutils inverts in float32, 1e-2 units off 1e5 from the origin.
    return View(view_matrix=np.linalg.inv(np.array(camera.matrix_world, dtype=float)),
                projection_matrix=np.array(projection, dtype=float), width=int(width), height=int(height))


def _rendered_collections(collection, found):
    """The collections under ``collection`` (itself included) that no "Disable in Renders" hides."""
    if not getattr(collection, "hide_render", False):
        found.add(collection.name_full)
        for child in collection.children:
            _rendered_collections(child, found)
    return found


def _visible(obj, view_layer, for_viewport):
    """In the view layer (its collection not excluded) and shown: the eye and monitor toggles
    for the viewport; for a render the camera toggle (``hide_render``) of the object and of the
    collections holding it (shown when one collection holding it renders)."""
    if obj.name not in view_layer.objects:
        return False
    if for_viewport:
        return obj.visible_get(view_layer=view_layer)
    rendered = _rendered_collections(view_layer.id_data.collection, set())
    return not obj.hide_render and any(c.name_full in rendered for c in obj.users_collection)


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


def world_radiance(world):
    """(3,) radiance of a uniform world (core.sky.world_radiance), zero for none. With nodes: the
    Background node on the active World Output's Surface, its Color x Strength; a linked input
    (an image, a sky texture) is not read: its socket's own value stands for it (the docs say
    so); any other surface shader: zero. Without nodes: ``world.color``."""
    if world is None:
        return np.zeros(3)
    if world.node_tree is None or not (bpy.app.version >= (5, 0, 0) or world.use_nodes):
        colour, strength = world.color, 1.0
    else:
        outputs = [node for node in world.node_tree.nodes if node.type == "OUTPUT_WORLD"]
        output = next((node for node in outputs if node.is_active_output), outputs[0] if outputs else None)
        links = output.inputs["Surface"].links if output is not None else ()
        background = links[0].from_node if links else None
        if background is None or background.type != "BACKGROUND":
            return np.zeros(3)
        colour, strength = background.inputs["Color"].default_value, background.inputs["Strength"].default_value
    try:
        return sky.world_radiance(colour, strength)
    except CloudError as error:
        raise CloudError(f"world {world.name!r}: {error}") from None


def frame_lights(scene, depsgraph, for_viewport=False):
    """The lights of a frame: the visible suns (``sun_lights``) and, where the scene's World Light
    is on and its world is not black, the sky lights of core.sky standing for the world (six, or
    fewer where the suns leave fewer of the renderer's MAX_LIGHTS slots)."""
    lights = sun_lights(scene, depsgraph, for_viewport)
    if scene.impostor_clouds.world_light:
        lit = sum(bool(np.any(light.radiance > 0)) for light in lights)   # the renderer skips dark suns
        lights += sky.sky_lights(world_radiance(scene.world), sky.sky_directions(MAX_LIGHTS - lit))
    return lights


def sun_light_names(depsgraph, for_viewport=False):
    """The names of the suns ``sun_lights`` returns, in its order (the objects a composite hides
    for its render without the cloud-casting suns, compositing.py)."""
    return [obj.name for obj in sorted(depsgraph.view_layer.objects, key=lambda o: o.name)
            if obj.type == "LIGHT" and obj.data.type == "SUN" and _visible(obj, depsgraph.view_layer, for_viewport)]


# -- clouds ------------------------------------------------------------------------------------

def cloud_objects(scene, view_layer=None, for_viewport=False):
    """The scene's visible cloud sources (``impostor_cloud.enabled``), by name.

    ``view_layer`` defaults to the context's when ``scene`` is the context scene, else the first."""
    view_layer = view_layer or _default_view_layer(scene)
    return [obj for obj in sorted(view_layer.objects, key=lambda o: o.name)
            if obj.impostor_cloud.enabled and _visible(obj, view_layer, for_viewport)]


def render_settings(scene, clouds):
    """One RenderSettings for the frame: the scene's settings (``scene.impostor_clouds``: light
    slices, light map, the frame-wide switches) and the clouds' quality, the largest impostor
    resolution and views any cloud asks for (each cloud renders at least at its own). A scene
    property named like another RenderSettings field (a scene setting added later) is passed on."""
    return frame_render_settings(scene, [obj.impostor_cloud.to_settings().validated() for obj in clouds])


def frame_render_settings(scene, settings):
    """``render_settings`` of clouds with the CloudSettings ``settings`` (a list, one per cloud)."""
    if not settings:
        raise CloudError("there is no cloud: make an object a cloud first (Make Cloud)")
    group = scene.impostor_clouds
    try:
        frame = group.to_settings().validated()
    except CloudError as error:
        raise CloudError(f"scene {scene.name!r}: {error}") from None
    values = {name: getattr(frame, name) for name in SceneSettings.names() if name in _RENDER_FIELDS}
    values.update({name: getattr(group, name) for name in _RENDER_FIELDS
                   if name not in values and name not in RENDER_ONLY and hasattr(group, name)})
    values["slices"] = AUTO_SLICES if frame.auto_slices else frame.slices
    return RenderSettings(impostor_resolution=max(s.impostor_resolution for s in settings),
                          impostor_views=max(s.impostor_views for s in settings), **values)


def _volume_centers(obj, obj_eval, entry, matrix, rotation):
    """World block centres filling the object's mesh (``_volume_center_steps`` run to its end)."""
    return run_steps(_volume_center_steps(obj, obj_eval, entry, matrix, rotation))


def _fill_inputs(obj, obj_eval, matrix, rotation):
    """(vertices, triangles, frame matrix) the fill of ``obj``'s mesh is made from (CloudError
    for what cannot be filled)."""
    if obj.type != "MESH":
        raise CloudError(f"{obj.name!r} is a {obj.type.lower()}, not a mesh: a Mesh Volume cloud needs "
                         "a closed mesh (or give the object a particle system and use Particles)")
    vertices, triangles = evaluated_mesh_arrays(obj_eval)
    vertices = vertices.astype(float)
    if len(vertices) == 0 or len(triangles) == 0:
        raise CloudError(f"the mesh of {obj.name!r} is empty (no faces): give it a closed mesh, "
                         "or use a particle system as the source")
    # world = R @ (frame point) + t, so frame point = R^T (M3 @ local): the object's scale and shear.
    return vertices, triangles, rotation.T @ matrix[:3, :3]


def _fill_current(entry, inputs):
    """Whether the entry's fill was made from ``inputs`` (rotating the object moves the frame
    matrix only by rounding: it is compared with a tolerance)."""
    frame = inputs[2]
    return entry.fill_centers is not None and _same_arrays(entry.fill_inputs[:2], inputs[:2]) \
        and np.allclose(entry.fill_inputs[2], frame, rtol=0.0, atol=1e-6 * np.abs(frame).max())


def _volume_center_steps(obj, obj_eval, entry, matrix, rotation):
    """World block centres filling the object's mesh, in steps (yields the fill's progress).

    The fill runs in the object's ROTATION frame (world axes turned with the object, scale and
    modifiers applied): the spacing stays exactly block_radius in world units even under
    non-uniform scale, and the lattice turns and moves rigidly with the object instead of
    reshuffling under a world-aligned grid. Moving or rotating the object therefore never refills.
    """
    inputs = _fill_inputs(obj, obj_eval, matrix, rotation)
    if not _fill_current(entry, inputs):
        vertices, triangles, frame = inputs
        entry.fill_centers = yield from fill_steps(vertices @ frame.T, triangles, entry.settings.block_radius,
                                                   entry.settings.seed)
        entry.fill_inputs = inputs
    if len(entry.fill_centers) == 0:
        raise CloudError(f"the mesh of {obj.name!r} is thinner than a block: no block centre lies "
                         "inside it; lower block_radius or thicken the mesh")
    return matrix[:3, 3] + entry.fill_centers @ rotation.T


def is_built(obj, depsgraph):
    """Whether ``block_set`` of ``obj`` would only place blocks already built: its cache entry
    holds the prototypes of its settings and (Mesh Volume) the fill of its mesh as it is now. A
    cloud that cannot be built at all counts as built: it fails at once, without work."""
    entry = _cache.get(_cache_key(obj))
    if entry is None:
        return False
    try:
        settings = _cloud_settings(obj)
        if entry.geometry != (obj.impostor_cloud.source, *_values(settings, _GEOMETRY_FIELDS)) \
                or entry.prototype_inputs != _values(settings, _PROTOTYPE_FIELDS):
            return False
        if obj.impostor_cloud.source != "VOLUME":
            return True
        obj_eval = obj.evaluated_get(depsgraph)
        matrix = np.array(obj_eval.matrix_world, dtype=float)
        rotation = np.array(obj_eval.matrix_world.to_quaternion().to_matrix(), dtype=float)
        return _fill_current(entry, _fill_inputs(obj, obj_eval, matrix, rotation))
    except CloudError:
        return True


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
    # The viewport's Display Amount below 100 % leaves the particles it hides ALIVE with size 0.
    alive = (states == _ALIVE) & (sizes > 0)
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


def _values(settings, names):
    return tuple((name, getattr(settings, name)) for name in names)


def _cloud_settings(obj):
    """The validated CloudSettings of cloud ``obj`` (CloudError naming the object)."""
    try:
        return obj.impostor_cloud.to_settings().validated()
    except CloudError as error:
        raise CloudError(f"cloud {obj.name!r}: {error}") from None


def _entry(obj, settings, source, fresh=False, store=True):
    """The object's cache entry, made anew when its geometry changed (or ``fresh``), its
    prototypes when they did; a new entry goes into the cache only with ``store``."""
    key = _cache_key(obj)
    entry = _cache.get(key)
    geometry = (source, *_values(settings, _GEOMETRY_FIELDS))
    if fresh or entry is None or entry.geometry != geometry:
        entry = _Built(geometry=geometry, settings=settings)
        if store:
            _cache[key] = entry
    entry.settings = settings
    prototype_inputs = _values(settings, _PROTOTYPE_FIELDS)
    if entry.prototype_inputs != prototype_inputs:
        # Unit density: the cloud's density is a per-instance scale, so a density change keeps them.
        entry.prototypes = make_prototypes(settings.with_changes(density=1.0))
        entry.prototype_inputs, entry.placed_inputs, entry.placed = prototype_inputs, (), None
    return entry


def _with_instance_values(placed, settings):
    """``placed`` with this cloud's per-instance values: density scale, albedo, anisotropy."""
    m = len(placed)
    return replace(placed, density_scales=np.asarray(placed.density_scales, dtype=float) * float(settings.density),
                   albedo=np.tile(np.asarray(settings.albedo, dtype=float), (m, 1)),
                   anisotropy=np.full(m, float(settings.anisotropy)))


def _placed(obj, obj_eval, entry, settings, matrix, rotation, scene):
    """The blocks placed on the entry's prototypes (cached while their inputs are the same)."""
    if obj.impostor_cloud.source == "VOLUME":
        centers, scales, alive = _volume_centers(obj, obj_eval, entry, matrix, rotation), None, None
    else:
        centers, scales, alive = _particle_arrays(obj, obj_eval, settings, scene)
    placed_inputs = (centers, scales, alive, rotation)
    if entry.placed is not None and _same_arrays(entry.placed_inputs, placed_inputs):
        return entry.placed
    if alive is None:
        placed = blocks_from_centers(settings, entry.prototypes, centers, object_rotation=rotation)
    else:
        # Dead particles get a harmless placeholder so prototype ids follow particle indices.
        placed = subset_blocks(blocks_from_centers(settings, entry.prototypes, np.where(alive[:, None], centers, 0.0),
                                                   np.where(alive, scales, settings.block_radius),
                                                   object_rotation=rotation), alive)
    entry.placed_inputs, entry.placed = placed_inputs, placed
    return placed


def build_steps(obj, depsgraph, fresh=False, announce=True):
    """The slow part of ``block_set`` in steps (a generator yielding its progress, 0 to 1): the
    prototypes and, for a Mesh Volume, the fill. Only when it ends is the result put in the
    cache (``block_set`` then only places the blocks), so stopping early changes nothing.
    ``fresh``: rebuild even what is cached (Refresh Cloud); ``announce``: bump ``generation()``
    when the entry is new (the viewport's own refinement does not, or it would restart itself)."""
    new = fresh or _cache_key(obj) not in _cache
    entry = _entry(obj, _cloud_settings(obj), obj.impostor_cloud.source, fresh, store=False)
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
    settings = _cloud_settings(obj)
    entry = _entry(obj, settings, obj.impostor_cloud.source)
    obj_eval = obj.evaluated_get(depsgraph)
    matrix = np.array(obj_eval.matrix_world, dtype=float)
    rotation = np.array(obj_eval.matrix_world.to_quaternion().to_matrix(), dtype=float)
    scene = depsgraph.scene
    angle = float(settings.swirl_speed) * scene.frame_float * scene.render.fps_base / scene.render.fps
    try:
        placed = _placed(obj, obj_eval, entry, settings, matrix, rotation, scene)
        instance_inputs = (matrix, angle, *_values(settings, _INSTANCE_FIELDS))
        if entry.blocks is not None and entry.blocks_placed is placed \
                and _same_arrays(entry.instance_inputs, instance_inputs):
            return entry.blocks
        blocks = _with_instance_values(placed, settings)
        if angle != 0.0:
            blocks = swirl(blocks, matrix[:3, 3], matrix[:3, 2], angle)
    except CloudError as error:
        message = str(error)
        raise CloudError(message if obj.name in message else f"cloud {obj.name!r}: {message}") from None
    entry.instance_inputs, entry.blocks_placed, entry.blocks = instance_inputs, placed, blocks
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
