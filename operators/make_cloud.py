"""Make Cloud: the active object becomes a cloud source, with settings sized to the object.
Built in steps with a progress bar; Esc cancels and leaves the object as it was; a cloud over the
particle or time budget asks first."""

import bpy
from bpy.props import BoolProperty
import numpy as np

from .. import api, budget, scene_bridge, source_display, viewport_draw
from ..core.model import CloudError
from ..ui.preferences import quality_settings
from .common import ModePoll
from .modal_steps import StepJob, invoke_checked, modal_step, run_job

# A new cloud is about this many blocks thick across the object's largest dimension: a volume
# gets blocks of that size, a particle system the optical depth of that many blocks.
_BLOCKS_ACROSS = 4
# Particle and density defaults relative to the block radius, as CloudSettings' defaults
# (particle_radius 0.12, density 2.0 for block_radius 0.5 and 200 particles per block).
_PARTICLE_TO_BLOCK = 0.24
_DENSITY_TIMES_RADIUS_AND_COUNT = 2.0 * 0.5 * 200


def _initial_block_radius(obj, size):
    """World block radius for a new cloud on ``obj``: a few blocks across a volume, or about the
    spacing of the particles of a particle system (so neighbouring blocks overlap)."""
    if not len(obj.particle_systems):
        return size / _BLOCKS_ACROSS
    count = max(1, obj.particle_systems[0].settings.count)
    extent = [d for d in obj.dimensions if d > 1e-6] or [1.0]
    return (float(np.prod(extent)) / count) ** (1.0 / len(extent))


def initial_settings(obj, context):
    """The settings a new cloud on ``obj`` starts with: the preferred quality preset, block and
    particle sizes from the object's size, and a density that gives the whole cloud the optical
    depth of the default cube cloud, whatever the object's size, source and particle count."""
    settings = quality_settings(context)
    size = min(max(max(obj.dimensions), 1e-3), 1e4)
    radius = min(max(_initial_block_radius(obj, size), 1e-3), 1e3)
    settings["block_radius"] = radius
    settings["particle_radius"] = _PARTICLE_TO_BLOCK * radius
    settings["density"] = _DENSITY_TIMES_RADIUS_AND_COUNT / ((size / _BLOCKS_ACROSS) * settings["particles_per_block"])
    return settings


def _checked(context):
    """(object, its initial settings), or CloudError for what cannot become a cloud."""
    obj = context.active_object
    if obj is None:
        raise CloudError("there is no active object: select a closed mesh or an object with a particle system")
    if obj.impostor_cloud.enabled:
        raise CloudError(f"{obj.name!r} is already a cloud: use Refresh Cloud to rebuild it, "
                         "or Remove Cloud first to start again")
    # The api accepts it (a script may raise the count later); an artist is told now.
    if len(obj.particle_systems) and obj.particle_systems[0].settings.count == 0:
        raise CloudError(f"the particle system of {obj.name!r} emits no particles: "
                         "raise its Number of particles")
    return obj, initial_settings(obj, context)


def _make_job(operator, context):
    """The job: the settings applied at once, the blocks built in steps; undone on cancel."""
    obj, settings = _checked(context)
    allow_large = getattr(operator, "allow_large", False)
    before = _snapshot(obj.impostor_cloud)
    api.create_cloud(obj, allow_large=allow_large, build=False, **settings)
    if allow_large:
        budget.confirm(obj)
    depsgraph = context.evaluated_depsgraph_get()

    def steps():
        yield from scene_bridge.build_steps(obj, depsgraph)
        scene_bridge.block_set(obj, depsgraph)   # what the first frame would say (a thin mesh)
        yield 1.0

    return StepJob(f"Make Cloud {obj.name!r}", steps(), undo=lambda: _restore(obj, before))


def _finished(operator, context, job):
    obj = context.active_object
    viewport_draw.tag_viewports(context)
    operator.report({"INFO"}, f"{obj.name!r} is now a {obj.impostor_cloud.source.lower()} cloud")
    return {"FINISHED"}


def _snapshot(group):
    """Every cloud property of ``group`` (to put back on cancel)."""
    return {name: (tuple(value) if hasattr(value, "__len__") and not isinstance(value, str) else value)
            for name in group.bl_rna.properties.keys() if name != "rna_type"
            for value in (getattr(group, name),)}


def _restore(obj, values):
    """Put back the cloud properties and the source's display as they were before the job."""
    group = obj.impostor_cloud
    for name, value in values.items():
        setattr(group, name, value)
    source_display.restore_source(obj)
    scene_bridge.invalidate(obj, scene_bridge.BLOCKS)


class IMPOSTOR_CLOUDS_OT_make_cloud(ModePoll, bpy.types.Operator):
    """Make the active object a cloud: a closed mesh is filled with particle blocks, an object with a particle system gets one block per particle"""

    bl_idname = "impostor_clouds.make_cloud"
    bl_label = "Make Cloud"
    bl_options = {"REGISTER", "UNDO"}
    poll_message = "Switch to Object Mode to make a cloud"

    allow_large: BoolProperty(name="Allow Large", default=False, options={"HIDDEN", "SKIP_SAVE"},
                              description="Build even over the particle or time budget (the preferences)")

    def invoke(self, context, event):
        def check():
            obj, settings = _checked(context)
            source = "PARTICLES" if len(obj.particle_systems) else "VOLUME"
            budget.check(context.scene, context.evaluated_depsgraph_get(), [obj],
                         settings=obj.impostor_cloud.to_settings().with_changes(**settings).validated(),
                         source=source, frame=False)

        return invoke_checked(self, context, event, check, "Build a large cloud?")

    def execute(self, context):
        return run_job(self, context, _make_job, _finished)

    def modal(self, context, event):
        return modal_step(self, context, event, _finished)


CLASSES = (IMPOSTOR_CLOUDS_OT_make_cloud,)
