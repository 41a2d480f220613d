"""Make Cloud: the active object becomes a cloud source, with settings sized to the object."""

import bpy
import numpy as np

from .. import api
from ..core.model import CloudError
from ..ui.preferences import quality_settings
from .common import ModePoll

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


class IMPOSTOR_CLOUDS_OT_make_cloud(ModePoll, bpy.types.Operator):
    """Make the active object a cloud: a closed mesh is filled with particle blocks, an object with a particle system gets one block per particle"""

    bl_idname = "impostor_clouds.make_cloud"
    bl_label = "Make Cloud"
    bl_options = {"REGISTER", "UNDO"}
    poll_message = "Switch to Object Mode to make a cloud"

    def execute(self, context):
        obj = context.active_object
        try:
            if obj is None:
                raise CloudError("there is no active object: select a closed mesh or an object with a particle system")
            if obj.impostor_cloud.enabled:
                raise CloudError(f"{obj.name!r} is already a cloud: use Refresh Cloud to rebuild it, "
                                 "or Remove Cloud first to start again")
            # The api accepts it (a script may raise the count later); an artist is told now.
            if len(obj.particle_systems) and obj.particle_systems[0].settings.count == 0:
                raise CloudError(f"the particle system of {obj.name!r} emits no particles: "
                                 "raise its Number of particles")
            api.create_cloud(obj, **initial_settings(obj, context))
        except CloudError as error:
            self.report({"ERROR"}, str(error))
            return {"CANCELLED"}
        self.report({"INFO"}, f"{obj.name!r} is now a {obj.impostor_cloud.source.lower()} cloud")
        return {"FINISHED"}


CLASSES = (IMPOSTOR_CLOUDS_OT_make_cloud,)
