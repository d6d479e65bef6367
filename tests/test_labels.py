"""DualHands-Sem labels on grasps built to touch known parts, the balancing rule, and the
label -> evaluate pipeline on a small dataset folder written here."""

import csv
import json

import numpy as np
import pytest
import torch
import trimesh

from dhagrasp_warp import evaluate, labels
from dhagrasp_warp.contact import NO_PART, ContactModel
from dhagrasp_warp.dataset import Dataset, atomic_save_npz, write_manifest
from dhagrasp_warp.hand import ShadowHand, mirror_pose
from dhagrasp_warp.objects import ObjectMesh, write_object

HALF_Y = 0.02  # the slab's half thickness


def two_part_slab() -> ObjectMesh:
    """A 'bottle' of two slabs (x +-6 cm, y +-2 cm): body z in [-5, 27] cm, lid z in [28, 50] cm."""
    body = trimesh.creation.box(extents=(0.12, 2 * HALF_Y, 0.32))
    body.apply_translation((0, 0, 0.11))
    lid = trimesh.creation.box(extents=(0.12, 2 * HALF_Y, 0.22))
    lid.apply_translation((0, 0, 0.39))
    return ObjectMesh("slab", np.concatenate([body.vertices, lid.vertices]),
                      np.concatenate([body.faces, lid.faces + len(body.vertices)]),
                      face_part=np.r_[np.zeros(len(body.faces), int), np.ones(len(lid.faces), int)],
                      part_names=("body", "lid"), category="bottle")


@pytest.fixture(scope="module")
def hand():
    return ShadowHand("right", n_surface_points=256)


def flat_right(hand, heights, gap=1e-3):
    """Flat right hands over the slab's +y face (palm facing -y), wrist at the given heights z."""
    pose = hand.canonical_pose(len(heights))
    front = -float(hand.surface_points(pose[:1])[0, :, 1].min())
    pose[:, 1] = HALF_Y + front + gap
    pose[:, 2] = torch.tensor(heights, dtype=torch.float32)
    return pose


def mirrored(pose):
    return mirror_pose(pose, torch.tensor([0.0, 1.0, 0.0]))


def test_part_fractions_and_single_part_labels(hand):
    obj = two_part_slab()
    model = ContactModel(hand)
    pts, nrm, face = obj.sample_surface(3000, seed=0)
    point_part = torch.as_tensor(obj.face_part[face])
    hc = model(flat_right(hand, [0.0, 0.40, 0.245]), torch.tensor(pts, dtype=torch.float32),
               torch.tensor(nrm, dtype=torch.float32))
    frac = labels.part_fractions(hc, point_part, 2).numpy()
    for b in range(3):  # reference: sums over the in-contact points of each part
        w = np.where(hc.part[b].numpy() != NO_PART, hc.contact[b].numpy(), 0.0)
        ref = np.array([w[point_part.numpy() == k].sum() for k in range(2)])
        np.testing.assert_allclose(frac[b], ref / ref.sum(), atol=1e-6)
    assert labels.assign_parts(torch.as_tensor(frac)).tolist() == [0, 1, -1]  # body, lid, straddling
    assert 0.05 < frac[2].min()


def test_text_labels():
    assert labels.hand_label("left", "bottle", "lid") == "left bottle lid"
    assert labels.grasp_label("mug", "handle", "body") == "right mug handle, left mug body"


def test_balance_rule():
    def kept(lab, seed=0):
        k = labels.balance(lab, seed)
        return {x: int((np.asarray(lab)[k] == x).sum()) for x in sorted(set(lab))}

    lab = ["a"] * 100 + ["b"] * 20 + ["c"] * 10
    assert kept(lab) == {"a": 43, "b": 20, "c": 10}  # n1 > 2 n2: cut to the mean count (43)
    assert kept(["a"] * 100 + ["b"] * 40 + ["c"] + ["d"]) == {"a": 40, "b": 40, "c": 1, "d": 1}  # never below n2
    assert kept(["a"] * 30 + ["b"] * 20) == {"a": 30, "b": 20}  # no cut at n1 <= 2 n2
    assert kept(["a"] * 5) == {"a": 5}
    assert np.array_equal(labels.balance(lab, 1), labels.balance(lab, 1))
    assert not np.array_equal(labels.balance(lab, 1), labels.balance(lab, 2))


def write_source(folder, hand):
    """A SymOpt-style dataset: the segmented slab with four dual grasps and an unsegmented box."""
    (folder / "objects").mkdir(parents=True)
    write_object(two_part_slab(), folder / "objects" / "slab.obj")
    box = trimesh.creation.box(extents=(0.05, 0.05, 0.05))
    write_object(ObjectMesh("plain", box.vertices, box.faces), folder / "objects" / "plain.obj")
    right = flat_right(hand, [0.0, 0.40, 0.245, 0.0])
    left = mirrored(flat_right(hand, [0.0, 0.40, 0.245, 0.40]))
    atomic_save_npz(folder / "grasps" / "slab.npz", right_pose=right.numpy(), left_pose=left.numpy(),
                    scale=np.ones(4, np.float32))
    atomic_save_npz(folder / "grasps" / "plain.npz", right_pose=right[:1].numpy(), left_pose=left[:1].numpy(),
                    scale=np.ones(1, np.float32))
    write_manifest(folder, {"kind": "dual-hand", "objects": [
        {"code": "slab", "mesh": "objects/slab.obj", "category": "bottle", "split": "seen"},
        {"code": "plain", "mesh": "objects/plain.obj", "split": "unseen"}]})


def test_label_then_evaluate(tmp_path, hand, capsys):
    src, dst = tmp_path / "symopt", tmp_path / "sem"
    write_source(src, hand)
    assert labels.main([str(src), str(dst), "--points", "1500", "--quiet"]) == 0
    ds = Dataset(dst)
    assert ds.codes == ["slab"]
    assert ds.manifest["skipped"] == [{"code": "plain", "reason": "no part labels"}]
    g = ds.grasps("slab")
    assert g["source_index"].tolist() == [0, 1, 3]  # the straddling grasp is dropped
    assert g["label"].tolist() == ["right bottle body, left bottle body", "right bottle lid, left bottle lid",
                                   "right bottle body, left bottle lid"]
    assert g["right_label"].tolist() == ["right bottle body", "right bottle lid", "right bottle body"]
    assert g["right_part"].tolist() == [0, 1, 0] and g["left_part"].tolist() == [0, 1, 1]
    assert np.all(g["right_fraction"] > 0.95)
    norms = np.linalg.norm(g["right_directions"], axis=-1)
    assert np.allclose(norms[g["right_mask"]], 1, atol=1e-5) and np.all(norms[~g["right_mask"]] == 0)
    assert g["right_mask"][:, 5].all()  # the palm touches in every kept grasp
    obj = ds.load_object("slab")
    assert obj.part_names == ("body", "lid") and obj.category == "bottle"
    assert ds.objects["slab"]["split"] == "seen" and ds.objects["slab"]["kept"] == 3

    # predicted directions that satisfy the rule: thumb and index at the body (large part), or
    # thumb and index at the lid (small part: two fingers); the flat hands' own touches do not
    D = np.zeros((3, 6, 3), np.float32)
    M = np.zeros((3, 6), bool)
    M[:, :2] = True
    for row, target in enumerate(g["right_part"]):
        D[row, :2] = [[0, 1, 0], [-1, 0, 0]] if target == 0 else [[0, 0.1, 1], [0.1, 0, 1]]
    D /= np.maximum(np.linalg.norm(D, axis=-1, keepdims=True), 1e-9)
    arrays = {**g, "right_directions": D, "right_mask": M, "left_directions": D, "left_mask": M}
    arrays["left_part"] = g["right_part"]
    atomic_save_npz(dst / "grasps" / "slab.npz", **arrays)

    out = tmp_path / "eval"
    capsys.readouterr()
    assert evaluate.main([str(dst), "--out", str(out), "--grid-mm", "2", "--hand-points", "512",
                          "--object-points", "1500", "--quiet"]) == 0
    printed = capsys.readouterr().out
    assert "Table III" in printed and "pen_rl vol" in printed and "grasp_s" in printed
    table = json.loads((out / "table.json").read_text())
    rows = {r["split"]: r for r in table["rows"]}
    assert set(rows) == {"seen", "all"} and rows["all"]["grasps"] == 3
    allrow = rows["all"]
    assert allrow["Q1r"] == 0 and allrow["Q1l"] == 0 and allrow["Q1t"] > 0  # one-sided hands, closure together
    assert allrow["pen_ro"] < 0.05 and allrow["pen_rl_vol"] == 0
    assert allrow["dir_s"] == 1 and allrow["dir_d"] == 1
    assert allrow["grasp_s"] == 0 and allrow["grasp_d"] == 0  # palm and thumb only: no finger pair
    assert allrow["sigma_r"] > 0 and allrow["sigma_a"] is None  # one grasp per affordance
    with open(out / "per_grasp.csv") as f:
        assert len(list(csv.DictReader(f))) == 3
    with open(out / "table.csv") as f:
        assert [r["split"] for r in csv.DictReader(f)] == ["seen", "all"]
    assert (out / "distributions.png").stat().st_size > 1000


def test_label_errors(tmp_path, hand, capsys):
    assert labels.main([str(tmp_path / "missing"), str(tmp_path / "out"), "--quiet"]) == 2
    assert "missing: no such file or folder" in capsys.readouterr().err
    with pytest.raises(ValueError, match="min_fraction"):
        labels.LabelConfig(min_fraction=1.5)
