"""Seed grasp synthesis: kept grasps per second and yield, our search against DexGraspNet's (not a test).

    python benchmarks/bench_seed.py --device cuda --batch 1024 --runs adam:300,anneal:300,anneal:6000
    python benchmarks/bench_seed.py --device cpu --batch 32 --objects demo-bottle-000,demo-knife-000

Each run ``method:steps`` synthesises ``--batch`` hands per object (one round) with the default
``SeedConfig`` otherwise; ``anneal`` is DexGraspNet's coupled annealing (6,000 steps there). Per run
it prints the wall time (synchronised), search steps per second, the kept fraction (E_pen < 1 mm,
E_dis < 5 mm), kept grasps per second, and the kept grasps' mean E_fc, mean Q1, diversity sigma (mean
distance of corresponding hand vertices, cm) and deepest visual-mesh point (mm).
"""

import argparse
import time

import numpy as np
import torch

from dhagrasp_warp.demo import demo_objects
from dhagrasp_warp.hand import ShadowHand
from dhagrasp_warp.seed import SeedConfig, quality, synthesize


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--device", default="cpu")
    p.add_argument("--batch", type=int, default=32)
    p.add_argument("--runs", default="adam:300,anneal:300", help="comma-separated method:steps")
    p.add_argument("--objects", default="demo-bottle-000,demo-pistol-000,demo-knife-000",
                   help="demo codes, or 'all'")
    p.add_argument("--threads", type=int, default=None, help="torch CPU threads")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    objects = {o.code: o for o in demo_objects()}
    codes = list(objects) if args.objects == "all" else args.objects.split(",")
    hand = ShadowHand(device=args.device)
    synthesize(objects[codes[0]], SeedConfig(batch=2, steps=2), hand)  # compile and warm up
    device = torch.device(args.device)
    print(f"device {args.device}, batch {args.batch}, objects {len(codes)}")
    print("| method | steps | s/object | steps/s | kept % | kept/s | E_fc | Q1 | sigma cm | vis. depth mm |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for run in args.runs.split(","):
        method, steps = run.split(":")
        cfg = SeedConfig(batch=args.batch, steps=int(steps), method=method, seed=args.seed)
        seconds, kept, tried, fc, q1, sigma, depth = 0.0, 0, 0, [], [], [], []
        for code in codes:
            if device.type == "cuda":
                torch.cuda.synchronize(device)
            t = time.perf_counter()
            r = synthesize(objects[code], cfg, hand)
            if device.type == "cuda":
                torch.cuda.synchronize(device)
            seconds += time.perf_counter() - t
            kept += int(r.kept.sum())
            tried += len(r.kept)
            fc += list(r.measures["E_fc"][r.kept])
            depth += list(r.measures["pen_visual"][r.kept])
            qual = quality(objects[code], hand, r.pose[r.kept])
            if qual["q1_mean"] is not None:
                q1 += [qual["q1_mean"]] * int(r.kept.sum())
            if qual["diversity"] is not None:
                sigma.append(qual["diversity"])
        mean = lambda v: float(np.mean(v)) if len(v) else float("nan")
        print(f"| {method} | {steps} | {seconds / len(codes):.1f} | {int(steps) * len(codes) / seconds:.1f} | "
              f"{100 * kept / tried:.1f} | {kept / seconds:.2f} | {mean(fc):.3f} | {mean(q1):.3f} | "
              f"{100 * mean(sigma):.1f} | {1000 * max(depth, default=float('nan')):.2f} |", flush=True)


if __name__ == "__main__":
    main()
