"""Modules Blender bundles (OpenImageIO, openvdb): importable as they are inside Blender; in the
bpy wheel they sit in the wheel's own ``lib/python3.X/site-packages``, off ``sys.path``."""

import importlib
import os
import sys

import bpy


def bundled_site_packages():
    """The folder of Blender's bundled Python modules for the running Python version."""
    version = f"python{sys.version_info.major}.{sys.version_info.minor}"
    return os.path.join(bpy.utils.system_resource("PYTHON"), "lib", version, "site-packages")


def bundled_module(name):
    """Import ``name`` (for example "OpenImageIO" or "openvdb") from Blender's own copy."""
    try:
        return importlib.import_module(name)
    except ImportError:
        folder = bundled_site_packages()
        if folder not in sys.path:
            sys.path.append(folder)
        return importlib.import_module(name)
