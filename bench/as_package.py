"""Run a benchmark script as a module of the package ``impostor_clouds`` (its relative imports
work as installed; the tests import the repository the same way, through .pytest_pkgroot)."""

import pathlib
import runpy
import sys


def run(module):
    """Run ``impostor_clouds.bench.<module>`` as ``__main__``."""
    repo = pathlib.Path(__file__).resolve().parent.parent
    root = repo / ".pytest_pkgroot"
    root.mkdir(exist_ok=True)
    if not (root / "impostor_clouds").exists():
        (root / "impostor_clouds").symlink_to(repo, target_is_directory=True)
    sys.path.insert(0, str(root))
    runpy.run_module(f"impostor_clouds.bench.{module}", run_name="__main__", alter_sys=True)
