"""Contact representation against float64 references: brute-force closest points on every
triangle of the posed hand mesh, exact winding numbers, and the capsule formula in numpy."""

import numpy as np
import pytest
import torch

from dhagrasp_warp.contact import NO_PART, ContactConfig, ContactModel, affordance_directions, dual_contact
from dhagrasp_warp.hand import ShadowHand, mirror_pose

CFG = ContactConfig()


@pytest.fixture(scope="module")
def right():
    hand = ShadowHand("right", n_surface_points=512, seed=1)
    return ContactModel(hand, CFG)


def random_poses(hand, n, rng):
    """Random joint angles within the limits, random rotation, palm near the origin."""
    pose = hand.canonical_pose(n)
    lo, hi = hand.joint_lower.numpy(), hand.joint_upper.numpy()
    pose[:, 9:] = torch.tensor(rng.uniform(lo, hi, (n, 22)), dtype=torch.float32)
    q, _ = np.linalg.qr(rng.normal(size=(n, 3, 3)))
    pose[:, 3:9] = torch.tensor(np.concatenate([q[:, :, 0], q[:, :, 1]], axis=1), dtype=torch.float32)
    pose[:, :3] = torch.tensor(rng.uniform(-0.02, 0.02, (n, 3)), dtype=torch.float32)
    return pose


def object_points_near(hand, pose, rng, n_near=160, n_far=40):
    """Points 0.2-8 mm outside the hand surface with normals facing the hand (plus noise), and a
    few far away points with random normals."""
    sp = hand.surface_points(pose)[0].numpy().astype(np.float64)
    sn = hand.surface_normals(pose)[0].numpy().astype(np.float64)
    i = rng.choice(len(sp), n_near, replace=False)
    near = sp[i] + sn[i] * rng.uniform(2e-4, 8e-3, (n_near, 1))
    n_near_normals = -sn[i] + 0.3 * rng.normal(size=(n_near, 3))
    far = sp.mean(0) + rng.normal(size=(n_far, 3)) * 0.3
    normals = np.concatenate([n_near_normals, rng.normal(size=(n_far, 3))])
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    return np.concatenate([near, far]), normals


def closest_on_triangles(x, tris):
    """Closest points (F, 3) of one point x on each triangle (F, 3, 3): the in-plane projection
    where it falls inside, else the best of the three edges."""
    a, b, c = tris[:, 0], tris[:, 1], tris[:, 2]
    n = np.cross(b - a, c - a)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    proj = x - ((x - a) * n).sum(-1, keepdims=True) * n
    inside = np.all([(np.cross(v - u, proj - u) * n).sum(-1) >= 0 for u, v in ((a, b), (b, c), (c, a))], 0)
    cand = [np.where(inside[:, None], proj, np.inf)]
    for u, v in ((a, b), (b, c), (c, a)):
        t = np.clip(((x - u) * (v - u)).sum(-1) / ((v - u) ** 2).sum(-1), 0, 1)
        cand.append(u + t[:, None] * (v - u))
    cand = np.stack(cand)  # (4, F, 3)
    d = np.linalg.norm(np.where(np.isinf(cand), 1e9, cand - x), axis=-1)
    return cand[d.argmin(0), np.arange(len(tris))]


def closest_on_mesh(points, V, F):
    """Brute force closest points (N, 3), distances (N,) and triangle (N,) of points on a mesh,
    skipping only triangles that provably cannot be closest: dist(x, T) >= (distance to T's
    nearest vertex) - (T's longest edge), and the nearest vertex overall bounds the answer."""
    tris = V[F]
    edge = np.max([np.linalg.norm(tris[:, i] - tris[:, (i + 1) % 3], axis=1) for i in range(3)], 0)
    dv = np.sqrt(((points[:, None] - V[None]) ** 2).sum(-1))  # (N, V)
    dt = dv[:, F].min(-1)  # (N, F)
    out = []
    for x, dtx, bound in zip(points, dt, dv.min(1)):
        keep = np.flatnonzero(dtx - edge <= bound)
        cp = closest_on_triangles(x, tris[keep])
        d = np.linalg.norm(cp - x, axis=1)
        out.append((cp[d.argmin()], d.min(), keep[d.argmin()]))
    return tuple(np.array(z) for z in zip(*out))


def winding_inside(p, tris):
    """Exact generalised winding number > 1/2 of points p (N, 3) w.r.t. triangles (F, 3, 3)."""
    a, b, c = (tris[None, :, k] - p[:, None] for k in range(3))
    la, lb, lc = (np.linalg.norm(x, axis=-1) for x in (a, b, c))
    num = (a * np.cross(b, c)).sum(-1)
    den = la * lb * lc + (a * b).sum(-1) * lc + (a * c).sum(-1) * lb + (b * c).sum(-1) * la
    return (2.0 * np.arctan2(num, den)).sum(-1) / (4.0 * np.pi) > 0.5


def reference(hand, pose, points, normals, cfg=CFG):
    """(contact, part, distance) in float64 from trimesh and numpy."""
    verts, faces = hand.mesh(pose)
    V, F = verts[0].numpy().astype(np.float64), faces.numpy()
    closest, dist, tri = closest_on_mesh(points, V, F)
    delta = closest - points
    along = np.clip((delta * normals).sum(1), -cfg.bottom, cfg.top)
    d_axis = np.linalg.norm(delta - along[:, None] * normals, axis=1)
    c = np.minimum(cfg.radius / np.maximum(d_axis, 1e-12), 1.0)
    face_link = hand.vertex_link.numpy()[F[:, 0]]
    inside = np.zeros(len(points), bool)
    for link in range(hand.n_links):  # a point outside a link's box is not inside the link
        tris = V[F[face_link == link]]
        box = np.all((points >= tris.min((0, 1))) & (points <= tris.max((0, 1))), axis=1)
        inside[box] |= winding_inside(points[box], tris)
    c = np.where(inside, 1.0, np.where(dist < cfg.reach, c, 0.0))
    part = np.where(c >= cfg.threshold, np.asarray(hand.link_parts)[face_link[tri]], NO_PART)
    return c, part, np.where(dist < cfg.reach, dist, np.inf), inside


def test_contact_map_matches_brute_force(right):
    rng = np.random.default_rng(0)
    hand = right.hand
    poses = torch.cat([hand.canonical_pose(1), random_poses(hand, 2, rng)])
    for b in range(len(poses)):
        pts, nrm = object_points_near(hand, poses[b:b + 1], rng)
        hc = right(poses[b:b + 1], torch.tensor(pts, dtype=torch.float32), torch.tensor(nrm, dtype=torch.float32))
        c_ref, part_ref, d_ref, inside = reference(hand, poses[b:b + 1], pts, nrm)
        c = hc.contact[0].numpy()
        finite = np.isfinite(d_ref)
        assert np.array_equal(np.isfinite(hc.distance[0].numpy()), finite)
        np.testing.assert_allclose(hc.distance[0].numpy()[finite], d_ref[finite], atol=2e-6)
        np.testing.assert_allclose(c, c_ref, atol=2e-3)
        clear = np.abs(c_ref - CFG.threshold) > 1e-2
        assert np.array_equal(hc.part[0].numpy()[clear], part_ref[clear])
        assert (c[:160] > 0).all() and (c[~finite] == 0).all() and (~finite).any()  # out of reach: 0
        assert 0 < (part_ref != NO_PART).sum() < len(pts)  # the test sees both classes


def test_directions_and_part_map(right):
    rng = np.random.default_rng(1)
    hand = right.hand
    pose = random_poses(hand, 3, rng)
    pts, nrm = object_points_near(hand, pose[:1], rng)
    P = torch.tensor(pts, dtype=torch.float32)
    hc = right(pose, P, torch.tensor(nrm, dtype=torch.float32))
    assert hc.part_map.shape == (3, len(pts), 7)
    assert torch.all(hc.part_map.sum(-1) == 1)
    norms = hc.directions.norm(dim=-1)
    assert torch.allclose(norms[hc.mask], torch.ones(int(hc.mask.sum())), atol=1e-5)
    assert torch.all(norms[~hc.mask] == 0)
    assert hc.mask[0].any()
    for b in range(3):  # reference: contact-weighted centre of each part's points, from the mean point
        for k in range(6):
            sel = hc.part[b].numpy() == k
            assert bool(hc.mask[b, k]) == bool(sel.any())
            if sel.any():
                w = hc.contact[b].numpy()[sel].astype(np.float64)
                centre = (w[:, None] * pts[sel]).sum(0) / w.sum()
                ref = (centre - pts.mean(0)) / np.linalg.norm(centre - pts.mean(0))
                np.testing.assert_allclose(hc.directions[b, k].numpy(), ref, atol=1e-4)


def test_batched_equals_single_and_repeatable(right):
    rng = np.random.default_rng(2)
    hand = right.hand
    pose = random_poses(hand, 3, rng)
    pts, nrm = object_points_near(hand, pose[1:2], rng)
    P, N = torch.tensor(pts, dtype=torch.float32), torch.tensor(nrm, dtype=torch.float32)
    batch = right(pose, P[None].repeat(3, 1, 1), N[None].repeat(3, 1, 1))
    again = right(pose, P, N)
    for b in range(3):
        one = right(pose[b:b + 1], P, N)
        assert torch.equal(one.contact[0], batch.contact[b])
        assert torch.equal(one.part[0], batch.part[b])
    assert torch.equal(again.contact, batch.contact) and torch.equal(again.directions, batch.directions)


def test_dual_contact_uses_each_hand():
    rng = np.random.default_rng(3)
    left_hand = ShadowHand("left", n_surface_points=256)
    right_model = ContactModel(ShadowHand("right", n_surface_points=256))
    left_model = ContactModel(left_hand)
    rp = random_poses(right_model.hand, 1, rng)
    lp = mirror_pose(rp, torch.tensor([1.0, 0.0, 0.0]))
    pts, nrm = object_points_near(right_model.hand, rp, rng)
    P, N = torch.tensor(pts, dtype=torch.float32), torch.tensor(nrm, dtype=torch.float32)
    S = torch.diag(torch.tensor([-1.0, 1.0, 1.0]))
    r, l = dual_contact(right_model, left_model, rp, lp, P, N)
    lm = left_model(lp, P @ S, N @ S)  # the mirrored scene: the left hand sees the same contacts
    np.testing.assert_allclose(lm.contact.numpy(), r.contact.numpy(), atol=2e-3)
    assert l.contact.shape == r.contact.shape
    with pytest.raises(ValueError, match="right and a left"):
        dual_contact(left_model, right_model, rp, lp, P, N)


def test_affordance_directions_zero_without_contact():
    pts = torch.randn(2, 50, 3, dtype=torch.float64)
    part = torch.full((2, 50), NO_PART)
    part[0, :5] = 2
    d, m = affordance_directions(pts, torch.ones(2, 50, dtype=torch.float64), part)
    assert m.tolist() == [[False, False, True, False, False, False], [False] * 6]
    assert torch.all(d[~m] == 0)


def test_bad_input_raises(right):
    pose = right.hand.canonical_pose(2)
    pts = torch.zeros(2, 10, 3)
    with pytest.raises(ValueError, match="pose"):
        right(pose[:, :30], pts, pts)
    with pytest.raises(ValueError, match="normals"):
        right(pose, pts, torch.zeros(2, 9, 3))
    bad = pts.clone()
    bad[0, 0, 0] = float("nan")
    with pytest.raises(ValueError, match="points: contains NaN"):
        right(pose, bad, pts)
    with pytest.raises(ValueError, match="threshold"):
        ContactConfig(threshold=1.5)
