"""The opaque scene as world triangles, read from Blender's evaluated depsgraph.

Every object instance the depsgraph evaluates (instancing, particle instances, geometry nodes and
modifiers included) contributes its loop triangles in world space, except the cloud sources,
which are drawn by the cloud renderer instead.
"""

import numpy as np

# Object types whose evaluated geometry Blender renders as surfaces.
_SURFACE_TYPES = {"MESH", "CURVE", "SURFACE", "FONT", "META"}


def _local_triangles(obj):
    """(T, 3, 3) float32 triangles of the evaluated ``obj`` in its local space."""
    owned = obj.type != "MESH"
    mesh = obj.to_mesh() if owned else obj.data
    try:
        if mesh is None or len(mesh.polygons) == 0:
            return np.zeros((0, 3, 3), dtype=np.float32)
        mesh.calc_loop_triangles()
        coordinates = np.empty(len(mesh.vertices) * 3, dtype=np.float32)
        mesh.vertices.foreach_get("co", coordinates)
        corners = np.empty(len(mesh.loop_triangles) * 3, dtype=np.int32)
        mesh.loop_triangles.foreach_get("vertices", corners)
        return coordinates.reshape(-1, 3)[corners].reshape(-1, 3, 3)
    finally:
        if owned:
            obj.to_mesh_clear()


def opaque_triangles(depsgraph, exclude=()):
    """(T, 3, 3) float32 world triangles of everything the depsgraph shows, except the objects
    in ``exclude`` (original or evaluated cloud source objects) and what they instance."""
    excluded = {obj.original.name_full for obj in exclude}
    cache = {}
    parts = []
    for instance in depsgraph.object_instances:
        obj = instance.object
        if obj.type not in _SURFACE_TYPES or obj.original.name_full in excluded:
            continue
        if instance.is_instance and instance.parent is not None and instance.parent.original.name_full in excluded:
            continue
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
        parts.append((local.reshape(-1, 3) @ matrix[:3, :3].T + matrix[:3, 3]).astype(np.float32).reshape(-1, 3, 3))
    if not parts:
        return np.zeros((0, 3, 3), dtype=np.float32)
    return np.concatenate(parts)
