"""Packaging: the mapped sub-packages import, and ``import dhagrasp_warp`` stays light."""

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_mapped_subpackages_import_from_their_folders():
    import dhagrasp_warp.kernels
    import dhagrasp_warp.scenes
    import dhagrasp_warp.sim

    for mod, folder in ((dhagrasp_warp.kernels, "kernels"), (dhagrasp_warp.sim, "sim"), (dhagrasp_warp.scenes, "scenes")):
        assert Path(mod.__file__).parent.name == folder


def test_import_is_light():
    code = ("import sys, dhagrasp_warp; heavy = {'pxr', 'matplotlib', 'newton', 'mujoco', 'warp', 'torch', 'trimesh'};"
            "print(sorted(heavy & set(sys.modules)))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=ROOT.parent)
    assert out.stdout.strip() == "[]"
