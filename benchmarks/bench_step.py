"""SymOpt's optimisation step on real pairs: E (Eq. 1-3 and the capped E_dis) and its gradient, as the
stream evaluates it (one batch of pairs of several objects, a MeshSDFSet), with the box tests before the
object's mesh queries (the default) and without them (``MeshSDF(cull=False)``, every point queried), in one
process. The pairs are SymOpt's own (sources filtered, mirrored, paired and scored by ``prepare_object`` /
``score_works``), at their starting poses and after ``--warm-steps`` Adam steps of the stream. Not a test:

    python benchmarks/bench_step.py --device cuda --pairs 4096
    python benchmarks/bench_step.py --device cpu                   # 64 pairs, the demo objects' variant 000
    python benchmarks/bench_step.py --dexgraspnet DATASET MESHDATA  # a DexGraspNet folder's objects instead
    python benchmarks/bench_step.py --device cuda --sync-check      # where a step waits for the GPU (torch's syncs)
    python benchmarks/bench_step.py --device cuda --profile         # a step's GPU time against its wall time
    python benchmarks/bench_step.py --device cuda --graph           # the step as one captured CUDA graph
    python benchmarks/bench_step.py --object-grids 32,64,128        # the step by the objects' grid size (the first: baseline)

Prints ms a step, object-mesh queries a step with the box tests (the share of points that reach a mesh
query), the ratio, and whether E and its gradient are bit-identical between the two.
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace

import numpy as np
import torch

from dhagrasp_warp.dual_hands import DualHands, hand_grid_spacing
from dhagrasp_warp.energies import MeshSDF, MeshSDFSet
from dhagrasp_warp.pose import LEFT, RIGHT
from dhagrasp_warp.symopt import SymOptConfig
from dhagrasp_warp.symopt.core import PairEnergy, prepare_object, score_works
from dhagrasp_warp.terms import e_phh_both, object_depth
from dhagrasp_warp.warp_torch import warp_stream

GRAPH_PARTS = ("step", "order", "phh", "pho")


def sources(a) -> list:
    from dhagrasp_warp.hand import ShadowHand
    from dhagrasp_warp.symopt import demo_sources, dexgraspnet_sources

    if a.dexgraspnet:
        return dexgraspnet_sources(*a.dexgraspnet, True, ShadowHand("right"))[:a.objects]
    return [s for s in demo_sources() if s.code.endswith("-000")][:a.objects]


def prepared(a, hands: DualHands, cfg: SymOptConfig) -> list:
    """The sources' objects prepared and their pairs scored, as SymOpt does before its first step (objects
    without pairs left out)."""
    works = []
    for src in sources(a):
        obj, pose, scale = src.load()
        works.append(prepare_object(obj, pose, scale, hands, cfg, a.device, score=False))
    score_works(works, cfg)
    return [w for w in works if w.pairs.shape[1]]


def batch(works, n: int, device: str):
    """The first pairs of each object, round robin (as the stream interleaves them), up to ``n``."""
    per = [w.pairs.shape[1] for w in works]
    take = [min(k, -(-n // len(works))) for k in per]
    rp, lp, sc, obj = [], [], [], []
    for k, (w, t) in enumerate(zip(works, take)):
        i, j = w.pairs[:, :t]
        rp.append(w.rp[i]), lp.append(w.lp[j]), obj.append(torch.full((t,), k))
        sc.append(torch.as_tensor(w.scale[i], dtype=torch.float32))
    cat = lambda xs: torch.cat(xs)[:n].to(device)  # noqa: E731
    order = torch.argsort(cat(obj), stable=True)    # rows grouped by object, as the stream queries them
    return cat(rp)[order], cat(lp)[order], cat(sc)[order], cat(obj)[order]


def step(energy: PairEnergy, x: torch.Tensor, scale, obj):
    r, l = x[:, RIGHT].clone().requires_grad_(True), x[:, LEFT].clone().requires_grad_(True)
    e = energy.terms(r, l, scale, obj)[0]
    e.sum().backward()
    return e.detach(), torch.cat((r.grad, l.grad), 1)


def warmed(energy: PairEnergy, x: torch.Tensor, scale, obj, steps: int, lr: float) -> torch.Tensor:
    """The poses ``x`` after ``steps`` Adam steps on E with the library's step size (the batch mid-run)."""
    x = x.clone().requires_grad_(True)
    opt = torch.optim.Adam([x], lr=lr)
    for _ in range(steps):
        opt.zero_grad()
        energy.terms(x[:, RIGHT], x[:, LEFT], scale, obj)[0].sum().backward()
        opt.step()
    return x.detach()


def graph_part(part: str, energy: PairEnergy, x: torch.Tensor, scale, obj):
    """The function ``--graph-part`` captures: the whole step, or one piece of its forward pass on the batch's
    posed hand points (``order``: the Morton order of E_phh's points, Warp's key kernel and radix sort; ``phh``:
    E_phh both ways; ``pho``: the hand points' depths in their objects), to find the piece that stops a capture."""
    if part == "step":
        return lambda: step(energy, x, scale, obj)
    import warp as wp

    from dhagrasp_warp.kernels import morton

    hands = energy.hands
    with torch.no_grad():
        Tr, Tl = hands.right.link_transforms(x[:, RIGHT]), hands.left.link_transforms(x[:, LEFT])
        pr, pl = hands.posed_points(Tr, Tl)
    if part == "phh":
        return lambda: e_phh_both(hands, Tr, Tl, pr, pl)
    if part == "pho":
        return lambda: (object_depth(energy.sdf, torch.cat((pr, pl), 1), scale, obj),)
    flat = pl.reshape(-1, 3).contiguous()
    keys = torch.empty(2 * len(flat), dtype=torch.int64, device=flat.device)
    order = torch.empty(2 * len(flat), dtype=torch.int32, device=flat.device)
    bounds = torch.stack((flat.amin(0), flat.amax(0)))

    def run():
        stream = warp_stream(flat.device)
        morton.spatial_order(wp.from_torch(flat, dtype=wp.vec3), wp.from_torch(bounds, dtype=wp.vec3), pl.shape[1],
                             wp.from_torch(keys), wp.from_torch(order), stream=stream)
        return (order[:len(flat)].float(),)
    return run


def timed(fn, device: str, repeat: int) -> float:
    sync = torch.cuda.synchronize if device.startswith("cuda") else (lambda: None)
    fn()
    sync()
    t0 = time.perf_counter()
    for _ in range(repeat):
        fn()
    sync()
    return (time.perf_counter() - t0) / repeat


def sync_sites(fn) -> dict:
    """{source line in this project: count} of the synchronizing CUDA calls torch sees while ``fn()`` runs
    (``torch.cuda.set_sync_debug_mode``; Warp's own copies to the host are not seen)."""
    import traceback
    import warnings

    sites: dict = {}

    def show(message, category, filename, lineno, file=None, line=None):
        ours = [f for f in traceback.extract_stack()[:-1] if "dhagrasp_warp" in f.filename or "kernels" in f.filename]
        key = f"{ours[-1].filename.split('site-packages/')[-1]}:{ours[-1].lineno} {ours[-1].line}" if ours else filename
        sites[key] = sites.get(key, 0) + 1

    torch.cuda.set_sync_debug_mode("warn")
    old = warnings.showwarning
    warnings.showwarning = show
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("always")
            warnings.showwarning = show
            fn()
    finally:
        warnings.showwarning = old
        torch.cuda.set_sync_debug_mode("default")
    return sites


def profile_steps(fn, n: int) -> None:
    """Print the wall time of ``n`` calls of ``fn`` against the GPU's kernel time in them (torch.profiler: torch's
    and Warp's kernels alike) and the ops of most GPU and most CPU time."""
    from torch.profiler import ProfilerActivity, profile

    fn()
    torch.cuda.synchronize()
    with profile(activities=[ProfilerActivity.CPU, ProfilerActivity.CUDA]) as prof:
        t0 = time.perf_counter()
        for _ in range(n):
            fn()
        torch.cuda.synchronize()
        wall = time.perf_counter() - t0
    events = prof.key_averages()
    gpu = sum(e.self_device_time_total for e in events) / 1e6
    kernels = sum(e.count for e in events if e.self_device_time_total > 0)
    print(f"{n} steps: wall {1e3 * wall / n:.1f} ms a step, GPU kernels {1e3 * gpu / n:.1f} ms a step "
          f"({100 * gpu / wall:.0f} % busy), {kernels / n:.0f} kernel launches a step (profiler overhead included)")
    print(events.table(sort_by="self_device_time_total", row_limit=15))
    print(events.table(sort_by="self_cpu_time_total", row_limit=15))


def graph_step(fn, device: str, repeat: int) -> None:
    """``fn()`` (a step: E and its gradient) captured as one CUDA graph (torch.cuda.graph, with Warp told of the
    capture so that its launches on torch's stream join it) against the eager step: ms a step each, and the largest
    difference between the replay's outputs and an eager step's (atomic sums may round otherwise). A step whose
    capture fails (a host sync or an allocation that cannot be captured) prints why."""
    import warp as wp

    eager = timed(fn, device, repeat)
    ref = [r.clone() for r in fn()]
    side = torch.cuda.Stream()
    side.wait_stream(torch.cuda.current_stream())
    with torch.cuda.stream(side):   # torch's rule: warm-up iterations on a side stream before the capture
        for _ in range(3):
            fn()
    torch.cuda.current_stream().wait_stream(side)
    graph, wdev = torch.cuda.CUDAGraph(), wp.get_device(device)
    try:
        with torch.cuda.graph(graph):
            stream = warp_stream(torch.device(device))
            wp.capture_begin(wdev, stream=stream, external=True)
            try:   # Warp's own allocations on the capturing stream too (else: not permitted while it captures)
                with wp.ScopedStream(stream, sync_enter=False):
                    out = fn()
            finally:
                wp.capture_end(wdev, stream=stream)
    except Exception as e:   # a benchmark: say what stopped the capture
        print(f"the step could not be captured as a CUDA graph: {type(e).__name__}: {e}")
        return
    replay = timed(graph.replay, device, repeat)
    graph.replay()
    torch.cuda.synchronize()
    diff = max(float((a - b).abs().max()) for a, b in zip(ref, out))
    print(f"eager {1e3 * eager:.2f} ms a step, one CUDA graph {1e3 * replay:.2f} ms ({eager / replay:.2f}x); "
          f"largest difference of E and dE/dpose from an eager step {diff:.3g}")


def queried(sdf: MeshSDFSet, points: torch.Tensor, scale, obj, cap: float) -> tuple[int, int]:
    """(points in their object's box, points within the cap of it) of the hand points: the queries of
    E_pho's depth and of E_dis' capped distance with the box tests."""
    lo = torch.stack([torch.as_tensor(s.tri.lower) for s in sdf.sdfs]).to(points)[obj][:, None]
    hi = torch.stack([torch.as_tensor(s.tri.upper) for s in sdf.sdfs]).to(points)[obj][:, None]
    q = points / scale[:, None, None]
    gap = torch.maximum(torch.maximum(lo - q, q - hi), torch.zeros_like(q)).norm(dim=-1)
    return int((gap == 0).sum()), int((gap <= cap / scale[:, None]).sum())


def object_grids(a, name: str, hands, cfg, works, x, scale, obj, repeat: int) -> None:
    """The step with the objects' distance grids of each of ``a.object_grids`` nodes along their longest side
    (the first: the baseline), at the start poses and after ``--warm-steps``: ms a step, the grids' build s, the
    ratio to the baseline and whether E and its gradient equal the baseline's bit for bit."""
    from dhagrasp_warp.symopt.core import object_grid_nodes   # (here: the script also runs on earlier versions)

    print(f"SymOpt step on {name}: {len(x)} pairs of {len(works)} objects, by the objects' grid (SymOpt's on "
          f"{a.device}: {object_grid_nodes(a.device)} nodes)")
    energies = {}
    for nodes in a.object_grids:
        t0 = time.perf_counter()
        sdfs = [MeshSDF(w.obj.vertices, w.obj.faces, a.device, check_finite=False, grid_nodes=nodes) for w in works]
        energies[nodes] = (PairEnergy(hands, MeshSDFSet(sdfs, check_finite=False), cfg), time.perf_counter() - t0)
    base = a.object_grids[0]
    print(f"{'poses':22} {'grid nodes':>10} {'build s':>8} {'ms a step':>10} {'ratio':>6} {'same':>5}")
    for label in ("start", f"after {a.warm_steps} steps"):
        if label != "start":
            x = warmed(energies[base][0], x, scale, obj, a.warm_steps, cfg.lr)
        ref = step(energies[base][0], x, scale, obj)
        t = {n: timed(lambda: step(e, x, scale, obj), a.device, repeat) for n, (e, _) in energies.items()}
        for n, (e, build) in energies.items():
            got = step(e, x, scale, obj)
            same = torch.equal(got[0], ref[0]) and torch.equal(got[1], ref[1])
            print(f"{label:22} {n:10d} {build:8.2f} {1e3 * t[n]:10.2f} {t[base] / t[n]:6.2f} {str(same):>5}")


def node_counts(text: str) -> list[int]:
    counts = [int(v) for v in text.split(",")]
    if not counts or min(counts) < 2:
        raise argparse.ArgumentTypeError(f"expected node counts >= 2 separated by commas, got {text!r}")
    return counts


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    p.add_argument("--objects", type=int, default=9, help="objects in the batch (default: %(default)s)")
    p.add_argument("--pairs", type=int, help="pairs in the batch (default: 4096 on cuda, 64 on the cpu)")
    p.add_argument("--dexgraspnet", nargs=2, metavar=("GRASPS", "MESHES"))
    p.add_argument("--warm-steps", type=int, default=20, help="stream steps before the second timing")
    p.add_argument("--repeat", type=int, help="timed steps (default: 20 on cuda, 3 on the cpu)")
    p.add_argument("--threads", type=int, default=1, help="torch threads on the cpu (default: %(default)s)")
    p.add_argument("--hand-grid", type=float,
                   help="step (m) of the hand links' distance grids (default: the device's, dual_hands.hand_grid_spacing; "
                        "the same results for any)")
    p.add_argument("--sync-check", action="store_true", help="cuda: list where 3 steps wait for the GPU, then stop")
    p.add_argument("--profile", action="store_true",
                   help="cuda: 5 steps under torch.profiler (GPU busy time against wall time, top kernels) at the start "
                        "poses and after --warm-steps, then stop")
    p.add_argument("--graph-part", choices=GRAPH_PARTS, default="step",
                   help="with --graph: capture only this piece (default: %(default)s, the whole step; run each in its "
                        "own process: a failed capture can leave the device unusable)")
    p.add_argument("--graph", action="store_true",
                   help="cuda: the step captured as one CUDA graph against the eager step (how much of a step is "
                        "launch latency), then stop")
    p.add_argument("--object-grids", type=node_counts, metavar="N,N,...",
                   help="the step with the objects' distance grids of these node counts along the longest side (the "
                        "first the baseline; SymOpt's: core.object_grid_nodes of the device), then stop")
    a = p.parse_args()
    torch.set_num_threads(a.threads)
    cuda = a.device.startswith("cuda")
    n, repeat = a.pairs or (4096 if cuda else 64), a.repeat or (20 if cuda else 3)
    cfg = SymOptConfig()
    a.hand_grid = a.hand_grid or hand_grid_spacing(a.device)
    hands = DualHands.build(cfg.hand_points, a.device, cfg.seed, grid_spacing=a.hand_grid)
    t0 = time.perf_counter()
    _ = hands.right_sdf, hands.left_sdf   # built on first use: here, to time them
    hand_build = time.perf_counter() - t0
    works = prepared(a, hands, cfg)
    rp, lp, scale, obj = batch(works, n, a.device)
    culled = PairEnergy(hands, MeshSDFSet([w.energy.sdf for w in works], check_finite=False), cfg)
    plain = PairEnergy(hands, MeshSDFSet([MeshSDF(w.obj.vertices, w.obj.faces, a.device, check_finite=False,
                                                  cull=False) for w in works], check_finite=False), cfg)
    x = torch.cat((rp, lp), 1)
    name = torch.cuda.get_device_name() if cuda else "cpu"
    if a.sync_check:
        if not cuda:
            p.error("--sync-check needs --device cuda")
        step(culled, x, scale, obj)
        sites = sync_sites(lambda: [step(culled, x, scale, obj) for _ in range(3)])
        print(f"synchronizing calls in 3 steps on {name}: {sum(sites.values())}")
        for key, n in sorted(sites.items(), key=lambda kv: -kv[1]):
            print(f"{n:5d}  {key}")
        return
    if a.graph:
        if not cuda:
            p.error("--graph needs --device cuda")
        print(f"SymOpt step on {name}: {len(x)} pairs of {len(works)} objects, start poses, captured: {a.graph_part}")
        graph_step(graph_part(a.graph_part, culled, x, scale, obj), a.device, repeat)
        return
    if a.object_grids:
        object_grids(a, name, hands, cfg, works, x, scale, obj, repeat)
        return
    if a.profile:   # at the start poses, then mid-run (most of a run's steps are of poses like these)
        if not cuda:
            p.error("--profile needs --device cuda")
        for label in ("start", f"after {a.warm_steps} steps"):
            if label != "start":
                x = warmed(culled, x, scale, obj, a.warm_steps, cfg.lr)
            print(f"SymOpt step on {name}: {len(x)} pairs of {len(works)} objects, {label} poses")
            profile_steps(lambda: step(culled, x, scale, obj), 5)
        return
    print(f"SymOpt step on {name}: {len(x)} pairs of {len(works)} objects, {cfg.hand_points} points a hand, "
          f"hand grids of {1e3 * a.hand_grid:g} mm (both hands' SDFs built in {hand_build:.2f} s)")
    print(f"{'poses':22} {'culled ms':>10} {'all ms':>9} {'ratio':>6} {'in box %':>9} {'in cap %':>9} {'same':>5}")
    for label in ("start", f"after {a.warm_steps} steps"):
        if label != "start":
            x = warmed(culled, x, scale, obj, a.warm_steps, cfg.lr)
        t_cull = timed(lambda: step(culled, x, scale, obj), a.device, repeat)
        t_all = timed(lambda: step(plain, x, scale, obj), a.device, repeat)
        (ea, ga), (eb, gb) = step(culled, x, scale, obj), step(plain, x, scale, obj)
        with torch.no_grad():
            pts = torch.cat((hands.right.surface_points(x[:, RIGHT]), hands.left.surface_points(x[:, LEFT])), 1)
            in_box, in_cap = queried(culled.sdf, pts, scale, obj, cfg.contact_cap)
        total = pts.shape[0] * pts.shape[1]
        same = torch.equal(ea, eb) and torch.equal(ga, gb)
        print(f"{label:22} {1e3 * t_cull:10.2f} {1e3 * t_all:9.2f} {t_all / t_cull:6.2f} "
              f"{100 * in_box / total:9.1f} {100 * in_cap / total:9.1f} {str(same):>5}")


if __name__ == "__main__":
    main()
