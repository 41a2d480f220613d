"""Starting Blender's GPU backend when Blender runs in background mode (the Blender layer: it
needs ``bpy``, so it lives outside ``gpu_shaders``).

``bpy`` in background mode (``blender -b``, the ``bpy`` wheel) has no GPU context until it is
started. Blender 5.3 has ``gpu.init()`` for it (0.14 s here); 4.5 has none, so a tiny engine with
``bl_use_gpu_context`` renders a 4x4 result once (about 0.07 s, /work/shared/notes/blender-gpu-facts.md).
The context then stays up across file loads for the rest of the process. Every ``api`` function
that draws calls ``ensure_gpu``.
"""

import bpy
import gpu

from .core.model import CloudError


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


def _boot_render():
    """Render one 4x4 frame with the boot engine in a scratch scene, then remove it all."""
    bpy.utils.register_class(_GPUBootEngine)
    scene = bpy.data.scenes.new("impostor_clouds_gpu_boot")
    camera = bpy.data.objects.new("impostor_clouds_gpu_boot", bpy.data.cameras.new("impostor_clouds_gpu_boot"))
    try:
        scene.collection.objects.link(camera)
        scene.camera = camera
        scene.render.engine = _GPUBootEngine.bl_idname
        scene.render.resolution_x = scene.render.resolution_y = 4
        scene.render.resolution_percentage = 100
        bpy.ops.render.render(scene=scene.name)
    finally:
        camera_data = camera.data
        bpy.data.objects.remove(camera)
        bpy.data.cameras.remove(camera_data)
        bpy.data.scenes.remove(scene)
        bpy.utils.unregister_class(_GPUBootEngine)


def _start():
    gpu.init() if hasattr(gpu, "init") else _boot_render()


def ensure_gpu():
    """Make gpu drawing possible; a no-op where it already is (the UI, or started before).

    CloudError, naming the cause and the fix, where Blender cannot give this process a GPU context."""
    if not bpy.app.background or gpu_available():
        return   # with a window, Blender's own GPU context is always there
    try:
        _start()
    except (RuntimeError, SystemError) as error:
        raise CloudError(f"could not start Blender's GPU backend in background mode ({error}): "
                         "run on a machine with OpenGL or Vulkan drivers (Mesa's llvmpipe will do), "
                         "or without -b") from None
    if not gpu_available():
        raise CloudError("could not start Blender's GPU backend in background mode (it started, "
                         "but drawing still fails): run on a machine with OpenGL or Vulkan drivers (Mesa's "
                         "llvmpipe will do), or without -b")
