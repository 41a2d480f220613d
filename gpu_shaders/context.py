"""Starting Blender's GPU backend when Blender runs in background mode.

``bpy`` in background mode has no GPU context until a render engine that asks for one runs.
A tiny engine with ``bl_use_gpu_context`` renders a 4x4 result once; the context then stays up
across file loads for the rest of the process.
"""

import bpy
import gpu


class _GPUBootEngine(bpy.types.RenderEngine):
    bl_idname = "IMPOSTOR_CLOUDS_GPU_BOOT"
    bl_label = "Impostor Clouds GPU start"
    bl_use_gpu_context = True

    def render(self, depsgraph):
        result = self.begin_result(0, 0, 4, 4)
        self.end_result(result)


def gpu_available():
    """True when gpu drawing calls work in this process."""
    try:
        gpu.state.viewport_get()
        gpu.matrix.get_projection_matrix()
        gpu.types.GPUTexture((1, 1), format="RGBA32F")
    except SystemError:
        return False
    return True


def ensure_gpu():
    """Make gpu drawing possible in background mode; a no-op where it already is."""
    if not bpy.app.background or gpu_available():
        return
    bpy.utils.register_class(_GPUBootEngine)
    scene = bpy.data.scenes.new("impostor_clouds_gpu_boot")
    camera = bpy.data.objects.new("impostor_clouds_gpu_boot", bpy.data.cameras.new("impostor_clouds_gpu_boot"))
    scene.collection.objects.link(camera)
    scene.camera = camera
    scene.render.engine = _GPUBootEngine.bl_idname
    scene.render.resolution_x = scene.render.resolution_y = 4
    scene.render.resolution_percentage = 100
    window_scene = bpy.context.window.scene if bpy.context.window else None
    try:
        bpy.ops.render.render(scene=scene.name)
    finally:
        camera_data = camera.data
        bpy.data.objects.remove(camera)
        bpy.data.cameras.remove(camera_data)
        bpy.data.scenes.remove(scene)
        bpy.utils.unregister_class(_GPUBootEngine)
        del window_scene
    if not gpu_available():
        raise RuntimeError("could not start Blender's GPU backend in background mode")
