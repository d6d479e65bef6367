"""Cost of the full-geometry acceptance test (dhagrasp_warp/kernels/full_check.py), with and without pruning by the pair's
deepest point so far (``FullGeometryCheck(prune=...)``, the baseline in the same process).

python benchmarks/bench_full_check.py [--pairs 16] [--device cpu] [--dataset DIR [--object CODE]]
python benchmarks/bench_full_check.py --object-grids 64,128,256 [...]

With --object-grids: the pruned check with the object's distance grid at each step (its box diagonal / each
number; the first is the baseline), build seconds and seconds per pair of each, and whether their depths are
bit-identical to the baseline's (the grid only skips queries, so they should be).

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
    args = p.parse_args()
    torch.set_num_threads(1)
    obj, rp, lp, scale = (dataset_pairs(args.dataset, args.object, args.pairs) if args.dataset
                          else demo_pairs(args.pairs))
    n = len(scale)
    hands = DualHands.build(1024, args.device)
    if args.object_grids:
        return compare_grids(hands, obj, rp, lp, scale, [int(d) for d in args.object_grids.split(",")], args)
    t = time.perf_counter()
    check = core.full_geometry_check(hands, obj, float(scale.max()))
    build = time.perf_counter() - t
    points = sum(2 * k for k in check.n_hand_points) + 2 * check.n_object_points
    print(f"{n} pairs; hand points {check.n_hand_points}, object points {check.n_object_points}, build {build:.1f} s")
    times, depths = {True: [], False: []}, {}
    for prune in (True, False):   # compile / warm up
        check.prune = prune
        core.full_depths(check, hands, rp[:1], lp[:1], scale[:1])
    for _ in range(args.rounds):
        for prune in (False, True):
            check.prune = prune
            if args.device != "cpu":
                torch.cuda.synchronize()
            t = time.perf_counter()
            depths[prune] = core.full_depths(check, hands, rp, lp, scale)
            times[prune].append((time.perf_counter() - t) / n)
    for prune, label in ((False, "every point queried (baseline)"), (True, "pruned by the pair's deepest")):
        dt = min(times[prune])
        print(f"{label}: {dt * 1e3:.1f} ms per pair, {points / dt / 1e6:.2f} M points/s")
    same = all(np.array_equal(depths[True][k], depths[False][k]) for k in depths[True])
    print(f"ratio {min(times[False]) / min(times[True]):.2f}x; depths bit-identical: {same}; "
          f"deepest (mm) ho {1e3 * depths[True]['depth_ho_full'].max():.2f}, "
          f"hh {1e3 * depths[True]['depth_hh_full'].max():.2f}, oh {1e3 * depths[True]['depth_oh_full'].max():.2f}")


def compare_grids(hands, obj, rp, lp, scale, divisions, args):
    """The pruned check with the object's grid at each of ``divisions``, the first as the baseline."""
    diag = float(np.linalg.norm(obj.vertices.max(0) - obj.vertices.min(0)))
    checks, depths, times = {}, {}, {d: [] for d in divisions}
    for d in divisions:
        t = time.perf_counter()
        checks[d] = core.full_geometry_check(hands, obj, float(scale.max()), object_grid=diag / d)
        print(f"grid diag/{d}{' (default)' if d == OBJECT_GRID_DIVISIONS else ''}: "
              f"build {time.perf_counter() - t:.2f} s")
        core.full_depths(checks[d], hands, rp[:1], lp[:1], scale[:1])   # compile / warm up
    for _ in range(args.rounds):
        for d in divisions:
            if args.device != "cpu":
                torch.cuda.synchronize()
            t = time.perf_counter()
            depths[d] = core.full_depths(checks[d], hands, rp, lp, scale)
            times[d].append((time.perf_counter() - t) / len(scale))
    base = divisions[0]
    for d in divisions:
        same = all(np.array_equal(depths[d][k], depths[base][k]) for k in depths[base])
        print(f"grid diag/{d}: {min(times[d]) * 1e3:.1f} ms per pair, {min(times[base]) / min(times[d]):.2f}x "
              f"diag/{base}; depths bit-identical to diag/{base}: {same}")


if __name__ == "__main__":
    main()
