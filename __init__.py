"""Impostor Clouds: real-time particle clouds with hierarchical depth impostors.

An extension (blender_manifest.toml, no bl_info). Every class is registered from ONE ordered
list and unregistered in reverse.
"""

import bpy

from . import handlers, operators, properties, ui

# Property groups first: the operators and panels refer to them.
CLASSES = (
    *properties.CLASSES,
    *operators.CLASSES,
    *ui.CLASSES,
)


def register():
    for cls in CLASSES:
        bpy.utils.register_class(cls)
    properties.register_properties()
    handlers.register()


def unregister():
    handlers.unregister()   # also frees the GPU resources and the cached blocks
    properties.unregister_properties()
    for cls in reversed(CLASSES):
        bpy.utils.unregister_class(cls)
