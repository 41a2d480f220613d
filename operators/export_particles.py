"""Export Particles: the active cloud's world particles at the current frame, as a .npz file."""

import os
import tempfile

import bpy
import numpy as np
from bpy.props import StringProperty
from bpy_extras.io_utils import ExportHelper

from .. import api
from ..core.model import CloudError
from .common import ModePoll, active_cloud

# The arrays written, in world space: positions (N,3), radii (N,), densities (N,) extinction
# per world unit, albedo (N,3), anisotropy (N,).
EXPORTED = ("positions", "radii", "densities", "albedo", "anisotropy")


def write_particles(path, particles):
    """Write the particle arrays to ``path`` as .npz, atomically: a reader sees the old file or
    the whole new one, never a partial write."""
    directory = os.path.dirname(os.path.abspath(path))
    handle, temporary = tempfile.mkstemp(prefix=".impostor_clouds_", suffix=".npz", dir=directory)
    try:
        with os.fdopen(handle, "wb") as stream:
            np.savez(stream, **{name: np.asarray(particles[name]) for name in EXPORTED})
        os.replace(temporary, path)
    except BaseException:
        os.unlink(temporary)
        raise


class IMPOSTOR_CLOUDS_OT_export_particles(ModePoll, bpy.types.Operator, ExportHelper):
    """Write the active cloud's particles of the current frame (world positions, radii, densities, albedo) to a .npz file"""

    bl_idname = "impostor_clouds.export_particles"
    bl_label = "Export Cloud Particles"
    bl_options = {"REGISTER"}

    filename_ext = ".npz"
    filter_glob: StringProperty(default="*.npz", options={"HIDDEN"})
    poll_message = "Switch to Object Mode to export a cloud"

    def execute(self, context):
        path = bpy.path.abspath(self.filepath)
        try:
            obj = active_cloud(context)
            if not os.path.isdir(os.path.dirname(os.path.abspath(path))):
                raise CloudError(f"the folder of {path} does not exist: choose an existing folder")
            particles = api.expand_particles(obj)
            write_particles(path, particles)
        except CloudError as error:
            self.report({"ERROR"}, str(error))
            return {"CANCELLED"}
        except OSError as error:
            self.report({"ERROR"}, f"cannot write {path}: {error.strerror}; choose another file or folder")
            return {"CANCELLED"}
        self.report({"INFO"}, f"wrote {len(particles['radii'])} particles of {obj.name!r} to {path}")
        return {"FINISHED"}


CLASSES = (IMPOSTOR_CLOUDS_OT_export_particles,)
