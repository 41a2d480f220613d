"""A cloud's source object out of the way: drawn as wire, invisible to Blender's own renders.

Make Cloud stores how the source was displayed and which ray-visibility flags it had, in an ID
property on the object (a leading underscore keeps it out of the Custom Properties panel; it is
saved with the file and undone with everything else), then shows the mesh as WIRE (as Quick
Smoke does for its domain) and turns every ray-visibility flag off, so Cycles and EEVEE neither
render it nor let it cast shadows. ``hide_render`` stays as it was: the cloud logic reads it as
"this cloud is off in renders". Workbench ignores ray visibility, so ``compositing.render_scene``
also hides the sources for its own render (measured: bpy 4.5.17 and 5.3.1, Workbench drew a
cube with ``visible_camera`` off, Cycles and EEVEE did not). Remove Cloud puts back exactly what was stored.
"""

import json

STORED = "_impostor_clouds_source_display"
RAY_FLAGS = ("visible_camera", "visible_shadow", "visible_diffuse", "visible_glossy",
             "visible_transmission", "visible_volume_scatter")
CLOUD_DISPLAY = "WIRE"


def _flags(obj):
    # A Volume object or an older Blender may lack a flag: only the ones it has.
    return [name for name in RAY_FLAGS if hasattr(obj, name)]


def is_hidden(obj):
    """Whether ``obj``'s display and ray visibility are stored (Make Cloud moved it out of the way)."""
    return STORED in obj.keys()


def hide_source(obj):
    """Store ``obj``'s display type and ray-visibility flags, then draw it as wire and make it
    invisible to renders. Stores only once: a second call keeps the first state."""
    if is_hidden(obj):
        return
    state = {"display_type": obj.display_type, **{name: bool(getattr(obj, name)) for name in _flags(obj)}}
    obj[STORED] = json.dumps(state)
    obj.display_type = CLOUD_DISPLAY
    for name in _flags(obj):
        setattr(obj, name, False)


def restore_source(obj):
    """Put back what ``hide_source`` stored and forget it; nothing when nothing is stored."""
    if not is_hidden(obj):
        return
    state = json.loads(obj[STORED])
    del obj[STORED]
    obj.display_type = state.pop("display_type")
    for name, value in state.items():
        if hasattr(obj, name):
            setattr(obj, name, value)
