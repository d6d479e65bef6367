"""Cost of the full-geometry acceptance test (kernels/full_check.py) on the demo bottle's pairs.

python benchmarks/bench_full_check.py [--pairs 16] [--device cpu]
Prints the dense point counts, seconds per pair and points checked per second (hand points twice,
in the object and in the other hand, plus the object points in each hand).
"""

import argparse
import time

import numpy as np
import torch

from dhagrasp_warp.dual_hands import DualHands
from dhagrasp_warp.hand import mirror_pose
from dhagrasp_warp.mirror import find_mirror_plane, surface_centroid
from dhagrasp_warp.symopt import core
from dhagrasp_warp.symopt.run import demo_sources


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--pairs", type=int, default=16)
    p.add_argument("--device", default="cpu")
    args = p.parse_args()
    torch.set_num_threads(1)
    obj, right_pose, scale = demo_sources(["demo-bottle-000"])[0].load()
    hands = DualHands.build(1024, args.device)
    t = time.perf_counter()
    check = core.full_geometry_check(hands, obj, float(scale.max()))
    build = time.perf_counter() - t
    surface, _, _ = obj.sample_surface(2000, seed=0)
    plane = find_mirror_plane(surface, center=surface_centroid(obj.vertices, obj.faces))
    n = args.pairs
    rp = torch.as_tensor(right_pose[:n], dtype=torch.float32)
    lp = mirror_pose(torch.as_tensor(right_pose[np.arange(n)[::-1].copy()], dtype=torch.float32),
                     torch.as_tensor(plane.normal, dtype=torch.float32),
                     torch.as_tensor(plane.center * scale[0], dtype=torch.float32))
    core.full_depths(check, hands, rp[:1], lp[:1], scale[:1])  # compile / warm up
    t = time.perf_counter()
    core.full_depths(check, hands, rp, lp, scale[:n])
    dt = (time.perf_counter() - t) / n
    points = sum(2 * k for k in check.n_hand_points) + 2 * check.n_object_points
    print(f"hand points {check.n_hand_points}, object points {check.n_object_points}, build {build:.1f} s; "
          f"{dt:.3f} s per pair, {points / dt / 1e6:.2f} M points/s")


if __name__ == "__main__":
    main()
