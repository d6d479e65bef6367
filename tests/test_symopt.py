"""SymOpt end to end on small real inputs, re-measured with an independent float64 reference."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest
import torch
import trimesh

from dhagrasp_warp.dataset import Dataset, DatasetError, atomic_save_npz, write_manifest
from dhagrasp_warp.demo import demo_object
from dhagrasp_warp.hand import ShadowHand
from dhagrasp_warp.mirror import find_mirror_plane
from dhagrasp_warp.objects import write_object
from dhagrasp_warp.render import default_pose
from dhagrasp_warp.symopt import SymOptConfig, dataset_sources, dexgraspnet_sources, run_symopt
from dhagrasp_warp.symopt.core import pair_total
from dhagrasp_warp.symopt.__main__ import main as symopt_main

# the optimiser's mechanics on tiny inputs; the contact rule, which drops most of them, is tested in test_contact_rule.py
CFG = SymOptConfig(hand_points=256, n_object_points=500, max_steps=60, lr=1e-3, batch_size=64, contact_rule=False,
                   balance_friction=0.0)  # the rule and the balance: test_contact_rule.py
CODES = ("demo-bottle-000", "demo-flashlight-000")


def _offset_poses(obj, hand, rng):
    """Right hands 7 mm off ``obj`` (at ``obj.scale``; fingers flexed toward it) from its +x and +y sides, jittered."""
    poses = []
    for axis in (0, 1):
        p = default_pose(obj, hand, axis=axis, gap=0.007).numpy()
        for _ in range(2):
            q = p.copy()
            q[:3] += rng.normal(0, 0.003, 3)
            poses.append(q)
    return poses


def _sources(folder, codes=CODES):
    """A single-hand dataset of :func:`_offset_poses` on each object."""
    hand = ShadowHand("right")
    rng = np.random.default_rng(0)
    entries = []
    for code in codes:
        obj = demo_object(code)
        poses = _offset_poses(obj, hand, rng)
        write_object(obj, folder / "objects" / f"{code}.obj")
        atomic_save_npz(folder / "grasps" / f"{code}.npz", right_pose=np.array(poses, np.float32),
                        scale=np.full(len(poses), obj.scale, np.float32))
        entries.append({"code": code, "mesh": f"objects/{code}.obj"})
    (folder / "objects").mkdir(exist_ok=True)
    write_manifest(folder, {"kind": "single-hand", "objects": entries})
    return folder


def _winding(points, v, f):
    """Generalised winding number of points (P,3) w.r.t. a triangle mesh, float64 numpy."""
    a, b, c = (v[f[:, i]][None] - points[:, None] for i in range(3))
    la, lb, lc = (np.linalg.norm(x, axis=-1) for x in (a, b, c))
    det = np.einsum("pfi,pfi->pf", a, np.cross(b, c))
    den = la * lb * lc + np.einsum("pfi,pfi->pf", a, b) * lc + np.einsum("pfi,pfi->pf", b, c) * la \
        + np.einsum("pfi,pfi->pf", c, a) * lb
    return np.arctan2(det, den).sum(-1) / (2 * np.pi)


def _depth_inside(points, v, f):
    """Depth of points inside a mesh (0 outside): winding number > 0.5, trimesh closest distance."""
    inside = _winding(points, v, f) > 0.5
    d = trimesh.proximity.closest_point(trimesh.Trimesh(v, f, process=False), points)[1]
    return np.where(inside, d, 0.0)


def _hand_depth(points, hand, pose):
    """Depth of world points inside the hand posed at ``pose``, link by link (float64)."""
    T = hand.link_transforms(torch.as_tensor(pose[None], dtype=torch.float64))[0].numpy()
    depth = np.zeros(len(points))
    for (v, f), Tk in zip(hand.link_meshes, T):
        local = (points - Tk[:3, 3]) @ Tk[:3, :3]
        lo, hi = v.min(0) - 1e-3, v.max(0) + 1e-3
        near = ((local > lo) & (local < hi)).all(1)
        if near.any():
            depth[near] = np.maximum(depth[near], _depth_inside(local[near], v, f))
    return depth


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    root = tmp_path_factory.mktemp("symopt")
    src = _sources(root / "src")
    out = root / "out"
    report = run_symopt(dataset_sources(src), out, CFG, progress=False)
    return src, out, report


def test_counts_add_up_and_manifest(run):
    src, out, report = run
    ds = Dataset(out)
    assert ds.codes == sorted(CODES)
    for entry in ds.manifest["objects"]:
        n = entry["sources"] - entry["sources_dropped"]
        assert entry["proposals"] == n * n                    # one scale: all N x N pairs
        assert 0 <= entry["kept"] <= entry["proposals"] - entry["discarded"]
        g = ds.grasps(entry["code"])
        assert len(g["right_pose"]) == len(g["left_pose"]) == entry["kept"]
        assert entry["mirror_plane"]["axis"] in "xyz"
    assert report.totals["kept"] == sum(o["kept"] for o in ds.manifest["objects"]) > 0
    assert ds.manifest["config"]["depth_threshold"] == CFG.depth_threshold
    assert "warp-lang" in ds.manifest["versions"]


def test_kept_pairs_meet_thresholds_independently(run):
    _, out, _ = run
    ds = Dataset(out)
    right = ShadowHand("right", dtype=torch.float64, n_surface_points=CFG.hand_points, seed=CFG.seed)
    left = ShadowHand("left", dtype=torch.float64, n_surface_points=CFG.hand_points, seed=CFG.seed)
    tol = CFG.depth_threshold + 2e-4                        # float32 kernels vs float64 reference
    checked = 0
    for code in ds.codes:
        obj, g = ds.load_object(code), ds.grasps(code)
        for k in range(min(3, len(g["right_pose"]))):
            rp, lp, s = g["right_pose"][k].astype(np.float64), g["left_pose"][k].astype(np.float64), g["scale"][k]
            pr = right.surface_points(torch.as_tensor(rp[None]))[0].numpy()
            pl = left.surface_points(torch.as_tensor(lp[None]))[0].numpy()
            for pts in (pr, pl):
                assert _depth_inside(pts, obj.vertices * s, obj.faces).max() <= tol
            assert _hand_depth(pl, right, rp).max() <= tol
            assert _hand_depth(pr, left, lp).max() <= tol
            checked += 1
    assert checked > 0


def test_rerun_rebuilds_only_the_deleted_object(run):
    src, out, _ = run
    a, b = CODES
    before = (out / "grasps" / f"{a}.npz").stat().st_mtime_ns
    kept_b = Dataset(out).grasps(b)["right_pose"]
    (out / "grasps" / f"{b}.npz").unlink()
    (out / "grasps" / f"{b}.json").unlink()
    run_symopt(dataset_sources(src), out, CFG, progress=False)
    assert (out / "grasps" / f"{a}.npz").stat().st_mtime_ns == before
    np.testing.assert_array_equal(Dataset(out).grasps(b)["right_pose"], kept_b)   # same seed, same result
    assert not list((out / "grasps").glob("*.tmp"))


def test_symmetric_object_picks_its_plane():
    # a cylinder along z with a knob on +x: mirror-symmetric only across the y = 0 plane
    body = trimesh.creation.cylinder(radius=0.3, height=1.5, sections=64)
    knob = trimesh.creation.box((0.3, 0.2, 0.4))
    knob.apply_translation((0.4, 0.0, 0.3))
    mesh = trimesh.util.concatenate([body, knob])
    mesh.apply_translation((0.2, -0.1, 0.05))
    pts = trimesh.sample.sample_surface(mesh, 4000, seed=1)[0]
    plane = find_mirror_plane(pts)
    assert plane.axis == 1
    assert plane.chamfer[1] < 0.5 * min(plane.chamfer[0], plane.chamfer[2])
    S = plane.reflection
    np.testing.assert_allclose(S @ S, np.eye(3), atol=1e-12)


def _bad_dexgraspnet(tmp_path, entries, code="thing"):
    grasp_dir, mesh_dir = tmp_path / "grasps", tmp_path / "meshes"
    grasp_dir.mkdir(), mesh_dir.mkdir()
    arr = np.empty(len(entries), dtype=object)
    arr[:] = entries
    np.save(grasp_dir / f"{code}.npy", arr, allow_pickle=True)
    return grasp_dir, mesh_dir


def _qpos():
    hand = ShadowHand("right")
    return hand.qpos_from_pose(hand.canonical_pose(1))[0]


def test_bad_inputs_give_clear_errors(tmp_path):
    q = _qpos()
    grasp_dir, mesh_dir = _bad_dexgraspnet(tmp_path, [{"qpos": q, "scale": 0.1}])
    with pytest.raises(DatasetError, match="thing.*no mesh"):                       # missing mesh
        run_symopt(dexgraspnet_sources(grasp_dir, mesh_dir, True, ShadowHand("right")), tmp_path / "o", CFG,
                   progress=False)
    with pytest.raises(DatasetError, match="pickle"):                               # untrusted pickle
        dexgraspnet_sources(grasp_dir, mesh_dir, False, ShadowHand("right"))[0].load()
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(DatasetError, match="no grasp files"):
        dexgraspnet_sources(empty, mesh_dir, True, ShadowHand("right"))


def test_missing_joint_and_nan_are_named_and_skip_bad_continues(tmp_path):
    q = _qpos()
    missing = {k: v for k, v in q.items() if k != "robot0:FFJ2"}
    nan = dict(q, WRJTx=float("nan"))
    grasp_dir, mesh_dir = tmp_path / "grasps", tmp_path / "meshes"
    grasp_dir.mkdir(), mesh_dir.mkdir()
    for code, entry in (("no-joint", missing), ("nan-pose", nan)):
        arr = np.empty(1, dtype=object)
        arr[:] = [{"qpos": entry, "scale": 0.1}]
        np.save(grasp_dir / f"{code}.npy", arr, allow_pickle=True)
        write_object(demo_object("demo-bottle-000"), mesh_dir / f"{code}.obj")
    hand = ShadowHand("right")
    with pytest.raises(ValueError, match="FFJ2"):
        dexgraspnet_sources(grasp_dir, mesh_dir, True, hand, ["no-joint"])[0].load()
    with pytest.raises(ValueError, match="(?i)nan"):
        dexgraspnet_sources(grasp_dir, mesh_dir, True, hand, ["nan-pose"])[0].load()
    out = tmp_path / "out"
    code = symopt_main(["--grasps", str(grasp_dir), "--meshes", str(mesh_dir), "--trust-pickle", "--out", str(out),
                        "--skip-bad", "--no-progress", "--hand-points", "128"])
    assert code == 0
    manifest = json.loads((out / "manifest.json").read_text())
    assert {s["code"] for s in manifest["skipped"]} == {"no-joint", "nan-pose"}
    assert all(s["reason"] for s in manifest["skipped"])


def test_optimiser_pulls_a_penetrating_pair_apart():
    from dhagrasp_warp.energies import MeshSDF
    from dhagrasp_warp.hand import mirror_pose
    from dhagrasp_warp.dual_hands import DualHands
    from dhagrasp_warp.symopt import PairEnergy, optimise_pairs

    obj = demo_object("demo-bottle-000")
    hands = DualHands.build(CFG.hand_points, "cpu", CFG.seed)
    rp = default_pose(obj, hands.right, axis=0, gap=0.0)[None].float()          # fingers sink into the bottle
    lp = mirror_pose(rp, torch.tensor([1.0, 0.0, 0.0]), torch.zeros(3))
    scale = torch.tensor([obj.scale], dtype=torch.float32)
    energy = PairEnergy(hands, MeshSDF(obj.vertices, obj.faces), CFG)
    cfg = SymOptConfig(**{**CFG.to_json(), "max_steps": 150})
    res = optimise_pairs(energy, rp, lp, scale, cfg)
    assert res["depth_ho"][0] <= cfg.depth_threshold < energy(rp, lp, scale)[4].item()
    assert res["kept"][0] and res["steps"][0] > 0
    assert res["e_pho"][0] < res["e_pho_init"][0]
    lo, hi = hands.right.joint_lower.numpy(), hands.right.joint_upper.numpy()
    for pose in (res["right_pose"][0], res["left_pose"][0]):
        assert (pose[9:] >= lo - 1e-6).all() and (pose[9:] <= hi + 1e-6).all()


SMALL = SymOptConfig(hand_points=128, n_object_points=300, max_steps=20, batch_size=5,
                     full_check=False, contact_rule=False, balance_friction=0.0)  # batching; the full check: test_fidelity.py
SCALES = (1.0, 1.1)                                     # x the bottle's own scale


@pytest.fixture(scope="module")
def bottle_hands():
    from dhagrasp_warp.dual_hands import DualHands

    return demo_object("demo-bottle-000"), DualHands.build(SMALL.hand_points, "cpu", SMALL.seed)


def test_pair_energy_at_per_pair_scales_matches_scaled_meshes(bottle_hands, one_thread):
    from dhagrasp_warp.energies import MeshSDF
    from dhagrasp_warp.hand import mirror_pose
    from dhagrasp_warp.symopt import PairEnergy

    obj, hands = bottle_hands
    scales = [obj.scale * f for f in SCALES for _ in (0, 1)]
    rp = torch.stack([default_pose(replace(obj, scale=s), hands.right, axis=k % 2, gap=0.0).float()   # fingers sink
                      for k, s in enumerate(scales)])
    lp = mirror_pose(rp, torch.tensor([1.0, 0.0, 0.0]), torch.zeros(3))
    scale = torch.tensor(scales, dtype=torch.float32)
    _, _, e_pho, _, depth_ho = PairEnergy(hands, MeshSDF(obj.vertices, obj.faces), SMALL)(rp, lp, scale)
    assert (e_pho > 1e-3).all()
    for f in SCALES:
        rows = torch.nonzero(scale == np.float32(obj.scale * f))[:, 0]
        ref = PairEnergy(hands, MeshSDF(obj.vertices * obj.scale * f, obj.faces), SMALL)
        _, _, e_ref, _, d_ref = ref(rp[rows], lp[rows], torch.ones(len(rows)))
        torch.testing.assert_close(e_pho[rows], e_ref, atol=1e-6, rtol=0)
        torch.testing.assert_close(depth_ho[rows], d_ref, atol=1e-6, rtol=0)


def test_symopt_object_optimises_all_scales_in_shared_batches(bottle_hands, one_thread):
    from dhagrasp_warp.symopt import symopt_object

    obj, hands = bottle_hands
    rng = np.random.default_rng(1)
    pose = np.array([p for f in SCALES for p in _offset_poses(replace(obj, scale=obj.scale * f), hands.right, rng)],
                    np.float32)
    scale = np.repeat(np.float32([obj.scale * f for f in SCALES]), len(pose) // len(SCALES))
    ticks = []
    out, counts, _ = symopt_object(obj, pose, scale, hands, SMALL, progress=ticks.append)
    assert sum(ticks) == pair_total(scale, SMALL) >= counts["proposals"]
    assert counts["kept"] == len(out["right_pose"]) <= counts["proposals"] - counts["discarded"]
    assert counts["optimised"] <= counts["proposals"] - counts["discarded"]
    np.testing.assert_array_equal(out["scale"], scale[out["right_source"]])
    np.testing.assert_array_equal(out["scale"], scale[out["left_source"]])
    # each scale alone gives the same kept pairs: a pair's trajectory does not depend on its batch-mates
    for s in np.unique(scale):
        rows = np.flatnonzero(scale == s)
        alone, n, _ = symopt_object(obj, pose[rows], scale[rows], hands, SMALL)
        mine = out["scale"] == s
        assert mine.sum() == n["kept"] > 0
        for key in ("right_source", "left_source"):
            np.testing.assert_array_equal(rows[alone[key]], out[key][mine])
        np.testing.assert_array_equal(alone["steps"], out["steps"][mine])
        for key in ("right_pose", "left_pose", "e_pho", "depth_hh", "depth_ho"):
            np.testing.assert_allclose(alone[key], out[key][mine], atol=1e-6)
        if s == scale[0]:
            assert (n["proposals"] - n["discarded"]) % SMALL.batch_size            # a batch held both scales
