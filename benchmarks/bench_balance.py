"""Cost of SymOpt's balance test per pair (not a test): ``metrics.balance_friction`` as SymOpt calls it (the
decision at the threshold, then the least friction on [0, threshold]) by its HiGHS model changed in place between
the programs (``solver="highs"``, the default) against scipy's ``linprog`` afresh for each program (``"linprog"``,
the version before), and the full search over [0, 3], in the same process, on the contacts of real kept pairs.

    python benchmarks/bench_balance.py DATASET [--threshold 0.25] [--share 0.35] [--max-pairs 40]

DATASET is a SymOpt dataset folder; the contacts are SymOpt's own (``symopt.core.primitive_contacts``:
the collision primitives, links within 2 mm); threshold and share default to SymOpt's. Prints the time
per pair of each way, their ratios to the first, how many pairs pass, and whether the two solvers' values agree.
"""

import argparse
import sys
import time

import numpy as np

from dhagrasp_warp.dual_hands import DualHands
from dhagrasp_warp.energies import MeshSDF
from dhagrasp_warp.metrics import BALANCE_MAX_MU, balance_friction
from dhagrasp_warp.sim.validate import read_dataset
from dhagrasp_warp.store.errors import DatasetError
from dhagrasp_warp.symopt.core import PairEnergy, SymOptConfig, primitive_contacts


def contacts(dataset: str, max_pairs: int, cfg: SymOptConfig) -> list:
    hands = DualHands.build(64)
    out = []
    for gs in read_dataset(dataset):
        k = min(len(gs.scale), max_pairs - len(out))
        arrays = {"right_pose": np.asarray(gs.right_pose[:k], np.float32),
                  "left_pose": np.asarray(gs.left_pose[:k], np.float32), "scale": np.asarray(gs.scale[:k], np.float32)}
        c = primitive_contacts(PairEnergy(hands, MeshSDF(gs.vertices, gs.faces), cfg), arrays, cfg)
        touch = c.distance <= cfg.contact_tolerance
        out += [(p[t], n[t]) for t, p, n in zip(touch, c.point, c.normal)]
        if len(out) >= max_pairs:
            break
    return out


def main() -> None:
    d = SymOptConfig()
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("dataset")
    ap.add_argument("--threshold", type=float, default=d.balance_friction)
    ap.add_argument("--share", type=float, default=d.balance_share)
    ap.add_argument("--max-pairs", type=int, default=40)
    a = ap.parse_args()
    cfg = SymOptConfig(balance_friction=a.threshold, balance_share=a.share)
    try:
        pairs = contacts(a.dataset, a.max_pairs, cfg)
    except DatasetError as e:   # not a dataset, or one that kept no pair: one line, exit 2
        print(f"bench_balance: {e}", file=sys.stderr)
        sys.exit(2)
    ways = ((f"[0, {a.threshold}], linprog", a.threshold, "linprog"),   # the baseline: the version before
            (f"[0, {a.threshold}], HiGHS model", a.threshold, "highs"),
            ("[0, 3], HiGHS model", BALANCE_MAX_MU, "highs"))
    timed = {}
    for name, upper, solver in ways:
        t0 = time.perf_counter()
        mu = np.array([balance_friction(p, n, a.share, upper=upper, solver=solver) for p, n in pairs])
        timed[name] = ((time.perf_counter() - t0) / len(pairs), mu)
    base = timed[ways[0][0]][0]
    for name, (t, mu) in timed.items():
        print(f"{name:>26}: {1e3 * t:7.2f} ms a pair ({base / t:5.2f}x), {int((mu <= a.threshold).sum())} of "
              f"{len(pairs)} pass")
    same = np.array_equal(timed[ways[0][0]][1], timed[ways[1][0]][1])
    differ = int(((timed[ways[2][0]][1] <= a.threshold) != (timed[ways[1][0]][1] <= a.threshold)).sum())
    print(f"the two solvers' values: {'the same' if same else 'DIFFERENT'}; the full search's verdicts differ on "
          f"{differ} of {len(pairs)} pairs (it stops within its 0.01 tolerance above the least friction, so a pair "
          f"just under the threshold can read above it)")


if __name__ == "__main__":
    main()
