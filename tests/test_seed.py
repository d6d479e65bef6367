"""Seed grasp synthesis: kept grasps re-measured with independent references (MuJoCo forward
kinematics of the collision primitives, numpy point-primitive distances, trimesh), determinism,
the energy terms against explicit formulas, bad input, the CLI and the shipped demo seeds."""

import json
from dataclasses import replace

import numpy as np
import pytest
import torch
import trimesh

from dhagrasp_warp.dataset import Dataset, DatasetError
from dhagrasp_warp.demo import demo_object, demo_objects
from dhagrasp_warp.hand import JOINT_NAMES, ShadowHand
from dhagrasp_warp.rotation import rot6d_to_matrix
from dhagrasp_warp.seed import SeedConfig, load_demo_seeds, main, run_seeds, synthesize, synthesize_objects
from dhagrasp_warp.seed_energy import (collision_spheres, contact_candidates, force_closure, relaxed_pose,
                                       self_penetration, sphere_centres)

SMALL = SeedConfig(batch=8, steps=100)


@pytest.fixture(scope="module")
def hand():
    return ShadowHand()


@pytest.fixture(scope="module")
def bulb():
    return demo_object("lightbulb")


@pytest.fixture(scope="module")
def result(hand, bulb):
    return synthesize(bulb, SMALL, hand)


@pytest.fixture(scope="module")
def mj_geoms():
    """geom poses of the palm-rooted MuJoCo hand as a function of the 22 joint angles."""
    mujoco = pytest.importorskip("mujoco")
    from dhagrasp_warp.sim.hand_model import hand_mjcf

    model = mujoco.MjModel.from_xml_path(str(hand_mjcf("right")))
    data = mujoco.MjData(model)
    qadr = [model.jnt_qposadr[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, n)] for n in JOINT_NAMES]

    def geoms(pose):
        data.qpos[qadr] = pose[9:]
        mujoco.mj_kinematics(model, data)
        R = rot6d_to_matrix(torch.as_tensor(pose[3:9], dtype=torch.float64)).numpy()
        out = []
        for g in range(model.ngeom):
            kind = "capsule" if model.geom_type[g] == mujoco.mjtGeom.mjGEOM_CAPSULE else "box"
            out.append((kind, model.geom_size[g].copy(), R @ data.geom_xpos[g] + pose[:3],
                        R @ data.geom_xmat[g].reshape(3, 3)))
        return out

    return geoms


def primitive_sdf(points, geoms):
    """Signed distance (negative inside) of points (M, 3) to the union of (kind, size, pos, R)."""
    d = np.full(len(points), np.inf)
    for kind, size, pos, R in geoms:
        q = (points - pos) @ R
        if kind == "capsule":
            axis = np.zeros_like(q)
            axis[:, 2] = np.clip(q[:, 2], -size[1], size[1])
            dg = np.linalg.norm(q - axis, axis=1) - size[0]
        else:
            e = np.abs(q) - size
            dg = np.linalg.norm(np.maximum(e, 0), axis=1) + np.minimum(e.max(axis=1), 0)
        d = np.minimum(d, dg)
    return d


def test_kept_grasps_meet_thresholds_by_independent_measures(hand, bulb, result, mj_geoms):
    assert result.kept.sum() >= 2, "the fixed seed should keep some of the 8 hands"
    physical = trimesh.Trimesh(bulb.vertices * bulb.scale, bulb.faces, process=False)
    points, _ = trimesh.sample.sample_surface(bulb.trimesh(), SMALL.object_points, seed=SMALL.seed)
    points = points * bulb.scale
    for i in np.flatnonzero(result.kept):
        pose = result.pose[i].astype(np.float64)
        geoms = mj_geoms(pose)
        # DexGraspNet's E_pen: depths of object surface points inside the collision primitives
        e_pen = np.maximum(-primitive_sdf(points, geoms), 0).sum()
        assert e_pen < SMALL.max_pen + 1e-5
        assert e_pen == pytest.approx(result.measures["E_pen"][i], abs=2e-5)
        # the contacts lie on the hand's primitives, and E_dis is their distance to the object
        x = result.contact_points[i].astype(np.float64)
        assert np.abs(primitive_sdf(x, geoms)).max() < 2e-5
        _, dist, _ = trimesh.proximity.closest_point(physical, x)
        assert dist.sum() < SMALL.max_dis + 1e-5
        assert dist.sum() == pytest.approx(result.measures["E_dis"][i], abs=2e-5)
        # visual meshes: the reported deepest hand surface point
        surface = hand.surface_points(torch.as_tensor(result.pose[i])[None])[0].numpy().astype(np.float64)
        depth = trimesh.proximity.signed_distance(physical, surface).max()  # positive inside
        assert max(depth, 0) == pytest.approx(result.measures["pen_visual"][i], abs=5e-5)
        lower, upper = hand.joint_lower.numpy(), hand.joint_upper.numpy()
        assert (lower <= pose[9:] + 1e-6).all() and (pose[9:] <= upper + 1e-6).all()
        assert result.measures["E_fc"][i] < SMALL.max_fc and result.measures["E_spen"][i] < SMALL.max_spen


def test_same_seed_same_grasps(hand, bulb):
    for method in ("adam", "anneal"):
        cfg = SeedConfig(batch=3, steps=8, method=method)
        a, b = synthesize(bulb, cfg, hand), synthesize(bulb, cfg, hand)
        assert np.array_equal(a.pose, b.pose) and np.array_equal(a.contact_points, b.contact_points)
        c = synthesize(bulb, SeedConfig(batch=3, steps=8, method=method, seed=1), hand)
        assert not np.allclose(a.pose, c.pose)


def test_several_objects_in_one_batch(hand, bulb):
    """synthesize_objects: one search over two objects' hands, each measured on its own mesh (an independent
    float64 trimesh check of pen_visual and E_dis), deterministic, and one object alone is synthesize."""
    bottle = demo_object("bottle")
    cfg = SeedConfig(batch=4, steps=30)
    a = synthesize_objects([bulb, bottle], cfg, hand)
    b = synthesize_objects([bulb, bottle], cfg, hand)
    assert [r.code for r in a] == [bulb.code, bottle.code] and all(len(r.pose) == 4 for r in a)
    assert all(np.array_equal(x.pose, y.pose) and np.array_equal(x.contact_points, y.contact_points) for x, y in zip(a, b))
    for obj, r in zip((bulb, bottle), a):
        physical = trimesh.Trimesh(obj.vertices * obj.scale, obj.faces, process=False)
        for i in range(len(r.pose)):
            surface = hand.surface_points(torch.as_tensor(r.pose[i])[None])[0].numpy().astype(np.float64)
            depth = trimesh.proximity.signed_distance(physical, surface).max()   # positive inside
            assert max(depth, 0) == pytest.approx(r.measures["pen_visual"][i], abs=5e-5)
            _, dist, _ = trimesh.proximity.closest_point(physical, r.contact_points[i].astype(np.float64))
            assert dist.sum() == pytest.approx(r.measures["E_dis"][i], abs=2e-5)
    one = synthesize_objects([bulb], cfg, hand)[0]
    alone = synthesize(bulb, cfg, hand)
    assert np.array_equal(one.pose, alone.pose) and np.array_equal(one.kept, alone.kept)


def test_batched_seed_run_resumes_its_fixed_groups(hand, tmp_path):
    """run_seeds with batch_objects: groups are fixed by the object list, so an object lost in a kill is
    redone in its own group and comes out as in the uninterrupted run; other settings are refused."""
    objects = [demo_object(c) for c in ("demo-lightbulb-000", "demo-bottle-000", "demo-lock-000")]
    cfg = SeedConfig(batch=2, steps=5, batch_objects=2)
    out = tmp_path / "seeds"
    run_seeds(objects, out, cfg, progress=False)
    first = {o.code: Dataset(out).grasps(o.code) for o in objects}
    (out / "grasps" / "demo-bottle-000.json").unlink()   # as if killed before the first group's second object
    (out / "grasps" / "demo-bottle-000.npz").unlink()
    run_seeds(objects, out, cfg, progress=False)
    again = Dataset(out).grasps("demo-bottle-000")
    assert set(again) == set(first["demo-bottle-000"])
    assert all(np.array_equal(again[k], first["demo-bottle-000"][k]) for k in again)
    with pytest.raises(ValueError, match="batch_objects"):
        run_seeds(objects, out, replace(cfg, batch_objects=3), progress=False)


def test_force_closure_matches_the_grasp_matrix():
    rng = np.random.default_rng(0)
    x, n = rng.normal(size=(5, 4, 3)), rng.normal(size=(5, 4, 3))
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    for b in range(5):
        cross = [np.array([[0, -p[2], p[1]], [p[2], 0, -p[0]], [-p[1], p[0], 0]]) for p in x[b]]
        G = np.vstack((np.hstack([np.eye(3)] * 4), np.hstack(cross)))  # (6, 12)
        want = np.square(G @ n[b].reshape(-1)).sum()
        assert force_closure(torch.tensor(x[b]), torch.tensor(n[b])).item() == pytest.approx(want, rel=1e-9)
    antipodal = torch.tensor([[0.02, 0, 0], [-0.02, 0, 0]], dtype=torch.float64)
    assert force_closure(antipodal, -antipodal / 0.02).item() == pytest.approx(0.0, abs=1e-12)


def test_spheres_follow_the_primitives(hand):
    s = collision_spheres(hand)
    rng = np.random.default_rng(1)
    centres = s.centre.numpy().astype(np.float64)
    for li, geoms in enumerate(hand.collision_geoms):
        mine = (s.link == li).numpy()
        assert mine.any() == bool(geoms)
        for g in geoms:
            R = trimesh.transformations.quaternion_matrix(g["quat"])[:3, :3]
            size = np.asarray(g["size"])
            if g["type"] == "capsule":  # spheres of radius r inside the capsule, within 0.03 r of its surface
                u = rng.normal(size=(300, 3))
                u[:, 2] = 0
                surf = size[0] * u / np.linalg.norm(u, axis=1, keepdims=True)
                surf[:, 2] = rng.uniform(-size[1], size[1], 300)
            else:  # the union contains the box (corners included)
                surf = rng.uniform(-size, size, (300, 3))
                surf[:8] = np.array(np.meshgrid(*[[-1, 1]] * 3)).reshape(3, -1).T * size
            surf = surf @ R.T + g["pos"]
            gap = np.linalg.norm(surf[:, None] - centres[None, mine], axis=-1) - s.pen_radius.numpy()[mine]
            slack = 0.035 * size[0] if g["type"] == "capsule" else 1e-9
            assert (gap.min(1) <= slack).all()
    # no pair within one link; pairs only in the upper triangle
    i, j = torch.nonzero(s.pair_mask, as_tuple=True)
    assert (s.link[i] != s.link[j]).all() and (i < j).all()


def test_self_penetration_against_explicit_pairs(hand):
    s = collision_spheres(hand, 1.0, 2.0)
    pose = relaxed_pose(hand, 2)
    pose[1, 9:] = torch.as_tensor(np.random.default_rng(2).uniform(hand.joint_lower, hand.joint_upper))
    pose[1, [9, 13]] = torch.tensor([-0.349, 0.349])  # index and middle fingers spread into each other
    x = sphere_centres(hand.link_frames(pose), s).double()
    got = self_penetration(x.float(), s)
    assert got[0].item() == 0.0 and got[1].item() > 0.0
    r, mask = s.radius.double().numpy(), s.pair_mask.numpy()
    for b in range(2):
        want = sum(max(0.0, r[a] + r[c] - np.linalg.norm(x[b, a] - x[b, c]).item())
                   for a, c in zip(*np.nonzero(mask)))
        assert got[b].item() == pytest.approx(want, rel=1e-4, abs=1e-6)


def test_candidates_lie_on_primitives_facing_the_pocket(hand):
    c = contact_candidates(hand)
    assert len(c.link) > 50
    for li in torch.unique(c.link).tolist():
        geoms = [(g["type"], np.asarray(g["size"]), np.asarray(g["pos"]),
                  trimesh.transformations.quaternion_matrix(g["quat"])[:3, :3]) for g in hand.collision_geoms[li]]
        assert np.abs(primitive_sdf(c.local[c.link == li].numpy().astype(np.float64), geoms)).max() < 1e-6


def test_bad_input_is_reported(hand, bulb, tmp_path, capsys):
    with pytest.raises(ValueError, match="method"):
        synthesize(bulb, SeedConfig(method="newton"), hand)
    with pytest.raises(ValueError, match="batch"):
        synthesize(bulb, SeedConfig(batch=0), hand)
    with pytest.raises(ValueError, match="left"):
        synthesize(bulb, SMALL, ShadowHand("left"))
    with pytest.warns(UserWarning, match="units"):  # a mesh in millimetres, say
        synthesize(replace(bulb, scale=bulb.scale * 1000), SeedConfig(batch=1, steps=0), hand)
    missing = tmp_path / "nope.obj"
    assert main([str(missing), "--out", str(tmp_path / "out")]) == 2
    assert str(missing) in capsys.readouterr().err
    assert main(["--demo", "demo-teapot-000", "--out", str(tmp_path / "out")]) == 2
    assert "demo-teapot-000" in capsys.readouterr().err
    bad = tmp_path / "bad.npz"
    np.savez(bad, **{"x.right_pose": np.zeros((2, 30))})
    with pytest.raises(DatasetError, match="scale|shape"):
        load_demo_seeds(bad)


def test_cli_writes_a_dataset_and_dexgraspnet_files(hand, tmp_path):
    out = tmp_path / "seeds"
    argv = ["--demo", "demo-lightbulb-000", "--out", str(out), "--batch", "8", "--steps", "100",
            "--format", "dexgraspnet", "--pack", str(tmp_path / "packed.npz")]
    assert main(argv) == 0
    ds = Dataset(out)
    g = ds.grasps("demo-lightbulb-000")
    assert len(g["right_pose"]) >= 1
    assert ds.manifest["kind"] == "single-hand" and ds.load_object("demo-lightbulb-000").faces.shape[1] == 3
    assert (g["E_pen"] < 1e-3).all() and (g["E_dis"] < 5e-3).all()
    from dhagrasp_warp.interop import read_dexgraspnet

    pose, scale = read_dexgraspnet(out / "dexgraspnet" / "demo-lightbulb-000.npy", hand, trust_pickle=True)
    assert np.allclose(scale, g["scale"]) and len(pose) == len(g["right_pose"])
    R = [rot6d_to_matrix(torch.as_tensor(p[:, 3:9], dtype=torch.float64)) for p in (pose, g["right_pose"])]
    rest = [0, 1, 2] + list(range(9, 31))
    assert np.allclose(*R, atol=1e-5) and np.allclose(pose[:, rest], g["right_pose"][:, rest], atol=1e-5)
    packed = load_demo_seeds(tmp_path / "packed.npz")
    assert np.array_equal(packed["demo-lightbulb-000"]["right_pose"], g["right_pose"].astype(np.float32))
    assert "command" in json.loads((tmp_path / "packed.json").read_text())
    entry = (out / "grasps" / "demo-lightbulb-000.json").read_text()
    assert main(argv) == 0 and (out / "grasps" / "demo-lightbulb-000.json").read_text() == entry  # resumed


def test_shipped_demo_seeds():
    seeds = load_demo_seeds()
    objects = {o.code: o for o in demo_objects()}
    assert set(seeds) == set(objects)
    for code, s in seeds.items():
        assert len(s["right_pose"]) >= 12, code
        assert np.allclose(s["scale"], objects[code].scale, rtol=1e-6)
        assert (s["E_pen"] < 1e-3).all() and (s["E_dis"] < 5e-3).all()
        assert (s["E_fc"] < SeedConfig.max_fc).all() and (s["E_spen"] < SeedConfig.max_spen).all()


def test_cli_scale_applies_to_demo_objects(tmp_path):
    """--scale is every object's physical scale, the demo set's too (it was once ignored for them)."""
    out = tmp_path / "seeds"
    assert main(["--demo", "demo-lightbulb-000", "--scale", "0.2", "--out", str(out), "--batch", "2",
                 "--steps", "2", "--max-pen", "1", "--max-dis", "1", "--max-fc", "100", "--max-spen", "1"]) == 0
    ds = Dataset(out)
    assert ds.manifest["inputs"]["scale"] == 0.2
    assert ds.load_object("demo-lightbulb-000").scale == pytest.approx(0.2)
    assert np.allclose(ds.grasps("demo-lightbulb-000")["scale"], 0.2)
