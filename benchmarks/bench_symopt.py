"""SymOpt throughput: proposals processed (scored, optimised or discarded) per second, and memory.

Runs the library's per-object SymOpt (``symopt_object``) on demo objects whose shipped seed grasps
are jittered up to ``--sources`` right-hand grasps each (N x N proposals per object), or on a
DexGraspNet folder (``--dexgraspnet GRASPS MESHES``), on every ``--device`` in one process, and
prints a table with the ratio of each device to the first. Not a test; run on the GPU machine:

    python benchmarks/bench_symopt.py --device cuda cpu --cpu-sources 24
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from dhagrasp_warp.pose import JOINTS, N_JOINTS, POSE_DIM, TRANSLATION
from dhagrasp_warp.dual_hands import DualHands
from dhagrasp_warp.kernels.hand_sdf import GRID_SPACING
from dhagrasp_warp.symopt import SymOptConfig, symopt_object


def demo_inputs(n_objects: int, n_sources: int, seed: int, cfg: SymOptConfig):
    """(object, right_pose, scale) of the first demo objects: their shipped seed grasps, jittered,
    ``n_sources`` of them that pass SymOpt's source filter (so that N x N proposals are made)."""
    from dhagrasp_warp.demo import demo_objects
    from dhagrasp_warp.seed import load_demo_seeds
    from dhagrasp_warp.symopt.core import filter_sources

    seeds = load_demo_seeds()
    hands = DualHands.build(cfg.hand_points, "cpu", cfg.seed)
    rng = np.random.default_rng(seed)
    out = []
    for obj in [o for o in demo_objects() if o.code in seeds][:n_objects]:
        pose, scale = seeds[obj.code]["right_pose"], seeds[obj.code]["scale"]
        k = rng.integers(0, len(pose), 8 * n_sources)
        jitter = np.zeros((len(k), POSE_DIM), np.float32)
        jitter[:, TRANSLATION] = rng.normal(0, 5e-4, (len(k), 3))
        jitter[:, JOINTS] = rng.normal(0, 0.01, (len(k), N_JOINTS))
        cand, cand_scale = pose[k] + jitter, scale[k]
        surface = obj.sample_surface(cfg.n_object_points, seed=cfg.seed)[0]
        ok = np.zeros(len(k), bool)
        for s in np.unique(cand_scale):
            rows = np.flatnonzero(cand_scale == s)
            pts = torch.as_tensor(surface * s, dtype=torch.float32)[None]
            ok[rows] = filter_sources(hands, pts, torch.as_tensor(cand[rows]), cfg)[0]
        take = np.flatnonzero(ok)[:n_sources]
        out.append((obj, cand[take], cand_scale[take]))
    return out


def dexgraspnet_inputs(grasps: str, meshes: str, n_objects: int, n_sources: int):
    from dhagrasp_warp.hand import ShadowHand
    from dhagrasp_warp.symopt import dexgraspnet_sources

    out = []
    for src in dexgraspnet_sources(grasps, meshes, True, ShadowHand("right"))[:n_objects]:
        obj, pose, scale = src.load()
        out.append((obj, pose[:n_sources], scale[:n_sources]))
    return out


def run(inputs, cfg: SymOptConfig, device: str, grids: bool = True):
    hands = DualHands.build(cfg.hand_points, device, cfg.seed, GRID_SPACING if grids else None)
    label = device if grids else f"{device}, no grids"
    obj, pose, scale = inputs[0]
    symopt_object(obj, pose[:8], scale[:8], hands, cfg, device)          # warm-up: kernel compile, caches
    rows = []
    for obj, pose, scale in inputs:
        if device.startswith("cuda"):
            torch.cuda.synchronize()
            torch.cuda.reset_peak_memory_stats()
        t0 = time.perf_counter()
        _, counts, _ = symopt_object(obj, pose, scale, hands, cfg, device)
        if device.startswith("cuda"):
            torch.cuda.synchronize()
        dt = time.perf_counter() - t0
        mem = torch.cuda.max_memory_allocated() / 2**20 if device.startswith("cuda") else float("nan")
        rows.append(dict(device=label, object=obj.code, seconds=dt, rate=counts["proposals"] / dt, mem=mem, **counts))
    return rows


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--device", nargs="+", default=["cpu"])
    p.add_argument("--objects", type=int, default=3)
    p.add_argument("--sources", type=int, default=200, help="source grasps per object on GPUs")
    p.add_argument("--cpu-sources", type=int, default=24, help="source grasps per object on the CPU")
    p.add_argument("--max-steps", type=int, default=SymOptConfig.max_steps)
    p.add_argument("--batch-size", type=int, default=4096)
    p.add_argument("--hand-points", type=int, default=SymOptConfig.hand_points)
    p.add_argument("--dexgraspnet", nargs=2, metavar=("GRASPS", "MESHES"), help="use a DexGraspNet folder instead")
    p.add_argument("--no-grids-baseline", action="store_true",
                   help="also time each device with E_phh's distance grids off (the kernels' baseline)")
    a = p.parse_args()
    cfg = SymOptConfig(max_steps=a.max_steps, batch_size=a.batch_size, hand_points=a.hand_points)
    rows = []
    for device in a.device:
        n = a.cpu_sources if device == "cpu" else a.sources
        inputs = (dexgraspnet_inputs(*a.dexgraspnet, a.objects, n) if a.dexgraspnet
                  else demo_inputs(a.objects, n, seed=0, cfg=cfg))
        rows += run(inputs, cfg, device)
        if a.no_grids_baseline:
            rows += run(inputs, cfg, device, grids=False)
    name = torch.cuda.get_device_name() if torch.cuda.is_available() else "no GPU"
    print(f"\nSymOpt benchmark ({name}; hand points {cfg.hand_points}, max steps {cfg.max_steps}, "
          f"batch {cfg.batch_size})")
    head = f"{'device':16} {'object':34} {'src':>5} {'proposals':>9} {'discard':>7} {'optim':>6} {'kept':>6} " \
           f"{'steps':>6} {'s':>7} {'prop/s':>9} {'MiB':>7}"
    print(head + "\n" + "-" * len(head))
    for r in rows:
        print(f"{r['device']:16} {r['object']:34} {r['sources']:5d} {r['proposals']:9d} {r['discarded']:7d} "
              f"{r['optimised']:6d} {r['kept']:6d} {r['mean_steps']:6.1f} {r['seconds']:7.2f} {r['rate']:9.1f} "
              f"{r['mem']:7.0f}")
    labels = list(dict.fromkeys(r["device"] for r in rows))
    per_device = {d: sum(r["proposals"] for r in rows if r["device"] == d) /
                  sum(r["seconds"] for r in rows if r["device"] == d) for d in labels}
    for d, rate in per_device.items():
        print(f"{d}: {rate:.0f} proposals/s overall ({rate / per_device[labels[0]]:.2f}x {labels[0]})")


if __name__ == "__main__":
    main()
