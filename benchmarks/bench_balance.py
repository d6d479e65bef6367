"""Cost of SymOpt's balance test per pair (not a test): ``metrics.balance_friction`` as SymOpt calls it
(the decision at the threshold, then the least friction on [0, threshold]) against the full search over
[0, 3] in the same process, on the contacts of real kept pairs.

    python benchmarks/bench_balance.py DATASET [--threshold 0.5] [--max-pairs 40]

DATASET is a SymOpt dataset folder; the contacts are measured as SymOpt measures them
(``collision.link_contacts`` on the collision primitives, links within 2 mm). Prints the time per pair
of each way and their ratio, and how many pairs pass.
"""

import argparse
import time

import numpy as np
import torch

from dhagrasp_warp.collision import link_contacts
from dhagrasp_warp.dual_hands import DualHands
from dhagrasp_warp.energies import MeshSDF
from dhagrasp_warp.metrics import BALANCE_MAX_MU, balance_friction
from dhagrasp_warp.sim.validate import read_dataset


def contacts(dataset: str, max_pairs: int, tolerance: float = 2e-3) -> list:
    hands = DualHands.build(64)
    out = []
    for gs in read_dataset(dataset):
        sdf = MeshSDF(gs.vertices, gs.faces)
        k = min(len(gs.scale), max_pairs - len(out))
        sc = torch.as_tensor(gs.scale[:k], dtype=torch.float32)
        found = []
        for hand, col, pose in ((hands.right, hands.collision, gs.right_pose), (hands.left, hands.left_collision, gs.left_pose)):
            T = hand.link_transforms(torch.as_tensor(pose[:k], dtype=torch.float32))
            found.append(link_contacts(col, col.contact_samples(), sdf, sc, T))
        d, p, n = (torch.cat(z, 1).numpy() for z in zip(*found))
        out += [(p[b][d[b] <= tolerance], n[b][d[b] <= tolerance]) for b in range(k)]
        if len(out) >= max_pairs:
            break
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("dataset")
    ap.add_argument("--threshold", type=float, default=0.5)
    ap.add_argument("--max-pairs", type=int, default=40)
    a = ap.parse_args()
    pairs = contacts(a.dataset, a.max_pairs)
    timed = {}
    for name, upper in (("full search [0, 3]", BALANCE_MAX_MU), (f"SymOpt's, [0, {a.threshold}]", a.threshold)):
        t0 = time.perf_counter()
        mu = np.array([balance_friction(p, n, upper=upper) for p, n in pairs])
        timed[name] = ((time.perf_counter() - t0) / len(pairs), mu)
    (_, (base, mu_full)), (_, (ours, mu_ours)) = timed.items()
    for name, (t, mu) in timed.items():
        print(f"{name:>22}: {1e3 * t:7.1f} ms a pair, {int((mu <= a.threshold).sum())} of {len(pairs)} pass")
    agree = np.array_equal(mu_full <= a.threshold, mu_ours <= a.threshold)
    print(f"speed-up {base / ours:.2f}x; same verdicts: {agree}")


if __name__ == "__main__":
    main()
