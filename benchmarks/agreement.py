"""Agreement of two validation runs of the same grasps (e.g. Newton on the GPU and MuJoCo C on the CPU).

    python benchmarks/agreement.py VALIDATION_A VALIDATION_B

Reads each folder's trials.npz (what ``python -m dhagrasp_warp.validate`` writes), matches trials by
(object, grasp row, friction, direction), and prints the share of trials and of grasp-level verdicts
(a grasp passes at a friction when all six directions pass) on which the two agree, by both rules,
and how many trials one backend ejects the object (> 10 cm) where the other holds it.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np


def load(folder: str) -> dict:
    path = Path(folder) / "trials.npz"
    if not path.is_file():
        raise SystemExit(f"{path}: missing (not a validation folder)")
    with np.load(path, allow_pickle=False) as z:
        t = {k: z[k] for k in z.files}
    keys = {(str(c), int(g)): i for i, (c, g) in enumerate(zip(t["codes"], t["grasp_index"]))}
    return {"t": t, "keys": keys}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("a")
    p.add_argument("b")
    args = p.parse_args(argv)
    A, B = load(args.a), load(args.b)
    if not np.array_equal(A["t"]["frictions"], B["t"]["frictions"]):
        raise SystemExit("the two runs used different frictions")
    common = sorted(set(A["keys"]) & set(B["keys"]))
    if not common:
        raise SystemExit("no grasp in common")
    ia = np.array([A["keys"][k] for k in common])
    ib = np.array([B["keys"][k] for k in common])
    print(f"{len(common)} grasps x {len(A['t']['frictions'])} frictions x 6 directions in common")
    print("| rule | trials agree | grasp verdicts agree | A pass / B pass (grasp verdicts) |")
    print("|---|---:|---:|---:|")
    for rule in ("ours", "anchors"):
        a, b = A["t"][rule][ia], B["t"][rule][ib]          # (G, F, 6) bool
        ga, gb = a.all(-1), b.all(-1)
        print(f"| {rule} | {100 * (a == b).mean():.1f} % | {100 * (ga == gb).mean():.1f} % | "
              f"{100 * ga.mean():.1f} / {100 * gb.mean():.1f} % |")
    da, db = A["t"]["displacement"][ia], B["t"]["displacement"][ib]
    print(f"ejected (> 10 cm) in A where B moved < 2 cm: {int(((da > 0.1) & (db < 0.02)).sum())}; "
          f"in B where A moved < 2 cm: {int(((db > 0.1) & (da < 0.02)).sum())}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
