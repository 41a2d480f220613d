"""The add-on driven as Blender's interface drives it: operators called as a button calls them,
panels drawn into a layout that checks every call, the 3D viewport's draw into an offscreen."""

from types import SimpleNamespace

import bpy
import gpu
import numpy as np
from gpu_extras.batch import batch_for_shader
from mathutils import Matrix

from impostor_clouds import scene_bridge, viewport_draw
from impostor_clouds.scene_depth import opaque_triangles


def run(operator, obj, undo=False, **properties):
    """Call an operator as the panel does, with ``obj`` active and selected (None: nothing).
    ``undo``: push an undo step as a button does (Python calls skip it by default)."""
    selected = [obj] if obj is not None else []
    with bpy.context.temp_override(active_object=obj, object=obj, selected_objects=selected):
        return operator("EXEC_DEFAULT", undo, **properties)


# -- panels: the wheel cannot build a real UILayout ----------------------------------------------

_FUNCTIONS = bpy.types.UILayout.bl_rna.functions
ICONS = set(_FUNCTIONS["label"].parameters["icon"].enum_items.keys())


class CheckingLayout:
    """Records what a draw() puts in the layout; fails on anything Blender would reject."""

    def __init__(self, log):
        self.log = log
        self.active = True
        self.enabled = True
        self.use_property_split = False
        self.use_property_decorate = True

    def _check(self, function, kwargs):
        parameters = _FUNCTIONS[function].parameters
        unknown = set(kwargs) - set(parameters.keys())
        assert not unknown, f"UILayout.{function} has no parameter(s) {unknown}"
        if "icon" in kwargs:
            assert kwargs["icon"] in ICONS, f"unknown icon {kwargs['icon']!r}"

    def _sub(self, function, kwargs):
        self._check(function, kwargs)
        return CheckingLayout(self.log)

    def row(self, **kwargs):
        return self._sub("row", kwargs)

    def column(self, **kwargs):
        return self._sub("column", kwargs)

    def grid_flow(self, **kwargs):
        return self._sub("grid_flow", kwargs)

    def box(self, **kwargs):
        return self._sub("box", kwargs)

    def label(self, **kwargs):
        self._check("label", kwargs)
        self.log.append(("label", kwargs.get("text", ""), self.active))

    def prop(self, data, property, **kwargs):
        self._check("prop", kwargs)
        assert property in data.bl_rna.properties, f"{data.bl_rna.identifier} has no property {property!r}"
        self.log.append(("prop", property, self.active))

    def operator(self, operator, **kwargs):
        self._check("operator", kwargs)
        module, name = operator.split(".")
        assert name in dir(getattr(bpy.ops, module)), f"no operator {operator}"
        getattr(getattr(bpy.ops, module), name).get_rna_type()
        self.log.append(("operator", operator, self.active))
        return SimpleNamespace()


def draw_panel(panel, obj):
    """(poll, log) of ``panel`` drawn with ``obj`` active."""
    log = []
    with bpy.context.temp_override(active_object=obj, object=obj):
        context = bpy.context
        if hasattr(panel, "poll") and not panel.poll(context):
            return False, log
        panel.draw(SimpleNamespace(layout=CheckingLayout(log), properties=getattr(panel, "properties", ()),
                                   active_when=getattr(panel, "active_when", {})), context)
    return True, log


def labels(log):
    return " ".join(text for kind, text, _ in log if kind == "label")


# -- the 3D viewport ---------------------------------------------------------------------------

def camera_view(scene):
    """(View, depsgraph) of the scene camera at the scene's render size (at 100 %)."""
    depsgraph = bpy.context.evaluated_depsgraph_get()
    width, height = scene.render.resolution_x, scene.render.resolution_y
    return scene_bridge.view_from_camera(scene, scene.camera, width, height, depsgraph), depsgraph


def draw_offscreen(scene, view, depsgraph, occluders=True, view_id="test", settle=True, sources=False):
    """What a viewport does: its objects' depth first, then the POST_VIEW clouds. Returns the
    (H, W, 4) colour and draw_clouds' answer. ``settle``: when the draw left work to the
    refinement timer (over the frame budget), run its ticks to the end and draw again, as the
    viewport redraws after each tick: the image once it has settled. ``sources``: the cloud
    sources' own surfaces are in the depth too (as a real viewport draws them)."""
    image, drawn = _draw_once(scene, view, depsgraph, occluders, view_id, sources)
    if settle and viewport_draw.refining():
        while viewport_draw.refining():
            viewport_draw.refine_tick()
        image, drawn = _draw_once(scene, view, depsgraph, occluders, view_id, sources)
    return image, drawn


def _draw_once(scene, view, depsgraph, occluders, view_id, sources):
    width, height = view.width, view.height
    offscreen = gpu.types.GPUOffScreen(width, height, format="RGBA32F")
    clouds = [] if sources else scene_bridge.cloud_objects(scene, for_viewport=True)
    triangles = opaque_triangles(depsgraph, exclude=clouds).reshape(-1, 3) if occluders else np.zeros((0, 3))
    with offscreen.bind():
        framebuffer = gpu.state.active_framebuffer_get()
        framebuffer.clear(color=(0.0, 0.0, 0.0, 0.0), depth=1.0)
        with gpu.matrix.push_pop(), gpu.matrix.push_pop_projection():
            gpu.matrix.load_matrix(Matrix(view.view_matrix.tolist()))
            gpu.matrix.load_projection_matrix(Matrix(view.projection_matrix.tolist()))
            if len(triangles):
                shader = gpu.shader.from_builtin("UNIFORM_COLOR")
                batch = batch_for_shader(shader, "TRIS", {"pos": triangles.astype(np.float32)})
                gpu.state.depth_test_set("LESS")
                gpu.state.depth_mask_set(True)
                shader.bind()
                shader.uniform_float("color", (0.0, 0.0, 0.0, 0.0))
                batch.draw(shader)
                gpu.state.depth_test_set("NONE")
                gpu.state.depth_mask_set(False)
            drawn = viewport_draw.draw_clouds(scene, depsgraph, view, view_id=view_id)
            buffer = framebuffer.read_color(0, 0, width, height, 4, 0, "FLOAT")
    offscreen.free()
    buffer.dimensions = width * height * 4
    return np.array(buffer, dtype=np.float32).reshape(height, width, 4), drawn
