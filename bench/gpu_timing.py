"""Optional: the GPU-bound parts of the benchmark on a real GPU (headless, EGL), e.g. an NVIDIA machine.

    .venv-5.0/bin/python bench/gpu_timing.py [--plan quick|full] [--output bench/results/gpu]

bpy in background mode opens its GPU context through EGL, which picks the vendor's driver
where there is one (NVIDIA's libEGL_nvidia) and Mesa's llvmpipe elsewhere. This runs the same
passes as bench/run.py (the Figure 5 curve, image size and N growth; no Cycles, no EEVEE) and
says which renderer it got; nothing else depends on it.
"""

if __name__ == "__main__" and not __package__:
    import pathlib
    import runpy
    import sys

    _repo = pathlib.Path(__file__).resolve().parent.parent
    _root = _repo / ".pytest_pkgroot"
    _root.mkdir(exist_ok=True)
    if not (_root / "impostor_clouds").exists():
        (_root / "impostor_clouds").symlink_to(_repo, target_is_directory=True)
    sys.path.insert(0, str(_root))
    runpy.run_module("impostor_clouds.bench.gpu_timing", run_name="__main__", alter_sys=True)
    raise SystemExit(0)

import argparse
import os
import sys

import gpu

from ..gpu_shaders.context import ensure_gpu
from . import run


def main(argv=None):
    parser = argparse.ArgumentParser(description="GPU timing of the impostor passes (no Cycles, no EEVEE)")
    parser.add_argument("--plan", default="quick")
    parser.add_argument("--output", default="bench/results/gpu")
    args = parser.parse_args(argv)
    ensure_gpu()
    renderer = gpu.platform.renderer_get()
    if "llvmpipe" in renderer.lower():
        print(f"gpu_timing: the GPU context is {renderer!r} (software): these are CPU timings", flush=True)
    return run.main(["--plan", args.plan, "--output", args.output, "--only", "figure5", "sweeps",
                     "--no-cycles", "--no-eevee"])


if __name__ == "__main__":
    main()
    sys.stdout.flush()
    os._exit(0)
