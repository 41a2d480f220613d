"""gpu_start.py and the API as users meet it: a user's script in a fresh process of each Blender
wheel, nothing started before the first api call; and the error when no GPU can be started."""

import json
import math
import subprocess
import sys
from pathlib import Path

import bpy
import pytest

from impostor_clouds import api, gpu_start
from impostor_clouds.core.model import CloudError
from scene_builders import add_camera, primitive_cube, render_size

REPO = Path(__file__).resolve().parent.parent
SCRIPT = REPO / "tests" / "scripts" / "user_api_script.py"
PKGROOT = REPO / ".pytest_pkgroot"   # conftest links the package there as impostor_clouds
WHEELS = {"4.5": REPO / ".venv-4.5" / "bin" / "python", "5.3": REPO / ".venv-5.3" / "bin" / "python"}


@pytest.mark.parametrize("wheel", sorted(WHEELS))
def test_a_user_script_renders_with_only_the_public_api_in_a_fresh_process(wheel):
    python = WHEELS[wheel]
    if not python.exists():
        pytest.skip(f"no .venv-{wheel} in the repository (make venvs builds it)")
    process = subprocess.run([str(python), str(SCRIPT), "--", str(PKGROOT)], capture_output=True, text=True,
                             cwd=REPO, timeout=300)
    lines = [line for line in process.stdout.splitlines() if line.startswith("RESULT ")]
    assert process.returncode == 0 and lines, process.stdout[-2000:] + process.stderr[-3000:]
    result = json.loads(lines[-1][len("RESULT "):])
    assert result["version"].startswith(wheel)
    assert result["shape"] == [64, 64, 4] and result["finite"]
    assert result["alpha_max"] > 0.5                  # the cloud was drawn, not an empty target
    assert result["composite_covers_cloud"]           # the cloud over Workbench's render of the scene
    assert result["cloud_matches"]                    # with_scene's cloud layer is the plain frame
    assert "density" in result["refused"] and result["self_shadowing"]
    assert len(set(result["particles"])) == 1 and result["again_matches"] and result["removed"]


def test_no_gpu_is_a_cloud_error_naming_the_fix(monkeypatch):
    """Where the boot render cannot give a context, render_frame says so instead of Blender's
    SystemError about background mode (the rest of the suite shares one started GPU)."""
    monkeypatch.setattr(gpu_start, "gpu_available", lambda: False)
    with pytest.raises(CloudError, match="could not start Blender's GPU backend.*drivers"):
        gpu_start.ensure_gpu()


def test_render_frame_without_a_gpu_is_a_cloud_error_and_draws_nothing(monkeypatch, addon):
    def fail():
        raise RuntimeError("Error: no GPU backend")
    cube = primitive_cube()
    api.create_cloud(cube)
    add_camera((0.0, -6.0, 0.0), (math.pi / 2, 0.0, 0.0))
    render_size(32, 32)
    monkeypatch.setattr(gpu_start, "gpu_available", lambda: False)
    monkeypatch.setattr(gpu_start, "_start", fail)
    monkeypatch.setattr(api, "_shared_renderer", lambda: pytest.fail("drew without a GPU"))
    with pytest.raises(CloudError, match="no GPU backend.*OpenGL or Vulkan"):
        api.render_frame(bpy.context.scene)
