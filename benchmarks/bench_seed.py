"""Seed grasp synthesis: kept grasps per second and yield, our search against DexGraspNet's, and
many objects in one batch against one object at a time (not a test).

    python benchmarks/bench_seed.py --device cuda --batch 1024 --runs adam:300,anneal:300,anneal:6000
    python benchmarks/bench_seed.py --device cpu --batch 32 --objects demo-bottle-000,demo-knife-000
    python benchmarks/bench_seed.py --device cuda --objects variants:2 --batch-objects 18   # 18 objects, one batch

Each run ``method:steps`` synthesises ``--batch`` hands per object (one round) with the default
``SeedConfig`` otherwise; ``anneal`` is DexGraspNet's coupled annealing (6,000 steps there). Per run
it prints the wall time (synchronised), search steps per second, the kept fraction (E_pen < 1 mm,
E_dis < 5 mm), kept grasps per second, and the kept grasps' mean E_fc, mean Q1, diversity sigma (mean
distance of corresponding hand vertices, cm) and deepest visual-mesh point (mm).

``--batch-objects N``: each run also seeds the objects N at a time in one batch
(``seed.synthesize_objects``, what ``seed --batch-objects`` does) after the one-object-at-a-time
baseline, in the same process, and prints the speed-up of kept grasps per second. ``--objects
variants:K`` takes the demo codes of variants 0..K-1 of the nine categories (any number of objects).
"""

import argparse
import time

import numpy as np
import torch

from dhagrasp_warp.demo import demo_codes, demo_object
from dhagrasp_warp.hand import ShadowHand
from dhagrasp_warp.seed import SeedConfig, quality, synthesize, synthesize_objects


def codes_of(spec: str) -> list[str]:
    if spec == "all":
        return demo_codes(3)
    if spec.startswith("variants:"):
        return demo_codes(int(spec.split(":")[1]))
    return spec.split(",")


def timed_groups(objects: dict, groups: list[list[str]], cfg: SeedConfig, hand: ShadowHand) -> dict:
    """Seed every group in one batch; wall seconds (synchronised) and the kept grasps' measures."""
    device = hand.device
    seconds, kept, tried, fc, q1, sigma, depth = 0.0, 0, 0, [], [], [], []
    for group in groups:
        if device.type == "cuda":
            torch.cuda.synchronize(device)
        t = time.perf_counter()
        results = synthesize_objects([objects[c] for c in group], cfg, hand)
        if device.type == "cuda":
            torch.cuda.synchronize(device)
        seconds += time.perf_counter() - t
        for code, r in zip(group, results):
            kept += int(r.kept.sum())
            tried += len(r.kept)
            fc += list(r.measures["E_fc"][r.kept])
            depth += list(r.measures["pen_visual"][r.kept])
            qual = quality(objects[code], hand, r.pose[r.kept])
            if qual["q1_mean"] is not None:
                q1 += [qual["q1_mean"]] * int(r.kept.sum())
            if qual["diversity"] is not None:
                sigma.append(qual["diversity"])
    return {"seconds": seconds, "kept": kept, "tried": tried, "fc": fc, "q1": q1, "sigma": sigma, "depth": depth}


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--device", default="cpu")
    p.add_argument("--batch", type=int, default=32)
    p.add_argument("--runs", default="adam:300,anneal:300", help="comma-separated method:steps")
    p.add_argument("--objects", default="demo-bottle-000,demo-pistol-000,demo-knife-000",
                   help="demo codes, 'all' (the demo set) or 'variants:K' (variants 0..K-1 of every category)")
    p.add_argument("--batch-objects", type=int, default=0,
                   help="also seed the objects this many at a time in one batch (0: not)")
    p.add_argument("--threads", type=int, default=None, help="torch CPU threads")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    codes = codes_of(args.objects)
    objects = {c: demo_object(c) for c in codes}
    hand = ShadowHand(device=args.device)
    synthesize(objects[codes[0]], SeedConfig(batch=2, steps=2), hand)  # compile and warm up
    if args.batch_objects > 1:
        synthesize_objects([objects[c] for c in codes[:2]], SeedConfig(batch=2, steps=2), hand)
    print(f"device {args.device}, batch {args.batch} hands an object, objects {len(codes)}")
    print("| method | steps | objects a batch | s/object | steps/s | kept % | kept/s | E_fc | Q1 | sigma cm | vis. depth mm |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    mean = lambda v: float(np.mean(v)) if len(v) else float("nan")  # noqa: E731
    for run in args.runs.split(","):
        method, steps = run.split(":")
        cfg = SeedConfig(batch=args.batch, steps=int(steps), method=method, seed=args.seed)
        sizes = [1] + ([args.batch_objects] if args.batch_objects > 1 else [])
        rates = []
        for size in sizes:
            groups = [codes[k:k + size] for k in range(0, len(codes), size)]
            r = timed_groups(objects, groups, cfg, hand)
            s = r["seconds"]
            rates.append((r["kept"] / s, int(steps) * len(codes) / s))   # kept/s, object-steps/s
            print(f"| {method} | {steps} | {size} | {s / len(codes):.2f} | {int(steps) * len(groups) / s:.1f} | "
                  f"{100 * r['kept'] / r['tried']:.1f} | {r['kept'] / s:.2f} | {mean(r['fc']):.3f} | "
                  f"{mean(r['q1']):.3f} | {100 * mean(r['sigma']):.1f} | "
                  f"{1000 * max(r['depth'], default=float('nan')):.2f} |", flush=True)
        if len(rates) == 2:
            (k1, o1), (k2, o2) = rates
            kept = f"{k2 / k1:.2f}x the kept grasps per second and " if k1 > 0 else ""
            print(f"{method}:{steps}: {args.batch_objects} objects a batch give {kept}{o2 / o1:.2f}x the object-steps "
                  f"per second of one object at a time", flush=True)


if __name__ == "__main__":
    main()
