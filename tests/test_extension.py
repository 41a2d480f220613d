"""The installable extension: built and validated by Blender's own tool, installed from disk into
a fresh user repository as Preferences > Get Extensions > Install from Disk does, used, turned
off and on, uninstalled."""

import importlib
import os
import subprocess
import sys
import zipfile
from pathlib import Path

import bpy
import numpy as np
import pytest

from scene_builders import add_camera, add_light, cube
from ui_harness import run

REPO = Path(__file__).resolve().parent.parent
BLENDER_EXT = os.path.join(bpy.utils.system_resource("SCRIPTS"), "addons_core", "bl_pkg", "cli", "blender_ext.py")
PACKAGE_ID = "impostor_clouds"
NOT_SHIPPED = ("tests/", "bench/", "docs/", "scripts/", "requirements/", ".venv-", ".git", ".ci/", "build/",
               "out/", ".pytest", "pytest.ini", "__pycache__", "Makefile")


def blender_ext(*args):
    return subprocess.run([sys.executable, BLENDER_EXT, *args], capture_output=True, text=True, timeout=120)


@pytest.fixture(scope="module")
def package(tmp_path_factory):
    """The zip ``make extension`` makes, built here by the running Blender's own tool."""
    output = tmp_path_factory.mktemp("build")
    built = blender_ext("build", "--source-dir", str(REPO), "--output-dir", str(output))
    assert built.returncode == 0, built.stdout + built.stderr
    (zip_path,) = output.glob(f"{PACKAGE_ID}-*.zip")
    return zip_path


def test_the_package_validates_and_ships_only_the_add_on(package):
    validated = blender_ext("validate", str(package))
    assert validated.returncode == 0, validated.stdout + validated.stderr
    names = zipfile.ZipFile(package).namelist()
    shipped_by_us = [n for n in names if any(part in n for part in NOT_SHIPPED)]
    assert shipped_by_us == []
    for needed in ("blender_manifest.toml", "__init__.py", "core/model.py", "operators/make_cloud.py",
                   "ui/panels.py", "handlers.py", "viewport_draw.py", "gpu_shaders/renderer.py",
                   "gpu_shaders/gather_pass.frag.glsl"):
        assert needed in names
    manifest = zipfile.ZipFile(package).read("blender_manifest.toml").decode()
    assert 'blender_version_min = "4.5.0"' in manifest and 'files = "Export particles' in manifest


def test_install_from_disk_enable_use_disable_enable_uninstall(package, tmp_path):
    # The test package (imported as ``impostor_clouds``) must not be registered beside the installed one.
    assert not hasattr(bpy.types.Object, "impostor_cloud")
    repos = bpy.context.preferences.extensions.repos
    directory = tmp_path / "repo"
    directory.mkdir()
    repo = repos.new(name="Impostor Clouds Test", module="impostor_clouds_test", custom_directory=str(directory),
                     source="USER")
    module = f"bl_ext.{repo.module}.{PACKAGE_ID}"
    try:
        assert bpy.ops.extensions.package_install_files(
            repo=repo.module, filepath=str(package), enable_on_install=True) == {"FINISHED"}
        assert (directory / PACKAGE_ID / "blender_manifest.toml").is_file()
        assert module in bpy.context.preferences.addons
        installed = sys.modules[module]
        assert Path(installed.__file__).parent == directory / PACKAGE_ID
        handlers = sys.modules[module + ".handlers"]
        assert handlers.draw_handler_installed()

        # The installed add-on's preferences feed Make Cloud.
        bpy.context.preferences.addons[module].preferences.quality = "DRAFT"
        scene = bpy.context.scene
        add_camera((0.0, -7.0, 0.0), (np.pi / 2, 0.0, 0.0))
        add_light(energy=3.0)
        obj = cube()
        assert run(bpy.ops.impostor_clouds.make_cloud, obj) == {"FINISHED"}
        assert (obj.impostor_cloud.impostor_resolution, obj.impostor_cloud.particles_per_block) == (32, 100)
        api = importlib.import_module(module + ".api")
        image, info = api.render_frame(scene, width=32, height=32)
        assert image.shape == (32, 32, 4) and image[..., 3].max() > 0.3 and info["blocks"] > 0

        # Off: nothing of it is left registered; on again: it works again.
        assert bpy.ops.preferences.addon_disable(module=module) == {"FINISHED"}
        assert module not in bpy.context.preferences.addons
        assert not hasattr(bpy.types.Object, "impostor_cloud")
        assert not hasattr(bpy.types, "IMPOSTOR_CLOUDS_OT_make_cloud")
        assert not handlers.draw_handler_installed() and handlers.installed_app_handlers() == []
        assert bpy.ops.preferences.addon_enable(module=module) == {"FINISHED"}
        obj = bpy.data.objects["Cube"]
        assert obj.impostor_cloud.enabled   # the settings stayed in the file while it was off
        assert bpy.ops.impostor_clouds.remove_cloud.poll()
        assert run(bpy.ops.impostor_clouds.make_cloud, cube()) == {"FINISHED"}
    finally:
        if module in bpy.context.preferences.addons:
            bpy.ops.preferences.addon_disable(module=module)
        uninstalled = bpy.ops.extensions.package_uninstall(repo_directory=str(directory), pkg_id=PACKAGE_ID)
        repos.remove(repo)
    assert uninstalled == {"FINISHED"}
    assert not (directory / PACKAGE_ID).exists()
    assert not hasattr(bpy.types, "IMPOSTOR_CLOUDS_OT_make_cloud")
