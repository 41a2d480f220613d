"""The opaque scene as world triangles, read from Blender's evaluated depsgraph.

Every object instance the depsgraph evaluates (instancing, particle instances, geometry nodes and
modifiers included) contributes its loop triangles in world space, except the cloud sources,
which are drawn by the cloud renderer instead. Given a ``ScreenRegion`` (core/culling.py: where
the clouds can be seen), an object whose world bounding box cannot touch it is left out before
any of its triangles are read.
"""

import numpy as np

# Object types whose evaluated geometry Blender renders as surfaces.
_SURFACE_TYPES = {"MESH", "CURVE", "SURFACE", "FONT", "META"}


def evaluated_mesh_arrays(obj):
    """(vertices (V, 3) float32, loop triangles (T, 3) int32) of the evaluated ``obj`` in its
    local space (modifiers applied; curves, text and metaballs converted); both empty when it
    has no faces."""
    owned = obj.type != "MESH"
    mesh = obj.to_mesh() if owned else obj.data
    try:
        if mesh is None or len(mesh.polygons) == 0:
            return np.zeros((0, 3), dtype=np.float32), np.zeros((0, 3), dtype=np.int32)
        mesh.calc_loop_triangles()
        coordinates = np.empty(len(mesh.vertices) * 3, dtype=np.float32)
        mesh.vertices.foreach_get("co", coordinates)
        corners = np.empty(len(mesh.loop_triangles) * 3, dtype=np.int32)
        mesh.loop_triangles.foreach_get("vertices", corners)
        return coordinates.reshape(-1, 3), corners.reshape(-1, 3)
    finally:
        if owned:
            obj.to_mesh_clear()


def _local_triangles(obj):
    """(T, 3, 3) float32 triangles of the evaluated ``obj`` in its local space."""
    vertices, corners = evaluated_mesh_arrays(obj)
    return vertices[corners]


def _surfaces(depsgraph, exclude, region):
    """The depsgraph's surface instances (not the ``exclude`` objects or what they instance)
    whose world bounding box may touch ``region`` (every one when it is None)."""
    excluded = {obj.original.name_full for obj in exclude}
    for instance in depsgraph.object_instances:
        obj = instance.object
        if obj.type not in _SURFACE_TYPES or obj.original.name_full in excluded:
            continue
        if instance.is_instance and instance.parent is not None and instance.parent.original.name_full in excluded:
            continue
        if region is not None:
            local = np.array(obj.bound_box, dtype=np.float64)
            matrix = np.array(instance.matrix_world, dtype=np.float64)
            # An all-zero box may be one Blender has not computed: keep such an object.
            if np.any(local) and not region.overlaps_boxes((local @ matrix[:3, :3].T + matrix[:3, 3])[None])[0]:
                continue
        yield instance


def touches_region(depsgraph, region, exclude=()):
    """Whether any surface the depsgraph shows (but the ``exclude`` objects) may touch ``region``:
    bounding boxes only, no triangles read."""
    return any(True for _ in _surfaces(depsgraph, exclude, region))


def opaque_triangles(depsgraph, exclude=(), region=None, origin=None):
    """(T, 3, 3) float32 world triangles of everything the depsgraph shows, except the objects
    in ``exclude`` (original or evaluated cloud source objects) and what they instance, and
    (given a ScreenRegion) the objects whose bounding box cannot touch ``region``. Given
    ``origin`` (3,), relative to it: taken off in float64 before the float32 cast, so triangles
    far from the world origin keep their precision (as core.particles.recentred does for blocks)."""
    shift = np.zeros(3) if origin is None else np.asarray(origin, dtype=np.float64)
    cache = {}
    parts = []
    for instance in _surfaces(depsgraph, exclude, region):
        obj = instance.object
        # Instances share evaluated meshes (owned by the depsgraph while it lives): triangulate
        # each mesh once. Other types are converted per instance.
        key = obj.data.as_pointer() if obj.type == "MESH" else None
        local = cache.get(key) if key is not None else None
        if local is None:
            local = _local_triangles(obj)
            if key is not None:
                cache[key] = local
        if len(local) == 0:
            continue
        matrix = np.array(instance.matrix_world, dtype=np.float64)
        world = local.reshape(-1, 3) @ matrix[:3, :3].T + (matrix[:3, 3] - shift)
        parts.append(world.astype(np.float32).reshape(-1, 3, 3))
    if not parts:
        return np.zeros((0, 3, 3), dtype=np.float32)
    return np.concatenate(parts)
