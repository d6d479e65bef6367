"""Warp kernels (no torch) against brute-force float64 numpy references written here."""

import numpy as np
import pytest
import trimesh
import warp as wp

from dhagrasp_warp.kernels import hand_sdf, mesh_sdf, morton

DEVICE = "cpu"
TOL = 1.0e-5  # metres, for meshes ~10 cm across


# ---------------------------------------------------------------- float64 references (brute force)


def closest_on_triangles(p, tris):
    """Closest points (N, F, 3) of points p (N, 3) on every triangle tris (F, 3, 3)."""
    a, b, c = (tris[None, :, i] for i in range(3))
    n = np.cross(b - a, c - a)
    n = n / np.linalg.norm(n, axis=-1, keepdims=True)
    q = p[:, None] - ((p[:, None] - a) * n).sum(-1, keepdims=True) * n  # projection on the plane
    inside = np.ones(q.shape[:2], dtype=bool)
    for u, v in ((a, b), (b, c), (c, a)):
        inside &= (np.cross(v - u, q - u) * n).sum(-1) >= 0.0
    best = q.copy()
    best_d = np.where(inside, np.linalg.norm(p[:, None] - q, axis=-1), np.inf)
    for u, v in ((a, b), (b, c), (c, a)):
        e = v - u
        t = np.clip(((p[:, None] - u) * e).sum(-1) / (e * e).sum(-1), 0.0, 1.0)
        s = u + t[..., None] * e
        d = np.linalg.norm(p[:, None] - s, axis=-1)
        take = ~inside & (d < best_d)
        best[take], best_d[take] = s[take], d[take]
    return best, best_d


def winding_number(p, tris):
    """Exact generalised winding number of points p (N, 3) w.r.t. triangles (F, 3, 3)."""
    a, b, c = (tris[None, :, i] - p[:, None] for i in range(3))
    la, lb, lc = (np.linalg.norm(x, axis=-1) for x in (a, b, c))
    num = (a * np.cross(b, c)).sum(-1)
    den = la * lb * lc + (a * b).sum(-1) * lc + (a * c).sum(-1) * lb + (b * c).sum(-1) * la
    return (2.0 * np.arctan2(num, den)).sum(-1) / (4.0 * np.pi)


def reference_sdf(p, vertices, faces):
    """Signed distance (negative inside, winding number > 1/2), closest point and closest face."""
    tris = np.asarray(vertices, dtype=np.float64)[faces]
    cp, d = closest_on_triangles(p, tris)
    face = d.argmin(axis=1)
    rows = np.arange(len(p))
    sign = np.where(winding_number(p, tris) > 0.5, -1.0, 1.0)
    return sign * d[rows, face], cp[rows, face], d


def reference_rays(o, d, vertices, faces):
    """Distance to the first hit of rays o + t d (d unit), inf on a miss (Moller-Trumbore)."""
    tris = np.asarray(vertices, dtype=np.float64)[faces]
    e1, e2 = tris[None, :, 1] - tris[None, :, 0], tris[None, :, 2] - tris[None, :, 0]
    h = np.cross(d[:, None], e2)
    det = (e1 * h).sum(-1)
    s = o[:, None] - tris[None, :, 0]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = (s * h).sum(-1) / det
        qv = np.cross(s, e1)
        v = (d[:, None] * qv).sum(-1) / det
        t = (e2 * qv).sum(-1) / det
    ok = (np.abs(det) > 1e-15) & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 0)
    return np.where(ok, t, np.inf).min(axis=1)


# ---------------------------------------------------------------- random test meshes


def random_rotation(rng):
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    return q if np.linalg.det(q) > 0 else -q


def random_ellipsoid(rng):
    """A 5 cm icosphere under a random orientation-preserving affine map (~6-14 cm across)."""
    m = trimesh.creation.icosphere(subdivisions=2, radius=0.05)
    A = random_rotation(rng) @ np.diag(rng.uniform(0.6, 1.4, 3)) @ random_rotation(rng)
    return m.vertices @ A.T + rng.uniform(-0.05, 0.05, 3), np.asarray(m.faces)


def box_union(rng):
    """Two overlapping closed boxes, concatenated (not merged), randomly rotated: a union of parts."""
    a = trimesh.creation.box((0.10, 0.04, 0.04))
    b = trimesh.creation.box((0.04, 0.08, 0.06))
    b.apply_translation((0.02, 0.01, 0.0))
    m = trimesh.util.concatenate([a, b])
    return m.vertices @ random_rotation(rng).T, np.asarray(m.faces)


def points_near(rng, vertices, faces, n):
    """Points within ~2 cm of the surface (both sides) plus uniform points in the padded box."""
    m = trimesh.Trimesh(vertices, faces, process=False)
    s, fi = trimesh.sample.sample_surface(m, n // 2, seed=int(rng.integers(1 << 31)))
    near = s + m.face_normals[fi] * rng.uniform(-0.02, 0.02, (len(s), 1))
    lo, hi = vertices.min(0) - 0.02, vertices.max(0) + 0.02
    return np.concatenate([near, rng.uniform(lo, hi, (n - len(s), 3))])


def vec3(x):
    return wp.array(np.asarray(x, dtype=np.float32), dtype=wp.vec3, device=DEVICE)


def shuffled(n, seed=0):
    """A random processing order: results must not depend on it."""
    return wp.array(np.random.default_rng(seed).permutation(n).astype(np.int32), device=DEVICE)


MESHES = {"ellipsoid": random_ellipsoid, "box_union": box_union}


# ---------------------------------------------------------------- single-mesh kernels


@pytest.mark.parametrize("shape", sorted(MESHES))
def test_signed_and_unsigned_distance_match_reference(shape):
    rng = np.random.default_rng(1)
    v, f = MESHES[shape](rng)
    p = points_near(rng, v, f, 600)
    ref, cp, _ = reference_sdf(p, v, f)
    tri = mesh_sdf.build_mesh(v, f, DEVICE)
    P = vec3(p)
    dist, grad = wp.zeros(len(p), dtype=float, device=DEVICE), wp.zeros(len(p), dtype=wp.vec3, device=DEVICE)

    mesh_sdf.signed_distance(tri, P, shuffled(len(p)), dist, grad)
    d, g = dist.numpy(), grad.numpy()
    assert (ref < 0).sum() > 100 and (ref > 0).sum() > 100
    np.testing.assert_allclose(d, ref, atol=TOL, rtol=0)
    away = np.abs(ref) > 1e-4
    ref_grad = np.sign(ref)[:, None] * (p - cp) / np.abs(ref)[:, None]
    np.testing.assert_allclose(g[away], ref_grad[away], atol=1e-3)

    mesh_sdf.unsigned_distance(tri, P, shuffled(len(p)), dist, grad)
    np.testing.assert_allclose(dist.numpy(), np.abs(ref), atol=TOL, rtol=0)
    np.testing.assert_allclose(grad.numpy()[away], (np.sign(ref)[:, None] * ref_grad)[away], atol=1e-3)


def test_closest_point_and_face_normal():
    rng = np.random.default_rng(2)
    v, f = box_union(rng)
    p = points_near(rng, v, f, 300)
    _, cp_ref, d_all = reference_sdf(p, v, f)
    tri = mesh_sdf.build_mesh(v, f, DEVICE)
    cp, n = wp.zeros(len(p), dtype=wp.vec3, device=DEVICE), wp.zeros(len(p), dtype=wp.vec3, device=DEVICE)
    mesh_sdf.closest_point(tri, vec3(p), cp, n)
    np.testing.assert_allclose(cp.numpy(), cp_ref, atol=TOL)
    # the normal is that of a face attaining the minimum distance (ties at edges are fine)
    normals = trimesh.Trimesh(v, f, process=False).face_normals
    ties = d_all <= d_all.min(axis=1, keepdims=True) + 1e-6
    match = np.abs(normals[None] @ n.numpy()[:, :, None])[..., 0] > 1 - 1e-5  # (N, F)
    assert (match & ties).any(axis=1).all()


def test_ray_hits_match_reference_and_misses_are_inf():
    rng = np.random.default_rng(3)
    v, f = random_ellipsoid(rng)
    centre = v.mean(0)
    d = rng.normal(size=(200, 3))
    d[0] = 0.0  # a zero direction is a miss
    o = np.repeat(centre[None], len(d), 0)
    o[-50:] = centre + 0.5 * d[-50:] / np.linalg.norm(d[-50:], axis=1, keepdims=True)  # outside, facing away
    unit = d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-30)
    ref = reference_rays(o, unit, v, f)
    ref[0] = np.inf
    tri = mesh_sdf.build_mesh(v, f, DEVICE)
    hit, t = wp.zeros(len(d), dtype=wp.vec3, device=DEVICE), wp.zeros(len(d), dtype=float, device=DEVICE)
    mesh_sdf.ray_hit(tri, vec3(o), vec3(d), hit, t)
    assert np.isfinite(ref[1:-50]).all() and np.isinf(ref[-50:]).all()
    np.testing.assert_array_equal(np.isinf(t.numpy()), np.isinf(ref))
    hits = np.isfinite(ref)
    np.testing.assert_allclose(t.numpy()[hits], ref[hits], atol=TOL)
    np.testing.assert_allclose(hit.numpy()[hits], o[hits] + ref[hits, None] * unit[hits], atol=TOL)
    np.testing.assert_allclose(hit.numpy()[~hits], o[~hits], atol=1e-7)


def test_penetration_energy_sums_inside_depths():
    rng = np.random.default_rng(4)
    v, f = box_union(rng)
    B, N = 3, 200
    p = np.stack([points_near(rng, v, f, N) for _ in range(B)])
    p[0, :50] += 1.0  # far outside the box: culled
    tri = mesh_sdf.build_mesh(v, f, DEVICE)
    energy = wp.zeros(B, dtype=float, device=DEVICE)
    grad = wp.zeros((B, N), dtype=wp.vec3, device=DEVICE)
    P = wp.array(p.astype(np.float32), dtype=wp.vec3, device=DEVICE)
    mesh_sdf.penetration_energy(tri, P, shuffled(B * N), energy, grad)
    ref = np.stack([reference_sdf(x, v, f)[0] for x in p])
    np.testing.assert_allclose(energy.numpy(), np.maximum(-ref, 0).sum(1), atol=N * TOL)
    g = grad.numpy()
    assert np.all(g[ref > 0] == 0) and np.allclose(np.linalg.norm(g[ref < -1e-4], axis=1), 1, atol=1e-4)


def test_winding_number_sign_survives_a_hole():
    m = trimesh.creation.icosphere(subdivisions=3, radius=0.05)
    hole = m.triangles_center[0]
    v, f = m.vertices, np.delete(m.faces, 0, axis=0)
    assert not trimesh.Trimesh(v, f).is_watertight
    rng = np.random.default_rng(5)
    dirs = rng.normal(size=(2000, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    p = dirs * np.concatenate([rng.uniform(0.0, 0.04, 1000), rng.uniform(0.055, 0.08, 1000)])[:, None]
    p = p[np.linalg.norm(p - hole, axis=1) > 0.015]
    tri = mesh_sdf.build_mesh(v, f, DEVICE)
    dist, grad = wp.zeros(len(p), dtype=float, device=DEVICE), wp.zeros(len(p), dtype=wp.vec3, device=DEVICE)
    mesh_sdf.signed_distance(tri, vec3(p), shuffled(len(p)), dist, grad)
    inside = np.linalg.norm(p, axis=1) < 0.05
    np.testing.assert_array_equal(dist.numpy() < 0, inside)


def test_build_mesh_rejects_bad_meshes():
    v, f = np.asarray(trimesh.creation.box().vertices), np.asarray(trimesh.creation.box().faces)
    cases = [
        (np.zeros((0, 3)), f, "vertices must have shape"),
        (v, np.zeros((0, 3), dtype=int), "faces must have shape"),
        (v[:, :2], f, "vertices must have shape"),
        (v, f.astype(float), "integer"),
        (np.where(np.arange(8)[:, None] == 3, np.nan, v), f, "NaN"),
        (v, f + 1, "face indices"),
        (np.zeros((8, 3)), f, "degenerate"),
    ]
    for vertices, faces, message in cases:
        with pytest.raises(ValueError, match=message) as info:
            mesh_sdf.build_mesh(vertices, faces, DEVICE, name="my_object.obj")
        assert "my_object.obj" in str(info.value)


# ---------------------------------------------------------------- articulated hand depth (E_phh core)


def random_links(rng):
    """Three link meshes in their own frames and random rigid world transforms (B, 3) that overlap."""
    links = [
        (np.asarray(trimesh.creation.box((0.04, 0.02, 0.02)).vertices), np.asarray(trimesh.creation.box().faces)),
        random_ellipsoid(rng),
        box_union(rng),
    ]
    links[1] = (0.4 * links[1][0], links[1][1])
    T = np.tile(np.eye(4), (2, len(links), 1, 1))
    for b in range(2):
        for link in range(len(links)):
            T[b, link, :3, :3] = random_rotation(rng)
            T[b, link, :3, 3] = rng.uniform(-0.02, 0.02, 3)
    return links, T


def reference_hand_depth(p, links, T):
    """Per link in the world frame: depth = max over links whose winding number > 1/2 of the distance."""
    depth = np.zeros(len(p))
    for (v, f), Tl in zip(links, T):
        world = v @ Tl[:3, :3].T + Tl[:3, 3]
        sd = reference_sdf(p, world, f)[0]
        depth = np.maximum(depth, -sd)
    return depth


def test_hand_depth_matches_world_frame_reference_with_and_without_culling_in_any_order():
    rng = np.random.default_rng(6)
    links, T = random_links(rng)
    B, N = T.shape[0], 300
    p = rng.uniform(-0.05, 0.05, (B, N, 3))
    ref = np.stack([reference_hand_depth(p[b], links, T[b]) for b in range(B)])
    assert (ref > 0).sum() > 100
    built = hand_sdf.build_link_meshes(links, DEVICE)
    P = wp.array(p.astype(np.float32), dtype=wp.vec3, device=DEVICE)
    TT = wp.array(T.astype(np.float32), dtype=wp.mat44, device=DEVICE)
    results = []
    for cull, order in ((True, shuffled(B * N)), (False, wp.array(np.arange(B * N, dtype=np.int32)))):
        depth = wp.zeros((B, N), dtype=float, device=DEVICE)
        link = wp.zeros((B, N), dtype=wp.int32, device=DEVICE)
        grad = wp.zeros((B, N), dtype=wp.vec3, device=DEVICE)
        hand_sdf.hand_depth(built, P, order, TT, depth, link, grad, cull=cull)
        results.append((depth.numpy(), link.numpy(), grad.numpy()))
        np.testing.assert_allclose(depth.numpy(), ref, atol=TOL)
        np.testing.assert_array_equal(link.numpy() < 0, depth.numpy() == 0)
    for a, b in zip(*results):
        np.testing.assert_array_equal(a, b)


def test_link_grid_bounds_the_signed_distance_on_real_hand_links():
    """The grid's premise: s(n) - |q - n| <= s(q) <= s(n) + |q - n| for the nearest node n (float64 s),
    on real ShadowHand links with and without holes, at random points and points next to the holes."""
    from dhagrasp_warp.hand import ShadowHand

    rng = np.random.default_rng(11)
    links = [ShadowHand("right").link_meshes[k] for k in (2, 13, 20)]  # a finger with a hole, closed, a part with a hole
    built = hand_sdf.build_link_meshes(links, DEVICE)
    h, lower, dims = built.grid_spacing, built.lower.numpy(), built.grid_dims.numpy()
    grid, offset = built.grid.numpy(), built.grid_offset.numpy()
    assert [len(hand_sdf.holes(v, f)) > 0 for v, f in links] == [True, False, True]
    for k, (v, f) in enumerate(links):
        upper = lower[k] + h * (dims[k] - 1)
        edge = np.concatenate([pts for pts, _ in hand_sdf.holes(v, f)] + [np.zeros((0, 3))])
        near = edge[rng.integers(0, len(edge), 100)] + rng.normal(0, 2e-3, (100, 3)) if len(edge) else edge
        q = np.clip(np.concatenate([rng.uniform(lower[k], upper, (150, 3)), near]), lower[k], upper)
        ijk = np.clip(np.floor((q - lower[k]) / h + 0.5).astype(int), 0, dims[k] - 1)
        s_n = grid[offset[k] + (ijk[:, 0] * dims[k][1] + ijk[:, 1]) * dims[k][2] + ijk[:, 2]]
        r = np.linalg.norm(q - (lower[k] + h * ijk), axis=1)
        s_q = reference_sdf(q, v, f)[0]
        bounded = s_n > hand_sdf.NO_BOUND
        assert bounded.sum() > 100 and (s_q[bounded] < 0).any() and (s_q[bounded] > 0).any()
        assert np.all(s_n - r <= s_q + 1e-5, where=bounded) and np.all(s_q <= s_n + r + 1e-5, where=bounded)


def test_link_meshes_with_holes_keep_exact_depths():
    rng = np.random.default_rng(12)
    box = trimesh.creation.box((0.03, 0.02, 0.02))
    open_box = (np.asarray(box.vertices), np.asarray(box.faces)[2:])  # one side removed
    union = box_union(rng)
    assert len(hand_sdf.holes(*open_box)) == 1 and hand_sdf.holes(*union) == []
    built = hand_sdf.build_link_meshes([open_box, union], DEVICE)
    assert (built.grid.numpy()[: built.grid_offset.numpy()[1]] < hand_sdf.NO_BOUND).all()
    assert (built.grid.numpy()[built.grid_offset.numpy()[1]:] > hand_sdf.NO_BOUND).all()
    T = np.tile(np.eye(4), (1, 2, 1, 1))
    p = rng.uniform(-0.03, 0.03, (1, 400, 3))
    P = wp.array(p.astype(np.float32), dtype=wp.vec3, device=DEVICE)
    TT = wp.array(T.astype(np.float32), dtype=wp.mat44, device=DEVICE)
    out = []
    for cull in (True, False):
        depth = wp.zeros((1, 400), dtype=float, device=DEVICE)
        link = wp.zeros((1, 400), dtype=wp.int32, device=DEVICE)
        grad = wp.zeros((1, 400), dtype=wp.vec3, device=DEVICE)
        hand_sdf.hand_depth(built, P, wp.array(np.arange(400, dtype=np.int32)), TT, depth, link, grad, cull=cull)
        out.append(depth.numpy())
    np.testing.assert_array_equal(out[0], out[1])
    np.testing.assert_allclose(out[0][0], reference_hand_depth(p[0], [open_box, union], T[0]), atol=TOL)


def test_grid_built_coarse_first_equals_every_node_queried():
    """distance_grid's coarse-first build (signs proven by the grid of every other node, no winding number
    there) gives the values of querying every node, bit for bit: a real hand link with holes, an open box,
    a union of boxes, and odd and even node counts (the coarse grid's last node past or on the fine one's)."""
    from dhagrasp_warp.hand import ShadowHand

    rng = np.random.default_rng(13)
    box = trimesh.creation.box((0.03, 0.02, 0.02))
    meshes = [ShadowHand("right").link_meshes[2], (np.asarray(box.vertices), np.asarray(box.faces)[2:]),
              box_union(rng)]
    signs = []
    for v, f in meshes:
        tri = mesh_sdf.build_mesh(v, f, DEVICE)
        lower = np.asarray(v, np.float32).min(0) - 1e-3
        for spacing in (1.0e-3, 1.3e-3):
            dims = (np.floor((np.asarray(v).max(0) + 1e-3 - lower) / spacing) + 2).astype(np.int32)
            assert dims.min() >= 2 * mesh_sdf.COARSE_MIN_NODES - 1   # two coarse levels at least
            got = mesh_sdf.distance_grid(tri, v, f, lower, dims, spacing, DEVICE)
            ref = mesh_sdf.distance_grid(tri, v, f, lower, dims, spacing, DEVICE, coarse_first=False)
            np.testing.assert_array_equal(got.view(np.int32), ref.view(np.int32))
            b = ref[ref > hand_sdf.NO_BOUND]
            signs.append((b < 0).any() and (b > 0).any())
    assert signs == [True, True, False, False, True, True]   # (the open box's nodes are all near its hole)


def test_unbound_near_holes_marks_the_nodes_of_every_node_queried():
    """grids.unbound_near_holes measures only the nodes in each hole's box grown by its reach: the nodes it marks
    are those a query of every node marks (real hand links with holes, the palm's seven; grids of 1 and 3 mm)."""
    from scipy.spatial import cKDTree

    from dhagrasp_warp.hand import ShadowHand
    from dhagrasp_warp.kernels import grids

    for k in (2, 20):
        v, f = ShadowHand("right").link_meshes[k]
        lower = np.asarray(v, np.float32).min(0) - 2e-3
        for spacing in (1.0e-3, 3.0e-3):
            dims = (np.floor((np.asarray(v).max(0) + 2e-3 - lower) / spacing) + 2).astype(np.int32)
            nodes = grids.grid_nodes(lower, dims, spacing)
            got = grids.unbound_near_holes(np.zeros(len(nodes), np.float32), lower, dims, spacing, v, f)
            ref = np.zeros(len(nodes), bool)
            for points, perimeter in grids.holes(v, f):
                reach = 0.5 * perimeter + spacing * np.sqrt(3.0) + 1.0e-3
                ref |= cKDTree(points).query(nodes, distance_upper_bound=reach)[0] < reach
            assert 0 < ref.sum() < len(nodes)
            np.testing.assert_array_equal(got < grids.NO_BOUND, ref)


def test_build_link_meshes_names_the_bad_link():
    box = trimesh.creation.box()
    with pytest.raises(ValueError, match=r"link_meshes\[1\]"):
        hand_sdf.build_link_meshes([(box.vertices, box.faces), (np.zeros((0, 3)), box.faces)], DEVICE)
    with pytest.raises(ValueError, match="at least one"):
        hand_sdf.build_link_meshes([], DEVICE)


# ---------------------------------------------------------------- Morton ordering


def test_spatial_order_sorts_by_interleaved_grid_bits():
    rng = np.random.default_rng(7)
    p = rng.uniform(-0.1, 0.1, (1000, 3))
    p[0] = 5.0  # outside the given bounds: clamped to the last cell
    lo, hi = np.full(3, -0.1), np.full(3, 0.1)
    n, group = len(p), 300  # groups of 300 consecutive points, the last one short
    keys = wp.zeros(2 * n, dtype=wp.int64, device=DEVICE)
    order = wp.zeros(2 * n, dtype=wp.int32, device=DEVICE)
    morton.spatial_order(vec3(p), vec3(np.stack([lo, hi])), group, keys, order)
    cells = np.clip(((p - lo) / (hi - lo) * 1023).astype(np.int64), 0, 1023)
    ref = np.zeros(n, dtype=np.int64)
    for bit in range(10):
        for axis in range(3):
            ref |= ((cells[:, axis] >> bit) & 1) << (3 * bit + 2 - axis)
    ref |= (np.arange(n) // group) << 30
    o = order.numpy()[:n]
    np.testing.assert_array_equal(np.sort(o), np.arange(n))
    np.testing.assert_array_equal(keys.numpy()[:n], np.sort(ref))
    np.testing.assert_array_equal(ref[o], np.sort(ref))
