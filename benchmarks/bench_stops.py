"""SymOpt's per-pair stops in the main optimisation: the step cap (``--max-steps``) against the stall test
(``--stall-steps``), as pair-steps saved and pairs lost that reach the depth threshold without them.

Each object's pairs (SymOpt's own: sources filtered, mirrored, paired and scored) are optimised once per rule
with ``optimise_pairs`` (the per-object path; the stream gives the same pairs), the first rule being the
baseline. A pair "reaches" when its sampled depths end within the threshold (the sampled test; the contact rule,
full check and balance come after, the same for every rule). Prints a table; not a test:

    python benchmarks/bench_stops.py --dexgraspnet DATASET MESHDATA --sources 40
    python benchmarks/bench_stops.py --objects 12 --sources 8 --rules stall=0,cap=140,stall=60
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_symopt import check_job_args, job_parser, job_sources  # noqa: E402

from dhagrasp_warp.symopt import SymOptConfig  # noqa: E402

FIELDS = {"cap": "max_steps", "stall": "stall_steps"}


def _rules(text: str) -> list[tuple[str, int]]:
    rules = []
    for item in text.split(","):
        name, _, value = item.partition("=")
        if name not in FIELDS or not value.isdigit():
            raise argparse.ArgumentTypeError(f"--rules: cap=N or stall=N items, got {item!r}")
        rules.append((name, int(value)))
    return rules


def run(sources, cfg: SymOptConfig, rules: list[tuple[str, int]], device: str) -> list[dict]:
    """Per rule: pair-steps, pairs reaching the threshold, those of the first rule lost, and seconds."""
    from dhagrasp_warp.dual_hands import DualHands, hand_grid_spacing
    from dhagrasp_warp.symopt.core import optimise_pairs, prepare_object, score_works

    hands = DualHands.build(cfg.hand_points, device, cfg.seed, grid_spacing=hand_grid_spacing(device))
    cfgs = [replace(cfg, **{FIELDS[name]: value}) for name, value in rules]
    steps, kept, seconds = [[] for _ in rules], [[] for _ in rules], [0.0] * len(rules)
    for src in sources:
        obj, pose, scale = src.load()
        w = prepare_object(obj, pose, np.asarray(scale, np.float64), hands, cfg, device, score=False)
        score_works([w], cfg)
        if w.pairs.shape[1] == 0:
            continue
        args = (w.rp[w.pairs[0]], w.lp[w.pairs[1]],
                torch.as_tensor(w.scale[w.pairs[0]], dtype=torch.float32, device=device))
        for k, c in enumerate(cfgs):
            t0 = time.perf_counter()
            res = optimise_pairs(w.energy, *args, c)
            seconds[k] += time.perf_counter() - t0
            steps[k].append(res["steps"]), kept[k].append(res["kept"])
    base_steps, base_kept = np.concatenate(steps[0]), np.concatenate(kept[0])
    rows = []
    for (name, value), s, r, t in zip(rules, steps, kept, seconds):
        s, r = np.concatenate(s), np.concatenate(r)
        rows.append(dict(rule=f"--{FIELDS[name].replace('_', '-')} {value}", pairs=len(s), pair_steps=int(s.sum()),
                         saved=1.0 - s.sum() / max(base_steps.sum(), 1), reach=int(r.sum()),
                         lost=int((base_kept & ~r).sum()), seconds=t))
    return rows


def main(argv=None) -> None:
    p = job_parser(__doc__.split("\n")[0])
    p.add_argument("--rules", type=_rules, default=_rules("stall=0,cap=140,cap=100,stall=80,stall=60,stall=40"),
                   help="cap=N (--max-steps N) and stall=N (--stall-steps N, 0: off) items, the first the baseline "
                        "(default: stall=0,cap=140,cap=100,stall=80,stall=60,stall=40)")
    p.add_argument("--threads", type=int, default=1, help="torch threads on the cpu (default: %(default)s)")
    a = p.parse_args(argv)
    check_job_args(p, a)
    cfg = SymOptConfig(max_sources=a.sources)
    for name, value in a.rules:
        try:
            replace(cfg, **{FIELDS[name]: value})
        except ValueError as e:
            p.error(f"--rules {name}={value}: {e}")
    torch.set_num_threads(a.threads)
    rows = run(job_sources(a.dexgraspnet, a.objects), cfg, a.rules, a.device)
    print(f"\nSymOpt's stops on {a.device}, {a.sources} sources an object (baseline: {rows[0]['rule']})")
    print("| rule | pairs | pair-steps | saved | reach the threshold | of the baseline's lost | optimisation s |\n"
          "|---|---:|---:|---:|---:|---:|---:|")
    base = rows[0]
    for r in rows:
        print(f"| {r['rule']} | {r['pairs']} | {r['pair_steps']} | {100 * r['saved']:.1f} % | {r['reach']} | "
              f"{r['lost']} ({100 * r['lost'] / max(base['reach'], 1):.1f} %) | {r['seconds']:.1f} |")


if __name__ == "__main__":
    main()
