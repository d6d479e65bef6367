"""Throughput of the Warp distance kernels against plain torch and against the CPU (not a test).

    python benchmarks/bench_kernels.py --device cuda            # 4096 proposals x 2048 points
    python benchmarks/bench_kernels.py --device cpu             # small sizes

Queries are ShadowHand surface points (``dhagrasp_warp.hand``) of random poses around a ~20k-face
noisy sphere (5 cm), and, for E_phh, also the 400 mirrored pairs of one demo object's seed grasps
(the hands close together, as in SymOpt). Every row is forward + backward (gradient w.r.t. the points, and for E_phh
also w.r.t. link_T). "torch" is a dense plain-torch implementation of the same function
(point-triangle distance, exact winding-number sign, autograd), timed on a subset of the queries
and chunked to bound memory; "cpu" is the Warp kernel on the CPU with ``--cpu-proposals``.
"""

import argparse
import math
import time

import numpy as np
import torch
import trimesh

from dhagrasp_warp.energies import HandSDF, MeshSDF, e_phh, e_pho
from dhagrasp_warp.hand import ShadowHand, mirror_pose


def noisy_sphere(subdivisions: int, seed: int):
    m = trimesh.creation.icosphere(subdivisions=subdivisions, radius=0.05)
    r = 1.0 + 0.02 * np.random.default_rng(seed).standard_normal(len(m.vertices))
    return m.vertices * r[:, None], np.asarray(m.faces)


def random_poses(hand: ShadowHand, batch: int, seed: int) -> torch.Tensor:
    """Palms 6-9 cm from the object centre, random orientations, joints uniform in their limits."""
    g = torch.Generator().manual_seed(seed)
    d = torch.randn(batch, 3, generator=g)
    t = d / d.norm(dim=1, keepdim=True) * (0.06 + 0.03 * torch.rand(batch, 1, generator=g))
    R, _ = torch.linalg.qr(torch.randn(batch, 3, 3, generator=g))
    u = torch.rand(batch, len(hand.joint_names), generator=g)
    theta = hand.joint_lower.cpu() + u * (hand.joint_upper.cpu() - hand.joint_lower.cpu())
    pose = torch.cat((t, R[:, :, 0], R[:, :, 1], theta), dim=1)
    return pose.to(hand.device, hand.dtype)


# ---------------------------------------------------------------- plain torch reference


def symopt_pairs(right: ShadowHand, left: ShadowHand, n: int):
    """Left points and right link transforms of the n x n SymOpt pairs of demo-bottle-000's shipped
    seeds (hands close together, as E_phh sees them in SymOpt)."""
    from dhagrasp_warp.demo import demo_objects
    from dhagrasp_warp.mirror import find_mirror_plane, surface_centroid
    from dhagrasp_warp.seed import load_demo_seeds

    obj = next(o for o in demo_objects() if o.code == "demo-bottle-000")
    seeds = load_demo_seeds()[obj.code]
    dev = right.joint_lower.device
    rp = torch.as_tensor(seeds["right_pose"][:n], device=dev)
    s = float(seeds["scale"][0])
    plane = find_mirror_plane(obj.sample_surface(2000, seed=0)[0], center=surface_centroid(obj.vertices, obj.faces))
    lp = mirror_pose(rp, torch.as_tensor(plane.normal, dtype=torch.float32, device=dev),
                     torch.as_tensor(plane.center * s, dtype=torch.float32, device=dev))
    i, j = (k.reshape(-1) for k in torch.meshgrid(torch.arange(len(rp)), torch.arange(len(rp)), indexing="ij"))
    with torch.no_grad():
        return left.surface_points(lp[j]).contiguous(), right.link_transforms(rp[i]).contiguous()


def triangle_data(tris: torch.Tensor):
    """Per-triangle constants of torch_sdf, computed once: corners, unit normals, edges, 1/|edge|^2."""
    corners = [tris[None, :, i] for i in range(3)]
    n = torch.linalg.cross(corners[1] - corners[0], corners[2] - corners[0])
    edges = [(corners[i], corners[(i + 1) % 3] - corners[i]) for i in range(3)]
    return corners, n / n.norm(dim=-1, keepdim=True), [(u, e, 1.0 / (e * e).sum(-1)) for u, e in edges]


def torch_sdf(p: torch.Tensor, tri) -> torch.Tensor:
    """Signed distance (M,) of points (M, 3) to the triangles of ``triangle_data``, dense, differentiable."""
    (a, b, c), n, edges = tri
    x = p[:, None]
    h = ((x - a) * n).sum(-1)
    q = x - h[..., None] * n
    inside = torch.ones(h.shape, dtype=torch.bool, device=p.device)
    for u, e, _ in edges:
        inside = inside & ((torch.linalg.cross(e.expand_as(q), q - u) * n).sum(-1) >= 0)
    d2 = torch.where(inside, h * h, torch.full_like(h, math.inf))
    for u, e, inv_len2 in edges:
        t = (((x - u) * e).sum(-1) * inv_len2).clamp(0, 1)
        d2 = torch.minimum(d2, (x - u - t[..., None] * e).square().sum(-1))
    ra, rb, rc = a - x, b - x, c - x
    la, lb, lc = ra.norm(dim=-1), rb.norm(dim=-1), rc.norm(dim=-1)
    num = (ra * torch.linalg.cross(rb, rc)).sum(-1)
    den = la * lb * lc + (ra * rb).sum(-1) * lc + (ra * rc).sum(-1) * lb + (rb * rc).sum(-1) * la
    winding = torch.atan2(num, den).sum(-1) / (2 * math.pi)
    dist = d2.amin(dim=1).clamp_min(1e-20).sqrt()
    return torch.where(winding > 0.5, -dist, dist)


def torch_sdf_with_grad(p: torch.Tensor, tri, pairs: int):
    """Forward + backward of torch_sdf in chunks of at most ``pairs`` point-triangle pairs."""
    for chunk in p.split(max(1, pairs // tri[1].shape[1])):
        torch_sdf(chunk.detach().requires_grad_(), tri).sum().backward()


def torch_e_phh_with_grad(points, link_T, links, pairs: int):
    """E_phh of (B, N, 3) left points in the right hand (link_T (B, L, 4, 4)), dense torch, with grads."""
    points = points.detach().requires_grad_()
    link_T = link_T.detach().requires_grad_()
    B, N, _ = points.shape
    for b in range(B):
        depth = torch.zeros(N, device=points.device)
        for l, tri in enumerate(links):
            R, t = link_T[b, l, :3, :3], link_T[b, l, :3, 3]
            local = (points[b] - t) @ R  # R^T (p - t), row-wise
            sd = torch.cat([torch_sdf(chunk, tri) for chunk in local.split(max(1, pairs // tri[1].shape[1]))])
            depth = torch.maximum(depth, (-sd).clamp_min(0))
        depth.sum().backward()


# ---------------------------------------------------------------- timing


def timed(fn, device: torch.device, repeat: int) -> float:
    """Median wall time (s) of fn() after one warm-up call."""
    def sync():
        if device.type == "cuda":
            torch.cuda.synchronize(device)

    fn()
    sync()
    times = []
    for _ in range(repeat):
        start = time.perf_counter()
        fn()
        sync()
        times.append(time.perf_counter() - start)
    return float(np.median(times))


def warp_sdf_step(sdf, points):
    p = points.detach().requires_grad_()
    sdf(p).sum().backward()


def warp_e_pho_step(sdf, points):
    p = points.detach().requires_grad_()
    e_pho(sdf, p).sum().backward()


def warp_e_phh_step(hsdf, points, link_T):
    p, T = points.detach().requires_grad_(), link_T.detach().requires_grad_()
    e_phh(hsdf, p, T).sum().backward()


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    parser.add_argument("--proposals", type=int, help="batch of hand poses (default 4096 on cuda, 8 on cpu)")
    parser.add_argument("--points", type=int, default=2048, help="surface points per hand")
    parser.add_argument("--subdivisions", type=int, default=5, help="icosphere level: 5 gives 20480 faces")
    parser.add_argument("--torch-points", type=int, help="queries timed with plain torch (default 8192 / 128)")
    parser.add_argument("--cpu-proposals", type=int, default=8, help="proposals timed with Warp on the CPU")
    parser.add_argument("--pairs", type=int, default=1 << 21, help="point-triangle pairs per torch chunk")
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    device = torch.device(args.device)
    cuda = device.type == "cuda"
    B = args.proposals or (4096 if cuda else 8)
    Nt = args.torch_points or (8192 if cuda else 128)

    v, f = noisy_sphere(args.subdivisions, args.seed)
    right = ShadowHand("right", device=device, n_surface_points=args.points, seed=args.seed)
    left = ShadowHand("left", device=device, n_surface_points=args.points, seed=args.seed)
    pose_r = random_poses(right, B, args.seed)
    pose_l = mirror_pose(pose_r, torch.tensor([1.0, 0.0, 0.0], device=device))
    with torch.no_grad():
        points = right.surface_points(pose_r).contiguous()
        left_points = left.surface_points(pose_l).contiguous()
        link_T = right.link_transforms(pose_r).contiguous()
    N = points.shape[1]

    def tri(vertices, faces):
        return triangle_data(torch.tensor(vertices[faces], dtype=torch.float32, device=device))

    object_tri, link_tris = tri(v, f), [tri(lv, lf) for lv, lf in right.link_meshes]
    print(f"device {device}, {B} proposals x {N} points, object {len(f)} faces, hand {right.n_links} links "
          f"({sum(len(lf) for _, lf in right.link_meshes)} faces)")

    sdf = MeshSDF(v, f, device=device)
    unsorted = MeshSDF(v, f, device=device, sort_points=False)
    hsdf = HandSDF(right.link_meshes, device=device)
    hsdf_sorted = HandSDF(right.link_meshes, device=device, sort_points=True)
    hsdf_no_grid = HandSDF(right.link_meshes, device=device, grid_spacing=None)
    pair_points, pair_T = symopt_pairs(right, left, 20)
    bt, nt = max(1, Nt // N), min(Nt, N)  # whole proposals, or the first points of one
    # name: (device, queries, step, kind); kind pairs each Warp row with its torch and cpu rows
    cases = {
        "signed distance + grad": (device, B * N, lambda: warp_sdf_step(sdf, points), "sdf"),
        "  same, unsorted queries": (device, B * N, lambda: warp_sdf_step(unsorted, points), "sdf"),
        "E_pho + grad": (device, B * N, lambda: warp_e_pho_step(sdf, points), "sdf"),
        "E_phh + grad (points, link_T)": (device, B * N, lambda: warp_e_phh_step(hsdf, left_points, link_T), "phh"),
        "  same, Morton-sorted queries": (device, B * N, lambda: warp_e_phh_step(hsdf_sorted, left_points, link_T),
                                          "phh"),
        "  same, no distance grids": (device, B * N, lambda: warp_e_phh_step(hsdf_no_grid, left_points, link_T),
                                      "phh"),
        "E_phh, 400 SymOpt pairs": (device, pair_points.shape[0] * N,
                                    lambda: warp_e_phh_step(hsdf, pair_points, pair_T), "pairs"),
        "  same, no distance grids ": (device, pair_points.shape[0] * N,
                                       lambda: warp_e_phh_step(hsdf_no_grid, pair_points, pair_T), "pairs"),
        "torch signed distance + grad": (device, bt * nt, lambda: torch_sdf_with_grad(
            points[:bt, :nt].reshape(-1, 3), object_tri, args.pairs), "torch sdf"),
        "torch E_phh + grad": (device, bt * nt, lambda: torch_e_phh_with_grad(
            left_points[:bt, :nt], link_T[:bt], link_tris, args.pairs), "torch phh"),
    }
    if cuda:
        cpu, Bc = torch.device("cpu"), args.cpu_proposals
        sdf_cpu, hsdf_cpu = MeshSDF(v, f, device=cpu), HandSDF(right.link_meshes, device=cpu)
        pc, lc, Tc = points[:Bc].cpu(), left_points[:Bc].cpu(), link_T[:Bc].cpu()
        cases["cpu signed distance + grad"] = (cpu, Bc * N, lambda: warp_sdf_step(sdf_cpu, pc), "cpu sdf")
        cases["cpu E_phh + grad"] = (cpu, Bc * N, lambda: warp_e_phh_step(hsdf_cpu, lc, Tc), "cpu phh")

    rates, rows = {}, []
    for name, (dev, queries, step, kind) in cases.items():
        seconds = timed(step, dev, args.repeat)
        rates.setdefault(kind, queries / seconds)
        rows.append((name, dev, queries, seconds, kind))

    print(f"\n{'':32s} {'device':8s} {'queries':>10s} {'time ms':>10s} {'queries/s':>11s} {'x torch':>8s} "
          f"{'x cpu':>7s}")
    for name, dev, queries, seconds, kind in rows:
        qps = queries / seconds
        ratio = {ref: qps / rates.get(f"{ref} {kind}", math.nan) for ref in ("torch", "cpu")}
        print(f"{name:32s} {str(dev):8s} {queries:10d} {1e3 * seconds:10.2f} {qps:11.3e} {ratio['torch']:8.1f} "
              f"{ratio['cpu']:7.1f}")
    print(f"\nWarp signed distance + grad: {rates['sdf'] / 1e9:.3f} G queries/s on {device}")


if __name__ == "__main__":
    main()
