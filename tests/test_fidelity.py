"""The full-geometry acceptance test and honest stored depths (issue 21.1, 21.2).

The full check's Warp kernels are compared with an independent float64 reference (the brute-force
closest points and winding numbers of test_kernels) on a few hundred real hand points.
"""

import os
from dataclasses import replace

import numpy as np
import pytest
import torch
import trimesh

from dhagrasp_warp.demo import demo_object
from dhagrasp_warp.dense_points import surface_grid
from dhagrasp_warp.dual_hands import DualHands
from dhagrasp_warp.energies import OBJECT_GRID_DIVISIONS, FullGeometryCheck, MeshSDF
from dhagrasp_warp.hand import mirror_pose
from dhagrasp_warp.symopt import core
from test_kernels import closest_on_triangles, winding_number


@pytest.fixture(scope="module")
def hands():
    return DualHands.build(256)


def reference_depth(points, meshes):
    """Per point, max over the (world) meshes whose winding number > 1/2 of the distance to that mesh (float64)."""
    depth = np.zeros(len(points))
    for v, f in meshes:
        inside = winding_number(points, v[f]) > 0.5
        if inside.any():
            dist = closest_on_triangles(points[inside], v[f])[1].min(axis=1)
            depth[inside] = np.maximum(depth[inside], dist)
    return depth


def world_links(hand, T):
    return [(v.astype(np.float64) @ Tl[:3, :3].T + Tl[:3, 3], f) for (v, f), Tl in zip(hand.link_meshes, T)]


def test_surface_grid_has_every_vertex_and_no_edge_gap_over_the_spacing():
    box = trimesh.creation.box((0.02, 0.01, 0.004))
    h = 5.0e-4
    pts = surface_grid(box.vertices, box.faces, h, interior=False)
    assert np.isin(np.round(box.vertices / 1e-7), np.round(pts / 1e-7)).all()
    for a, b in box.vertices[box.edges_unique]:
        t = np.linspace(0.0, 1.0, 200)[:, None]
        on_edge = a + t * (b - a)
        gap = np.min(np.linalg.norm(on_edge[:, None] - pts[None], axis=-1), axis=1)
        assert gap.max() <= 0.5 * h + 1e-9
    faces = surface_grid(box.vertices, box.faces, h, face_spacing=2.0e-3)
    samples, _ = trimesh.sample.sample_surface(box, 500, seed=0)
    gap = np.min(np.linalg.norm(samples[:, None] - faces[None], axis=-1), axis=1)
    assert gap.max() <= 2.0e-3 / np.sqrt(3) + 1e-9 and len(faces) > len(pts)


def test_surface_grid_keeps_each_point_once_at_its_first_occurrence():
    """The merge of shared vertices and edge samples against numpy's row unique (first indices, in order), on an
    icosahedron (every edge as long, so every triangle gets the same n subdivisions)."""
    ico = trimesh.creation.icosahedron()
    v, f = np.asarray(ico.vertices, np.float64), np.asarray(ico.faces)
    edge = np.linalg.norm(v[f[0, 0]] - v[f[0, 1]])
    for n in (1, 3):
        w = np.stack(np.meshgrid(np.arange(n + 1), np.arange(n + 1), indexing="ij"), -1).reshape(-1, 2)
        w = np.concatenate((w, n - w.sum(1, keepdims=True)), 1)
        w = w[w[:, 2] >= 0] / n
        raw = np.concatenate((v, np.einsum("kc,fcj->fkj", w, v[f]).reshape(-1, 3)))
        _, first = np.unique(np.round(raw / 1e-7).astype(np.int64), axis=0, return_index=True)
        got = surface_grid(v, f, edge / n * (1 + 1e-9))
        assert len(got) == 10 * n * n + 2 and np.array_equal(got, raw[np.sort(first)])


def _sphere_in_palms(hands):
    """A unit icosphere at scales 4 and 3 cm with its centre at a palm point of two right hands and their
    mirrors: (sphere, scale (2,), right (2, 31), left (2, 31)), every depth of the full check real."""
    sphere = trimesh.creation.icosphere(subdivisions=2, radius=1.0)
    right = hands.right.canonical_pose(2)
    right[:, 9:] = 0.3 * (hands.right.joint_lower + hands.right.joint_upper)
    centre = hands.right.surface_points(right)[0, 0]           # a palm point: put the object's centre there
    right[:, :3] = -centre + torch.tensor([[0.0, 0.0, 0.0], [0.01, -0.01, 0.02]])
    left = mirror_pose(right, torch.tensor([0.0, 1.0, 0.0]), torch.tensor([0.0, 0.0, 0.0]))
    return sphere, torch.tensor([0.04, 0.03]), right, left


def test_full_check_matches_float64_reference_on_real_hand_points(hands):
    rng = np.random.default_rng(0)
    picks = []
    for hand in (hands.right, hands.left):
        local, link = hand.dense_surface_points(3.0e-3, 6.0e-3)
        i = rng.choice(len(local), 150, replace=False)
        picks.append((local[i], link[i]))
    sphere, scale, right, left = _sphere_in_palms(hands)
    check = FullGeometryCheck(hands.right_sdf, hands.left_sdf, picks[0], picks[1], sphere.vertices, sphere.faces,
                              sphere.vertices)
    Tr, Tl = hands.right.link_transforms(right), hands.left.link_transforms(left)
    got = {k: v.numpy() for k, v in check(Tr, Tl, scale).items()}
    for b in range(2):
        s = float(scale[b])
        obj = [(sphere.vertices * s, sphere.faces)]
        ho, hh, oh = 0.0, 0.0, 0.0
        for hand, T, other, To, (local, link) in ((hands.right, Tr[b], hands.left, Tl[b], picks[0]),
                                                 (hands.left, Tl[b], hands.right, Tr[b], picks[1])):
            Tn = T.double().numpy()
            world = np.einsum("nij,nj->ni", Tn[link, :3, :3], local.astype(np.float64)) + Tn[link, :3, 3]
            ho = max(ho, reference_depth(world, obj).max())
            hh = max(hh, reference_depth(world, world_links(other, To.double().numpy())).max())
            oh = max(oh, reference_depth(sphere.vertices * s, world_links(hand, Tn)).max())
        np.testing.assert_allclose([got["depth_ho_full"][b], got["depth_hh_full"][b], got["depth_oh_full"][b]],
                                   [ho, hh, oh], atol=2e-5)
    for key in ("depth_ho_full", "depth_hh_full", "depth_oh_full"):      # every kernel met real depths
        assert (got[key] > 1e-3).all()


def test_pruned_full_check_gives_the_unpruned_depths_bit_for_bit(hands):
    """Pruning by the pair's deepest point so far skips only queries that cannot raise the maxima."""
    local = [hand.dense_surface_points(2.0e-3, 4.0e-3) for hand in (hands.right, hands.left)]
    sphere, scale, right, left = _sphere_in_palms(hands)
    Tr, Tl = hands.right.link_transforms(right), hands.left.link_transforms(left)
    got = {}
    for prune in (True, False):
        check = FullGeometryCheck(hands.right_sdf, hands.left_sdf, local[0], local[1], sphere.vertices, sphere.faces,
                                  sphere.vertices, prune=prune)
        got[prune] = {k: v.numpy() for k, v in check(Tr, Tl, scale).items()}
    for key, v in got[True].items():
        assert (v > 1e-3).all()
        np.testing.assert_array_equal(v, got[False][key])


def test_object_grid_step_changes_no_depth(hands):
    """The object's distance grid only proves points outside (or bounds them); any step gives the same depths,
    bit for bit, as the coarsest here."""
    local = [hand.dense_surface_points(2.0e-3, 4.0e-3) for hand in (hands.right, hands.left)]
    sphere, scale, right, left = _sphere_in_palms(hands)
    Tr, Tl = hands.right.link_transforms(right), hands.left.link_transforms(left)
    diag = float(np.linalg.norm(sphere.vertices.max(0) - sphere.vertices.min(0)))
    got = [{k: v.numpy() for k, v in FullGeometryCheck(hands.right_sdf, hands.left_sdf, local[0], local[1],
                                                       sphere.vertices, sphere.faces, sphere.vertices,
                                                       object_grid=diag / d)(Tr, Tl, scale).items()}
           for d in (16, OBJECT_GRID_DIVISIONS, 256)]
    for other in got[1:]:
        for key, v in got[0].items():
            assert (v > 1e-3).all()
            np.testing.assert_array_equal(other[key], v)


def test_stop_above_keeps_depths_up_to_it_and_every_verdict(hands):
    """With ``stop_above`` a pair stops querying once a depth passes it: depths at most the stop are the exact
    ones, bit for bit, and those above it are lower bounds above it, so ``depth <= stop`` never changes."""
    local = [hand.dense_surface_points(2.0e-3, 4.0e-3) for hand in (hands.right, hands.left)]
    sphere, scale, right, left = _sphere_in_palms(hands)
    Tr, Tl = hands.right.link_transforms(right), hands.left.link_transforms(left)

    def depths(stop):
        return {k: v.numpy() for k, v in FullGeometryCheck(hands.right_sdf, hands.left_sdf, local[0], local[1],
                                                           sphere.vertices, sphere.faces, sphere.vertices,
                                                           stop_above=stop)(Tr, Tl, scale).items()}

    exact = depths(None)
    values = np.concatenate(list(exact.values()))
    assert values.min() > 1e-3
    for stop in (0.5 * values.min(), float(np.median(values)), 2.0 * values.max()):
        got = depths(stop)
        for key, v in exact.items():
            within = v <= stop
            np.testing.assert_array_equal(got[key][within], v[within])
            np.testing.assert_array_equal(got[key] <= stop, within)
            assert (got[key] <= v).all()
    assert any((depths(0.5 * values.min())[k] < v).any() for k, v in exact.items())   # some pair did stop early


def test_e_poh_matches_float64_reference_and_padding_adds_nothing(hands):
    """E_poh (terms.e_poh_both: the object's points in either hand, the refinement's term) against the float64
    winding-number reference, with padded rows (core.padded_points) giving the same sums and depths, and its
    gradient against central differences of the right hand's translation."""
    from dhagrasp_warp.terms import e_poh_both

    sphere, scale, right, left = _sphere_in_palms(hands)
    Tr, Tl = hands.right.link_transforms(right), hands.left.link_transforms(left)
    unit = sphere.vertices.astype(np.float32)
    points = torch.as_tensor(unit)[None] * scale[:, None, None]
    e, depth = e_poh_both(hands, Tr, Tl, points)
    for b in range(2):
        world = sphere.vertices * float(scale[b])
        d = [reference_depth(world, world_links(h, T[b].double().numpy()))
             for h, T in ((hands.right, Tr), (hands.left, Tl))]
        assert d[0].max() > 1e-3 and d[1].max() > 1e-3              # both hands hold real depths
        np.testing.assert_allclose(float(depth[b]), max(d[0].max(), d[1].max()), atol=2e-5)
        np.testing.assert_allclose(float(e[b]), d[0].sum() + d[1].sum(), rtol=1e-4)
    padded = core.padded_points([unit, unit[:10]], "cpu")         # the second object's rows padded far away
    assert padded.shape == (2, len(unit), 3)
    e_pad, depth_pad = e_poh_both(hands, Tr, Tl, padded[[1, 1]] * scale[:, None, None])
    e_few, depth_few = e_poh_both(hands, Tr, Tl, points[:, :10])
    np.testing.assert_allclose(e_pad.numpy(), e_few.numpy(), rtol=1e-6)
    np.testing.assert_array_equal(depth_pad.numpy(), depth_few.numpy())

    deep = reference_depth(sphere.vertices * float(scale[0]), world_links(hands.right, Tr[0].double().numpy()))
    inner = torch.as_tensor(unit[deep > 2e-3], dtype=torch.float64)[None] * float(scale[0])   # away from kinks
    assert inner.shape[1] >= 5

    def energy(t):
        pose = right[:1].double().clone()
        pose[:, :3] = t
        return e_poh_both(hands, hands.right.link_transforms(pose), Tl[:1].double(), inner)[0].sum()

    t = right[:1, :3].double().clone().requires_grad_(True)
    energy(t).backward()
    assert t.grad.norm() > 1.0                                         # a real push, not zero against zero
    h = 1e-5
    for i in range(3):
        step = torch.zeros_like(t)
        step[:, i] = h
        fd = (energy(t.detach() + step) - energy(t.detach() - step)).item() / (2 * h)
        np.testing.assert_allclose(t.grad[0, i].item(), fd, rtol=1e-2, atol=5e-3 * inner.shape[1])


def test_frozen_pose_is_stored_as_measured(hands, one_thread):
    """A pair kept at step 0 keeps its pose bit for bit, even with joints outside the limits."""
    sphere = trimesh.creation.icosphere(subdivisions=2, radius=1.0)
    cfg = core.SymOptConfig(max_steps=3)
    energy = core.PairEnergy(hands, MeshSDF(sphere.vertices, sphere.faces), cfg)
    right = hands.right.canonical_pose(1)
    right[:, :3] = torch.tensor([0.0, 0.0, 0.3])
    right[:, 9] = hands.right.joint_upper[0] + 0.2
    left = mirror_pose(right, torch.tensor([0.0, 0.0, 1.0]))
    res = core.optimise_pairs(energy, right, left, torch.tensor([0.05]), cfg)
    assert res["kept"][0] and res["steps"][0] == 0
    np.testing.assert_array_equal(res["right_pose"][0, 9:], right[0, 9:].numpy())


def test_project_sources_counts_and_clips(hands):
    pose = hands.right.canonical_pose(3).numpy()
    pose[0, 9] = hands.right.joint_upper[0].item() + 0.1
    pose[2, 20] = hands.right.joint_lower[11].item() - 0.3
    out, moved = core.project_sources(hands.right, pose)
    np.testing.assert_allclose(moved, [0.1, 0.0, 0.3], atol=1e-6)
    lo, hi = hands.right.joint_lower.numpy(), hands.right.joint_upper.numpy()
    assert ((out[:, 9:] >= lo) & (out[:, 9:] <= hi)).all()


def _check_stored(arrays, obj, hands, cfg):
    lo, hi = hands.right.joint_lower.numpy(), hands.right.joint_upper.numpy()
    for key in ("right_pose", "left_pose"):
        assert ((arrays[key][:, 9:] >= lo) & (arrays[key][:, 9:] <= hi)).all()
    energy = core.PairEnergy(hands, MeshSDF(obj.vertices, obj.faces), cfg)
    with torch.no_grad():
        _, e_phh, e_pho, d_hh, d_ho = energy(*(torch.as_tensor(arrays[k]) for k in ("right_pose", "left_pose", "scale")))
    np.testing.assert_allclose(arrays["depth_hh"], d_hh.numpy(), atol=1e-6)
    np.testing.assert_allclose(arrays["depth_ho"], d_ho.numpy(), atol=1e-6)
    check = core.full_geometry_check(hands, obj, float(arrays["scale"].max()), cfg.full_spacing, cfg.full_face_spacing)
    full = core.full_depths(check, hands, arrays["right_pose"], arrays["left_pose"], arrays["scale"])
    for key, v in full.items():
        np.testing.assert_allclose(arrays[key], v, atol=1e-6)
        assert (v <= cfg.depth_threshold).all()


def test_stored_depths_are_those_of_the_stored_poses_on_the_demo_set(one_thread):
    from dhagrasp_warp.symopt.run import demo_sources

    hands = DualHands.build(1024)
    obj, right_pose, scale = demo_sources(["demo-bottle-000"])[0].load()
    cfg = core.SymOptConfig(max_sources=3, refine_points=(2048,))
    arrays, counts, _ = core.symopt_object(obj, right_pose, scale, hands, cfg)
    dropped = sum(counts.get(k, 0) for k in ("failed_full", "failed_contact_first", "failed_contact"))
    assert counts["kept"] + dropped == counts["kept_sampled"]
    assert counts["kept"] > 0
    _check_stored(arrays, obj, hands, cfg)


@pytest.mark.skipif(not os.environ.get("DHAGRASP_DGN_SAMPLE"), reason="DHAGRASP_DGN_SAMPLE not set")
def test_stored_depths_hold_on_real_dexgraspnet_grasps(one_thread):
    from pathlib import Path

    from dhagrasp_warp.symopt.run import dexgraspnet_sources

    root = Path(os.environ["DHAGRASP_DGN_SAMPLE"])
    hands = DualHands.build(1024)
    src = dexgraspnet_sources(root / "dataset", root / "meshdata", True, hands.right)[0]
    obj, right_pose, scale = src.load()
    cfg = core.SymOptConfig(max_sources=12, refine_points=(2048,))
    arrays, counts, _ = core.symopt_object(obj, right_pose, scale, hands, cfg)
    assert counts["sources_projected"] >= 0
    if counts["kept"]:
        _check_stored(arrays, obj, hands, cfg)


def test_trajectories_start_at_the_sources_and_end_at_the_results(hands, one_thread):
    sphere = trimesh.creation.icosphere(subdivisions=2, radius=1.0)
    cfg = core.SymOptConfig(max_steps=5)
    energy = core.PairEnergy(hands, MeshSDF(sphere.vertices, sphere.faces), cfg)
    right = hands.right.canonical_pose(3)
    right[:, :3] = torch.tensor([[0.0, 0.0, 0.3], [0.0, 0.0, 0.02], [0.0, 0.01, 0.0]])
    left = mirror_pose(right, torch.tensor([0.0, 0.0, 1.0]))
    res = core.optimise_pairs(energy, right, left, torch.full((3,), 0.05), cfg, record_every=2, record_pairs=2)
    T = res["trajectory_right"].shape[0]
    assert res["trajectory_right"].shape == res["trajectory_left"].shape == (T, 2, 31) and T >= 2
    np.testing.assert_allclose(res["trajectory_right"][0], right[:2].numpy(), atol=1e-6)
    np.testing.assert_allclose(res["trajectory_right"][-1], res["right_pose"][:2], atol=1e-6)
    np.testing.assert_allclose(res["trajectory_left"][-1], res["left_pose"][:2], atol=1e-6)


def test_refine_groups_give_e_poh_only_to_pairs_with_the_object_in_a_hand():
    cfg = core.SymOptConfig()
    arrays = {"depth_oh_full": np.array([0.0, 2e-3, 1e-3, 5e-3, 0.0], np.float32)}
    points = np.ones((4, 3), np.float32)
    bad = np.array([0, 1, 3, 4])
    (with_poh, p), (plain, none) = core.refine_groups(arrays, bad, points, cfg)
    assert with_poh.tolist() == [1, 3] and p is points and plain.tolist() == [0, 4] and none is None
    assert [g.tolist() for g, _ in core.refine_groups(arrays, bad, None, cfg)] == [[0, 1, 3, 4]]   # E_poh off
    assert [(g.tolist(), q is None) for g, q in core.refine_groups(arrays, np.array([0]), points, cfg)] == [([0], True)]
    assert core.refine_object_points(demo_object("demo-bottle-000"), 0.1, replace(cfg, refine_object_spacing=0)) is None
    few = core.refine_object_points(demo_object("demo-bottle-000"), 0.1, replace(cfg, refine_object_points=500))
    assert few.shape == (500, 3) and few.dtype == np.float32


def test_a_capped_refinement_round_is_a_prefix_of_the_longer_one(hands, one_thread):
    """``refine_steps`` caps each refinement round; Adam's step has no schedule, so a pair capped at k steps has the
    poses of the uncapped run after k steps (its trajectory), and the rounds are given the cap."""
    sphere = trimesh.creation.icosphere(subdivisions=2, radius=1.0)
    cfg = core.SymOptConfig(max_steps=12)
    energy = core.PairEnergy(hands, MeshSDF(sphere.vertices, sphere.faces), cfg)
    right = hands.right.canonical_pose(2)
    right[:, :3] = torch.tensor([[0.0, 0.0, 0.02], [0.0, 0.01, 0.0]])   # deep in the sphere: never done in 12 steps
    left = mirror_pose(right, torch.tensor([0.0, 0.0, 1.0]))
    whole = core.optimise_pairs(energy, right, left, torch.full((2,), 0.05), cfg, record_every=1, record_pairs=2)
    capped = core.optimise_pairs(energy, right, left, torch.full((2,), 0.05), replace(cfg, max_steps=5))
    assert (capped["steps"] == 5).all() and (whole["steps"] == 12).all()
    np.testing.assert_array_equal(capped["right_pose"], whole["trajectory_right"][5])
    np.testing.assert_array_equal(capped["left_pose"], whole["trajectory_left"][5])
    seen = []

    def refine(dense, sdfs, parts, tight):   # records the rounds' settings, moves nothing
        seen.append(tight.max_steps)
        return [{"right_pose": p["right_pose"], "left_pose": p["left_pose"], "steps": np.zeros(len(p["scale"]), np.int64)}
                for p in parts]

    obj = demo_object("demo-bottle-000")   # the hands sit in its middle: both rounds refine them
    arrays = {"right_pose": right.numpy(), "left_pose": left.numpy(), "scale": np.full(2, 0.05, np.float32),
              "steps": np.zeros(2, np.int64)}
    check = core.full_geometry_check(hands, obj, 0.05, 2e-3, 4e-3)
    cfg = core.SymOptConfig(refine_steps=7, refine_points=(512, 1024), refine_object_spacing=0.0)
    core.accept_full_many([(energy, check, arrays, {}, lambda: None)], cfg, refine)
    assert seen == [7, 7]
    with pytest.raises(ValueError, match="refine_steps must be at least 1"):
        core.SymOptConfig(refine_steps=0)
