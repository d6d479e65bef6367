"""One argument rule and one error path for every command (dhagrasp_warp.cli): bad input in ->
one line ``<prog>: error: ...``, exit code 2, nothing written; shown defaults and help on every option."""

import argparse
import importlib
import json
import os
import subprocess
import sys
import zipfile

import numpy as np
import pytest
import torch
import trimesh

from dhagrasp_warp import cli

COMMANDS = {  # module -> its main (imported lazily, so a broken command fails its own rows only)
    "symopt": "dhagrasp_warp.symopt.__main__", "seed": "dhagrasp_warp.seed", "validate": "dhagrasp_warp.validate",
    "evaluate": "dhagrasp_warp.evaluate", "labels": "dhagrasp_warp.labels", "text2dir": "dhagrasp_warp.text2dir.__main__",
    "dir2grasp": "dhagrasp_warp.dir2grasp.__main__", "generate": "dhagrasp_warp.generate",
    "render": "dhagrasp_warp.render", "dataset": "dhagrasp_warp.dataset", "scenes": "dhagrasp_warp.scenes.__main__",
}


def module(name):
    return importlib.import_module(COMMANDS[name])


def run(capsys, name, argv):
    """(exit code, stderr) of ``name``'s main(argv) in this process."""
    capsys.readouterr()
    try:
        code = module(name).main(argv)
    except SystemExit as e:  # argparse's --help
        code = e.code
    return code, capsys.readouterr().err


def one_line_error(capsys, name, argv, *words):
    code, err = run(capsys, name, argv)
    assert code == 2, (name, argv, err)
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("python -m dhagrasp_warp.") and ": error: " in lines[0], err
    for w in words:
        assert w in lines[0], (w, lines[0])
    return lines[0]


def box_dataset(folder, size=0.04, n=2, truncate=False, garbage=False):
    """A one-object dataset folder (a box, two grasps); optionally a truncated or random-bytes grasp file."""
    (folder / "objects").mkdir(parents=True)
    (folder / "grasps").mkdir()
    trimesh.creation.box(extents=[size] * 3).export(folder / "objects" / "box.obj")
    path = folder / "grasps" / "box.npz"
    pose = np.zeros((n, 31))
    pose[:, 3], pose[:, 7] = 1.0, 1.0
    np.savez(path, right_pose=pose, left_pose=pose, scale=np.ones(n))
    if truncate:
        path.write_bytes(path.read_bytes()[:200])
    if garbage:
        path.write_bytes(np.random.default_rng(0).bytes(300))
    (folder / "manifest.json").write_text(json.dumps({"format": "dhagrasp-warp-dataset", "version": 1,
                                                      "objects": [{"code": "box", "mesh": "objects/box.obj"}]}))
    return folder


def snapshot(folder):
    return {p: p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


# --- argument types ---------------------------------------------------------------------------------------------

def test_number_types():
    assert cli.positive_int("3") == 3 and cli.non_negative_int("0") == 0 and cli.positive_float("1e-3") == 1e-3
    for parse, bad in ((cli.positive_int, ("0", "-1", "1.5", "x")), (cli.non_negative_int, ("-1",)),
                       (cli.positive_float, ("0", "-2", "nan", "x")), (cli.non_negative_float, ("-1e-9", "nan"))):
        for text in bad:
            with pytest.raises(argparse.ArgumentTypeError):
                parse(text)


COUNTS = [  # issue 20: meaningless numbers, each refused before any work
    ("symopt", ["--max-objects", "0"], "--max-objects"),
    ("symopt", ["--max-objects", "-1"], "--max-objects"),
    ("symopt", ["--max-sources", "0"], "--max-sources"),
    ("symopt", ["--lr", "0"], "--lr"),
    ("symopt", ["--max-steps", "0"], "--max-steps"),
    ("symopt", ["--batch-size", "0"], "--batch-size"),
    ("symopt", ["--balance-share", "2"], "--balance-share"),
    ("symopt", ["--balance-share", "-0.1"], "--balance-share"),
    ("seed", ["--demo", "--out", "x", "--scale", "0"], "--scale"),
    ("seed", ["--demo", "--out", "x", "--scale", "-1"], "--scale"),
    ("seed", ["--demo", "--out", "x", "--steps", "0"], "--steps"),
    ("seed", ["--demo", "--out", "x", "--batch", "0"], "--batch"),
    ("validate", ["DATA", "--limit", "-1"], "--limit"),
    ("validate", ["DATA", "--limit", "0"], "--limit"),
    ("validate", ["DATA", "--max-grasps", "0"], "--max-grasps"),
    ("validate", ["DATA", "--friction", "0,-1"], "--friction"),
    ("evaluate", ["DATA", "--batch-size", "0"], "--batch-size"),
    ("text2dir", ["train", "DATA", "--out", "x", "--steps", "0"], "--steps"),
    ("text2dir", ["train", "DATA", "--out", "x", "--batch-size", "0"], "--batch-size"),
    ("dir2grasp", ["train", "DATA", "--out", "x.pt", "--lr", "0"], "--lr"),
    ("dir2grasp", ["train", "DATA", "--out", "x.pt", "--val-fraction", "1.5"], "--val-fraction"),
    ("dir2grasp", ["train", "DATA", "--out", "x.pt", "--patience", "0"], "--patience"),
    ("dir2grasp", ["train", "DATA", "--out", "x.pt", "--patience", "3"], "--patience"),   # without --val-fraction
    ("dir2grasp", ["train", "DATA", "--out", "x.pt", "--val-fraction", "0.1", "--val-objects", "a"], "--val-objects"),
    ("symopt", ["--out", "x", "--refine-steps", "0"], "--refine-steps"),
    ("dir2grasp", ["predict", "DATA", "--dir2grasp", "x.pt", "--out", "x", "--tta-lr", "0"], "--tta-lr"),
    ("dir2grasp", ["predict", "DATA", "--dir2grasp", "x.pt", "--out", "x", "--tta-steps", "0"], "--tta-steps"),
    ("generate", ["--object", "demo-bottle-000", "--text", "t", "--out", "x", "--tta-lr", "-1"], "--tta-lr"),
    ("generate", ["--object", "demo-bottle-000", "--text", "t", "--out", "x", "--guidance", "-1"], "--guidance"),
    ("generate", ["--object", "demo-bottle-000", "--text", "t", "--out", "x", "-n", "0"], "-n"),
    ("render", ["--out", "x.png", "--index", "-1"], "--index"),
    ("symopt", ["--out", "x", "--hand-grid", "0"], "--hand-grid"),
]


@pytest.mark.parametrize("name, argv, option", COUNTS, ids=[f"{c[0]} {' '.join(c[1][-2:])}" for c in COUNTS])
def test_counts_and_sizes_must_be_positive(capsys, tmp_path, monkeypatch, name, argv, option):
    monkeypatch.chdir(tmp_path)
    one_line_error(capsys, name, argv, option)
    assert list(tmp_path.iterdir()) == []


# --- one error path ---------------------------------------------------------------------------------------------

@pytest.mark.parametrize("name, argv", [
    ("validate", ["{data}", "--backend", "mujoco-c"]),
    ("evaluate", ["{data}", "--quiet", "--no-plot"]),
    ("symopt", ["--grasps", "{data}", "--out", "{tmp}/out", "--no-progress"]),
    ("labels", ["{data}", "{tmp}/out", "--quiet"]),
    ("dir2grasp", ["train", "{data}", "--out", "{tmp}/out"]),
    ("text2dir", ["train", "{data}", "--out", "{tmp}/out", "--text-encoder", "hash"]),
    ("dataset", ["export", "{data}", "--format", "dexgraspnet", "--out", "{tmp}/out"]),
])
@pytest.mark.parametrize("fault", ["truncate", "garbage"])
def test_corrupt_npz_is_one_line_naming_the_file(capsys, tmp_path, name, argv, fault):
    data = box_dataset(tmp_path / "data", **{fault: True})
    before = snapshot(data)
    argv = [a.format(data=data, tmp=tmp_path) for a in argv]
    one_line_error(capsys, name, argv, "box.npz")
    assert snapshot(data) == before and not (tmp_path / "out").exists()


def test_held_out_objects_not_in_the_dataset_are_one_line(capsys, tmp_path):
    data = box_dataset(tmp_path / "data")
    argv = ["train", str(data), "--out", str(tmp_path / "out.pt"), "--val-objects", "nosuch"]
    one_line_error(capsys, "dir2grasp", argv, "no object 'nosuch'")
    assert not (tmp_path / "out.pt").exists()


def test_describe_names_the_file_of_a_bad_zip(tmp_path):
    path = tmp_path / "cut.npz"
    np.savez(path, a=np.arange(100))
    path.write_bytes(path.read_bytes()[:100])
    with pytest.raises(zipfile.BadZipFile) as e:
        np.load(path)
    assert str(path) in cli.describe(e.value)
    with pytest.raises(FileNotFoundError) as e:
        open(tmp_path / "none.npz", "rb")
    assert cli.describe(e.value).startswith(str(tmp_path / "none.npz"))


@pytest.mark.skipif(torch.cuda.is_available(), reason="this machine has CUDA")
@pytest.mark.parametrize("name, argv", [
    ("symopt", ["--out", "x"]), ("seed", ["--demo", "--out", "x"]), ("validate", ["DATA"]), ("evaluate", ["DATA"]),
    ("labels", ["DATA", "x"]), ("text2dir", ["train", "DATA", "--out", "x"]),
    ("text2dir", ["sample", "--object", "demo-bottle-000", "--text", "t"]),
    ("dir2grasp", ["predict", "DATA", "--dir2grasp", "ckpt.pt", "--out", "x"]),
    ("generate", ["--object", "demo-bottle-000", "--text", "t", "--out", "x"]),
])
def test_cuda_without_cuda_is_one_line_before_work(capsys, tmp_path, monkeypatch, name, argv):
    monkeypatch.chdir(tmp_path)
    one_line_error(capsys, name, [*argv, "--device", "cuda"], "--device cuda", "CUDA is not available")
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("name, argv", [
    ("symopt", ["--out", "{file}"]), ("seed", ["--demo", "--out", "{file}"]),
    ("validate", ["{data}", "--out", "{file}"]), ("evaluate", ["{data}", "--out", "{file}"]),
    ("labels", ["{data}", "{file}"]), ("text2dir", ["train", "{data}", "--out", "{file}", "--text-encoder", "hash"]),
    ("text2dir", ["predict", "{data}", "--out", "{file}", "--checkpoint", "{file}"]),
    ("dir2grasp", ["predict", "{data}", "--dir2grasp", "{file}", "--out", "{file}"]),
    ("generate", ["--object", "demo-bottle-000", "--text", "t", "--out", "{file}"]),
    ("dataset", ["export", "{data}", "--format", "dexgraspnet", "--out", "{file}"]),
    ("dataset", ["import", "{data}", "--meshes", "{data}", "--format", "dexgraspnet", "--out", "{file}"]),
])
def test_out_naming_an_existing_file_is_refused(capsys, tmp_path, name, argv):
    data = box_dataset(tmp_path / "data")
    file = tmp_path / "precious.txt"
    file.write_text("keep me")
    one_line_error(capsys, name, [a.format(data=data, file=file) for a in argv], "precious.txt", "is a file")
    assert file.read_text() == "keep me"


@pytest.mark.parametrize("name, argv", [
    ("text2dir", ["sample", "--object", "demo-bottle-000", "--text", "t", "--checkpoint", "{data}", "--out", "{dir}"]),
    ("dir2grasp", ["train", "{data}", "--out", "{dir}"]),
    ("render", ["--out", "{dir}"]),
    ("scenes", ["export", "{data}", "--object", "box", "--out", "{dir}"]),
])
def test_out_naming_a_folder_where_a_file_is_expected_is_refused(capsys, tmp_path, name, argv):
    data = box_dataset(tmp_path / "data")
    folder = tmp_path / "folder"
    folder.mkdir()
    one_line_error(capsys, name, [a.format(data=data, dir=folder) for a in argv], "is a folder")
    assert list(folder.iterdir()) == []


def test_missing_input_says_missing(capsys, tmp_path):
    nowhere = tmp_path / "nowhere"
    one_line_error(capsys, "symopt", ["--grasps", str(nowhere), "--out", str(tmp_path / "o")], "nowhere",
                   "no such file")
    one_line_error(capsys, "render", ["--pose-npz", str(nowhere), "--out", str(tmp_path / "x.png")], "nowhere")
    one_line_error(capsys, "render", ["--object", str(nowhere), "--out", str(tmp_path / "x.png")], "nowhere")
    one_line_error(capsys, "scenes", ["check", str(nowhere)], "nowhere")
    assert sorted(p.name for p in tmp_path.iterdir()) == []


def test_render_errors_are_one_line(capsys, tmp_path):
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"PK\x03\x04 not really a zip")
    one_line_error(capsys, "render", ["--pose-npz", str(bad), "--out", str(tmp_path / "x.png")], "bad.npz")
    one_line_error(capsys, "render", ["--object", "demo-teapot-000", "--out", str(tmp_path / "x.png")], "teapot")
    assert not (tmp_path / "x.png").exists()


# --- object size ------------------------------------------------------------------------------------------------

def test_object_size_range():
    from dhagrasp_warp.objects import MeshError, ObjectMesh, check_object_size

    box = trimesh.creation.box(extents=[1.0, 1.0, 1.0])  # diagonal sqrt(3) m at scale 1
    obj = ObjectMesh("box", box.vertices, box.faces, scale=0.05)
    check_object_size(obj)
    for scale in (1000.0, 1e-4):
        with pytest.raises(MeshError, match="--any-size"):
            check_object_size(obj, scale)
        check_object_size(obj, scale, any_size=True)
    with pytest.raises(MeshError, match="outside"):
        check_object_size(obj, np.array([0.05, 0.06, 1000.0]))
    check_object_size(obj, np.zeros(0))   # no grasps: nothing to check (the loader says "no grasps")


def test_demo_objects_are_in_the_size_range():
    from dhagrasp_warp.demo import demo_objects
    from dhagrasp_warp.objects import check_object_size

    for obj in demo_objects():
        check_object_size(obj)


@pytest.mark.parametrize("size", [5.0, 1e-4])
def test_render_and_generate_refuse_objects_far_outside_the_hands_size(capsys, tmp_path, size):
    mesh = tmp_path / "box.obj"
    trimesh.creation.box(extents=[size] * 3).export(mesh)
    one_line_error(capsys, "render", ["--object", str(mesh), "--out", str(tmp_path / "x.png")], "--any-size")
    assert not (tmp_path / "x.png").exists()
    ckpt = tmp_path / "ckpt"
    ckpt.write_text("")
    one_line_error(capsys, "generate", ["--object", str(mesh), "--text", "right hand on the cap, left on the body",
                                        "--out", str(tmp_path / "gen"), "--text2dir", str(ckpt),
                                        "--dir2grasp", str(ckpt)], "--any-size")
    assert not (tmp_path / "gen").exists()


# --- names, help, defaults ----------------------------------------------------------------------------------------

def parsers():
    """Every (sub)command's parser."""
    for name in COMMANDS:
        p = module(name).build_parser()
        subs = [a for a in p._actions if isinstance(a, argparse._SubParsersAction)]
        if subs:
            for sub_name, sp in subs[0].choices.items():
                yield f"{name} {sub_name}", sp
        else:
            yield name, p


def test_every_option_has_help_and_shows_its_default():
    for name, p in parsers():
        assert p.prog.startswith("python -m dhagrasp_warp.") and "sim.validate" not in p.prog, p.prog
        for a in p._actions:
            if a.help == argparse.SUPPRESS:
                continue
            assert a.help, (name, a.dest)
            shown = p._get_formatter()._get_help_string(a)
            if a.option_strings and a.default not in (None, False, argparse.SUPPRESS) and a.default is not True:
                assert "default" in shown.lower(), (name, a.option_strings, shown)


def test_one_name_for_which_objects_and_how_many_grasps():
    for name, p in parsers():
        flags = {f for a in p._actions for f in a.option_strings if a.help != argparse.SUPPRESS}
        assert "--codes" not in flags and "--limit" not in flags, name
    args = module("evaluate").build_parser().parse_args(["DATA", "--codes", "a", "b", "--limit", "3"])
    assert args.objects == ["a", "b"] and args.max_grasps == 3
    args = module("validate").build_parser().parse_args(["DATA", "--limit", "2"])
    assert args.max_grasps == 2


def test_validate_usage_and_text_help():
    assert module("validate").build_parser().format_usage().startswith("usage: python -m dhagrasp_warp.validate ")
    helps = {name: p.format_help() for name, p in parsers()}
    assert "any wording" not in helps["text2dir sample"] and "any wording" not in helps["generate"]
    from dhagrasp_warp.text2dir import ParseError, parse_text

    with pytest.raises(ParseError):  # what the help now says: text that names no part is refused
        parse_text("hold it")


def test_validate_summary_says_what_the_rate_means():
    from dhagrasp_warp.sim.scene import SimSettings
    from dhagrasp_warp.sim.validate import ValidationResult
    from dhagrasp_warp.validate import explain

    shape = (4, 2, 6)
    result = ValidationResult(["a", "a", "b", "b"], np.arange(4), np.array([0.5, 1.0]), np.zeros(shape),
                              np.zeros(shape), np.ones(shape, bool), SimSettings())
    text = explain(result)
    assert "4 grasps (2 objects)" in text and "6 trials per grasp and friction" in text and "48 trials" in text
    assert "2 cm" in text and "15 deg" in text and "contact remains" in text


# --- Warp stays unconfigured at import ----------------------------------------------------------------------------

def test_import_leaves_warp_config_alone():
    code = ("import warp as wp\n"
            "before = {k: getattr(wp.config, k) for k in dir(wp.config) if not k.startswith('_')}\n"
            "import dhagrasp_warp, dhagrasp_warp.kernels.hand_sdf, dhagrasp_warp.kernels.mesh_sdf, "
            "dhagrasp_warp.kernels.morton, dhagrasp_warp.contact, dhagrasp_warp.sim.scene, dhagrasp_warp.cli\n"
            "after = {k: getattr(wp.config, k) for k in before}\n"
            "changed = {k for k in before if before[k] is not after[k] and before[k] != after[k]}\n"
            "assert not changed, changed\n")
    subprocess.run([sys.executable, "-c", code], check=True, env={**os.environ, "OMP_NUM_THREADS": "1"})


def test_quiet_warp_hides_start_up_lines_unless_verbose():
    code = ("import sys\nfrom dhagrasp_warp import cli\ncli.quiet_warp(len(sys.argv) > 1)\n"
            "import warp as wp\nwp.init()\n")
    quiet = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert "Warp" not in quiet.stdout + quiet.stderr
    loud = subprocess.run([sys.executable, "-c", code, "verbose"], capture_output=True, text=True, check=True)
    assert "Warp" in loud.stdout + loud.stderr


# --- fuzz: every reader fails with an input error, never a crash of another kind --------------------------------

def test_readers_raise_input_errors_on_random_bytes_truncations_and_shapes(tmp_path):
    from dhagrasp_warp.dataset import Dataset, load_grasps
    from dhagrasp_warp.objects import load_object

    rng = np.random.default_rng(0)
    good = tmp_path / "good.npz"
    np.savez(good, right_pose=np.zeros((3, 31)), scale=np.ones(3))
    blob = good.read_bytes()
    mesh = tmp_path / "good.obj"
    trimesh.creation.box(extents=[0.05] * 3).export(mesh)
    text = mesh.read_bytes()
    cases = [("npz", load_grasps, blob[:k]) for k in rng.integers(0, len(blob), 12)]
    cases += [("npz", load_grasps, rng.bytes(int(n))) for n in rng.integers(0, 2000, 6)]
    cases += [("obj", load_object, text[:k]) for k in rng.integers(0, len(text) // 2, 6)]
    cases += [("obj", load_object, rng.bytes(500))]
    for i, shape in enumerate([(3, 30), (3,), (0, 31), (2, 31, 1)]):
        bad = tmp_path / f"shape{i}.npz"
        np.savez(bad, right_pose=rng.normal(size=shape), scale=np.ones(3))
        cases.append(("npz", load_grasps, bad.read_bytes()))
    for i, (ext, reader, data) in enumerate(cases):
        path = tmp_path / f"case{i}.{ext}"
        path.write_bytes(data)
        with pytest.raises(cli.INPUT_ERRORS) as e:
            reader(path)
        assert str(path) in cli.describe(e.value) or path.name in cli.describe(e.value), (i, cli.describe(e.value))
    folder = box_dataset(tmp_path / "data")
    (folder / "manifest.json").write_bytes(rng.bytes(100))
    with pytest.raises(cli.INPUT_ERRORS):
        Dataset(folder)


def test_dataset_import_refuses_objects_far_outside_the_hands_size(capsys, tmp_path):
    data = box_dataset(tmp_path / "data")
    assert module("dataset").main(["export", str(data), "--format", "dexgraspnet", "--out", str(tmp_path / "npy")]) == 0
    meshes = tmp_path / "meshes"
    meshes.mkdir()
    trimesh.creation.box(extents=[5.0] * 3).export(meshes / "box.obj")
    argv = ["import", str(tmp_path / "npy"), "--meshes", str(meshes), "--format", "dexgraspnet", "--trust-pickle"]
    one_line_error(capsys, "dataset", [*argv, "--out", str(tmp_path / "out")], "box.obj", "--any-size")
    assert not (tmp_path / "out").exists()
    assert module("dataset").main([*argv, "--out", str(tmp_path / "any"), "--any-size"]) == 0


@pytest.mark.parametrize("size", [5.0, 1e-4])
def test_symopt_refuses_objects_far_outside_the_hands_size(capsys, tmp_path, size):
    data = box_dataset(tmp_path / "data", size=size)
    one_line_error(capsys, "symopt", ["--grasps", str(data), "--out", str(tmp_path / "out"), "--no-progress"],
                   "--any-size")
    assert not list((tmp_path / "out").glob("grasps/*"))
