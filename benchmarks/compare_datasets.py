"""Compare two SymOpt datasets of the same input (e.g. one version's run against another's, or a GPU run
against the CPU's): per object the kept pairs (by their right and left source rows and scale), the pairs both
kept, and the largest difference of their stored numbers. Not a test:

    python benchmarks/compare_datasets.py BASE NEW
"""

from __future__ import annotations

import argparse

import numpy as np

from dhagrasp_warp.store.reader import Dataset


def pair_keys(g: dict) -> list[tuple]:
    return list(zip(g["right_source"].tolist(), g["left_source"].tolist(), np.round(g["scale"], 6).tolist()))


def compare(base: str, new: str) -> tuple[int, int, int]:
    a, b = Dataset(base), Dataset(new)
    total_a = total_b = common = 0
    print(f"{'object':34} {'base':>6} {'new':>6} {'both':>6} {'max |pose diff|':>16} {'max |mu diff|':>14}")
    for code in sorted(set(a.codes) | set(b.codes)):
        ga = a.grasps(code) if code in a.codes else None
        gb = b.grasps(code) if code in b.codes else None
        ka = pair_keys(ga) if ga is not None else []
        kb = pair_keys(gb) if gb is not None else []
        rows_b = {k: i for i, k in enumerate(kb)}
        both = [(i, rows_b[k]) for i, k in enumerate(ka) if k in rows_b]
        pose = mu = 0.0
        if both:
            ia, ib = (np.array(x) for x in zip(*both))
            pose = max(float(np.abs(ga[k][ia] - gb[k][ib]).max()) for k in ("right_pose", "left_pose"))
            if "mu_balance" in ga and "mu_balance" in gb:
                fin = np.isfinite(ga["mu_balance"][ia]) & np.isfinite(gb["mu_balance"][ib])
                mu = float(np.abs(ga["mu_balance"][ia][fin] - gb["mu_balance"][ib][fin]).max(initial=0.0))
        total_a, total_b, common = total_a + len(ka), total_b + len(kb), common + len(both)
        print(f"{code:34} {len(ka):6d} {len(kb):6d} {len(both):6d} {pose:16.3g} {mu:14.3g}")
    print(f"{'all':34} {total_a:6d} {total_b:6d} {common:6d}   "
          f"(kept by one only: {100 * (total_a + total_b - 2 * common) / max(1, total_a):.2f} % of base)")
    return total_a, total_b, common


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("base", help="a SymOpt dataset folder")
    p.add_argument("new", help="another, of the same input")
    a = p.parse_args()
    compare(a.base, a.new)


if __name__ == "__main__":
    main()
