"""What a cloud will cost before it is built (core/cost.py counted from the Blender objects), the
budgets of ui/preferences.py, and the refusal the API and the viewport make above them.

The per-unit costs are measured once per session (gpu_shaders/calibration.py) the first time an
estimate is asked for with a GPU; without one, the costs measured on the development machine
(llvmpipe, 2 cores, bpy 4.5) stand in until there is.
"""

import numpy as np

from . import compositing, scene_bridge
from .core import cost
from .core.model import CloudError
from .core.sky import slice_set_count
from .scene_depth import evaluated_mesh_arrays
from .ui.preferences import budgets

# Measured with gpu_shaders/calibration.py on llvmpipe (Mesa 22.3, 2 shared cores), bpy 4.5:
# the middle of three runs. Used only while no GPU context exists to calibrate with.
MEASURED_COSTS = {"tiles": 4.1e-4, "impostor_fragments": 4.0e-8, "light_instances": 5.5e-6, "light_texels": 4.4e-8,
                  "frame": 7.0e-4, "gather_instances": 3.4e-5, "gather_pixels": 6.4e-7, "build": 2.0e-3,
                  "grid_points": 0.0, "blocks": 3.4e-6, "prototype_particles": 4.0e-8}

_costs = None
# Clouds confirmed over the budget (Build Anyway): cache key -> the settings confirmed.
_confirmed = {}


def calibrated():
    return _costs is not None


def costs(measure=True):
    """Per-unit costs of this session, calibrated at the first call that has a GPU (``measure``
    False: the stand-in costs until then, for a draw that must not wait for the calibration)."""
    global _costs
    if _costs is None and measure:
        from .gpu_start import gpu_available
        if not gpu_available():
            return MEASURED_COSTS
        from .gpu_shaders.calibration import calibrate
        _costs = calibrate()
    return _costs if _costs is not None else MEASURED_COSTS


def workload(obj, depsgraph, settings=None, source=None):
    """The core Workload of cloud source ``obj`` with ``settings`` (default its own), counted
    from its evaluated mesh or alive particles; nothing is built."""
    settings = settings or obj.impostor_cloud.to_settings().validated()
    source = source or obj.impostor_cloud.source
    obj_eval = obj.evaluated_get(depsgraph)
    if source == "VOLUME":
        vertices, triangles = evaluated_mesh_arrays(obj_eval) if obj.type == "MESH" else (np.zeros((0, 3)), ())
        world = np.asarray(vertices, dtype=float) @ np.array(obj_eval.matrix_world, dtype=float)[:3, :3].T
        return cost.volume_workload(world, triangles, settings)
    if len(obj_eval.particle_systems) == 0:
        return cost.particle_workload(0, settings.block_radius, settings)
    particles = obj_eval.particle_systems[0].particles
    locations = np.empty(len(particles) * 3, dtype=np.float32)
    states = np.empty(len(particles), dtype=np.int32)
    particles.foreach_get("location", locations)
    particles.foreach_get("alive_state", states)
    alive = locations.reshape(-1, 3)[states == scene_bridge._ALIVE]
    radius = 0.5 * float(np.linalg.norm(np.ptp(alive, axis=0))) if len(alive) else 0.0
    return cost.particle_workload(len(alive), radius + settings.block_radius, settings)


def _light_count(scene, depsgraph):
    try:
        return max(1, slice_set_count(scene_bridge.frame_lights(scene, depsgraph)))
    except CloudError:
        return 1


def pixels_per_unit(view, center):
    """Screen pixels per world unit at world point ``center`` seen by ``view``."""
    p = np.asarray(view.projection_matrix, dtype=float)
    if not view.is_perspective:
        return abs(p[0, 0]) * 0.5 * view.width
    depth = -(np.asarray(view.view_matrix, dtype=float) @ np.append(center, 1.0))[2]
    return abs(p[0, 0]) * 0.5 * view.width / max(float(depth), 1e-6)


def _inputs(scene, depsgraph, clouds, view, settings, source):
    """(workloads, RenderSettings, light count, pixels per unit) of ``clouds``."""
    settings_list = [settings or obj.impostor_cloud.to_settings().validated() for obj in clouds]
    loads = [workload(obj, depsgraph, s, source) for obj, s in zip(clouds, settings_list)]
    scale = None
    if view is not None and clouds:
        center = np.mean([np.array(obj.evaluated_get(depsgraph).matrix_world)[:3, 3] for obj in clouds], axis=0)
        scale = pixels_per_unit(view, center)
    return loads, scene_bridge.frame_render_settings(scene, settings_list), _light_count(scene, depsgraph), scale


def estimate(scene, depsgraph, clouds, width, height, view=None, settings=None, source=None, measure=True):
    """The core Estimate of building ``clouds`` and one ``width`` x ``height`` frame.
    ``settings``/``source``: what a single cloud is about to get, instead of its own."""
    loads, frame_settings, lights, scale = _inputs(scene, depsgraph, clouds, view, settings, source)
    return cost.estimate(loads, frame_settings, lights, width, height, costs(measure), scale)


def confirm(obj):
    """Build ``obj`` with its current settings even over the budget (the Build Anyway button)."""
    _confirmed[scene_bridge._cache_key(obj)] = obj.impostor_cloud.to_settings()


def confirmed(obj):
    return _confirmed.get(scene_bridge._cache_key(obj)) == obj.impostor_cloud.to_settings()




def check(scene, depsgraph, clouds, width=256, height=256, view=None, allow_large=False, settings=None,
          source=None, measure=True, frame=True):
    """CloudError naming the counts and the setting that would fix it when building ``clouds``
    (unless all are built already) and, with ``frame``, rendering one ``width`` x ``height`` frame
    would go over the preferred budgets; nothing is checked with ``allow_large``. Returns the
    Estimate (None with ``allow_large``)."""
    if allow_large or not clouds:
        return None
    particle_budget, time_budget, _ = budgets()
    loads, frame_settings, lights, scale = _inputs(scene, depsgraph, clouds, view, settings, source)
    include_build = settings is not None or not built(clouds, depsgraph)
    return cost.check_budget([obj.name for obj in clouds], loads, frame_settings, lights, width, height,
                             costs(measure), particle_budget, time_budget, scale, include_build, frame)


def built(clouds, depsgraph):
    """Whether every cloud of ``clouds`` has its blocks built for its settings and mesh as they
    are (the build then costs nothing more; scene_bridge.is_built)."""
    return all(scene_bridge.is_built(obj, depsgraph) for obj in clouds)


def animation_line(scene, frames):
    """The first progress line of an animation render: the clouds' counts and the estimated time
    of the clouds for ``frames`` frames at the scene's render size."""
    # The gather draws final_antialias^2 samples per pixel of the render.
    samples = scene.impostor_clouds.final_antialias
    width, height = compositing.render_size(scene)
    try:
        depsgraph = scene_bridge.evaluated_depsgraph(scene)
        clouds = scene_bridge.cloud_objects(scene, depsgraph.view_layer)
        view = scene_bridge.view_from_camera(scene, scene.camera, samples * width, samples * height, depsgraph)
        result = estimate(scene, depsgraph, clouds, samples * width, samples * height, view)
    except CloudError as error:
        return f"estimate: not available ({error})"
    total = result.build_seconds + frames * result.frame_seconds
    return (f"estimate: {result.summary()} at {width} x {height} ({samples} x {samples} samples a pixel); the "
            f"clouds of {frames} frame(s) in about {cost.duration(total)} (the scene's own render not counted)")
