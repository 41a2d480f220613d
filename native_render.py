"""The clouds in Blender's own renders run in background mode: ``blender -b file.blend -f N``
and ``-a``, a render farm, a script's ``bpy.ops.render.render(write_still=True)`` or
``(animation=True)``; and F12's image.

What works where (measured, bpy 4.5.17 and 5.3.1 wheels, Workbench, EEVEE, Cycles):
- In background mode the render handlers run on the main thread. Drawing with ``gpu`` works in
  ``render_pre`` of a job's FIRST frame with every engine, and in every handler with Cycles;
  after Workbench or EEVEE rendered a frame, the next ``gpu`` call of the same job crashes the
  process (segmentation fault). So the cloud layer is drawn in ``render_pre``: every frame under
  Cycles, the first frame of the job under a GPU engine (the others print why).
- Changing Blender data between the frames of an animation (``hide_render``, an image
  datablock, the output settings for a linear read-back) crashed the NEXT frame. So within a
  job the only data change is hiding the sources once (Workbench ignores ray visibility) until
  ``render_complete``; an animation's OpenEXR frames get the clouds in ``render_write`` through
  OpenImageIO alone (no Blender data), other formats of an animation stay Blender's (a message).
- A one-frame job (F12 from a script, ``write_still``, ``-f N``) is composited in
  ``render_complete``: the Render Result read back linear, the clouds over it, the written file
  written again with the scene's output settings and colour management (atomically), and the
  composite put in the "Impostor Clouds Render" image. The clouds' shadows on the scene
  (compositing.sun_shadows: their transmittance drawn in ``render_pre``) need one more render
  per shadowing sun, without it: a render started in ``render_complete`` works (4.5.17, 5.3.1),
  one started in ``render_pre`` or ``render_write`` of an animation crashed the process.
- So a Cycles job with OpenEXR output lets Blender cast the shadows (scene option "Shadows in
  Blender's Renders"): in ``render_init`` (adding objects there works, 4.5.17 and 5.3.1) each
  cloud gets a shadow caster, a Volume object seen by shadow rays only showing a .vdb sequence in
  a temporary folder (bake_volume.shadow_caster); ``render_pre`` writes the frame's .vdb (a file,
  not Blender data: the frame's render reads it after the handler) and leaves the cloud layer's
  shadows out, so the plane is not darkened twice; ``render_complete`` / ``render_cancel``
  remove the casters and their files. EEVEE's volumes shadow no surface (measured), Workbench is
  not lit by suns: their animation frames have no cloud shadows (a message; the script's have).
  Without casters a one-frame job's OpenEXR, composited in ``render_write``, is written again
  with the shadows in ``render_complete``.
- In the interface renders run in a thread: nothing is drawn or changed there. After F12 a
  one-shot timer (handlers.py) composites on the main thread into "Impostor Clouds Render" and
  shows it in an Image Editor (not testable in the wheel, which has no interface).
"""

import hashlib
import os
import shutil
import tempfile
import time

import bpy
import numpy as np

from . import api, bake_volume, compositing, scene_bridge
from .core.model import CloudError
from .operators.render_image import show_image, store_image

_GPU_SAFE_ENGINES = {"CYCLES"}          # engines that leave the GPU usable between frames
# Engines in which a Volume object shadows the scene's surfaces. Measured (the plane under a
# shadow caster, 64 x 64): Cycles 44 % darker, as Cycles rendering the medium; EEVEE within 1 % of
# the plane without it (4.5.17 and 5.3.1, volumetric shadows on or off): its volumes shadow no surface.
_SHADOW_ENGINES = {"CYCLES"}
_UNWRITABLE_FORMATS = {"FFMPEG", "AVI_JPEG", "AVI_RAW", "OPEN_EXR_MULTILAYER"}

_job = {}          # this render job: started, frames, gpu_spent (a GPU engine rendered), hidden sources
_frame = {}        # the frame being rendered: number, cloud (H, W, 4), path (its file, when written)


def _wanted(scene):
    """Whether this render gets clouds: the option on, not one of the add-on's own renders."""
    settings = getattr(scene, "impostor_clouds", None)
    return (settings is not None and settings.native_renders and not compositing.internal_render
            and not scene.render.engine.startswith("IMPOSTOR_CLOUDS"))


def job_started(scene):
    """render_init: a new job (one still, or one animation); the clouds' shadow casters made."""
    _job.clear()
    _job.update(started=time.time(), gpu_spent=False, frames=0)
    _frame.clear()
    if _wanted(scene) and bpy.app.background and scene.impostor_clouds.native_shadows:
        _make_casters(scene)


def _no_shadows(why):
    print(f"Impostor Clouds: this render has no cloud shadows on the scene: {why}", flush=True)


def _make_casters(scene):
    """One shadow caster per cloud (bake_volume.shadow_caster) for this job's frames: Blender's own
    render casts the clouds' shadows (render_init is the last moment Blender data may change before
    the frames; each frame's .vdb is written in render_pre, a file, not data)."""
    clouds = scene_bridge.cloud_objects(scene)
    if not clouds:
        return
    engine = scene.render.engine
    if engine == "BLENDER_WORKBENCH":
        _no_shadows("Workbench lights the scene by its studio light, not by the suns: render with Cycles")
        return
    if engine not in _SHADOW_ENGINES or scene.render.image_settings.file_format != "OPEN_EXR":
        # Only OpenEXR animation frames get clouds (frame_written); a one-frame job gets the shadows
        # in render_complete (over_render), the frames of an EEVEE animation none (job_complete says so).
        return
    if not scene_bridge.sun_lights(scene, scene_bridge.evaluated_depsgraph(scene)):
        _no_shadows("no visible Sun lamp lights the scene; add one for the clouds to cast a shadow")
        return
    folder = tempfile.mkdtemp(prefix="impostor_clouds_shadows_")
    frames = range(min(scene.frame_start, scene.frame_current), max(scene.frame_end, scene.frame_current) + 1)
    casters = []
    for cloud in clouds:
        voxel_size = bake_volume.default_voxel_size(cloud, bake_volume.SHADOW_VOXELS_PER_PARTICLE_RADIUS)
        try:
            bake_volume.check_size(cloud, voxel_size)
        except CloudError as error:
            _no_shadows(f"{cloud.name!r}: {error}")
            continue
        casters.append((cloud, bake_volume.shadow_caster(cloud, folder, frames), voxel_size))
    _job.update(casters=casters, caster_folder=folder, caster_frames=frames)


def _bake_casters(scene):
    """render_pre: each shadow caster's .vdb of this frame (the cloud's particles now, voxelised)."""
    casters, frames = _job.get("casters"), _job.get("caster_frames", ())
    if not casters:
        return
    if scene.frame_current not in frames:
        _no_shadows(f"frame {scene.frame_current} is outside the frames {frames.start}-{frames.stop - 1} "
                    "the job began with")
        return
    _evaluated_at_frame(scene)
    baked = _job.setdefault("caster_baked", {})   # cloud name: (its particles' digest, the file)
    for cloud, _, voxel_size in casters:
        particles = bake_volume.cloud_particles(cloud)
        digest = _digest(particles)
        path = bake_volume.frame_path(_job["caster_folder"], cloud.name, scene.frame_current)
        previous = baked.get(cloud.name)
        if previous is not None and previous[0] == digest:
            os.link(previous[1], path)   # a still cloud: the frame before's file again, not voxelised again
        else:
            bake_volume.bake_frame(particles, voxel_size, path)
        baked[cloud.name] = (digest, path)


def _digest(particles):
    """A digest of the particles a bake voxelises: equal digests, equal grids."""
    digest = hashlib.sha1(repr(particles.get("smooth")).encode())
    for key in ("positions", "radii", "densities"):
        digest.update(np.ascontiguousarray(particles[key]).tobytes())
    return digest.digest()


def _remove_casters():
    """The job's shadow casters and their files removed: nothing of them stays in the user's file."""
    for _, caster, _ in _job.pop("casters", ()):
        try:
            bake_volume.remove_volume_object(caster)
        except ReferenceError:
            pass
    folder = _job.pop("caster_folder", None)
    if folder is not None:
        shutil.rmtree(folder, ignore_errors=True)


def end_job():
    """render_complete and render_cancel: the hidden sources shown again, the shadow casters gone."""
    show_sources()
    _remove_casters()


def _evaluated_at_frame(scene):
    """The scene's evaluated depsgraph at the frame being rendered."""
    depsgraph = scene_bridge.evaluated_depsgraph(scene)
    if depsgraph.scene_eval.frame_current != scene.frame_current:
        # An animation job moves the render's own depsgraph to the frame, not the one read here.
        scene.frame_set(scene.frame_current)


def cloud_layer(scene):
    """The clouds of the current frame occluded by the scene, drawn now: (cloud, transmittance,
    shadows), render_frame's ``cloud`` layer (premultiplied linear, (H, W, 4)), its transmittance
    over the scene's sub-pixels (compositing.composite) and its ``shadows`` (sun name:
    transmittance at the surfaces, compositing.sun_shadows; the renders without those suns
    come after Blender's render, in ``over_render``)."""
    _evaluated_at_frame(scene)
    with compositing.inside_blenders_render():
        _, info = api.render_frame(scene, with_scene=True, depth_layer=False)
    # A copy: the renderer's image may alias a GPU read-back buffer that the next frame reuses.
    transmittance = info["transmittance"]
    return (np.array(info["cloud"], dtype=np.float32, copy=True),
            None if transmittance is None else np.array(transmittance, dtype=np.float32, copy=True),
            list(info["shadows"].items()))


def over_render(layer, scene_image, scene=None):
    """The ``cloud_layer`` over Blender's own render (or one of its EXR's RGBA). Given ``scene``
    (after the job's render: a render may start again) the clouds' shadows too, one more render
    of the scene per shadowing sun (compositing.without_suns); between the frames of an
    animation a render crashed the next frame (bpy 4.5.17 and 5.3.1), so those have none."""
    cloud, transmittance, shadows = layer
    if shadows and scene is not None:
        scene_image = compositing.without_suns(scene, scene_image, shadows, scene_bridge.cloud_objects(scene))
    return compositing.composite(cloud, scene_image, transmittance)


def _skip(scene, why):
    print(f"Impostor Clouds: frame {scene.frame_current} has no clouds: {why}", flush=True)


def before_frame(scene):
    """render_pre: draw the cloud layer while the GPU is usable, hide the sources for the frame."""
    _frame.clear()
    _job["frames"] = _job.get("frames", 0) + 1
    if not _wanted(scene) or not bpy.app.background:
        return
    try:
        _bake_casters(scene)
    except (CloudError, OSError) as error:
        _no_shadows(str(error))
    if _job.get("gpu_spent"):
        _skip(scene, f"{scene.render.engine} cannot share the GPU after the first frame of a job; "
                     "render with Cycles, one frame per job (-f N), or scripts/render_animation.py")
        return
    clouds = scene_bridge.cloud_objects(scene)
    if not clouds:
        return
    try:
        cloud = cloud_layer(scene)
    except (CloudError, SystemError, RuntimeError) as error:
        # SystemError: no GPU in this process (a render started before any file was loaded).
        _skip(scene, str(error))
        return
    if scene.render.engine not in _GPU_SAFE_ENGINES:
        # Only this first frame gets clouds. Workbench ignores ray visibility: the sources are
        # hidden for the whole job (hide_render) and shown again in render_complete; a change
        # between the frames of an animation crashed its next frame (bpy 5.3.1). Cycles keeps
        # them out by the ray visibility Make Cloud set (and hide_render would hide the clouds).
        _job["gpu_spent"] = True
        hidden = [obj for obj in clouds if not obj.hide_render]
        for obj in hidden:
            obj.hide_render = True
        _job["hidden"] = hidden
    if _job.get("casters"):
        cloud = (*cloud[:2], [])   # Blender's render has the shadows: not darkened twice
    _frame.update(number=scene.frame_current, cloud=cloud)


def show_sources():
    """Show the sources hidden for the job again (render_complete, render_cancel)."""
    for obj in _job.pop("hidden", ()):
        try:
            obj.hide_render = False
        except ReferenceError:
            pass


def _written_path(scene):
    """The file Blender just wrote for this frame (an animation frame, or the still's path)."""
    candidates = [bpy.path.abspath(scene.render.frame_path(frame=scene.frame_current))]
    still = bpy.path.abspath(scene.render.filepath)
    candidates += [still, still + scene.render.file_extension]
    existing = [path for path in candidates if os.path.isfile(path)
                and os.path.getmtime(path) >= _job.get("started", 0) - 1.0]
    return max(existing, key=os.path.getmtime) if existing else None


def frame_written(scene):
    """render_write: a linear EXR gets the clouds now (OpenImageIO only); other formats wait
    for render_complete, which composites them when the job was one frame."""
    if "cloud" not in _frame:
        return
    settings = scene.render.image_settings
    path = _written_path(scene)
    if path is None:
        _skip(scene, "its file was not found after Blender wrote it")
    elif settings.file_format == "OPEN_EXR":
        layer = _frame["cloud"]
        _rewrite_exr(path, lambda rgba: over_render(layer, rgba))
        if layer[2]:   # shadows: only render_complete may render them, for a one-frame job
            _frame["exr"] = path
            _job["unshadowed"] = _job.get("unshadowed", 0) + 1
    elif settings.file_format in _UNWRITABLE_FORMATS:
        _skip(scene, f"{settings.file_format} output cannot be rewritten: write PNG or EXR frames")
    else:
        _frame["path"] = path


def _rewrite_exr(path, new_rgba):
    """The RGBA of the linear EXR at ``path`` replaced by ``new_rgba(rgba)`` (the clouds over
    Blender's render), its other channels kept; atomically."""
    io = compositing.oiio()
    buffer = io.ImageBuf(path)
    spec = buffer.spec()
    names = list(spec.channelnames)
    pixels = compositing.read_image(path)
    rgba = [names.index(name) for name in ("R", "G", "B", "A")]
    pixels[..., rgba] = new_rgba(pixels[..., rgba])
    out_spec = io.ImageSpec(spec)
    out_spec.set_format(io.FLOAT)
    with compositing.atomic_output(path) as temporary:
        output = io.ImageOutput.create(temporary)
        if output is None or not output.open(temporary, out_spec) or \
                not output.write_image(np.ascontiguousarray(pixels[::-1], dtype=np.float32)):
            raise CloudError(f"cannot write {path}: {io.geterror()}")
        output.close()


def job_complete(scene):
    """render_complete: a one-frame job (F12, write_still, -f N) gets its composite: the
    written file again and the "Impostor Clouds Render" image. Blender data may change only now:
    doing it between the frames of an animation crashed the next frame (bpy 5.3.1)."""
    end_job()
    if "cloud" not in _frame:
        return
    if _job.get("frames", 0) != 1:
        if "path" in _frame:
            _skip(scene, "animation frames get clouds only as OpenEXR (or render them with "
                         "scripts/render_animation.py)")
        if _job.get("unshadowed"):
            print(f"Impostor Clouds: {_job['unshadowed']} frames have no cloud shadows on the scene: Blender's "
                  "animation renders allow no second render (scripts/render_animation.py has them)", flush=True)
        return
    # Read before over_render's renders for the shadows replace the Render Result.
    layer, path = _frame["cloud"], _frame.get("path")
    exr = _frame.get("exr")
    image = over_render(layer, compositing.read_render_result(scene), scene)
    if path is not None:
        write_like_blender(path, image, scene)
    if exr is not None:   # its clouds were laid in render_write; now with their shadows
        _rewrite_exr(exr, lambda rgba: image)
    store_image(image)


def write_like_blender(path, image, scene):
    """``image`` saved to ``path`` with the scene's output settings and colour management, atomically."""
    height, width = image.shape[:2]
    buffer = bpy.data.images.new("impostor_clouds_native", width, height, alpha=True, float_buffer=True)
    try:
        buffer.pixels.foreach_set(np.ascontiguousarray(image, dtype=np.float32).ravel())
        with compositing.atomic_output(path) as temporary:
            buffer.save_render(temporary, scene=scene)
    finally:
        bpy.data.images.remove(buffer)


def show_after_render(scene):
    """The interface's F12, after the render: the composite into the image and an Image Editor
    (main thread, from a one-shot timer). Returns None (the timer does not repeat)."""
    try:
        if _wanted(scene) and scene_bridge.cloud_objects(scene):
            layer = cloud_layer(scene)
            image = over_render(layer, compositing.read_render_result(scene), scene)
            show_image(bpy.context, store_image(image))
    except (CloudError, KeyError, ReferenceError) as error:
        print(f"Impostor Clouds: the render has no clouds: {error}", flush=True)
    return None
