"""The ``dhagrasp`` entry point and the top-level notebook API."""

import subprocess
import sys

import pytest


def test_help_lists_every_subcommand(capsys):
    from dhagrasp_warp.__main__ import COMMANDS, main

    assert main(["--help"]) == 0
    out = capsys.readouterr().out
    for name in ("symopt", "seed", "validate", "evaluate", "scenes", "view", "render", "labels", "text2dir",
                 "dir2grasp", "generate", "dataset"):
        assert f"  {name} " in out and name in COMMANDS
    assert main(["nonsense"]) == 2


def test_subcommand_reaches_the_module(tmp_path, capsys):
    from dhagrasp_warp.__main__ import main

    with pytest.raises(SystemExit) as e:  # the view CLI's own bad-input exit, through the dispatcher
        main(["view", str(tmp_path / "missing")])
    assert e.value.code == 2 and "no manifest.json" in capsys.readouterr().err


def test_api_names_resolve_without_heavy_imports(tmp_path):
    code = ("import sys, dhagrasp_warp as dw; names = [dw.load, dw.run_symopt, dw.run_validation, dw.export_dataset,"
            " dw.open_viewer]; print(sorted({'torch', 'warp'} & set(sys.modules)))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=tmp_path)
    assert out.stdout.strip() == "[]"
    import dhagrasp_warp

    from dhagrasp_warp.dataset import Dataset

    assert dhagrasp_warp.Dataset is Dataset


def test_run_validation_and_export_through_the_api(tmp_path):
    """One grasp, one friction, six short MuJoCo C trials: the API's arguments reach validate_dataset."""
    import numpy as np

    import dhagrasp_warp as dw
    from dhagrasp_warp.dataset import atomic_save_npz, write_manifest
    from dhagrasp_warp.demo import demo_object
    from dhagrasp_warp.hand import ShadowHand
    from dhagrasp_warp.objects import write_object

    obj = demo_object("demo-bottle-000")
    write_object(obj, tmp_path / "ds" / "objects" / f"{obj.code}.obj")
    pose = ShadowHand("right", n_surface_points=16).canonical_pose().numpy()
    pose[0, :3] = (0.0, -0.2, 0.0)  # the open hand well away from the bottle: it falls in every direction
    atomic_save_npz(tmp_path / "ds" / "grasps" / f"{obj.code}.npz", right_pose=pose,
                    scale=np.array([obj.scale], np.float32))
    write_manifest(tmp_path / "ds", {"kind": "single-hand", "objects": [{"code": obj.code}]})
    result = dw.run_validation(tmp_path / "ds", frictions=(1.0,), backend="mujoco-c", duration=0.1,
                               out=tmp_path / "val")
    assert result.contact.shape == (1, 1, 6) and not result.success("ours").any()
    assert (tmp_path / "val" / "success.png").is_file()
    assert len(dw.export_dataset(tmp_path / "ds", tmp_path / "pq", "parquet")) == 1
    assert dw.load(tmp_path / "ds").codes == [obj.code]
