"""Does a pair's SymOpt step depend on its batch? E (Eq. 1-3 and the capped E_dis), its terms, the link
transforms and the gradient of sample pairs, computed in a full batch of real pairs and again in smaller
batches (the first pairs of it, and each sample pair alone), compared bit for bit, stage by stage. On the
CPU every row should be equal; on a GPU a stage whose kernels are picked by the batch's shape (torch's
batched matrix products, its reductions) shows up as unequal rows, and the stream (batches of thousands)
and the per-object path (batches that shrink to a few pairs) then drift apart over Adam's steps. Not a test:

    python benchmarks/bench_invariance.py --device cuda --pairs 4096
    python benchmarks/bench_invariance.py --device cpu                       # 64 pairs of the demo objects
    python benchmarks/bench_invariance.py --dexgraspnet DATASET MESHDATA     # a DexGraspNet folder's objects

Prints, per stage, how many of the sample pairs differ from the full batch in each smaller batch, and the
largest difference between a pair alone and in the full batch. Uses only the library's public API, so an earlier version can run it too.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_step import batch, prepared  # noqa: E402

from dhagrasp_warp.dual_hands import DualHands, hand_grid_spacing  # noqa: E402
from dhagrasp_warp.energies import MeshSDFSet  # noqa: E402
from dhagrasp_warp.pose import LEFT, RIGHT  # noqa: E402
from dhagrasp_warp.symopt import SymOptConfig  # noqa: E402
from dhagrasp_warp.symopt.core import PairEnergy  # noqa: E402

STAGES = ("right link_T", "left link_T", "E", "E_phh", "E_pho", "depth_hh", "depth_ho", "dE/dpose")


def stages(energy: PairEnergy, x: torch.Tensor, scale, obj) -> list[torch.Tensor]:
    """Every stage's rows for the pairs ``x`` (B, 62) in one batch."""
    r, l = x[:, RIGHT].clone().requires_grad_(True), x[:, LEFT].clone().requires_grad_(True)
    with torch.no_grad():
        Tr = energy.hands.right.link_transforms(r.detach()).reshape(len(x), -1)
        Tl = energy.hands.left.link_transforms(l.detach()).reshape(len(x), -1)
    e, e_phh, e_pho, d_hh, d_ho, _ = energy.terms(r, l, scale, obj)
    e.sum().backward()
    return [Tr, Tl, e.detach(), e_phh.detach(), e_pho.detach(), d_hh.detach(), d_ho.detach(),
            torch.cat((r.grad, l.grad), 1)]


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    p.add_argument("--objects", type=int, default=9, help="objects in the batch (default: %(default)s)")
    p.add_argument("--pairs", type=int, help="pairs in the full batch (default: 4096 on cuda, 64 on the cpu)")
    p.add_argument("--samples", type=int, default=16, help="pairs compared (default: %(default)s)")
    p.add_argument("--dexgraspnet", nargs=2, metavar=("GRASPS", "MESHES"))
    a = p.parse_args()
    torch.set_num_threads(1)
    cuda = a.device.startswith("cuda")
    n = a.pairs or (4096 if cuda else 64)
    cfg = SymOptConfig()
    hands = DualHands.build(cfg.hand_points, a.device, cfg.seed, grid_spacing=hand_grid_spacing(a.device))
    works = prepared(a, hands, cfg)
    rp, lp, scale, obj = batch(works, n, a.device)
    energy = PairEnergy(hands, MeshSDFSet([w.energy.sdf for w in works], check_finite=False), cfg)
    x = torch.cat((rp, lp), 1)
    n = len(x)
    k = min(a.samples, n)
    picks = torch.cat((torch.arange(min(k, 8)), torch.linspace(8, min(n, 256) - 1, max(k - 8, 0)).round().long())).unique()
    picks = picks[picks < n]
    full = stages(energy, x, scale, obj)
    name = torch.cuda.get_device_name() if cuda else "cpu"
    print(f"batch invariance on {name}: {n} pairs of {len(works)} objects, {len(picks)} sample pairs among the first 256")
    sizes = [m for m in (256, 32) if m < n]
    cols = [f"in {m}" for m in sizes] + ["alone"]
    print(f"{'stage':14}" + "".join(f"{c + ' differ':>14}" for c in cols) + f"{'max |diff|':>12}")
    results = []
    for m in sizes:
        part = stages(energy, x[:m], scale[:m], obj[:m])
        sel = picks[picks < m]
        results.append([(f[sel] != s[sel]).any(-1) if f.dim() > 1 else f[sel] != s[sel] for f, s in zip(full, part)]
                       + [sel])
    alone = [stages(energy, x[i:i + 1], scale[i:i + 1], obj[i:i + 1]) for i in picks.tolist()]
    big = [0.0] * len(STAGES)
    for s, label in enumerate(STAGES):
        row = []
        for res in results:
            sel = res[-1]
            row.append(f"{int(res[s].sum())}/{len(sel)}")
        diffs = []
        for j, i in enumerate(picks.tolist()):
            f, o = full[s][i], alone[j][s][0]
            diffs.append(bool((f != o).any()))
            big[s] = max(big[s], float((f.double() - o.double()).abs().max()))
        row.append(f"{sum(diffs)}/{len(picks)}")
        print(f"{label:14}" + "".join(f"{c:>14}" for c in row) + f"{big[s]:>12.3g}")


if __name__ == "__main__":
    main()
