"""Metrics against independent references: Q1 through the polar polytope (scipy's
HalfspaceIntersection) and linprog membership, analytic box distances, exact polytope volumes."""

import numpy as np
import pytest
import torch
import trimesh
from scipy.optimize import linprog
from scipy.spatial import ConvexHull, HalfspaceIntersection

from dhagrasp_warp.energies import HandSDF, MeshSDF
from dhagrasp_warp.hand import ShadowHand, mirror_pose
from dhagrasp_warp.metrics import (MetricsConfig, diversity, directions_hitting, friction_cone_wrenches, hand_object,
                                   parts_touching, penetration_volume, q1_batch, q1_from_contacts, q1_from_wrenches,
                                   semantic_rule)

# ------------------------------------------------------------------------------ Q1 references


def reference_wrenches(points, normals, mu=1.0, edges=8, weight=10.0):
    """Cone-edge wrenches written out contact by contact (same tangent convention as documented)."""
    rows = []
    for p, n in zip(points, normals):
        n = n / np.linalg.norm(n)
        a = np.array([1.0, 0, 0]) if abs(n[0]) <= 0.9 else np.array([0, 1.0, 0])
        u = np.cross(n, a)
        u /= np.linalg.norm(u)
        v = np.cross(n, u)
        for k in range(edges):
            f = n + mu * (np.cos(2 * np.pi * k / edges) * u + np.sin(2 * np.pi * k / edges) * v)
            rows.append(np.concatenate([f, weight * np.cross(p, f)]))
    return np.array(rows)


def polar_distance(w):
    """Distance from an interior origin to the boundary of conv(w) = 1 / max |y| over the vertices
    of the polar {y : w_i . y <= 1}; also the boundary point y* / |y*|^2 nearest the origin."""
    hs = HalfspaceIntersection(np.c_[w, -np.ones(len(w))], np.zeros(w.shape[1]))
    y = hs.intersections[np.linalg.norm(hs.intersections, axis=1).argmax()]
    return 1.0 / np.linalg.norm(y), y / (y @ y)


def in_hull(x, w):
    """linprog feasibility: x = sum l_i w_i with l >= 0, sum l = 1 (w includes the zero wrench)."""
    w = np.vstack([w, np.zeros(w.shape[1])])
    res = linprog(np.zeros(len(w)), A_eq=np.vstack([w.T, np.ones(len(w))]), b_eq=np.r_[x, 1.0],
                  bounds=(0, None), method="highs")
    return res.status == 0


def sphere_contacts(rng, k, radius=0.05, cap=-1.0):
    """k contacts on a sphere (inward normals), optionally all in the polar cap z > cap."""
    d = rng.normal(size=(50 * k, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    d = d[d[:, 2] > cap][:k]
    return radius * d, -d


@pytest.mark.parametrize("seed", range(5))
def test_q1_matches_polar_and_lp(seed):
    rng = np.random.default_rng(seed)
    p, n = sphere_contacts(rng, int(rng.integers(5, 12)), radius=rng.uniform(0.03, 0.1))
    w = reference_wrenches(p, n)
    np.testing.assert_allclose(friction_cone_wrenches(p, n), w, atol=1e-12)
    q1 = q1_from_contacts(p, n)
    assert 0.0 < q1 < 1.0
    ref, boundary = polar_distance(w)
    assert q1 == pytest.approx(ref, rel=1e-9, abs=1e-12)
    assert np.linalg.norm(boundary) == pytest.approx(q1, rel=1e-9)
    assert in_hull((1 - 1e-6) * boundary, w) and not in_hull((1 + 1e-4) * boundary, w)


def test_q1_known_cases():
    r = 0.05
    # antipodal pinch, two contacts per side (distal and middle link): resists every wrench
    d = np.array([[1, 0, 0.2], [1, 0, -0.2], [-1, 0, 0.2], [-1, 0, -0.2]], dtype=float)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    assert q1_from_contacts(r * d, -d) > 0.01
    # two point contacts cannot resist torsion about their axis: rank-deficient wrenches, Q1 = 0
    d2 = np.array([[1.0, 0, 0], [-1.0, 0, 0]])
    assert q1_from_contacts(r * d2, -d2) == 0.0
    # contacts all on one side (a cap of half-angle 37 deg, cone half-angle 45 deg): no closure
    rng = np.random.default_rng(7)
    p, n = sphere_contacts(rng, 40, cap=0.8)
    assert len(p) == 40 and q1_from_contacts(p, n) == 0.0
    # clamped at 1, and no contacts at all is 0
    p, n = sphere_contacts(rng, 8)
    assert q1_from_wrenches(1e3 * reference_wrenches(p, n)) == 1.0
    assert q1_from_contacts(np.zeros((0, 3)), np.zeros((0, 3))) == 0.0


# ----------------------------------------------------- hands against a box (analytic reference)

HALF = np.array([0.07, 0.02, 0.16])  # box half extents (x, y, z), centred at (0, 0, 0.1)
CENTRE = np.array([0.0, 0.0, 0.1])


def box_sdf(p):
    q = np.abs(p - CENTRE) - HALF
    return np.linalg.norm(np.maximum(q, 0), axis=-1) + np.minimum(q.max(-1), 0)


@pytest.fixture(scope="module")
def scene():
    box = trimesh.creation.box(extents=2 * HALF)
    box.apply_translation(CENTRE)
    right = ShadowHand("right", n_surface_points=1024)
    left = ShadowHand("left", n_surface_points=1024)
    return right, left, MeshSDF(box.vertices, box.faces)


def sandwich(right, gaps):
    """Flat right hands above the box's +y face (palm facing -y) with their lowest surface point at
    the given gaps (m) from it, and their mirror images under the -y face."""
    pose = right.canonical_pose(len(gaps))
    front = -float(right.surface_points(pose[:1])[0, :, 1].min())
    pose[:, 1] = torch.tensor(HALF[1] + front + np.asarray(gaps), dtype=torch.float32)
    return pose, mirror_pose(pose, torch.tensor([0.0, 1.0, 0.0]))


def test_hand_object_contacts_and_penetration(scene):
    right, left, sdf = scene
    rp, lp = sandwich(right, [1e-3, -3e-3, 1.2e-2])
    cfg = MetricsConfig()
    scale = torch.ones(3)
    for hand, pose in ((right, rp), (left, lp)):
        ho = hand_object(hand, sdf, pose, scale, cfg)
        pts = hand.surface_points(pose).numpy().astype(np.float64)
        d = box_sdf(pts)
        np.testing.assert_allclose(ho.penetration.numpy(), np.maximum(-d.min(1), 0), atol=1e-6)
        link = hand.point_link.numpy()
        per_link = np.stack([d[:, link == k].min(1) for k in range(hand.n_links)], 1)
        assert np.array_equal(ho.contact_valid.numpy(), per_link < cfg.contact_distance)
        c = ho.contact_points.numpy()
        assert np.abs(box_sdf(c)).max() < 1e-6  # on the surface
        top = ho.contact_valid.numpy() & (np.abs(np.abs(c[..., 1]) - HALF[1]) < 1e-6)
        expect = np.array([0.0, -np.sign(c[..., 1][top][0]), 0.0])
        np.testing.assert_allclose(ho.contact_normals.numpy()[top], np.broadcast_to(expect, (top.sum(), 3)), atol=1e-6)
    ho_r, ho_l = hand_object(right, sdf, rp, scale), hand_object(left, sdf, lp, scale)
    assert ho_r.contact_valid[0].sum() >= 3
    # one side alone is not force closure; both sides together are
    assert np.all(q1_batch([ho_r]) == 0) and np.all(q1_batch([ho_l]) == 0)
    q1t = q1_batch([ho_r, ho_l])
    assert q1t[0] > 0.01 and q1t[1] > 0.01
    assert q1t[2] == 0 and ho_r.contact_valid[2].sum() == 0  # 12 mm away: no contact within 1 cm


def test_q1_zero_above_max_penetration(scene):
    right, left, sdf = scene
    rp, lp = sandwich(right, [-3e-3, -7e-3])
    ho_r, ho_l = hand_object(right, sdf, rp, torch.ones(2)), hand_object(left, sdf, lp, torch.ones(2))
    q = q1_batch([ho_r, ho_l])
    assert ho_r.penetration[1] > 5e-3 > ho_r.penetration[0]
    assert q[0] > 0 and q[1] == 0


def test_hand_object_scale_invariance(scene):
    """A hand against the box scaled by s equals the box mesh / s queried at points / s, times s."""
    right, _, sdf = scene
    rp, _ = sandwich(right, [2e-3])
    small = trimesh.creation.box(extents=HALF)  # the box halved about the origin
    half = MeshSDF(small.vertices + CENTRE / 2, small.faces)
    a = hand_object(right, sdf, rp, torch.ones(1))
    b = hand_object(right, half, rp, torch.full((1,), 2.0))
    assert torch.equal(a.contact_valid, b.contact_valid)
    np.testing.assert_allclose(b.contact_points.numpy(), a.contact_points.numpy(), atol=1e-6)
    np.testing.assert_allclose(b.penetration.numpy(), a.penetration.numpy(), atol=1e-6)


# ------------------------------------------------------------------------------ pen_rl volume


def box_halfspaces(half, R, t):
    """Halfspaces A x + b <= 0 of a box with half extents ``half``, rotation R, centre t."""
    A = np.concatenate([R.T, -R.T])
    b = -np.concatenate([half, half]) - A @ t
    return np.c_[A, b]


def interior_point(hs):
    """Chebyshev centre of the halfspaces A x + b <= 0 (linprog)."""
    A, b = hs[:, :-1], hs[:, -1]
    norm = np.linalg.norm(A, axis=1)
    res = linprog(np.r_[np.zeros(A.shape[1]), -1.0], A_ub=np.c_[A, norm], b_ub=-b,
                  bounds=[(None, None)] * A.shape[1] + [(0, None)], method="highs")
    assert res.status == 0 and res.x[-1] > 0
    return res.x[:-1]


def test_penetration_volume_of_two_boxes():
    rng = np.random.default_rng(4)
    ha, hb = np.array([0.02, 0.015, 0.025]), np.array([0.025, 0.02, 0.015])
    a, b = trimesh.creation.box(extents=2 * ha), trimesh.creation.box(extents=2 * hb)
    sa, sb = HandSDF([(a.vertices, a.faces)]), HandSDF([(b.vertices, b.faces)])
    Ta, Tb, exact = [], [], []
    for k in range(3):
        R, _ = np.linalg.qr(rng.normal(size=(3, 3)))
        R *= np.sign(np.linalg.det(R))
        t = rng.uniform(-0.012, 0.012, 3)
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = R, t
        Ta.append(np.eye(4))
        Tb.append(T)
        hs = np.concatenate([box_halfspaces(ha, np.eye(3), np.zeros(3)), box_halfspaces(hb, R, t)])
        exact.append(ConvexHull(HalfspaceIntersection(hs, interior_point(hs)).intersections).volume)
    Ta = torch.tensor(np.array(Ta), dtype=torch.float32)[:, None]
    Tb = torch.tensor(np.array(Tb), dtype=torch.float32)[:, None]
    vol = penetration_volume(sa, Ta, sb, Tb, spacing=1e-3).numpy()
    np.testing.assert_allclose(vol, exact, rtol=0.03)
    apart = Tb.clone()
    apart[:, 0, 0, 3] += 0.1
    assert np.all(penetration_volume(sa, Ta, sb, apart, spacing=1e-3).numpy() == 0)
    with pytest.raises(ValueError, match="spacing"):
        penetration_volume(sa, Ta, sb, Tb, spacing=0.0)


def test_penetration_volume_of_hands_is_symmetric(scene):
    right, left, _ = scene
    rp, lp = sandwich(right, [0.0])
    lp[:, 1] += 0.045  # the left palm moved 5 mm into the right one
    hr, hl = HandSDF(right.link_meshes), HandSDF(left.link_meshes)
    Tr, Tl = right.link_transforms(rp), left.link_transforms(lp)
    v1 = penetration_volume(hr, Tr, hl, Tl, 2e-3)
    v2 = penetration_volume(hl, Tl, hr, Tr, 2e-3)
    assert v1[0] > 0
    assert v1[0] == pytest.approx(float(v2[0]), rel=0.05)


# --------------------------------------------------------------------- diversity and semantics


def test_diversity_matches_pairwise_loop():
    rng = np.random.default_rng(5)
    v = rng.normal(size=(5, 7, 3))
    ref = np.mean([np.linalg.norm(v[i] - v[j], axis=1).mean() for i in range(5) for j in range(i + 1, 5)])
    assert diversity(torch.tensor(v)) == pytest.approx(ref, rel=1e-12)
    assert np.isnan(diversity(torch.tensor(v[:1])))


def test_semantic_rule_cases():
    T, I, M, R, Li, P = range(6)

    def on(*parts):
        x = torch.zeros(6, dtype=torch.bool)
        x[list(parts)] = True
        return x

    cases = [((I, M), True, True), ((T,), True, False), ((P, I), True, False), ((T, Li), True, True),
             ((T, I), False, True), ((I, M, R), False, False), ((T, P), False, False), ((T, R), False, True)]
    got = semantic_rule(torch.stack([on(*c[0]) for c in cases]), torch.tensor([c[1] for c in cases]))
    assert got.tolist() == [c[2] for c in cases]


def test_parts_touching():
    part = torch.tensor([[0, 1, 6, 5], [2, 2, 6, 0]])
    point_part = torch.tensor([1, 1, 0, 0])
    got = parts_touching(part, point_part, torch.tensor([1, 0]))
    assert got.tolist() == [[True, True, False, False, False, False], [True, False, False, False, False, False]]


def test_directions_hitting_last_crossing():
    """Two overlapping parts (a body box and a lid box on top): a ray from the body centre along +z
    first meets the body's top face inside the lid, but leaves the object through the lid."""
    body = trimesh.creation.box(extents=(0.06, 0.06, 0.10))
    lid = trimesh.creation.box(extents=(0.04, 0.04, 0.04))
    lid.apply_translation((0, 0, 0.06))
    V = np.concatenate([body.vertices, lid.vertices])
    F = np.concatenate([body.faces, lid.faces + len(body.vertices)])
    sdf = MeshSDF(V, F)
    pts = np.concatenate([body.sample(800, seed=0), lid.sample(400, seed=1)])
    part = torch.tensor([0] * 800 + [1] * 400)
    D = torch.zeros(1, 6, 3)
    D[0, 0] = torch.tensor([0.0, 0.0, 1.0])  # thumb: up, through the lid
    D[0, 1] = torch.tensor([1.0, 0.0, 0.0])  # index: sideways, the body
    D[0, 2] = torch.tensor([0.0, 0.0, -1.0])  # middle: down, the body
    mask = torch.tensor([[True, True, True, False, False, False]])
    centre = torch.zeros(1, 3)
    P = torch.tensor(pts, dtype=torch.float32)
    lid_hits = directions_hitting(sdf, D, mask, centre, P, part, torch.tensor([1]))
    body_hits = directions_hitting(sdf, D, mask, centre, P, part, torch.tensor([0]))
    assert lid_hits.tolist() == [[True, False, False, False, False, False]]
    assert body_hits.tolist() == [[False, True, True, False, False, False]]


def _two_contact_mu(p, n):
    """Two contacts balance only by equal and opposite forces along the line through them: the
    friction needed is the tangent of the larger angle between a normal and that line."""
    d = (p[1] - p[0]) / np.linalg.norm(p[1] - p[0])
    return max(np.tan(np.arccos(np.clip(n[0] @ d, -1, 1))), np.tan(np.arccos(np.clip(n[1] @ -d, -1, 1))))


def test_balance_friction_matches_the_two_contact_closed_form():
    from dhagrasp_warp.metrics import balance_friction

    rng = np.random.default_rng(5)
    for _ in range(6):
        p = rng.normal(size=(2, 3)) * 0.03
        d = (p[1] - p[0]) / np.linalg.norm(p[1] - p[0])
        n = []
        for sign in (1.0, -1.0):      # inward normals tilted 5-20 deg off the line, about a random axis
            axis = np.cross(d, rng.normal(size=3))
            axis /= np.linalg.norm(axis)
            a = np.radians(rng.uniform(5, 20))
            n.append(sign * (d * np.cos(a) + np.cross(axis, d) * np.sin(a)))
        n = np.array(n)
        ref = _two_contact_mu(p, n)
        mu = balance_friction(p, n)
        # the pyramid is inscribed in the cone: exact where an edge points the right way, else up to 1/cos(pi/8)
        assert ref - 1e-3 <= mu <= ref / np.cos(np.pi / 8) + 0.011   # bisection to 0.01


def test_balance_friction_of_simple_grips():
    from dhagrasp_warp.metrics import balance_friction

    ring = np.array([[np.cos(t), np.sin(t), 0.0] for t in 2 * np.pi * np.arange(3) / 3]) * 0.04
    assert balance_friction(ring, -ring / 0.04) == 0.0            # three normals 120 deg apart: no friction needed
    assert balance_friction(ring[:1], -ring[:1] / 0.04) == float("inf")   # one contact pushes the object away
    same = np.array([[0.0, 0.0, 0.0], [0.01, 0.0, 0.0]])
    assert balance_friction(same, np.array([[0, 0, 1.0], [0, 0, 1.0]])) == float("inf")   # both push one way
    pinch = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 0.03]])
    assert balance_friction(pinch, np.array([[0, 0, 1.0], [0, 0, -1.0]])) == 0.0


def test_balance_friction_by_one_highs_model_equals_a_fresh_linprog_a_program():
    """The HiGHS model changed in place between the bisection's programs gives the values of scipy's ``linprog``
    solving each program afresh, on contact sets of 2 to 16 contacts with normals tilted off the centre (some
    balance without friction, some need some, some cannot balance below the upper bound)."""
    from dhagrasp_warp.balance import balance_friction

    rng = np.random.default_rng(11)
    found = set()
    for k in range(40):
        p = rng.normal(size=(2 + k % 15, 3)) * 0.03
        n = -p / np.linalg.norm(p, axis=1, keepdims=True) + rng.normal(size=p.shape) * (0.1 + 0.05 * (k % 8))
        for upper in (0.25, 3.0):
            mu = balance_friction(p, n, 0.35, upper=upper)
            assert mu == balance_friction(p, n, 0.35, upper=upper, solver="linprog")
            found.add("zero" if mu == 0 else "inf" if np.isinf(mu) else "some")
    assert found == {"zero", "inf", "some"}
    with pytest.raises(ValueError, match="solver"):
        balance_friction(p, n, solver="simplex")


def _contact_sets(seed: int, n: int, vary: bool = False) -> list:
    """n contact sets (points, inward normals toward their centre) of 4 contacts (4 to 6 with ``vary``)."""
    rng = np.random.default_rng(seed)
    sets = []
    for k in range(n):
        p = rng.normal(size=(4 + (k % 3 if vary else 0), 3))
        sets.append((p, -p / np.linalg.norm(p, axis=1, keepdims=True)))
    return sets


def test_balance_frictions_over_processes_equal_the_serial_values():
    from dhagrasp_warp import balance

    sets = _contact_sets(4, 2 * balance.PARALLEL_BALANCE, vary=True)   # enough for two workers
    serial = balance.balance_frictions(sets, 0.35, 0.5, workers=1)
    assert balance.balance_frictions(sets, 0.35, 0.5, workers=2) == serial
    assert serial == [balance.balance_friction(p, n, 0.35, upper=0.5) for p, n in sets]
    assert balance.balance_frictions([], 0.35, 0.5, workers=2) == []


def _count_pools(monkeypatch) -> list:
    """The worker counts of the pools asked for from here on."""
    from dhagrasp_warp import pool

    asked = []
    made = pool.process_pool
    monkeypatch.setattr(pool, "process_pool", lambda n: asked.append(n) or made(n))
    return asked


def test_balance_frictions_use_one_pool_whatever_the_share_count(monkeypatch):
    """Objects with different numbers of contact sets (two shares, then three) reuse the one pool of
    ``workers`` processes: spawning a pool costs seconds (each process imports numpy and scipy)."""
    from dhagrasp_warp import balance

    asked = _count_pools(monkeypatch)
    sets = _contact_sets(5, 3 * balance.PARALLEL_BALANCE)
    two = balance.balance_frictions(sets[:2 * balance.PARALLEL_BALANCE], 0.35, 0.5, workers=3)
    three = balance.balance_frictions(sets, 0.35, 0.5, workers=3)
    assert asked == [3, 3]
    assert three[:len(two)] == two == balance.balance_frictions(sets[:len(two)], 0.35, 0.5, workers=1)


def test_a_warm_pool_takes_smaller_shares_with_the_same_values(monkeypatch):
    """After ``warm_balance_pool`` (SymOpt on a GPU starts it beside the steps) a share of WARM_BALANCE sets a worker
    goes to the pool (one made cold needs PARALLEL_BALANCE); the values are the serial ones."""
    from dhagrasp_warp import balance, pool

    balance.warm_balance_pool(2)
    assert pool.pool_ready(2) and not pool.pool_ready(5)
    asked = _count_pools(monkeypatch)
    sets = _contact_sets(6, 2 * balance.WARM_BALANCE)
    assert balance.balance_frictions(sets, 0.35, 0.5, workers=2) == balance.balance_frictions(sets, 0.35, 0.5, workers=1)
    assert asked == [2]
