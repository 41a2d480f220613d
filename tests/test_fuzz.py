"""Reliability under random use: random cloud settings, cameras, suns, image sizes and edits
between frames (settings changed, objects deleted, the file saved and reloaded, the cloud
operators run, the viewport drawn), through the public ``api`` and the operators as a user
drives them.

Every call either succeeds (a frame: finite, alpha in [0, 1], radiance within the energy bound
of tests/test_stress.py) or raises ``CloudError`` (an operator: reports it and cancels); nothing
else escapes; a refused create_cloud changes nothing. GPU objects, the renderer's GPU memory and
the add-on's own Python objects are the same before and after the whole run (measured on one
fixed frame, as tests/test_lifecycle.py does). The process's resident memory is printed, not
asserted: over 100 scenarios it rose by 230 to 600 MB in steps of up to 180 MB (measured) while
all of the above stayed flat, so the steps are allocator pages and Blender's own data of the
reloaded files, not pinned down further.

Fixed seed (derandomize): ``IMPOSTOR_CLOUDS_FUZZ_EXAMPLES`` scenarios of STEPS frames each
(default 100 x 6 = 600 frames, 55 to 110 s measured here on 2 shared cores); ``make fuzz`` runs
many more (300 scenarios: 282 s).
"""

import gc
import math
import os
import resource

import bpy
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from impostor_clouds import api
from impostor_clouds.core.model import DEPTH_DETAILS, DISTRIBUTIONS, CloudError, CloudSettings, SunLight
from impostor_clouds.scene_bridge import view_from_camera
from scene_builders import add_camera, add_light, cube, emitter
from test_lifecycle import live_gpu_objects
from test_stress import energy_bound
from ui_harness import draw_offscreen, run

# 55 to 110 s measured on 2 shared cores (bpy 5.3.1, 4.5.17).
pytestmark = [pytest.mark.usefixtures("addon"), pytest.mark.slow]

EXAMPLES = int(os.environ.get("IMPOSTOR_CLOUDS_FUZZ_EXAMPLES", "100"))
STEPS = 5

# -- what is drawn ---------------------------------------------------------------------------------

# Kept cheap: at most ~1000 blocks of 48 particles at 48 x 48 pixels (the cube's half-size times
# its scale over the block radius, cubed), impostors up to 128 texels.
_valid = {
    "particles_per_block": st.integers(1, 48),
    "block_radius": st.floats(0.3, 2.0),
    "particle_radius": st.floats(0.005, 1.0),
    "radius_variation": st.floats(0.0, 1.0),
    "density_variation": st.floats(0.0, 1.0),
    "density": st.one_of(st.just(0.0), st.floats(1e-4, 1e4)),
    "albedo": st.tuples(*[st.floats(0.0, 1.0)] * 3),
    "anisotropy": st.floats(-0.99, 0.99),
    "prototype_count": st.integers(1, 4),
    "rotations_per_prototype": st.integers(1, 4),
    "distribution": st.sampled_from(DISTRIBUTIONS),
    "seed": st.integers(0, 2 ** 31 - 1),
    "swirl_speed": st.floats(-10.0, 10.0),
    "slices": st.integers(8, 64),
    "auto_slices": st.booleans(),
    "impostor_resolution": st.integers(8, 128),
    "impostor_views": st.integers(1, 4),
    "depth_detail": st.sampled_from(sorted(DEPTH_DETAILS)),
}
# Values a script may pass by mistake: each must be refused with CloudError.
_invalid = {
    "particles_per_block": st.sampled_from([0, -3, 10001, 2.5]),
    "block_radius": st.sampled_from([0.0, -1.0, math.inf, math.nan]),
    "particle_radius": st.sampled_from([0.0, -0.1, math.nan]),
    "density": st.sampled_from([-1.0, math.nan, math.inf, 1e7]),
    "anisotropy": st.sampled_from([1.0, -1.0, 2.0, math.nan]),
    "albedo": st.sampled_from([(1.5, 0.5, 0.5), (-0.1, 0.0, 0.0), (math.nan, 0.5, 0.5)]),
    "slices": st.sampled_from([0, 4, 7, 65]),
    "impostor_resolution": st.sampled_from([4, 2048]),
    "distribution": st.just("SQUARE"),
    "swirl_speed": st.just(math.nan),
    "depth_detail": st.sampled_from(["ULTRA", 1]),
}


@st.composite
def cloud_settings(draw):
    """Some of the settings (per cloud, and the scene's slices and depth detail), now and then one bad."""
    names = draw(st.lists(st.sampled_from(sorted(_valid)), min_size=1, max_size=len(_valid), unique=True))
    chosen = {name: draw(_valid[name]) for name in names}
    if draw(st.integers(0, 9)) == 0:
        name = draw(st.sampled_from(sorted(_invalid)))
        chosen[name] = draw(_invalid[name])
    return chosen


camera = st.fixed_dictionaries({
    "distance": st.one_of(st.floats(0.05, 1.0), st.floats(3.0, 40.0)),  # inside the cloud, or outside
    "azimuth": st.floats(0.0, 2 * math.pi),
    "elevation": st.floats(-1.5, 1.5),
    "ortho": st.booleans(),
    "lens": st.floats(10.0, 200.0),
})
sun = st.fixed_dictionaries({
    "rotation": st.tuples(*[st.floats(-math.pi, math.pi)] * 3),
    "energy": st.one_of(st.just(0.0), st.floats(0.01, 20.0)),
    "color": st.tuples(*[st.floats(0.0, 1.0)] * 3),
})
# The edits that leave nothing to render (deleting the cloud or camera) rarer than the others.
EDITS = ("none", "settings", "settings", "settings", "move_camera", "move_camera", "move_sun", "add_sun",
         "zero_scale_sun", "delete_cloud", "delete_camera", "delete_sun", "save_and_reload", "save_and_reload",
         "make_cloud", "refresh_cloud", "remove_cloud", "second_cloud", "frame", "frame", "viewport")
step = st.fixed_dictionaries({
    "edit": st.sampled_from(EDITS),
    "settings": cloud_settings(),
    "camera": camera,
    "sun": sun,
    "size": st.tuples(st.integers(8, 48), st.integers(8, 48)),
    "frame": st.integers(1, 50),
    # Now and then over the scene's own (Workbench) render, at the scene's size: the render path.
    "with_scene": st.integers(0, 4).map(lambda k: k == 0),
})
scenario = st.fixed_dictionaries({
    "source": st.sampled_from(["VOLUME", "PARTICLES"]),
    "scale": st.floats(0.5, 1.5),
    "settings": cloud_settings(),
    "camera": camera,
    "suns": st.lists(sun, min_size=0, max_size=2),
    "steps": st.lists(step, min_size=STEPS, max_size=STEPS),
})

# -- the scene a scenario edits --------------------------------------------------------------------


def place_camera(obj, spec):
    direction = np.array([math.cos(spec["elevation"]) * math.cos(spec["azimuth"]),
                          math.cos(spec["elevation"]) * math.sin(spec["azimuth"]), math.sin(spec["elevation"])])
    obj.location = tuple(spec["distance"] * direction)
    # Look at the origin: the camera's -Z along -direction.
    obj.rotation_euler = _look_rotation(-direction)
    obj.data.type = "ORTHO" if spec["ortho"] else "PERSP"
    obj.data.lens = spec["lens"]
    obj.data.ortho_scale = max(2.0 * spec["distance"], 1.0)
    obj.data.clip_start = min(0.01, 0.5 * spec["distance"])


def _look_rotation(forward):
    from mathutils import Vector
    return Vector(forward.tolist()).to_track_quat("-Z", "Y").to_euler()


def place_sun(obj, spec):
    obj.rotation_euler = spec["rotation"]
    obj.data.energy, obj.data.color = spec["energy"], spec["color"]


def apply_settings(scene, obj, chosen):
    """The drawn settings through the api: per-cloud ones to ``obj`` (create_cloud), the others
    (slices, where a version keeps them per scene) to the scene (set_render_settings)."""
    per_cloud = {name: value for name, value in chosen.items() if name in CloudSettings.names()}
    frame_wide = {name: value for name, value in chosen.items() if name not in per_cloud}
    if frame_wide:
        call(api.set_render_settings, scene, **frame_wide)
    if obj is not None:
        before = cloud_state(obj)
        if call(api.create_cloud, obj, **per_cloud) is None:
            assert cloud_state(obj) == before, "a refused create_cloud changed the cloud"


def cloud_state(obj):
    """Every cloud property of ``obj`` (plain values), to see that a refused call changed nothing."""
    group = obj.impostor_cloud
    return {name: tuple(value) if hasattr(value, "__len__") and not isinstance(value, str) else value
            for name in ("enabled", "source", *CloudSettings.names()) for value in (getattr(group, name),)}


def new_cloud(kind, scale, settings, name):
    """A cube (VOLUME) or an emitter of a few particles (PARTICLES) made a cloud by the api."""
    obj = cube(name) if kind == "VOLUME" else emitter(20, name)
    obj.scale = (scale, scale, scale)
    bpy.context.view_layer.update()
    apply_settings(bpy.context.scene, obj, settings)
    return obj


def build(spec):
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    scene.render.engine = "BLENDER_WORKBENCH"
    new_cloud(spec["source"], spec["scale"], spec["settings"], "Cloud")
    place_camera(add_camera(name="Camera"), spec["camera"])
    for index, light in enumerate(spec["suns"]):
        place_sun(add_light(name=f"Sun {index}"), light)
    return scene


def objects_of(kind):
    return [obj for obj in bpy.context.scene.objects if obj.type == kind]


def edit(scene, change, path):
    """Apply one edit between frames, as a user would."""
    kind = change["edit"]
    clouds = [obj for obj in scene.objects if obj.impostor_cloud.enabled]
    suns = objects_of("LIGHT")
    if kind == "settings" and clouds:
        apply_settings(scene, clouds[0], change["settings"])
    elif kind == "move_camera" and scene.camera is not None:
        place_camera(scene.camera, change["camera"])
    elif kind == "move_sun" and suns:
        place_sun(suns[0], change["sun"])
    elif kind == "add_sun":
        place_sun(add_light(name=f"Sun {len(suns)}"), change["sun"])
    elif kind == "zero_scale_sun" and suns:
        suns[0].scale = (1.0, 1.0, 0.0)
    elif kind == "delete_cloud" and clouds:
        bpy.data.objects.remove(clouds[0])
    elif kind == "delete_camera" and scene.camera is not None:
        bpy.data.objects.remove(scene.camera)
    elif kind == "delete_sun" and suns:
        bpy.data.objects.remove(suns[0])
    elif kind == "save_and_reload":
        bpy.ops.wm.save_as_mainfile(filepath=path)
        bpy.ops.wm.open_mainfile(filepath=path)
    elif kind in ("make_cloud", "refresh_cloud", "remove_cloud"):
        target = (objects_of("MESH") or [None])[0]
        operator(getattr(bpy.ops.impostor_clouds, kind), target)
    elif kind == "second_cloud":
        new_cloud("VOLUME", 0.7, change["settings"], "Cloud 2").location = (1.5, 0.0, 0.0)
    elif kind == "frame":
        scene.frame_set(change["frame"])
    elif kind == "viewport" and scene.camera is not None:
        check_viewport(scene, change["size"])
    bpy.context.view_layer.update()
    return bpy.context.scene   # a reloaded file has a new scene


# -- the promises ------------------------------------------------------------------------------------

calls = {"frames": 0, "refused": 0, "combinations": 0}


def call(function, *args, **kwargs):
    """``function``'s result, or None where it raised CloudError; anything else escapes the test."""
    try:
        return function(*args, **kwargs)
    except CloudError as error:
        assert str(error), "a CloudError without a message"
        calls["refused"] += 1
        return None


def operator(op, obj):
    """An operator as a button calls it: it finishes or cancels, reporting why (Blender turns an
    ERROR report into RuntimeError("Error: ...") for a script); a Python traceback escapes."""
    with bpy.context.temp_override(active_object=obj, object=obj, selected_objects=[obj] if obj else []):
        if not op.poll():   # a greyed-out button: nothing to press
            return
    try:
        assert run(op, obj) <= {"FINISHED", "CANCELLED"}
    except RuntimeError as error:
        message = str(error)
        assert message.startswith("Error:") and "Traceback" not in message, message
        calls["refused"] += 1


def energy_limit(scene, width, height):
    """(H, W, 3) bound on radiance per unit alpha (tests/test_stress.py energy_bound): the phase at
    each ray, the largest over the clouds' anisotropies, times the largest albedo, summed over the
    suns (read here from the lamps, not through the add-on). A final render averages n x n
    sub-pixel rays (final_antialias) and the reduced VOLUME grid's colour is a bilinear mean of
    neighbouring texels, so a pixel's bound is the largest of its sub-pixels' and its neighbours'
    (with a wide lens and a strong lobe the phase changes by tens of % across one pixel)."""
    clouds = [obj.impostor_cloud for obj in scene.objects if obj.impostor_cloud.enabled]
    albedo = np.max([tuple(cloud.albedo) for cloud in clouds], axis=0)
    n = scene.impostor_clouds.final_antialias
    view = view_from_camera(scene, scene.camera, width * n, height * n, bpy.context.evaluated_depsgraph_get())
    lights = []
    for obj in objects_of("LIGHT"):
        if obj.data.type == "SUN" and not obj.hide_render:
            z = np.array(obj.matrix_world, dtype=float)[:3, 2]
            lights.append(SunLight(-z / np.linalg.norm(z), np.array(obj.data.color, dtype=float) * obj.data.energy))
    bound = np.max([energy_bound(view, lights, albedo, g) for g in {cloud.anisotropy for cloud in clouds}], axis=0)
    pooled = np.pad(bound.reshape(height, n, width, n, 3).max(axis=(1, 3)), ((1, 1), (1, 1), (0, 0)), mode="edge")
    return np.max([pooled[dy:dy + height, dx:dx + width] for dy in range(3) for dx in range(3)], axis=0)


def check_viewport(scene, size):
    """The viewport's draw of the scene camera's view (what Solid shading shows): drawn or not,
    or CloudError (which the draw handler shows in the panel); a drawn image finite, alpha in [0, 1]."""
    depsgraph = bpy.context.evaluated_depsgraph_get()
    view = view_from_camera(scene, scene.camera, size[0], size[1], depsgraph)
    outcome = call(draw_offscreen, scene, view, depsgraph, view_id="fuzz")
    if outcome is not None and outcome[1]:
        image = outcome[0]
        assert np.all(np.isfinite(image)) and image[..., 3].min() >= 0.0 and image[..., 3].max() <= 1.0


def check_pixels(image):
    assert np.all(np.isfinite(image)), "non-finite pixels"
    alpha, rgb = image[..., 3], image[..., :3]
    assert alpha.min() >= 0.0 and alpha.max() <= 1.0, f"alpha in [{alpha.min()}, {alpha.max()}]"
    assert rgb.min() >= 0.0, f"negative radiance {rgb.min()}"


def check_frame(scene, size, with_scene=False):
    width, height = size
    if with_scene:
        scene.render.resolution_x, scene.render.resolution_y = width, height
        scene.render.resolution_percentage = 100
        outcome = call(api.render_frame, scene, with_scene=True)
    else:
        outcome = call(api.render_frame, scene, width=width, height=height)
    calls["combinations"] += 1
    if outcome is None:
        return
    image, info = outcome
    calls["frames"] += 1
    assert image.shape == (height, width, 4) and image.dtype == np.float32
    assert info["width"] == width and info["height"] == height
    check_pixels(image)
    cloud = info["cloud"] if with_scene else image
    if with_scene:
        check_pixels(cloud)
        # The composite is the cloud over the scene: never less covered than the cloud alone.
        assert np.all(image[..., 3] >= cloud[..., 3] - 1e-6)
    # float32 phase and ray rounding stay within 1 % (as in test_stress).
    limit = cloud[..., 3:] * energy_limit(scene, width, height)
    assert np.all(cloud[..., :3] <= limit * 1.01 + 1e-30), \
        f"radiance / bound up to {np.max(cloud[..., :3] / (limit + 1e-30))}"


# -- the run -----------------------------------------------------------------------------------------


def own_objects():
    """{type name: count} of the add-on's own Python objects alive (BlockSets, caches, renderers)."""
    gc.collect()
    counts = {}
    for obj in gc.get_objects():
        if str(getattr(type(obj), "__module__", "")).startswith("impostor_clouds"):
            counts[type(obj).__name__] = counts.get(type(obj).__name__, 0) + 1
    return counts


def fixed_frame():
    """(live GPU objects, renderer texture bytes, the add-on's Python objects) after rendering one
    fixed small frame in a new file."""
    build({"source": "VOLUME", "scale": 1.0, "camera": {"distance": 7.0, "azimuth": -1.5, "elevation": 0.2,
                                                        "ortho": False, "lens": 50.0},
           "suns": [{"rotation": (0.6, 0.2, 0.3), "energy": 3.0, "color": (1.0, 1.0, 1.0)}],
           "settings": {"particles_per_block": 20, "block_radius": 0.5, "impostor_resolution": 32}})
    image, _ = api.render_frame(bpy.context.scene, width=32, height=32)
    assert image[..., 3].max() > 0.1
    return live_gpu_objects(), api._renderer.texture_bytes(), own_objects()


def rss_mb():
    """The process's resident memory now (MB)."""
    with open("/proc/self/statm") as statm:
        return int(statm.read().split()[1]) * resource.getpagesize() / 2 ** 20


def test_random_use_keeps_every_promise(tmp_path):
    path = str(tmp_path / "fuzz.blend")
    fixed_frame()   # warm: the shaders and pools of a first frame are made once
    before = fixed_frame()
    rss_before = rss_mb()
    calls.update(frames=0, refused=0, combinations=0)

    @settings(max_examples=EXAMPLES, derandomize=True, database=None, deadline=None, print_blob=True,
              suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large,
                                     HealthCheck.function_scoped_fixture])
    @given(scenario)
    def use(spec):
        scene = build(spec)
        check_frame(scene, (24, 24))
        for change in spec["steps"]:
            scene = edit(scene, change, path)
            check_frame(scene, change["size"], change["with_scene"])

    use()
    after = fixed_frame()
    print(f"fuzz: {calls['combinations']} frames asked, {calls['frames']} rendered, {calls['refused']} "
          f"CloudErrors; RSS {rss_before:.0f} -> {rss_mb():.0f} MB; GPU {before} -> {after}")
    assert calls["combinations"] >= EXAMPLES * (STEPS + 1)
    # Both outcomes were exercised: frames and refusals.
    assert calls["frames"] > EXAMPLES and calls["refused"] > 0
    assert after == before, f"GPU objects, renderer memory or the add-on's objects grew: {before} -> {after}"
