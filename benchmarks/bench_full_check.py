"""Cost of the full-geometry acceptance test (dhagrasp_warp/kernels/full_check.py), with and without pruning by the pair's
deepest point so far (``FullGeometryCheck(prune=...)``, the baseline in the same process).

python benchmarks/bench_full_check.py [--pairs 16] [--device cpu] [--dataset DIR [--object CODE]]
python benchmarks/bench_full_check.py --object-grids 64,128,256 [...]
python benchmarks/bench_full_check.py --stop-above 1.5 [...]

With --object-grids: the pruned check with the object's distance grid at each step (its box diagonal / each
number; the first is the baseline), build seconds and seconds per pair of each, and whether their depths are
bit-identical to the baseline's (the grid only skips queries, so they should be).
With --stop-above MM: every depth exact (the baseline) against stopping a pair at MM millimetres (SymOpt's check
stops at its threshold), and whether the depths up to MM and the verdicts depth <= MM are the same.

Without --dataset: the demo bottle's mirrored start poses (deep pairs, as SymOpt's first check sees many).
With --dataset: a SymOpt dataset's stored pairs of one object (kept pairs: all within the threshold).
Prints the dense point counts, seconds per pair and points checked per second of both ways, their ratio,
and whether the depths are bit-identical (they are on the CPU; on a GPU the atomic maxima are exact too).
"""

import argparse
import time

import numpy as np
import torch

from dhagrasp_warp.dual_hands import DualHands
from dhagrasp_warp.energies import OBJECT_GRID_DIVISIONS
from dhagrasp_warp.hand import mirror_pose
from dhagrasp_warp.mirror import find_mirror_plane, surface_centroid
from dhagrasp_warp.store import Dataset
from dhagrasp_warp.symopt import core
from dhagrasp_warp.symopt.run import demo_sources


def demo_pairs(n: int):
    """The demo bottle and n pairs of its k shipped seeds: pair i is right seed i % k with the mirror of seed
    (k - 1 - i % k + i // k) % k (all k * k pairs once before any repeats)."""
    obj, right_pose, scale = demo_sources(["demo-bottle-000"])[0].load()
    surface, _, _ = obj.sample_surface(2000, seed=0)
    plane = find_mirror_plane(surface, center=surface_centroid(obj.vertices, obj.faces))
    k, i = len(right_pose), np.arange(n)
    r, left = i % k, (k - 1 - i % k + i // k) % k
    rp = torch.as_tensor(right_pose[r], dtype=torch.float32)
    lp = mirror_pose(torch.as_tensor(right_pose[left], dtype=torch.float32),
                     torch.as_tensor(plane.normal, dtype=torch.float32),
                     torch.as_tensor(plane.center * scale[0], dtype=torch.float32))
    return obj, rp.numpy(), lp.numpy(), np.asarray(scale[r], np.float32)


def dataset_pairs(folder: str, code: str | None, n: int):
    """One object of a SymOpt dataset and its first n stored pairs."""
    data = Dataset(folder)
    code = code or next(c for c in data.codes if data.entry(c).get("kept", 0) > 0)
    g = data.grasps(code, ("right_pose", "left_pose", "scale"))
    return data.load_object(code), g["right_pose"][:n], g["left_pose"][:n], g["scale"][:n].astype(np.float32)


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--pairs", type=int, default=16, help="pairs checked (default: 16)")
    p.add_argument("--device", default="cpu", help="cpu or cuda (default: cpu)")
    p.add_argument("--dataset", help="a SymOpt dataset folder: check its stored pairs instead of the demo's")
    p.add_argument("--object", help="the dataset's object (default: its first with kept pairs)")
    p.add_argument("--rounds", type=int, default=2, help="timed rounds of each way, alternating (default: 2)")
    p.add_argument("--object-grids", help="comma-separated divisions of the object's box diagonal: compare the "
                                          "object's distance grid at these steps instead of pruning on and off")
    p.add_argument("--stop-above", type=float, metavar="MM",
                   help="compare exact depths with stopping each pair at MM millimetres instead")
    args = p.parse_args()
    torch.set_num_threads(1)
    obj, rp, lp, scale = (dataset_pairs(args.dataset, args.object, args.pairs) if args.dataset
                          else demo_pairs(args.pairs))
    hands = DualHands.build(1024, args.device)
    if args.object_grids:
        return compare_grids(hands, obj, rp, lp, scale, [int(d) for d in args.object_grids.split(",")], args)
    t = time.perf_counter()
    check = core.full_geometry_check(hands, obj, float(scale.max()))
    build = time.perf_counter() - t
    points = sum(2 * k for k in check.n_hand_points) + 2 * check.n_object_points
    print(f"{len(scale)} pairs; hand points {check.n_hand_points}, object points {check.n_object_points}, "
          f"build {build:.1f} s")
    if args.stop_above:
        stop = args.stop_above * 1e-3
        ways = {"every depth exact (baseline)": (check, {"stop_above": None}),
                f"stopped above {args.stop_above:g} mm": (check, {"stop_above": stop})}
        depths, dt = timed(ways, hands, rp, lp, scale, args)
        exact, got = depths.values()
        same = all(np.array_equal(exact[k] <= stop, got[k] <= stop)
                   and np.array_equal(exact[k][exact[k] <= stop], got[k][exact[k] <= stop]) for k in exact)
        report(dt, points)
        passing = np.logical_and.reduce([v <= stop for v in exact.values()])
        print(f"ratio {list(dt.values())[0] / list(dt.values())[1]:.2f}x; pairs passing {int(passing.sum())} of "
              f"{len(scale)}; "
              f"verdicts and depths up to {args.stop_above:g} mm the same: {same}")
        return
    ways = {"every point queried (baseline)": (check, {"prune": False}),
            "pruned by the pair's deepest": (check, {"prune": True})}
    depths, dt = timed(ways, hands, rp, lp, scale, args)
    report(dt, points)
    base, pruned = depths.values()
    same = all(np.array_equal(pruned[k], base[k]) for k in pruned)
    print(f"ratio {list(dt.values())[0] / list(dt.values())[1]:.2f}x; depths bit-identical: {same}; "
          f"deepest (mm) ho {1e3 * pruned['depth_ho_full'].max():.2f}, "
          f"hh {1e3 * pruned['depth_hh_full'].max():.2f}, oh {1e3 * pruned['depth_oh_full'].max():.2f}")


def timed(ways: dict, hands, rp, lp, scale, args) -> tuple[dict, dict]:
    """Each way {label: (check, attributes set on it first)} run once to warm up, then ``args.rounds`` times in
    turn: (depths, best seconds per pair) by label."""
    def run(label, pairs):
        check, attrs = ways[label]
        for key, value in attrs.items():
            setattr(check, key, value)
        return core.full_depths(check, hands, rp[pairs], lp[pairs], scale[pairs])

    for label in ways:   # compile / warm up
        run(label, slice(0, 1))
    depths, times = {}, {label: [] for label in ways}
    for _ in range(args.rounds):
        for label in ways:
            if args.device != "cpu":
                torch.cuda.synchronize()
            t = time.perf_counter()
            depths[label] = run(label, slice(None))
            times[label].append((time.perf_counter() - t) / len(scale))
    return depths, {label: min(t) for label, t in times.items()}


def report(dt: dict, points: int) -> None:
    for label, t in dt.items():
        print(f"{label}: {t * 1e3:.1f} ms per pair, {points / t / 1e6:.2f} M points/s")


def compare_grids(hands, obj, rp, lp, scale, divisions, args):
    """The pruned check with the object's grid at each of ``divisions``, the first as the baseline."""
    diag = float(np.linalg.norm(obj.vertices.max(0) - obj.vertices.min(0)))
    ways = {}
    for d in divisions:
        t = time.perf_counter()
        ways[d] = (core.full_geometry_check(hands, obj, float(scale.max()), object_grid=diag / d), {})
        print(f"grid diag/{d}{' (default)' if d == OBJECT_GRID_DIVISIONS else ''}: "
              f"build {time.perf_counter() - t:.2f} s")
    depths, dt = timed(ways, hands, rp, lp, scale, args)
    base = divisions[0]
    for d in divisions:
        same = all(np.array_equal(depths[d][k], depths[base][k]) for k in depths[base])
        print(f"grid diag/{d}: {dt[d] * 1e3:.1f} ms per pair, {dt[base] / dt[d]:.2f}x "
              f"diag/{base}; depths bit-identical to diag/{base}: {same}")


if __name__ == "__main__":
    main()
