"""DexGraspBench and Parquet exports: round trips back into the project's dataset folder format."""

import json

import numpy as np
import pytest
import torch


@pytest.fixture(scope="module")
def small_dataset(tmp_path_factory):
    """Three dual-hand grasps on the demo hammer with extras of every kind (scalars, text, (N, 6, 3))."""
    from dhagrasp_warp.dataset import atomic_save_npz, write_manifest
    from dhagrasp_warp.demo import demo_object
    from dhagrasp_warp.hand import ShadowHand
    from dhagrasp_warp.objects import write_object
    from dhagrasp_warp.rotation import matrix_to_rot6d

    out = tmp_path_factory.mktemp("fmt") / "ds"
    obj = demo_object("demo-hammer-000")
    rng = np.random.default_rng(0)
    poses = {}
    for side in ("right", "left"):
        hand = ShadowHand(side, n_surface_points=16)
        lo, hi = hand.joint_lower.double().numpy(), hand.joint_upper.double().numpy()
        q, _ = np.linalg.qr(rng.normal(size=(3, 3, 3)))
        q *= np.sign(np.linalg.det(q))[:, None, None]  # proper rotations
        r6 = matrix_to_rot6d(torch.as_tensor(q)).numpy()
        poses[side] = np.concatenate([rng.normal(0, 0.1, (3, 3)), r6, rng.uniform(lo, hi, (3, 22))], 1).astype(np.float32)
    write_object(obj, out / "objects" / f"{obj.code}.obj")
    atomic_save_npz(out / "grasps" / f"{obj.code}.npz", right_pose=poses["right"], left_pose=poses["left"],
                    scale=np.array([0.1, 0.1, 0.12], np.float32), e_phh=np.array([1.0, 2.0, 3.0], np.float32),
                    steps=np.array([5, 6, 7]), label=np.array(["right hammer handle, left hammer head", "", "x"]),
                    right_directions=rng.normal(size=(3, 6, 3)).astype(np.float32))
    write_manifest(out, {"kind": "dual-hand", "generator": "symopt", "inputs": {"source": "built-in demo set"},
                         "config": {"steps": 7}, "versions": {"numpy": np.__version__},
                         "objects": [{"code": obj.code, "mesh": f"objects/{obj.code}.obj", "category": "hammer"}]})
    return out, obj.code


def test_parquet_round_trip_and_datasets_library(small_dataset, tmp_path):
    import datasets

    from dhagrasp_warp.dataset import Dataset
    from dhagrasp_warp.store.parquet import export_parquet, import_parquet

    folder, code = small_dataset
    shards = export_parquet(folder, tmp_path / "pq", rows_per_shard=2)
    assert len(shards) == 2
    card = (tmp_path / "pq" / "README.md").read_text()
    assert card.startswith("---\nconfigs:") and "generator: `symopt`" in card and '"steps": 7' in card
    loaded = datasets.load_dataset("parquet", data_dir=str(tmp_path / "pq"), split="train")
    assert loaded.num_rows == 3 and loaded[2]["code"] == code and len(loaded[0]["right_pose"]) == 31
    assert datasets.load_dataset(str(tmp_path / "pq"), split="train").num_rows == 3  # the card's configs
    import_parquet(tmp_path / "pq", tmp_path / "back")
    a, b = Dataset(folder).grasps(code), Dataset(tmp_path / "back").grasps(code)
    assert a.keys() == b.keys()
    for key in a:
        assert a[key].dtype == b[key].dtype and a[key].shape == b[key].shape, key
        np.testing.assert_array_equal(a[key], b[key])
    manifest = json.loads((tmp_path / "back" / "manifest.json").read_text())
    assert manifest["generator"] == "symopt" and manifest["objects"][0]["category"] == "hammer"
    np.testing.assert_allclose(Dataset(tmp_path / "back").load_object(code).vertices,
                               Dataset(folder).load_object(code).vertices, atol=1e-6)


def test_dexgraspbench_round_trip(small_dataset, tmp_path):
    from scipy.spatial.transform import Rotation

    from dhagrasp_warp.dataset import Dataset, DatasetError
    from dhagrasp_warp.hand import ShadowHand
    from dhagrasp_warp.rotation import rot6d_to_matrix
    from dhagrasp_warp.store.dexgraspbench import OPEN_FRACTION, export_dexgraspbench, import_dexgraspbench

    folder, code = small_dataset
    report = export_dexgraspbench(folder, tmp_path / "dgb")
    assert report == {"files": 3, "squeeze": {code: "grasp"}}
    entry = np.load(tmp_path / "dgb" / "graspdata" / code / "2.npy", allow_pickle=True).item()
    g = Dataset(folder).grasps(code)
    assert entry["obj_scale"] == pytest.approx(0.12) and (tmp_path / "dgb" / entry["obj_path"]).is_file()
    # quaternion (w x y z) against scipy's (x y z w), float64
    R = rot6d_to_matrix(torch.as_tensor(g["left_pose"][2:3, 3:9], dtype=torch.float64))[0].numpy()
    w, x, y, z = entry["left_grasp_qpos"][3:7]
    np.testing.assert_allclose(Rotation.from_quat([x, y, z, w]).as_matrix(), R, atol=1e-6)
    np.testing.assert_array_equal(entry["squeeze_qpos"], entry["grasp_qpos"])
    hand = ShadowHand("right", n_surface_points=16)
    lo, hi = hand.joint_lower.double().numpy(), hand.joint_upper.double().numpy()
    joints = g["right_pose"][2, 9:].astype(np.float64)
    expect = np.clip(joints + OPEN_FRACTION * (np.clip(0.0, lo, hi) - joints), lo, hi)
    np.testing.assert_allclose(entry["pregrasp_qpos"][7:], expect, atol=1e-6)
    with pytest.raises(DatasetError, match="pickles"):
        import_dexgraspbench(tmp_path / "dgb", tmp_path / "back", trust_pickle=False)
    import_dexgraspbench(tmp_path / "dgb", tmp_path / "back", trust_pickle=True)
    b = Dataset(tmp_path / "back").grasps(code)
    for side in ("right_pose", "left_pose"):
        np.testing.assert_allclose(b[side][:, :3], g[side][:, :3], atol=1e-6)
        np.testing.assert_allclose(b[side][:, 9:], g[side][:, 9:], atol=1e-6)
        Ra, Rb = (rot6d_to_matrix(torch.as_tensor(p[:, 3:9], dtype=torch.float64)) for p in (g[side], b[side]))
        np.testing.assert_allclose(Rb.numpy(), Ra.numpy(), atol=1e-6)
    np.testing.assert_allclose(b["scale"], g["scale"])


def test_dexgraspbench_uses_a_stored_squeeze(small_dataset, tmp_path):
    from dhagrasp_warp.dataset import Dataset, atomic_save_npz
    from dhagrasp_warp.store.dexgraspbench import export_dexgraspbench, import_dexgraspbench

    folder, code = small_dataset
    src = tmp_path / "sq"
    import shutil

    shutil.copytree(folder, src)
    g = Dataset(src).grasps(code)
    squeeze = {f"{s}_squeeze": g[f"{s}_pose"].copy() for s in ("right", "left")}
    for a in squeeze.values():
        a[:, 9:] += 0.01
    atomic_save_npz(src / "grasps" / f"{code}.npz", **g, **squeeze)
    assert export_dexgraspbench(src, tmp_path / "dgb")["squeeze"] == {code: "stored"}
    entry = np.load(tmp_path / "dgb" / "graspdata" / code / "0.npy", allow_pickle=True).item()
    np.testing.assert_allclose(entry["left_squeeze_qpos"][7:], squeeze["left_squeeze"][0, 9:], atol=1e-6)
    import_dexgraspbench(tmp_path / "dgb", tmp_path / "back", trust_pickle=True)
    np.testing.assert_allclose(Dataset(tmp_path / "back").grasps(code)["right_squeeze"][:, 9:],
                               squeeze["right_squeeze"][:, 9:], atol=1e-6)


def test_cli_export_formats(small_dataset, tmp_path, capsys):
    from dhagrasp_warp.dataset import main

    folder, _ = small_dataset
    assert main(["export", str(folder), "--format", "parquet", "--out", str(tmp_path / "p")]) == 0
    assert main(["export", str(folder), "--format", "dexgraspbench", "--out", str(tmp_path / "d")]) == 0
    out = capsys.readouterr().out
    assert "parquet" in out and "no squeeze pose" in out
    assert main(["import", str(tmp_path / "p"), "--format", "parquet", "--out", str(tmp_path / "b")]) == 0
    assert main(["export", str(tmp_path / "nothing"), "--format", "parquet", "--out", str(tmp_path / "x")]) == 2
