"""Torch wrappers: values against float64 references, gradients against finite differences,
zero-copy and no host round trips, input validation."""

import itertools
import os

import numpy as np
import pytest
import torch
import trimesh
import warp as wp
from scipy.spatial import cKDTree
from test_kernels import (TOL, box_union, points_near, random_ellipsoid, random_links, reference_hand_depth,
                          reference_sdf)
from torch.overrides import TorchFunctionMode

from dhagrasp_warp.energies import HandSDF, LinkPoints, MeshSDF, chamfer_distance, e_phh, e_pho

# Kernels compute in float32: central differences on float64 inputs with a step of 10 um see
# ~1e-8 m of rounding in the distance, i.e. ~1e-3 error in a unit-size gradient.
GRADCHECK = dict(eps=1e-5, atol=5e-3, rtol=1e-2)


def near_points(rng, v, f, n, min_dist=2e-3):
    """Random points near a mesh at least ``min_dist`` from its surface (float64 tensor)."""
    p = points_near(rng, v, f, 4 * n)
    p = p[np.abs(reference_sdf(p, v, f)[0]) > min_dist][:n]
    return torch.tensor(p, dtype=torch.float64)


@pytest.fixture(scope="module")
def ellipsoid():
    rng = np.random.default_rng(10)
    v, f = random_ellipsoid(rng)
    return v, f, MeshSDF(v, f)


@pytest.fixture(scope="module")
def hand():
    links, T = random_links(np.random.default_rng(11))
    return links, torch.tensor(T), HandSDF(links)


def test_mesh_sdf_values_shapes_and_dtypes(ellipsoid):
    v, f, sdf = ellipsoid
    p = near_points(np.random.default_rng(12), v, f, 60, min_dist=0.0)
    ref = torch.tensor(reference_sdf(p.numpy(), v, f)[0])
    d = sdf(p.reshape(3, 20, 3))
    assert d.shape == (3, 20) and d.dtype == torch.float64
    torch.testing.assert_close(d.reshape(-1), ref, atol=TOL, rtol=0)
    torch.testing.assert_close(sdf(p.float()), ref.float(), atol=TOL, rtol=0)
    strided = torch.stack([p, p], dim=1)[:, 1]  # non-contiguous
    torch.testing.assert_close(sdf.unsigned(strided), ref.abs(), atol=TOL, rtol=0)
    cp, n = sdf.closest(p)
    torch.testing.assert_close((p - cp).norm(dim=-1), ref.abs(), atol=TOL, rtol=0)
    torch.testing.assert_close(n.norm(dim=-1), torch.ones(len(p), dtype=torch.float64), atol=1e-5, rtol=0)
    assert sdf(torch.zeros(0, 3)).shape == (0,)


def test_ray_hits_broadcast_and_mask(ellipsoid):
    v, f, sdf = ellipsoid
    centre = torch.tensor(v.mean(0))
    dirs = torch.randn(4, 6, 3, generator=torch.Generator().manual_seed(13), dtype=torch.float64)
    dirs[0, 0] = 0.0
    hit, t = sdf.ray_hits(centre, dirs)
    assert hit.shape == (4, 6, 3) and t.shape == (4, 6)
    mask = torch.isfinite(t)
    assert not mask[0, 0] and mask.sum() == 23 and torch.isfinite(hit).all()
    torch.testing.assert_close(sdf.unsigned(hit[mask]), torch.zeros(23, dtype=torch.float64), atol=TOL, rtol=0)


def test_mesh_sdf_gradients_match_finite_differences(ellipsoid):
    v, f, sdf = ellipsoid
    p = near_points(np.random.default_rng(14), v, f, 24).requires_grad_()
    assert torch.autograd.gradcheck(sdf, (p,), **GRADCHECK)
    assert torch.autograd.gradcheck(sdf.unsigned, (p,), **GRADCHECK)


def test_depth_is_the_clamped_signed_distance_bit_for_bit(ellipsoid):
    """MeshSDF.depth (a box test before the mesh query) = (-sdf).clamp_min(0), values and gradients, bit for
    bit; against float64 trimesh; finite differences inside; per row of a mesh set; scaled object_depth."""
    from dhagrasp_warp.energies import MeshSDFSet
    from dhagrasp_warp.terms import object_depth, object_sdf
    rng = np.random.default_rng(16)
    v, f, sdf = ellipsoid
    v2, f2 = box_union(rng)
    sdf2 = MeshSDF(v2, f2)
    for (vv, ff), m in (((v, f), sdf), ((v2, f2), sdf2)):
        far = rng.uniform(-0.3, 0.3, (200, 3))                 # mostly outside the box: no query
        p = torch.tensor(np.concatenate([points_near(rng, vv, ff, 400), far]))
        a, b = p.clone().requires_grad_(), p.clone().requires_grad_()
        da, db = m.depth(a), (-m(b)).clamp_min(0)
        assert torch.equal(da, db) and (da > 0).sum() > 20 and (da == 0).sum() > 200
        w = torch.rand(len(p), dtype=torch.float64)
        (da * w).sum().backward()
        (db * w).sum().backward()
        assert torch.equal(a.grad, b.grad)
        torch.testing.assert_close(da, torch.tensor(-reference_sdf(p.numpy(), vv, ff)[0]).clamp_min(0), atol=TOL,
                                   rtol=0)
    inside = near_points(rng, v, f, 60)
    inside = inside[sdf(inside) < 0][:12].requires_grad_()
    assert len(inside) >= 6 and torch.autograd.gradcheck(sdf.depth, (inside,), **GRADCHECK)
    # with signed-distance grids (points they prove outside, or beyond the radius, unqueried; those whose sign
    # they prove without the winding number): the same, bit for bit, on the ellipsoid, the union of boxes and a box with one side open (a hole: no bound near it)
    box = trimesh.creation.box((0.08, 0.05, 0.06))
    opened = (np.asarray(box.vertices), np.asarray(box.faces)[2:])
    for (vv, ff), nodes in itertools.product(((v, f), (v2, f2), opened), (12, 64)):   # 64: SymOpt's finer grids
        plain, gridded = MeshSDF(vv, ff), MeshSDF(vv, ff, grid_nodes=nodes)
        deep = 0.3 * vv[rng.choice(len(vv), 200)] + 0.7 * vv.mean(0)   # mostly deep inside: the grid proves it
        p = torch.tensor(np.concatenate([points_near(rng, vv, ff, 600), rng.uniform(-0.2, 0.2, (200, 3)), deep]))[None]
        for near in (False, True):   # near: the same within the radius; beyond it, the true value or none (1e6)
            a, b = p.clone().requires_grad_(), p.clone().requires_grad_()
            da, db = (gridded.near(a, 0.01), plain.near(b, 0.01)) if near else (gridded.depth(a), plain.depth(b))
            keep = db <= 0.01 if near else torch.ones_like(db, dtype=torch.bool)
            assert keep.sum() > 100 and torch.equal(da[keep], db[keep])
            assert ((da[~keep] == db[~keep]) | (da[~keep] == 1.0e6)).all()
            w = torch.rand_like(da) * keep
            (da * w).sum().backward()
            (db * w).sum().backward()
            assert torch.equal(a.grad, b.grad)
    both, index = MeshSDFSet([sdf, sdf2]), torch.tensor([1, 0, 1])
    q = torch.stack([torch.tensor(points_near(rng, *((v, f), (v2, f2))[k], 50)) for k in index.tolist()])
    d = both.depth(q, index)
    assert torch.equal(both.bound(index).depth(q), d)
    for row, k in enumerate(index.tolist()):
        assert torch.equal(d[row], (sdf, sdf2)[k].depth(q[row]))
    scale = torch.tensor([0.5, 2.0, 1.3], dtype=torch.float64)
    assert torch.equal(object_depth(both, q, scale, index), (-object_sdf(both, q, scale, index)).clamp_min(0))


def test_near_distance_culls_only_points_beyond_the_radius(ellipsoid):
    """MeshSDF.near: the signed distance, bit for bit, of points within the radius of the box; farther ones
    1e6 m and no gradient (they are surely beyond the radius); e_dis through it equals the unculled formula."""
    from types import SimpleNamespace

    from dhagrasp_warp.energies import MeshSDFSet
    from dhagrasp_warp.terms import e_dis, object_sdf
    rng = np.random.default_rng(17)
    v, f, sdf = ellipsoid
    p = torch.tensor(np.concatenate([points_near(rng, v, f, 300), rng.uniform(-0.3, 0.3, (300, 3))]))[None]
    radius = 0.01
    a, b = p.clone().requires_grad_(), p.clone().requires_grad_()
    near, full = sdf.near(a, radius), sdf(b)
    box = np.linalg.norm(np.maximum(np.maximum(v.min(0) - p[0].numpy(), p[0].numpy() - v.max(0)), 0), axis=-1)
    kept = torch.tensor(box <= radius)
    assert 50 < kept.sum() < 550
    assert torch.equal(near[0, kept], full[0, kept]) and (near[0, ~kept] == 1.0e6).all()
    assert (full[0, ~kept] > radius).all()                      # culled points are beyond the radius
    w = torch.rand(600, dtype=torch.float64)
    (near[0] * w * kept).sum().backward()
    (full[0] * w * kept).sum().backward()
    assert torch.equal(a.grad, b.grad)
    plain = MeshSDF(v, f, cull=False)
    assert torch.equal(plain.near(p, radius), full) and torch.equal(plain.depth(p), (-full).clamp_min(0))
    both = MeshSDFSet([sdf, plain])
    assert not both.cull and torch.equal(both.near(p, torch.tensor([0]), radius), full)
    # E_dis (capped at 1 cm) through the culled distances, against the formula on plain distances
    hands = SimpleNamespace(right=SimpleNamespace(fingertip_mask=torch.arange(600) % 3 == 0,
                                                  fingertip_index=torch.arange(0, 600, 3)),
                            left=SimpleNamespace(fingertip_mask=torch.arange(600) % 5 == 0,
                                                 fingertip_index=torch.arange(0, 600, 5)))
    pts = torch.cat([p, p.flip(1)])
    scale = torch.tensor([0.8, 1.25], dtype=torch.float64)
    tips = torch.cat((pts[:, hands.right.fingertip_mask], pts[:, hands.left.fingertip_mask]), 1)
    d = object_sdf(sdf, tips, scale).clamp_min(0)
    want = torch.where(d < 0.01, d, torch.zeros_like(d)).sum(-1)
    assert torch.equal(e_dis(hands, sdf, pts, pts, scale, 0.01), want) and (want > 0).all()


def test_e_pho_value_and_gradient():
    rng = np.random.default_rng(15)
    v, f = box_union(rng)
    sdf = MeshSDF(v, f)
    p = torch.stack([near_points(rng, v, f, 40) for _ in range(3)])
    ref = torch.tensor([np.maximum(-reference_sdf(x, v, f)[0], 0).sum() for x in p.numpy()])
    assert (ref > 0).all()
    torch.testing.assert_close(e_pho(sdf, p), ref, atol=40 * TOL, rtol=0)
    assert torch.autograd.gradcheck(lambda x: e_pho(sdf, x), (p.requires_grad_(),), **GRADCHECK)
    assert torch.equal(e_pho(sdf, p), e_pho(sdf, p))  # deterministic on CPU


def test_hand_depth_and_e_phh(hand):
    links, T, hsdf = hand
    rng = np.random.default_rng(16)
    p = torch.tensor(rng.uniform(-0.05, 0.05, (T.shape[0], 200, 3)))
    ref = torch.tensor(np.stack([reference_hand_depth(p[b].numpy(), links, T[b].numpy()) for b in range(len(p))]))
    depth = hsdf.depth(p, T)
    assert depth.shape == (2, 200) and depth.dtype == torch.float64 and (depth > 0).sum() > 60
    torch.testing.assert_close(depth, ref, atol=TOL, rtol=0)
    torch.testing.assert_close(e_phh(hsdf, p, T), ref.sum(-1), atol=200 * TOL, rtol=0)


def test_hand_depth_gradients_wrt_points_and_link_T(hand):
    links, T, hsdf = hand
    rng = np.random.default_rng(17)
    p = rng.uniform(-0.05, 0.05, (2, 400, 3))
    ref = np.stack([reference_hand_depth(p[b], links, T[b].numpy()) for b in range(2)])
    inside = np.stack([np.flatnonzero(ref[b] > 2e-3)[:12] for b in range(2)])  # deep enough for FD
    p = torch.tensor(np.take_along_axis(p, inside[..., None], axis=1)).requires_grad_()
    T = T.clone().requires_grad_()
    assert torch.autograd.gradcheck(hsdf.depth, (p, T), **GRADCHECK)
    hsdf.depth(p, T).sum().backward()
    assert T.grad.abs().sum() > 0 and torch.all(T.grad[..., 3, :] == 0)


def test_link_points_match_float64_transforms_and_their_gradient():
    """LinkPoints (one Warp launch each way) against R q + t in float64 numpy, and its gradient against
    torch autograd of the same formula in float64; a link without points gets a zero gradient."""
    rng = np.random.default_rng(21)
    L, counts = 4, [5, 0, 7, 3]
    link = np.repeat(np.arange(L), counts)
    local = rng.uniform(-0.03, 0.03, (len(link), 3))
    R = np.linalg.qr(rng.normal(size=(3, L, 3, 3)))[0]
    T = np.zeros((3, L, 4, 4))
    T[..., :3, :3], T[..., :3, 3], T[..., 3, 3] = R, rng.uniform(-0.1, 0.1, (3, L, 3)), 1.0
    ref = np.einsum("bnij,nj->bni", T[:, link][..., :3, :3], local) + T[:, link][..., :3, 3]
    pts = LinkPoints(torch.tensor(local), torch.tensor(link), L)
    Tt = torch.tensor(T, requires_grad=True)
    world = pts(Tt)
    assert world.shape == (3, len(link), 3) and world.dtype == torch.float64
    np.testing.assert_allclose(world.detach().numpy(), ref, atol=1e-7, rtol=0)
    w = torch.tensor(rng.normal(size=ref.shape))
    (world * w).sum().backward()
    T64 = torch.tensor(T, requires_grad=True)
    loc = torch.tensor(local)
    ((torch.einsum("bnij,nj->bni", T64[:, link, :3, :3], loc) + T64[:, link, :3, 3]) * w).sum().backward()
    np.testing.assert_allclose(Tt.grad.numpy(), T64.grad.numpy(), atol=1e-5, rtol=1e-5)
    assert torch.all(Tt.grad[:, 1] == 0) and torch.all(Tt.grad[..., 3, :] == 0)
    with pytest.raises(ValueError, match="non-decreasing"):
        LinkPoints(torch.tensor(local), torch.tensor(link[::-1].copy()), L)
    with pytest.raises(ValueError, match="link_T"):
        pts(Tt[:, :2])


def test_symopt_hand_points_are_the_poses_surface_points():
    """DualHands.posed_points of the link transforms = ShadowHand.surface_points of the poses (float32)."""
    from dhagrasp_warp.dual_hands import DualHands
    from dhagrasp_warp.pose import POSE_DIM

    hands = DualHands.build(256)
    pose = torch.zeros(3, POSE_DIM)
    pose[:, 3], pose[:, 7] = 1.0, 1.0
    pose[:, 9:] = torch.tensor(np.random.default_rng(3).uniform(0.0, 0.4, (3, POSE_DIM - 9)), dtype=torch.float32)
    pr, pl = hands.posed_points(hands.right.link_transforms(pose), hands.left.link_transforms(pose))
    torch.testing.assert_close(pr, hands.right.surface_points(pose), atol=1e-6, rtol=0)
    torch.testing.assert_close(pl, hands.left.surface_points(pose), atol=1e-6, rtol=0)


def test_chamfer_distance_matches_kdtree():
    g = torch.Generator().manual_seed(18)
    a = torch.rand(2, 300, 3, generator=g, dtype=torch.float64)
    b = torch.rand(2, 200, 3, generator=g, dtype=torch.float64)
    ref = [0.5 * (cKDTree(y).query(x)[0].mean() + cKDTree(x).query(y)[0].mean()) for x, y in zip(a.numpy(), b.numpy())]
    torch.testing.assert_close(chamfer_distance(a, b), torch.tensor(ref), atol=1e-12, rtol=0)
    torch.testing.assert_close(chamfer_distance(a, a.flip(1)), torch.zeros(2, dtype=torch.float64))
    a.requires_grad_()
    chamfer_distance(a, b).sum().backward()
    assert torch.isfinite(a.grad).all() and a.grad.abs().sum() > 0


def test_warp_views_share_memory_and_no_host_round_trip(ellipsoid, hand):
    v, f, _ = ellipsoid
    t = torch.zeros(5, 3)
    w = wp.from_torch(t, dtype=wp.vec3)
    assert w.ptr == t.data_ptr() and w.device == wp.get_device("cpu")
    w.fill_(wp.vec3(1.0, 2.0, 3.0))
    assert t[4].tolist() == [1.0, 2.0, 3.0]  # Warp wrote into the tensor's memory

    sdf = MeshSDF(v, f, check_finite=False)
    links, T, _ = hand
    hsdf = HandSDF(links, check_finite=False)
    p = near_points(np.random.default_rng(19), v, f, 32).reshape(2, 16, 3).float().requires_grad_()
    T = T.float().requires_grad_()
    host_reads = {torch.Tensor.cpu, torch.Tensor.numpy, torch.Tensor.item, torch.Tensor.tolist, torch.Tensor.__bool__,
                  torch.Tensor.__float__, torch.Tensor.__int__}

    class Record(TorchFunctionMode):
        calls = []

        def __torch_function__(self, func, types, args=(), kwargs=None):
            self.calls.append(func)
            return func(*args, **(kwargs or {}))

    # the mode sees the Python-level calls of the forward passes, the profiler also the backward ones
    with Record() as record, torch.profiler.profile(activities=[torch.profiler.ProfilerActivity.CPU]) as prof:
        loss = sdf(p).sum() + e_pho(sdf, p).sum() + e_phh(hsdf, p, T).sum() + sdf.unsigned(p).sum()
        loss.backward()
        sdf.ray_hits(p, p)
        sdf.closest(p)
    assert len(record.calls) > 20 and not host_reads.intersection(record.calls)
    ops = {event.name for event in prof.events()}
    assert "aten::mul" in ops and not ops.intersection({"aten::item", "aten::_local_scalar_dense", "aten::_to_copy"})
    assert p.grad.device == p.device and T.grad.device == T.device


def test_morton_ordering_does_not_change_results(ellipsoid, hand):
    v, f, sdf = ellipsoid
    links, T, hsdf = hand
    p = torch.tensor(np.random.default_rng(21).uniform(-0.06, 0.06, (2, 500, 3)), dtype=torch.float32)
    plain, sorted_mesh = MeshSDF(v, f, sort_points=False), MeshSDF(v, f, sort_points=True)
    sorted_hand = HandSDF(links, sort_points=True)
    assert not sdf.sort_points and sorted_mesh.sort_points   # the default sorts on CUDA devices only
    assert torch.equal(sorted_mesh(p), plain(p)) and torch.equal(sorted_mesh.unsigned(p), plain.unsigned(p))
    assert torch.equal(sorted_mesh.depth(p), plain.depth(p))
    assert torch.equal(hsdf.depth(p, T.float()), sorted_hand.depth(p, T.float()))
    torch.testing.assert_close(e_pho(sorted_mesh, p), e_pho(plain, p), atol=1e-6, rtol=0)  # summation order differs


@pytest.mark.skipif(not (torch.cuda.is_available() and wp.is_cuda_available()), reason="needs CUDA")
def test_cuda_matches_cpu(ellipsoid):
    v, f, cpu = ellipsoid
    gpu = MeshSDF(v, f, device="cuda:0")
    p = near_points(np.random.default_rng(20), v, f, 64).float()
    q = p.cuda().requires_grad_()
    d = gpu(q)
    d.sum().backward()
    assert d.device == q.device and q.grad.device == q.device
    torch.testing.assert_close(d.cpu(), cpu(p), atol=TOL, rtol=0)
    torch.testing.assert_close(e_pho(gpu, q[None]).cpu(), e_pho(cpu, p[None]), atol=64 * TOL, rtol=0)


@pytest.mark.skipif(not (torch.cuda.is_available() and wp.is_cuda_available()), reason="needs CUDA")
def test_one_warp_stream_a_torch_stream_stays_registered(ellipsoid):
    """The wrappers' Warp stream of torch's stream is made once and kept: a Warp wrapper of an outside stream
    unregisters it when destroyed (and a capture begun on it with it), so one made per launch broke CUDA graphs."""
    from dhagrasp_warp.warp_torch import warp_stream

    dev = torch.device("cuda:0")
    assert warp_stream(torch.device("cpu")) is None
    first = warp_stream(dev)
    assert warp_stream(dev) is first and first.cuda_stream == torch.cuda.current_stream(dev).cuda_stream
    side = torch.cuda.Stream(dev)
    with torch.cuda.stream(side):
        assert warp_stream(dev).cuda_stream == side.cuda_stream and warp_stream(dev) is not first
    v, f, _ = ellipsoid
    gpu = MeshSDF(v, f, device="cuda:0", check_finite=False)   # (the finite check reads a value back: no capture)
    q = near_points(np.random.default_rng(21), v, f, 64).float().cuda()
    ref = gpu(q).clone()
    graph = torch.cuda.CUDAGraph()
    side.wait_stream(torch.cuda.current_stream(dev))
    with torch.cuda.stream(side):   # torch's rule: a warm-up on a side stream before the capture
        gpu(q)
    torch.cuda.current_stream(dev).wait_stream(side)
    with torch.cuda.graph(graph):   # Warp's launches join torch's capture, and Warp's end of it finds its stream
        stream = warp_stream(dev)
        wp.capture_begin(wp.get_device("cuda:0"), stream=stream, external=True)
        try:
            out = gpu(q)
        finally:
            wp.capture_end(wp.get_device("cuda:0"), stream=stream)
    graph.replay()
    torch.cuda.synchronize()
    assert torch.equal(out, ref)


def _raises_before_launch(message, fn, *args):
    with pytest.raises(ValueError, match=message) as info:
        fn(*args)
    warp_dir = os.path.dirname(wp.__file__)
    assert not any(str(entry.path).startswith(warp_dir) for entry in info.traceback)


def test_bad_inputs_raise_value_error_before_launch(ellipsoid, hand):
    _, _, sdf = ellipsoid
    links, T, hsdf = hand
    p = torch.zeros(2, 4, 3)
    _raises_before_launch("points: expected shape", sdf, torch.zeros(4, 2))
    _raises_before_launch("points: expected float32 or float64", sdf, torch.zeros(4, 3, dtype=torch.int64))
    _raises_before_launch("points: expected a torch.Tensor", sdf, np.zeros((4, 3)))
    _raises_before_launch("points: contains NaN", sdf, torch.tensor([[0.0, float("nan"), 0.0]]))
    _raises_before_launch("directions: contains NaN or inf", sdf.ray_hits, p, torch.full_like(p, float("inf")))
    _raises_before_launch(r"points: expected shape \(\*, \*, 3\)", e_pho, sdf, torch.zeros(4, 3))
    _raises_before_launch(r"link_T: expected shape \(2, 3, 4, 4\)", hsdf.depth, p, T[:, :2])
    _raises_before_launch("link_T: expected float32", hsdf.depth, p, T.int())
    _raises_before_launch("link_T: contains NaN", hsdf.depth, p, torch.full_like(T, float("nan")))
    _raises_before_launch("points: contains NaN", e_phh, hsdf, torch.full_like(p, float("nan")), T)
    _raises_before_launch(r"a: expected shape \(B, N, 3\)", chamfer_distance, torch.zeros(2, 0, 3), p)
    _raises_before_launch("batch sizes", chamfer_distance, p, p[:1])
    box = trimesh.creation.box()
    _raises_before_launch("mesh: faces must have shape", MeshSDF, box.vertices, np.zeros((0, 3), dtype=int))
    _raises_before_launch(r"link_meshes\[0\]: vertices", HandSDF, [(np.zeros((0, 3)), box.faces)])


# --- dhagrasp_warp.terms: each term against a float64 reference ----------------------------------------------------

def test_terms_e_phh_both_and_scaled_object_depth(hand, ellipsoid):
    from types import SimpleNamespace

    from dhagrasp_warp.terms import e_phh_both, object_depth, object_sdf
    links, T, hsdf = hand
    rng = np.random.default_rng(40)
    pr, pl = (torch.tensor(rng.uniform(-0.05, 0.05, (2, 150, 3))) for _ in range(2))
    Tl = T.flip(0).contiguous()
    e, depth = e_phh_both(SimpleNamespace(right_sdf=hsdf, left_sdf=hsdf), T, Tl, pr, pl)
    d_lr = np.stack([reference_hand_depth(pl[b].numpy(), links, T[b].numpy()) for b in range(2)])
    d_rl = np.stack([reference_hand_depth(pr[b].numpy(), links, Tl[b].numpy()) for b in range(2)])
    assert (d_lr > 0).any() and (d_rl > 0).any()
    torch.testing.assert_close(e, torch.tensor(d_lr.sum(-1) + d_rl.sum(-1)), atol=300 * TOL, rtol=0)
    torch.testing.assert_close(depth, torch.tensor(np.maximum(d_lr.max(-1), d_rl.max(-1))), atol=TOL, rtol=0)
    v, f, sdf = ellipsoid
    scale = torch.tensor([0.5, 2.0], dtype=torch.float64)
    p = torch.stack([near_points(rng, v * s, f, 60) for s in scale.tolist()])
    ref = torch.tensor(np.stack([s * reference_sdf(x / s, v, f)[0] for x, s in zip(p.numpy(), scale.tolist())]))
    torch.testing.assert_close(object_sdf(sdf, p, scale), ref, atol=2 * TOL, rtol=0)
    torch.testing.assert_close(object_depth(sdf, p, scale), (-ref).clamp_min(0), atol=2 * TOL, rtol=0)


def test_terms_capped_e_dis_fingertip_gap_and_e_con(ellipsoid):
    from types import SimpleNamespace

    from dhagrasp_warp.terms import e_con, e_dis, fingertip_gap
    v, f, sdf = ellipsoid
    rng = np.random.default_rng(41)
    n = 40
    tips = torch.zeros(n, dtype=torch.bool)
    tips[::2] = True
    link = torch.arange(n) % 4                                         # fingertip points on links 0 and 2
    side = SimpleNamespace(fingertip_mask=tips, fingertip_index=torch.nonzero(tips)[:, 0], point_link=link)
    hands = SimpleNamespace(right=side, left=side)
    pr, pl = (torch.stack([near_points(rng, v, f, n) for _ in range(2)]) for _ in range(2))
    scale, cap = torch.ones(2, dtype=torch.float64), 5e-3
    out = np.stack([reference_sdf(x, v, f)[0] for x in torch.cat((pr[:, tips], pl[:, tips]), 1).numpy()]).clip(0)
    ref = np.where(out < cap, out, 0).sum(-1)
    assert (out > cap).any() and ((out > 0) & (out < cap)).any()
    torch.testing.assert_close(e_dis(hands, sdf, pr, pl, scale, cap), torch.tensor(ref), atol=n * TOL, rtol=0)
    gap = fingertip_gap(hands, sdf, pr, pl, scale)
    k = n // 2                                                         # right hand's tip points, then the left's
    per_link = [out[:, h * k:(h + 1) * k][:, link[tips].numpy() == li].min(-1) for h in range(2) for li in (0, 2)]
    torch.testing.assert_close(gap, torch.tensor(np.stack(per_link, -1)), atol=TOL, rtol=0)
    both = torch.stack((pr, pl), 1)
    dist = np.abs(np.stack([[reference_sdf(x, v, f)[0] for x in b] for b in both[:, :, tips].numpy()]))
    torch.testing.assert_close(e_con(sdf, both, side.fingertip_index), torch.tensor(dist.mean(-1).sum(-1)), atol=TOL, rtol=0)


def test_terms_e_d_brute_force():
    from dhagrasp_warp.contact import NUM_PARTS
    from dhagrasp_warp.terms import e_d
    rng = np.random.default_rng(42)
    B, Nh = 3, 30
    both = torch.tensor(rng.normal(size=(B, 2, Nh, 3)))
    hit = torch.tensor(rng.normal(size=(B, 2, NUM_PARTS, 3)))
    valid = torch.tensor(rng.random((B, 2, NUM_PARTS)) < 0.6)
    valid[0, 0] = False                                                # a hand without directions: 0
    part = torch.tensor(np.arange(Nh) % NUM_PARTS)
    ref = np.zeros(B)
    for b in range(B):
        for h in range(2):
            d = [np.linalg.norm(both[b, h, part == k].numpy() - hit[b, h, k].numpy(), axis=-1).min()
                 for k in range(NUM_PARTS) if valid[b, h, k]]
            ref[b] += np.mean(d) if d else 0.0
    torch.testing.assert_close(e_d(hit, valid, both, part), torch.tensor(ref), atol=1e-12, rtol=0)


def test_terms_seeding_terms_against_numpy(ellipsoid):
    from types import SimpleNamespace

    from dhagrasp_warp.terms import contact_distance, e_pen_spheres, force_closure, joint_violation, self_penetration
    rng = np.random.default_rng(43)
    x, n = rng.normal(size=(4, 5, 3)), rng.normal(size=(4, 5, 3))
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    G = [np.vstack([np.hstack([np.eye(3)] * 5),                         # grasp matrix: forces, then torques x_i x n_i
                    np.hstack([np.array([[0, -p[2], p[1]], [p[2], 0, -p[0]], [-p[1], p[0], 0]]) for p in xb])])
         for xb in x]
    ref = [np.sum((g @ nb.reshape(-1)) ** 2) for g, nb in zip(G, n)]
    torch.testing.assert_close(force_closure(torch.tensor(x), torch.tensor(n)), torch.tensor(ref), rtol=1e-12,
                               atol=1e-12)
    lo, hi = torch.tensor([-1.0, 0.0, 0.5]), torch.tensor([1.0, 0.2, 2.0])
    q = torch.tensor([[1.5, -0.1, 1.0], [0.0, 0.1, 0.0]])
    hand = SimpleNamespace(joint_lower=lo, joint_upper=hi)
    torch.testing.assert_close(joint_violation(hand, q), torch.tensor([0.6, 0.5]))
    c = rng.normal(scale=0.004, size=(2, 6, 3))
    r = rng.uniform(0.002, 0.008, 6)
    mask = np.triu(rng.random((6, 6)) < 0.7, 1).astype(float)
    ref = [sum(mask[i, j] * max(0.0, r[i] + r[j] - np.linalg.norm(cb[i] - cb[j])) for i in range(6) for j in range(6))
           for cb in c]
    s = SimpleNamespace(radius=torch.tensor(r), pair_mask=torch.tensor(mask))
    got = self_penetration(torch.tensor(c), s)
    assert (got > 0).all()
    torch.testing.assert_close(got, torch.tensor(ref), rtol=1e-10, atol=1e-12)
    v, f, sdf = ellipsoid
    y = torch.stack([near_points(rng, v, f, 50, min_dist=3e-3) for _ in range(2)])
    radius = torch.full((50,), 5e-3, dtype=torch.float64)
    ref = np.stack([np.maximum(5e-3 - reference_sdf(b, v, f)[0], 0).sum() for b in y.numpy()])
    assert (ref > 0).all()
    torch.testing.assert_close(e_pen_spheres(sdf, y, radius), torch.tensor(ref), atol=50 * TOL, rtol=0)
    closest = torch.tensor(rng.normal(size=(2, 7, 3)), requires_grad=True)
    p = torch.tensor(rng.normal(size=(2, 7, 3)), requires_grad=True)
    torch.testing.assert_close(contact_distance(p, closest), (p - closest).norm(dim=-1), atol=1e-9, rtol=0)
    assert torch.autograd.gradcheck(contact_distance, (p, closest))


def test_hand_depth_with_grid_bounds_is_bit_identical_to_without():
    """The link grids skip queries and shrink the closest-point search radius to |s_n| + r_n: depths and
    gradients the same bits as with no grid (every link in its box queried from its box's diagonal), on the
    ShadowHand's own links with points deep inside, near the surface and outside; the 2 mm grids of the CPU on
    every link, the 1 mm grids of CUDA (dual_hands.hand_grid_spacing) on the fingers' middle and distal links."""
    from dhagrasp_warp.hand import ShadowHand

    hand = ShadowHand("right")
    pose = hand.canonical_pose(3)
    pose[:, 9:] = 0.5 * (hand.joint_lower + hand.joint_upper)
    T = hand.link_transforms(pose).double()
    rng = np.random.default_rng(18)
    pts = hand.surface_points(pose).double()                              # (3, N, 3): on the surface, then moved
    p = (pts[:, rng.choice(pts.shape[1], 300)] + torch.tensor(rng.normal(0, 4e-3, (3, 300, 3)))).requires_grad_()
    fingers = [k for k, n in enumerate(hand.link_names) if n.endswith(("middle", "distal"))]
    for links, spacing in ((list(range(hand.n_links)), 2.0e-3), (fingers, 1.0e-3)):
        meshes = [hand.link_meshes[k] for k in links]
        out = []
        for sdf in (HandSDF(meshes, grid_spacing=spacing), HandSDF(meshes, grid_spacing=None)):
            Tg = T[:, links].clone().requires_grad_()
            d = sdf.depth(p, Tg)
            gp, gT = torch.autograd.grad(d.square().sum(), (p, Tg))
            out.append((d.detach(), gp, gT))
        assert (out[0][0] > 2e-3).sum() > 10 and ((out[0][0] > 0) & (out[0][0] < 5e-4)).sum() > 3
        for a, b in zip(*out):
            assert torch.equal(a, b)


def test_link_gradient_sums_are_the_same_bits_per_pair_and_per_link_and_match_float64(hand):
    """E_phh's backward sums each link's point gradients in point order, without atomics: one thread a pair (the
    CPU's launch) and one a (pair, link) (the GPU's) give the same bits; both match a float64 sum."""
    from dhagrasp_warp.kernels import hand_sdf

    links, T, hsdf = hand
    rng = np.random.default_rng(18)
    p = torch.tensor(rng.uniform(-0.05, 0.05, (T.shape[0], 300, 3)), dtype=torch.float32)
    Tf = T.float().contiguous()
    B, N = p.shape[:2]
    depth, link = torch.empty(B, N), torch.empty(B, N, dtype=torch.int32)
    grad_local = torch.empty_like(p)
    order = torch.arange(B * N, dtype=torch.int32)
    w = lambda x, dtype=None: wp.from_torch(x, dtype=dtype) if dtype else wp.from_torch(x)   # noqa: E731
    hand_sdf.hand_depth(hsdf.links, w(p, wp.vec3), w(order), w(Tf, wp.mat44), w(depth), w(link),
                        w(grad_local, wp.vec3))
    assert (link >= 0).sum() > 60 and len(set(link[link >= 0].tolist())) == Tf.shape[1]   # every link has points
    g = torch.tensor(rng.uniform(0.5, 2.0, (B, N)), dtype=torch.float32)
    out = {}
    for kernel, dim in ((hand_sdf.hand_depth_pair_gradient_kernel, B),
                        (hand_sdf.hand_depth_link_gradient_kernel, (B, Tf.shape[1]))):
        grad_T = torch.zeros_like(Tf)
        wp.launch(kernel, dim=dim, inputs=[w(p, wp.vec3), w(Tf, wp.mat44), w(link), w(grad_local, wp.vec3), w(g)],
                  outputs=[w(grad_T, wp.mat44)], device="cpu")
        out[kernel.key] = grad_T
    a, b = out.values()
    assert torch.equal(a, b) and a.abs().sum() > 0
    ref = np.zeros((B, Tf.shape[1], 4, 4))
    for bb, n in zip(*np.nonzero(link.numpy() >= 0)):
        l, Tn = int(link[bb, n]), Tf[bb, int(link[bb, n])].double().numpy()
        q = grad_local[bb, n].double().numpy() * float(g[bb, n])
        ref[bb, l, :3, :3] += np.outer(p[bb, n].double().numpy() - Tn[:3, 3], q)
        ref[bb, l, :3, 3] -= Tn[:3, :3] @ q
    np.testing.assert_allclose(a.double().numpy(), ref, atol=1e-5, rtol=1e-5)


def test_row_sum_kernel_adds_each_row_in_order():
    """kernels.reduce.row_sum (energies.row_sum's CUDA path, here on the CPU device): each row's values added in
    index order, the float32 sum a sequential loop gives, whatever the number of rows."""
    import warp as wp

    from dhagrasp_warp.kernels import reduce

    x = np.random.default_rng(0).standard_normal((7, 1000)).astype(np.float32)
    out = wp.zeros(7, dtype=float, device="cpu")
    reduce.row_sum(wp.array(x, dtype=float, device="cpu"), out)
    want = np.zeros(7, np.float32)
    for n in range(x.shape[1]):
        want += x[:, n]
    assert np.array_equal(out.numpy(), want)
    one = wp.zeros(1, dtype=float, device="cpu")
    reduce.row_sum(wp.array(x[3:4], dtype=float, device="cpu"), one)
    assert one.numpy()[0] == out.numpy()[3]
