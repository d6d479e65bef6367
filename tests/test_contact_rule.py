"""SymOpt's contact rule: link distances on the collision primitives against MuJoCo's own geom
distances, the rule itself, and the kept pairs of a demo run obeying it."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest
import torch

from dhagrasp_warp.collision import HandCollision, link_contact_distance, link_contacts, opposed_contact
from dhagrasp_warp.demo import demo_object
from dhagrasp_warp.dual_hands import DualHands
from dhagrasp_warp.energies import MeshSDF
from dhagrasp_warp.hand import HandPart, mirror_pose
from dhagrasp_warp.pose import JOINTS
from dhagrasp_warp.rotation import xyzw_to_wxyz
from dhagrasp_warp.seed import load_demo_seeds
from dhagrasp_warp.sim.reference import MujocoReference
from dhagrasp_warp.sim.scene import SimSettings, object_geometry, pose_transforms
from dhagrasp_warp.terms import object_sdf

CODE = "demo-bottle-000"


@pytest.fixture(scope="module")
def hands():
    return DualHands.build(64)


def _mujoco_link_distances(obj, scale, right, left):
    """Per side, {link name: min over its collision geoms of mj_geomDistance to the object's hulls}."""
    ref = MujocoReference(object_geometry(obj.vertices * scale, obj.faces, 1000.0), ("right", "left"), SimSettings())
    m, d = ref.model, ref.data
    for root, joints, pose in zip(ref.roots, ref.hand_joints, (right, left)):
        X = pose_transforms(pose[None].astype(np.float64))[0]
        m.body_pos[root], m.body_quat[root] = X[:3], xyzw_to_wxyz(X[3:7])
        d.qpos[m.jnt_qposadr[joints]] = pose[JOINTS]
    mujoco.mj_kinematics(m, d)
    fromto, out = np.zeros(6), []
    for side in ("right", "left"):
        dist = {}
        for h in ref.hand_geoms:
            name = m.body(int(m.geom_bodyid[h])).name
            if not name.startswith(side + "/"):
                continue
            g = min(mujoco.mj_geomDistance(m, d, int(h), int(o), 0.05, fromto) for o in ref.object_geoms)
            link = name.split("/", 1)[1]
            dist[link] = min(dist.get(link, np.inf), g)
        out.append(dist)
    return out


def test_link_distances_match_mujoco_geom_distances(hands):
    """The simulator's own distances (MuJoCo C, convex hulls of the demo object's convex parts) against
    the capsule-axis / box-surface samples on the Warp signed distance: within 0.1 mm."""
    obj = demo_object("bottle")
    seeds = load_demo_seeds()[CODE]
    right = seeds["right_pose"][:4].astype(np.float32)
    scale = seeds["scale"][:4].astype(np.float32)
    sdf = MeshSDF(obj.vertices, obj.faces)
    normal = torch.tensor([1.0, 0.0, 0.0])
    left = torch.stack([mirror_pose(torch.as_tensor(r[None]), normal)[0] for r in right]).numpy()
    sc = torch.as_tensor(scale)
    ours = []
    for hand, col, poses in ((hands.right, hands.collision, right), (hands.left, hands.left_collision, left)):
        T = hand.link_transforms(torch.as_tensor(poses))
        ours.append(link_contact_distance(col, col.contact_samples(), lambda p: object_sdf(sdf, p, sc), T).numpy())
    compared = 0
    for i in range(len(right)):
        ref = _mujoco_link_distances(obj, float(scale[i]), right[i], left[i])
        for side in range(2):
            for li, name in enumerate(hands.right.link_names):
                if name in ref[side] and ref[side][name] < 0.01:
                    assert abs(ours[side][i, li] - ref[side][name]) < 1e-4, (i, side, name)
                    compared += 1
                elif name not in ref[side]:
                    assert np.isinf(ours[side][i, li])  # a link without collision primitives
    assert compared >= 20


def test_the_rule_wants_thumb_another_finger_and_enough_links(hands):
    parts = hands.collision.link_parts
    names = hands.right.link_names
    far = torch.full((1, len(names)), 0.05)

    def touching(*links):
        d = far.clone()
        for n in links:
            d[0, names.index("robot0:" + n)] = 0.001
        return bool(opposed_contact(d, parts, 2e-3, 3)[0])

    assert touching("thdistal", "ffdistal", "mfdistal")
    assert touching("thdistal", "thmiddle", "ffdistal")
    assert not touching("thdistal", "thmiddle", "palm")              # no other finger
    assert not touching("ffdistal", "mfdistal", "rfdistal", "lfdistal")  # no thumb: a hook, not a grasp
    assert not touching("thdistal", "ffdistal")                       # two links
    assert int(parts[names.index("robot0:thdistal")]) == int(HandPart.THUMB)


def test_kept_pairs_obey_the_rule(hands):
    from dhagrasp_warp.symopt import core
    from dhagrasp_warp.symopt.run import demo_sources

    obj, right_pose, scale = demo_sources([CODE])[0].load()
    cfg = core.SymOptConfig(max_sources=5, hand_points=256, full_check=False, squeeze_depth=0.0, balance_friction=0.0)
    stages = []
    arrays, counts, _ = core.symopt_object(obj, right_pose, scale, DualHands.build(256), cfg, stage=stages.append)
    assert stages == ["contact rule", "balance", "measure"]    # what the progress bar shows after the last pair
    times = counts["stage_seconds"]                # ... and the entry's seconds per step
    assert set(times) == {"prepare", "score", "optimise", *stages} and all(t >= 0 for t in times.values())
    assert counts["kept"] > 0 and counts["failed_contact_first"] > 0
    assert counts["kept"] + counts["failed_contact_first"] == counts["kept_sampled"]
    assert "failed_contact" not in counts          # no full check: no pose moved after the first rule
    energy = core.PairEnergy(DualHands.build(256), MeshSDF(obj.vertices, obj.faces), cfg)
    ok, links = core.contact_links(energy, arrays, cfg)
    assert ok.all()
    np.testing.assert_array_equal(links, np.stack((arrays["contact_links_right"], arrays["contact_links_left"]), 1))
    assert (links >= cfg.min_contact_links).all()
    off = core.SymOptConfig(**{**cfg.to_json(), "contact_rule": False})
    loose, n, _ = core.symopt_object(obj, right_pose, scale, DualHands.build(256), off)
    assert n["kept"] == n["kept_sampled"] == counts["kept_sampled"] and "failed_contact" not in n
    assert n["kept"] >= counts["kept"]


def test_e_dis_links_pulls_near_links_to_the_gap_and_leaves_the_rest():
    from dhagrasp_warp.terms import e_dis_links

    d = torch.tensor([[-1e-3, 2e-4, 1e-3, 4e-3, 6e-3, float("inf")]], requires_grad=True)
    e = e_dis_links(d, 5e-4, 5e-3)
    torch.testing.assert_close(e, torch.tensor([(1e-3 - 5e-4) + (4e-3 - 5e-4)]))
    e.sum().backward()   # only the links between the gap and the cap are pulled, none through the surface
    assert d.grad.tolist() == [[0.0, 0.0, 1.0, 1.0, 0.0, 0.0]]


def test_hold_contact_stops_a_pair_only_once_it_meets_the_rule():
    from dataclasses import replace

    from dhagrasp_warp.symopt import core
    from dhagrasp_warp.symopt.run import demo_sources

    obj, right_pose, scale = demo_sources([CODE])[0].load()
    hands = DualHands.build(256)
    cfg = core.SymOptConfig(max_sources=4, hand_points=256, full_check=False, squeeze_depth=0.0, max_steps=40,
                            hold_contact=True, contact_rule=False)
    work = core.prepare_object(obj, right_pose, scale, hands, cfg)
    bi, bj = work.pairs
    sc = torch.as_tensor(work.scale[bi], dtype=torch.float32)
    res = core.optimise_pairs(work.energy, work.rp[bi], work.lp[bj], sc, cfg)
    stopped = res["steps"] < cfg.max_steps
    assert stopped.any() and (~stopped).any()
    with torch.no_grad():   # a pair that stopped early meets the depth threshold and the (sampled) rule as stored
        done = work.energy.terms(torch.as_tensor(res["right_pose"]), torch.as_tensor(res["left_pose"]), sc)[-1]
    assert done.numpy()[stopped].all()
    plain = core.PairEnergy(hands, work.energy.sdf, replace(cfg, hold_contact=False))
    away = tuple(torch.as_tensor(res[k][stopped]) for k in ("right_pose", "left_pose"))
    for pose in away:       # the stopped pairs moved 20 cm away from the object: no depth, and no contact either
        pose[:, :3] += 0.2
    with torch.no_grad():
        assert plain.terms(*away, sc[stopped])[-1].all() and not work.energy.terms(*away, sc[stopped])[-1].any()


def test_balance_keeps_the_pairs_whose_contacts_balance_at_the_friction():
    from dhagrasp_warp.metrics import balance_friction
    from dhagrasp_warp.symopt import core
    from dhagrasp_warp.symopt.run import demo_sources

    obj, right_pose, scale = demo_sources([CODE])[0].load()
    hands = DualHands.build(256)
    off = core.SymOptConfig(max_sources=5, hand_points=256, full_check=False, squeeze_depth=0.0, balance_friction=0.0)
    every, n_off, _ = core.symopt_object(obj, right_pose, scale, hands, off)
    assert "failed_balance" not in n_off and np.isfinite(every["mu_balance"]).all()   # the rule leaves >= 6 contacts
    tight = core.SymOptConfig(**{**off.to_json(), "balance_friction": float(np.median(every["mu_balance"]))})
    kept, n, _ = core.symopt_object(obj, right_pose, scale, hands, tight)
    assert 0 < n["kept"] < n_off["kept"] and n["kept"] + n["failed_balance"] == n_off["kept"]
    assert (kept["mu_balance"] <= tight.balance_friction).all()
    # the stored number is the contacts' own: recomputed from the stored poses, one pair by hand
    energy = core.PairEnergy(hands, MeshSDF(obj.vertices, obj.faces), off)
    pose = {k: torch.as_tensor(kept[k][:1]) for k in ("right_pose", "left_pose", "scale")}
    pts, nrm = [], []
    for hand, col, p in ((hands.right, hands.collision, pose["right_pose"]),
                         (hands.left, hands.left_collision, pose["left_pose"])):
        d, c, nn = link_contacts(col, col.contact_samples(), energy.sdf, pose["scale"], hand.link_transforms(p))
        ref = link_contact_distance(col, col.contact_samples(), lambda q: object_sdf(energy.sdf, q, pose["scale"]),
                                    hand.link_transforms(p))   # the rule's distances (checked against MuJoCo above)
        assert torch.equal(d, ref)
        # with ``within`` (SymOpt's: samples beyond it unqueried): the touching links bit for bit, the rest none
        dw, cw, nw = link_contacts(col, col.contact_samples(), energy.sdf, pose["scale"], hand.link_transforms(p),
                                   within=off.contact_tolerance)
        touch = d <= off.contact_tolerance
        assert touch.any() and (~touch).any() and torch.equal(dw[touch], d[touch]) and torch.isinf(dw[~touch]).all()
        assert torch.equal(cw[touch], c[touch]) and torch.equal(nw[touch], nn[touch]) and (cw[~touch] == 0).all()
        pts.append(c[0][d[0] <= off.contact_tolerance]); nrm.append(nn[0][d[0] <= off.contact_tolerance])
    mu = balance_friction(torch.cat(pts).numpy(), torch.cat(nrm).numpy(), tight.balance_share, upper=tight.balance_friction)
    assert mu == pytest.approx(kept["mu_balance"][0], abs=1e-6)


def test_balance_of_several_objects_in_one_call_equals_object_by_object():
    """accept_balance_many (SymOpt's finish of a stream: every object's linear programs together) against
    accept_balance one object at a time, on contact sets of inward normals (one object without pairs)."""
    from dhagrasp_warp.symopt import core

    rng = np.random.default_rng(7)
    cfg = core.SymOptConfig(balance_friction=0.4)

    def contacts(n):
        p = rng.normal(size=(n, 6, 3)) * 0.03
        d = np.where(rng.random((n, 6)) < 0.7, 0.0, np.inf).astype(np.float32)
        return core.PrimitiveContacts(d, p.astype(np.float32), (-p / np.linalg.norm(p, axis=-1, keepdims=True)
                                                              + 0.3 * rng.normal(size=p.shape)).astype(np.float32))

    items = []
    for n in (9, 0, 5):
        arrays = {"right_pose": rng.normal(size=(n, 31)).astype(np.float32), "steps": np.arange(n)}
        items.append((arrays, {}, contacts(n)))
    alone = [core.accept_balance(None, a, cfg, counts, c) for a, counts, c in items]
    together_counts = [{} for _ in items]
    together = core.accept_balance_many([(a, k, c) for (a, _, c), k in zip(items, together_counts)], cfg)
    for x, y in zip(alone, together):
        assert x.keys() == y.keys() and all(np.array_equal(x[k], y[k]) for k in x)
    assert [c for _, c, _ in items] == together_counts
    assert 0 < sum(len(a["steps"]) for a in together) < 14 and sum(c["failed_balance"] for c in together_counts) > 0
