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
