"""The anchors' .npy formats: round trips, the BimanGrasp left-hand conversion against MuJoCo."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from dhagrasp_warp.dataset import Dataset, DatasetError, atomic_save_npz, main as dataset_main, write_manifest
from dhagrasp_warp.demo import demo_object
from dhagrasp_warp.hand import ShadowHand
from dhagrasp_warp.interop import read_npy_list, to_bimangrasp_left
from dhagrasp_warp.objects import write_object


def _random_poses(hand, n, seed):
    g = torch.Generator().manual_seed(seed)
    lo, hi = hand.joint_lower.double(), hand.joint_upper.double()
    theta = lo + (hi - lo) * torch.rand(n, 22, generator=g, dtype=torch.float64)
    r6 = torch.randn(n, 6, generator=g, dtype=torch.float64)
    from dhagrasp_warp.rotation import matrix_to_rot6d, rot6d_to_matrix

    return torch.cat((0.1 * torch.randn(n, 3, generator=g, dtype=torch.float64),
                      matrix_to_rot6d(rot6d_to_matrix(r6)), theta), 1).float().numpy()


@pytest.fixture()
def dual_dataset(tmp_path):
    right, left = ShadowHand("right"), ShadowHand("left")
    obj = demo_object("demo-lock-000")
    folder = tmp_path / "ds"
    write_object_path = folder / "objects" / f"{obj.code}.obj"
    write_object_path.parent.mkdir(parents=True)
    write_object(obj, write_object_path)
    atomic_save_npz(folder / "grasps" / f"{obj.code}.npz", right_pose=_random_poses(right, 5, 0),
                    left_pose=_random_poses(left, 5, 1), scale=np.full(5, 0.1, np.float32))
    write_manifest(folder, {"objects": [{"code": obj.code, "mesh": f"objects/{obj.code}.obj"}]})
    return folder, obj.code


@pytest.mark.parametrize("fmt", ["dexgraspnet", "bimangrasp"])
def test_export_import_round_trip(dual_dataset, tmp_path, fmt):
    folder, code = dual_dataset
    assert dataset_main(["export", str(folder), "--format", fmt, "--out", str(tmp_path / "npy")]) == 0
    entries = read_npy_list(tmp_path / "npy" / f"{code}.npy", trust_pickle=True)
    assert len(entries) == 5 and all(abs(e["scale"] - 0.1) < 1e-6 for e in entries)
    assert dataset_main(["import", str(tmp_path / "npy"), "--meshes", str(folder / "objects"), "--format", fmt,
                         "--out", str(tmp_path / "back"), "--trust-pickle"]) == 0
    a, b = Dataset(folder).grasps(code), Dataset(tmp_path / "back").grasps(code)
    for side in ("right", "left") if fmt == "bimangrasp" else ("right",):
        hand = ShadowHand(side)
        pa = hand.surface_points(torch.as_tensor(a[f"{side}_pose"]))
        pb = hand.surface_points(torch.as_tensor(b[f"{side}_pose"]))
        torch.testing.assert_close(pa, pb, atol=1e-5, rtol=0)


def test_import_refuses_untrusted_pickles(dual_dataset, tmp_path):
    folder, code = dual_dataset
    dataset_main(["export", str(folder), "--format", "dexgraspnet", "--out", str(tmp_path / "npy")])
    assert dataset_main(["import", str(tmp_path / "npy"), "--meshes", str(folder / "objects"),
                         "--format", "dexgraspnet", "--out", str(tmp_path / "back")]) == 2
    with pytest.raises(DatasetError, match="--trust-pickle"):
        read_npy_list(tmp_path / "npy" / f"{code}.npy", trust_pickle=False)


def test_bimangrasp_left_hand_conversion_matches_their_kinematics():
    """BimanGrasp's left hand = the right chain with the thumb base at +y: MuJoCo FK of it with the
    converted joint values puts every body where our mirrored left hand puts it."""
    mujoco = pytest.importorskip("mujoco")
    from dhagrasp_warp.sim.hand_model import hand_mjcf

    xml = hand_mjcf("right").read_text().replace('pos="0.034 -0.009 0.029"', 'pos="0.034 0.009 0.029"')
    assert 'pos="0.034 0.009 0.029"' in xml
    model = mujoco.MjModel.from_xml_string(xml)
    data = mujoco.MjData(model)
    left = ShadowHand("left", dtype=torch.float64)
    rng = np.random.default_rng(3)
    lo, hi = left.joint_lower.numpy(), left.joint_upper.numpy()
    for _ in range(5):
        theta = rng.uniform(lo, hi)
        theirs = to_bimangrasp_left(dict(zip(left.joint_names, theta)))
        for name, value in theirs.items():
            data.qpos[model.jnt_qposadr[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name)]] = value
        mujoco.mj_kinematics(model, data)
        pose = torch.cat((torch.zeros(3), torch.tensor([1.0, 0, 0, 0, 1, 0]), torch.as_tensor(theta))).double()
        T = left.link_transforms(pose[None])[0].numpy()
        for k, name in enumerate(left.link_names):
            np.testing.assert_allclose(data.xpos[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, name)],
                                       T[k, :3, 3], atol=1e-6, err_msg=name)
