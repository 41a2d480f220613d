"""Render a .blend's cloud animation from the command line, inside Blender or with the bpy wheel.

    blender -b scene.blend -P scripts/render_animation.py -- --output DIR [options]
    .venv-5.3/bin/python scripts/render_animation.py scene.blend --output DIR [options]

Options: --frames A-B (default: the scene's range), --frame-step N (the scene's), --format png|exr|both (png),
--resolution-percent N (the scene's), --skip-existing (resume: keep frames already written).
Each frame is the scene rendered by its own engine with the clouds composited over it, written
as DIR/frame_NNNN.png / .exr. A bad invocation prints why on stderr, exits non-zero and writes
nothing.
"""

import argparse
import importlib
import importlib.util
import os
import sys
import tempfile
import time

import bpy

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PACKAGE = "impostor_clouds"
CLOUD_ERROR = ()  # the package's CloudError, once it is loaded


class UsageError(Exception):
    """A bad invocation: the message says what and how to fix it."""


def frame_range(text):
    """'A-B' or 'A' -> range of frames (argparse type)."""
    try:
        first, _, last = text.partition("-") if not text.startswith("-") else (text, "", "")
        first, last = int(first), int(last or first)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a frame range: write it as A-B, e.g. 1-48") from None
    if last < first:
        raise argparse.ArgumentTypeError(f"frame range {text!r} ends before it starts: write the first frame first")
    return range(first, last + 1)


def percent(text):
    try:
        value = int(text)
    except ValueError:
        value = 0
    if not 1 <= value <= 1000:
        raise argparse.ArgumentTypeError(f"{text!r} is not a resolution percentage: give a whole number from 1 to 1000")
    return value


def step(text):
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1:
        raise argparse.ArgumentTypeError(f"{text!r} is not a frame step: give a whole number of at least 1")
    return value


def parse_arguments(inside_blender):
    parser = argparse.ArgumentParser(
        prog="blender -b scene.blend -P render_animation.py --" if inside_blender else "render_animation.py",
        description="Render the clouds of a .blend over its scene, frame by frame.")
    if not inside_blender:
        parser.add_argument("blend", help="the .blend file to render")
    parser.add_argument("--output", required=True, help="folder for frame_NNNN.png / .exr (created if missing)")
    parser.add_argument("--frames", type=frame_range, help="frames A-B (default: the scene's frame range)")
    parser.add_argument("--frame-step", type=step, help="render every Nth frame (default: the scene's frame step)")
    parser.add_argument("--format", choices=("png", "exr", "both"), default="png")
    parser.add_argument("--resolution-percent", type=percent, help="render size in percent (default: the scene's)")
    parser.add_argument("--skip-existing", action="store_true", help="keep frames already written (resume)")
    argv = sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else ([] if inside_blender else sys.argv[1:])
    return parser.parse_args(argv)


def load_package():
    """The add-on: the installed extension when Blender enabled it, else this repository's copy."""
    global CLOUD_ERROR
    package = _installed_package() or _repository_package()
    CLOUD_ERROR = importlib.import_module(package.__name__ + ".core.model").CloudError
    return package


def _installed_package():
    for name, module in sys.modules.items():
        if name.startswith("bl_ext.") and name.endswith("." + PACKAGE):
            return module
    return None


def _repository_package():
    if PACKAGE not in sys.modules:
        spec = importlib.util.spec_from_file_location(
            PACKAGE, os.path.join(REPO, "__init__.py"), submodule_search_locations=[REPO])
        package = importlib.util.module_from_spec(spec)
        sys.modules[PACKAGE] = package
        spec.loader.exec_module(package)
        package.register()
    return sys.modules[PACKAGE]


def open_blend(path):
    if not os.path.isfile(path):
        raise UsageError(f"{path}: no such .blend file; give the path of an existing .blend")
    if not os.access(path, os.R_OK):
        raise UsageError(f"{path}: cannot read the .blend (permission denied); check its permissions")
    try:
        bpy.ops.wm.open_mainfile(filepath=path, load_ui=False)
    except RuntimeError as error:
        raise UsageError(f"{path}: Blender cannot open it ({str(error).strip()}); is it a .blend file?") from None


def check_output_folder(path):
    """Raise UsageError unless ``path`` is, or can be created as, a writable folder (creates nothing)."""
    existing = os.path.abspath(path)
    while not os.path.exists(existing):
        existing = os.path.dirname(existing)
    if not os.path.isdir(existing):
        raise UsageError(f"output folder {path}: {existing} is a file, not a folder; choose another output folder")
    try:
        # Writing is the only reliable test (permissions, read-only mounts, running as root).
        with tempfile.TemporaryFile(dir=existing):
            pass
    except OSError as error:
        raise UsageError(f"output folder {path} is not writable ({error.strerror}); choose another output folder") \
            from None


def progress_printer(total, started):
    """The per-frame callback of render_frames that prints frame, time and ETA."""
    rendered_seconds = []

    def report(index, frame, seconds, skipped):
        if not skipped:
            rendered_seconds.append(seconds)
        mean = sum(rendered_seconds) / len(rendered_seconds) if rendered_seconds else 0.0
        state = "kept (exists)" if skipped else f"{seconds:6.2f} s"
        print(f"frame {frame:4d} ({index + 1}/{total}) {state}, elapsed {time.perf_counter() - started:6.1f} s, "
              f"ETA {(total - index - 1) * mean:6.1f} s", flush=True)

    return report


def main():
    # Blender runs a -P script after loading the .blend named before it; the bpy wheel starts
    # with no file, and its script is given the .blend to open.
    inside_blender = bool(bpy.app.binary_path) or bool(bpy.data.filepath)
    arguments = parse_arguments(inside_blender)
    check_output_folder(arguments.output)
    package = load_package()
    if inside_blender:
        if not bpy.data.filepath:
            raise UsageError("no .blend is open: run blender -b scene.blend -P render_animation.py -- --output DIR")
    else:
        open_blend(arguments.blend)
    importlib.import_module(package.__name__ + ".gpu_start").ensure_gpu()
    scene_bridge = importlib.import_module(package.__name__ + ".scene_bridge")
    animation = importlib.import_module(package.__name__ + ".operators.render_animation")
    scene = bpy.context.scene
    if scene.camera is None:
        raise UsageError(f"scene {scene.name!r} has no camera: add one and make it the scene camera")
    if not scene_bridge.cloud_objects(scene):
        raise UsageError(f"scene {scene.name!r} has no cloud: make an object a cloud (Make Cloud) and save the .blend")
    if arguments.resolution_percent:
        scene.render.resolution_percentage = arguments.resolution_percent
    # Like Blender's own -a: the range from its first frame in steps of the scene's frame step.
    frames = arguments.frames or range(scene.frame_start, scene.frame_end + 1)
    frames = range(frames.start, frames.stop, arguments.frame_step or max(1, scene.frame_step))
    extensions = ("png", "exr") if arguments.format == "both" else (arguments.format,)
    os.makedirs(arguments.output, exist_ok=True)
    print(importlib.import_module(package.__name__ + ".budget").animation_line(scene, len(frames)), flush=True)
    started = time.perf_counter()
    rendered = animation.render_frames(scene, arguments.output, frames, extensions, arguments.skip_existing,
                                       progress_printer(len(frames), started))
    print(f"rendered {len(rendered)} frame(s) into {os.path.abspath(arguments.output)} "
          f"in {time.perf_counter() - started:.1f} s", flush=True)


def run():
    try:
        main()
        code = 0
    except UsageError as error:
        print(f"render_animation: {error}", file=sys.stderr)
        code = 2
    except CLOUD_ERROR as error:
        print(f"render_animation: {error}", file=sys.stderr)
        code = 1
    sys.stdout.flush()
    sys.stderr.flush()
    if bpy.app.binary_path:
        sys.exit(code)
    # The bpy wheel can hang in its own teardown at interpreter exit; everything is written by now.
    os._exit(code)


if __name__ == "__main__":
    run()
