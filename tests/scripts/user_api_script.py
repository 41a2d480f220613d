"""A user's script, as run by ``blender -b -P user_api_script.py -- PKGROOT`` (here: the bpy wheel's
python): only the public ``api``, nothing started before. Prints one JSON line of what it got.

Installed, Blender enables the extension at startup and disables it at quit; with the wheel the
script makes those two calls itself. Nothing else of the add-on is touched.
"""

import json
import math
import sys

sys.path.insert(0, sys.argv[sys.argv.index("--") + 1])

import bpy  # noqa: E402
import numpy as np  # noqa: E402

import impostor_clouds  # noqa: E402

impostor_clouds.register()   # what Blender does for an enabled extension
from impostor_clouds import api  # noqa: E402
from impostor_clouds.core.model import CloudError  # noqa: E402

api.release_gpu()   # nothing held yet: a no-op, not an error
bpy.ops.wm.read_factory_settings(use_empty=True)
scene = bpy.context.scene
bpy.ops.mesh.primitive_cube_add(size=1.0)
cube = bpy.context.object
bpy.ops.object.camera_add(location=(0.0, -6.0, 0.0), rotation=(math.pi / 2, 0.0, 0.0))
scene.camera = bpy.context.object
bpy.ops.object.light_add(type="SUN", rotation=(0.4, 0.3, 0.0))
bpy.context.object.data.energy = 3.0
scene.render.engine = "BLENDER_WORKBENCH"
scene.render.resolution_x = scene.render.resolution_y = 64
scene.render.resolution_percentage = 100

api.create_cloud(cube, block_radius=0.25, density=8.0, impostor_resolution=16)
api.set_render_settings(scene, self_shadowing=True)
image, info = api.render_frame(scene)
composite, scene_info = api.render_frame(scene, with_scene=True)
blocks = api.refresh_cloud(cube)
particles = api.expand_particles(cube)
api.release_gpu()
again, _ = api.render_frame(scene)   # after releasing: a new renderer, the same image
try:
    api.create_cloud(cube, density=-1.0)
    refused = ""
except CloudError as error:
    refused = str(error)
api.remove_cloud(cube)
print("RESULT " + json.dumps({
    "version": bpy.app.version_string,
    "removed": not cube.impostor_cloud.enabled,
    "shape": list(image.shape),
    "finite": bool(np.all(np.isfinite(image)) and np.all(np.isfinite(composite))),
    "alpha_max": float(image[..., 3].max()),
    "composite_covers_cloud": bool(np.all(composite[..., 3] >= image[..., 3] - 1e-5)),
    "cloud_matches": bool(np.allclose(scene_info["cloud"], image, atol=1e-5)),
    "refused": refused,
    "self_shadowing": bool(info["render_settings"].self_shadowing),
    "particles": [len(particles["radii"]), info["particles"], blocks * cube.impostor_cloud.particles_per_block],
    "again_matches": bool(np.allclose(again, image, atol=1e-6)),
}), flush=True)
impostor_clouds.unregister()   # what Blender does at quit (bpy 4.5 crashes at exit with it registered)
