"""pytest against the bpy wheel: the GPU started once per session, the add-on registered per module
that asks for it, the file reset per test."""

import os
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
# Installed, the add-on is ``bl_ext.<repo>.impostor_clouds``; here a link named after the
# package lets the tests import it (with its relative imports) as ``impostor_clouds``.
PKGROOT = REPO / ".pytest_pkgroot"
PKGROOT.mkdir(exist_ok=True)
_link = PKGROOT / "impostor_clouds"
if not _link.exists():
    _link.symlink_to(REPO, target_is_directory=True)
sys.path.insert(0, str(PKGROOT))

import bpy  # noqa: E402

import impostor_clouds  # noqa: E402
from impostor_clouds.gpu_start import ensure_gpu  # noqa: E402


@pytest.fixture(scope="session", autouse=True)
def gpu_context():
    ensure_gpu()


@pytest.fixture(scope="module")
def addon():
    """The add-on registered from the first test that asks for it to the end of its module
    (pytest sets up the wider scope first: registered before each test's empty file)."""
    impostor_clouds.register()
    yield
    impostor_clouds.unregister()


@pytest.fixture(autouse=True)
def empty_file():
    bpy.ops.wm.read_factory_settings(use_empty=True)
    yield


_exit_status = 0


def pytest_sessionfinish(session, exitstatus):
    global _exit_status
    _exit_status = int(exitstatus)


def pytest_unconfigure(config):
    # bpy 4.5 can hang in its own teardown at interpreter exit; everything is reported by now.
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(_exit_status)
