"""EEVEE volumetrics of the same OpenVDB volume, as a real-time peer.

EEVEE renders volumes in a froxel grid (tile size in pixels x steps in depth, spread between
``volumetric_start`` and ``volumetric_end``), single scattering, with optional volumetric
shadows. One frame here is one ``render.render`` with one temporal sample (as a viewport frame
is), timed warm: the first render compiles the shaders and is reported apart.
"""

import time

import bpy

from .cycles_reference import read_exr, volume_scene


def eevee_engine():
    """The EEVEE engine identifier of this Blender (4.2 to 4.5 call it BLENDER_EEVEE_NEXT)."""
    names = {item.identifier for item in bpy.types.RenderSettings.bl_rna.properties["engine"].enum_items}
    return "BLENDER_EEVEE_NEXT" if "BLENDER_EEVEE_NEXT" in names else "BLENDER_EEVEE"


def variants(camera_distance, cloud_radius):
    """EEVEE settings to compare: its defaults, and the best volume settings (smallest tiles,
    many steps, shadows on, the froxel depth range fitted to the cloud)."""
    near = max(0.1, camera_distance - 1.2 * cloud_radius)
    far = camera_distance + 1.2 * cloud_radius
    return {
        "eevee_default": {},
        "eevee_best": {"volumetric_tile_size": "2", "volumetric_samples": 256,
                       "volumetric_sample_distribution": 0.0, "use_volumetric_shadows": True,
                       "volumetric_shadow_samples": 64, "volumetric_start": near, "volumetric_end": far},
    }


def render_eevee(job, settings, frames, exr_path):
    """Render ``job``'s volume scene (see cycles_reference.render_jobs) with EEVEE ``settings``.

    Returns ``(image, first_seconds, frame_seconds list)``: the image of the last frame, the
    first (compiling) render, and ``frames`` warm renders.
    """
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = volume_scene(job)
    scene.render.engine = eevee_engine()
    eevee = scene.eevee
    eevee.taa_render_samples = 1
    for name, value in settings.items():
        setattr(eevee, name, value)
    scene.render.filepath = str(exr_path)
    start = time.perf_counter()
    bpy.ops.render.render(write_still=True, scene=scene.name)
    first = time.perf_counter() - start
    seconds = []
    for _ in range(int(frames)):
        start = time.perf_counter()
        bpy.ops.render.render(write_still=True, scene=scene.name)
        seconds.append(time.perf_counter() - start)
    return read_exr(exr_path), first, seconds
