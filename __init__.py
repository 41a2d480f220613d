"""Impostor Clouds: real-time particle clouds with hierarchical depth impostors.

An extension (blender_manifest.toml, no bl_info). Every class is registered from ONE ordered
list and unregistered in reverse.
"""

import bpy

from . import properties, scene_bridge

# Property groups first: the operators and panels refer to them.
CLASSES = (
    *properties.CLASSES,
)


def register():
    for cls in CLASSES:
        bpy.utils.register_class(cls)
    properties.register_properties()
    # handlers.register() goes here (handlers.py keeps every draw handler, app handler and timer).


def unregister():
    # handlers.unregister() goes here, before anything it uses is taken down.
    properties.unregister_properties()
    for cls in reversed(CLASSES):
        bpy.utils.unregister_class(cls)
    scene_bridge.invalidate_all()
