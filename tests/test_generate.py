"""``python -m dhagrasp_warp.generate`` end to end on a demo object with tiny checkpoints made here:
Text2Dir through its training API, Dir2Grasp through ``python -m dhagrasp_warp.dir2grasp train``."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from dhagrasp_warp.dataset import Dataset, atomic_save_npz
from dhagrasp_warp.demo import demo_object
from dhagrasp_warp.dir2grasp import Dir2Grasp, TTAConfig
from dhagrasp_warp.dir2grasp.__main__ import main as dir2grasp_main
from dhagrasp_warp.generate import generate, main as generate_main
from dhagrasp_warp.objects import load_object, write_object
from dhagrasp_warp.scenes import validate_stage
from dhagrasp_warp.text2dir.model import normalisation
from test_dir2grasp import CODE, make_dataset

TEXT = "hold the bottle body with the right hand and twist the lid with the left"


pytestmark = pytest.mark.usefixtures("one_thread")


@pytest.fixture(scope="module")
def checkpoints(tmp_path_factory):
    from dhagrasp_warp.text2dir import Text2DirConfig, Vocabulary
    from dhagrasp_warp.text2dir.train import LabelledData, TrainConfig, train

    root = tmp_path_factory.mktemp("gen")
    data = make_dataset(root / "data")
    d2g = root / "d2g.pt"
    assert dir2grasp_main(["train", str(data), "--out", str(d2g), "--epochs", "2", "--batch-size", "3",
                           "--points", "512", "--width", "16", "--hand-points", "128"]) == 0
    obj = demo_object(CODE)
    surface = torch.as_tensor(obj.sample_surface(256, seed=0)[0], dtype=torch.float32)[None]
    rng = np.random.default_rng(0)
    D = rng.normal(size=(4, 2, 6, 3))
    D /= np.linalg.norm(D, axis=-1, keepdims=True)
    M = (rng.random((4, 2, 6)) < 0.7).astype(np.float32)
    labelled = LabelledData(surface, torch.zeros(4, dtype=torch.long), torch.full((4,), float(np.log(obj.scale))),
                            ["right bottle body, left bottle lid"] * 4,
                            torch.as_tensor(D * M[..., None], dtype=torch.float32), torch.as_tensor(M),
                            Vocabulary.demo(), [CODE])
    t2d = root / "t2d"
    train(labelled, t2d, Text2DirConfig(text_encoder="hash", width=32, layers=1, point_groups=8, point_k=16, n_points=64, steps=8),
          TrainConfig(epochs=2, batch_size=4, n_surface=256), progress=False)
    return t2d, d2g


def test_dir2grasp_train_writes_its_loss_history(checkpoints):
    import csv

    d2g = checkpoints[1]
    rows = list(csv.DictReader(open(d2g.with_suffix(".loss.csv"))))
    assert [int(r["epoch"]) for r in rows] == [0, 1]
    assert {"total", "hand", "con", "part", "pen", "trans", "geo", "joints", "verts"} <= set(rows[0])
    assert all(float(r["total"]) > 0 for r in rows)
    assert d2g.with_suffix(".loss.png").stat().st_size > 1000


def test_generate_end_to_end(checkpoints, tmp_path, capsys):
    t2d, d2g = checkpoints
    out = tmp_path / "out"
    argv = ["--object", CODE, "--text", TEXT, "-n", "3", "--out", str(out), "--text2dir", str(t2d),
            "--dir2grasp", str(d2g), "--tta-steps", "5", "--renders", "1"]
    assert generate_main(argv) == 0
    assert "right bottle body, left bottle lid" in capsys.readouterr().out
    ds = Dataset(out)
    assert ds.codes == [CODE] and ds.manifest["text"] == TEXT
    g = ds.grasps(CODE)
    assert g["right_pose"].shape == (3, 31) and g["left_pose"].shape == (3, 31)
    np.testing.assert_allclose(g["scale"], demo_object(CODE).scale, rtol=1e-6)
    assert g["right_directions"].shape == (3, 6, 3) and bool((g["e_t"] <= g["e_t_init"]).all())
    assert np.isfinite(g["e_t"]).all()
    assert ds.load_object(CODE).faces.shape == demo_object(CODE).faces.shape
    assert validate_stage(str(out / "scene.usda")) == []
    png = out / "render" / "grasp_0000.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and not (out / "render" / "grasp_0001.png").exists()
    # same seed, same grasps
    again = tmp_path / "again"
    assert generate_main([*argv[:7], str(again), *argv[8:], "--renders", "0"]) == 0
    np.testing.assert_array_equal(Dataset(again).grasps(CODE)["left_pose"], g["left_pose"])
    # --guidance: Text2Dir's weight, recorded; unguided samples differ from the checkpoint's default
    plain = tmp_path / "unguided"
    assert generate_main([*argv[:7], str(plain), *argv[8:], "--renders", "0", "--guidance", "0"]) == 0
    assert Dataset(plain).manifest["guidance"] == 0 and ds.manifest["guidance"] is None
    assert not np.array_equal(Dataset(plain).grasps(CODE)["right_directions"], g["right_directions"])


def test_generate_from_given_directions_with_and_without_tta(checkpoints):
    _, d2g = checkpoints
    model = Dir2Grasp.load(d2g)
    obj = demo_object(CODE)
    D = torch.zeros(2, 2, 6, 3)
    D[:, 0, :, 0], D[:, 1, :, 0] = 1.0, -1.0  # right hand on +x, left on -x
    M = torch.ones(2, 2, 6)
    raw = generate(obj, D, M, model, None)
    tuned = generate(obj, D, M, model, TTAConfig(steps=10))
    np.testing.assert_array_equal(raw.e_t, raw.e_t_init)
    np.testing.assert_allclose(tuned.e_t_init, raw.e_t_init, rtol=1e-5)
    assert bool((tuned.e_t < tuned.e_t_init).all())
    centre, s = normalisation(obj.vertices * obj.scale)
    assert s == pytest.approx(obj.scale, rel=1e-6) and np.abs(centre).max() < 1e-9


def test_generate_bad_inputs(checkpoints, tmp_path, capsys):
    t2d, d2g = checkpoints
    base = ["-n", "2", "--out", str(tmp_path / "x"), "--text2dir", str(t2d), "--dir2grasp", str(d2g)]
    assert generate_main(["--object", CODE, "--text", "juggle it", *base]) == 2
    assert "error:" in capsys.readouterr().err
    assert generate_main(["--object", str(tmp_path / "nope.obj"), "--text", TEXT, *base]) == 2
    assert "nope.obj" in capsys.readouterr().err
    assert generate_main(["--object", CODE, "--text", TEXT, *base[:-1], str(tmp_path / "none.pt")]) == 2
    assert "none.pt" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


def test_predict_carries_labels_and_takes_given_directions(checkpoints, tmp_path, capsys):
    _, d2g = checkpoints
    data = make_dataset(tmp_path / "data", k=3)
    g = dict(Dataset(data).grasps(CODE))
    g["scale"] = g["scale"] * np.array([1.2, 1.0, 1.2], np.float32)  # two clouds: rows come out by scale
    labels = dict(label=np.array(["a", "b", "c"]), right_part=np.array([0, 1, 0]), left_part=np.array([1, 1, 0]))
    atomic_save_npz(data / "grasps" / f"{CODE}.npz", **g, **labels)
    rng = np.random.default_rng(1)
    D = rng.normal(size=(3, 6, 3)).astype(np.float32)
    D /= np.linalg.norm(D, axis=-1, keepdims=True)
    dirs = tmp_path / "dirs"
    make_dataset(dirs, k=3)
    atomic_save_npz(dirs / "grasps" / f"{CODE}.npz", **g, right_directions=D, left_directions=D[::-1].copy(),
                    right_mask=np.ones((3, 6), bool), left_mask=np.ones((3, 6), bool))
    args = ["predict", str(data), "--dir2grasp", str(d2g), "--no-tta"]
    assert dir2grasp_main([*args, "--out", str(tmp_path / "own")]) == 0
    assert dir2grasp_main([*args, "--out", str(tmp_path / "given"), "--directions-from", str(dirs)]) == 0
    own, given = Dataset(tmp_path / "own").grasps(CODE), Dataset(tmp_path / "given").grasps(CODE)
    order = np.concatenate([np.flatnonzero(g["scale"] == s) for s in np.unique(g["scale"])])
    for k, v in labels.items():
        np.testing.assert_array_equal(given[k], v[order])  # each output grasp keeps its source's labels
    np.testing.assert_allclose(given["scale"], g["scale"][order])
    assert not np.allclose(own["right_pose"], given["right_pose"])  # the given directions were used
    (dirs / "grasps" / f"{CODE}.npz").unlink()
    atomic_save_npz(dirs / "grasps" / f"{CODE}.npz", **g)
    assert dir2grasp_main([*args, "--out", str(tmp_path / "x"), "--directions-from", str(dirs)]) == 2
    assert f"dirs/grasps/{CODE}.npz: missing key(s) ['right_directions'" in capsys.readouterr().err


def test_predict_regenerates_a_dataset(checkpoints, tmp_path):
    _, d2g = checkpoints
    data = make_dataset(tmp_path / "data", k=2)
    out = tmp_path / "pred"
    assert dir2grasp_main(["predict", str(data), "--dir2grasp", str(d2g), "--out", str(out), "--tta-steps", "3",
                           "--tta-lr", "0.004"]) == 0
    g = Dataset(out).grasps(CODE)
    assert g["left_pose"].shape == (2, 31) and bool((g["e_t"] <= g["e_t_init"]).all())
    np.testing.assert_allclose(g["scale"], Dataset(data).grasps(CODE)["scale"], rtol=1e-6)
    made = json.loads((out / "manifest.json").read_text())  # the output says which model made it, and how
    assert made["model"]["config"]["scale_translation"] is True and made["model"]["epochs_run"] >= 1
    assert made["tta"]["steps"] == 3 and made["tta"]["lr"] == 0.004


def test_predict_passes_over_an_object_without_grasps(checkpoints, tmp_path):
    """A labelled dataset may list an object whose grasps were all dropped: predict regenerates the others
    and names it in the manifest (``without_grasps``) instead of stopping."""
    _, d2g = checkpoints
    data = make_dataset(tmp_path / "data", codes=(CODE, "demo-lock-000"), k=2)
    atomic_save_npz(data / "grasps" / "demo-lock-000.npz", right_pose=np.zeros((0, 31), np.float32),
                    left_pose=np.zeros((0, 31), np.float32), scale=np.zeros(0, np.float32))
    out = tmp_path / "pred"
    assert dir2grasp_main(["predict", str(data), "--dir2grasp", str(d2g), "--out", str(out), "--no-tta"]) == 0
    assert Dataset(out).codes == [CODE] and Dataset(out).grasps(CODE)["right_pose"].shape == (2, 31)
    assert json.loads((out / "manifest.json").read_text())["without_grasps"] == ["demo-lock-000"]


def test_text2dir_samples_any_frame_and_units_alike(checkpoints, tmp_path, capsys):
    """A mesh stored in centimetres, moved off the origin (as real meshes come), gives the directions of the
    same object normalised: ``text2dir sample --scale`` and ``generate`` put it in the training frame."""
    from dhagrasp_warp.objects import ObjectMesh
    from dhagrasp_warp.text2dir import Text2Dir
    from dhagrasp_warp.text2dir.__main__ import main as text2dir_main

    obj = demo_object(CODE)
    cm = ObjectMesh("bottle_cm", obj.vertices * obj.scale * 100.0 + (12.0, -3.0, 40.0), obj.faces)
    path = write_object(cm, tmp_path / "bottle_cm.obj")
    model = Text2Dir.load(checkpoints[0])
    want = model.sample_object(obj, TEXT, 3, seed=2)
    got = model.sample_object(load_object(path), TEXT, 3, seed=2, scale=0.01)
    for a, b in zip(want, got):
        np.testing.assert_allclose(b.numpy(), a.numpy(), atol=1e-4)
    out = tmp_path / "d.npz"
    assert text2dir_main(["sample", "--object", str(path), "--scale", "0.01", "--text", TEXT, "-n", "3", "--seed", "2",
                          "--checkpoint", str(checkpoints[0]), "--out", str(out)]) == 0
    capsys.readouterr()
    np.testing.assert_allclose(np.load(out)["right_directions"], want[0][:, 0].numpy(), atol=1e-4)


def test_the_shipped_checkpoints_load_and_generate(tmp_path):
    """``--text2dir pretrained --dir2grasp pretrained`` (the defaults) name the package's own checkpoints;
    the Dir2Grasp one turns given directions into grasps that TTA improves; Text2Dir's needs the `text` extra."""
    from pathlib import Path

    from dhagrasp_warp.generate import checkpoint_path

    d2g_path, t2d_path = checkpoint_path("pretrained", "dir2grasp"), checkpoint_path("pretrained", "text2dir")
    assert Path(d2g_path).is_file() and (Path(t2d_path) / "text2dir.pt").is_file()
    assert checkpoint_path("mine.pt", "dir2grasp") == "mine.pt"
    model = Dir2Grasp.load(d2g_path)
    assert model.meta["epochs_run"] >= 1 and "/" not in model.meta["data"]["dataset"].split(" ")[0]
    obj = demo_object("demo-bottle-003")
    D = torch.zeros(2, 2, 6, 3)
    D[:, 0, :, 0], D[:, 1, :, 0] = 1.0, -1.0
    gen = generate(obj, D, torch.ones(2, 2, 6), model, TTAConfig(steps=5))
    assert np.isfinite(gen.right_pose).all() and bool((gen.e_t < gen.e_t_init).all())
    pytest.importorskip("sentence_transformers")
    from dhagrasp_warp.text2dir import Text2Dir

    D, M = Text2Dir.load(t2d_path).sample_object(obj, TEXT, 2)
    assert D.shape == (2, 2, 6, 3) and M.shape == (2, 2, 6)
