"""Summarise a cProfile file of a SymOpt run (``python -m cProfile -o F -m dhagrasp_warp.symopt ...``): the
functions of this package by cumulative time, then every function by its own time. On a GPU the time a
host sync waits for the device shows up in the function that syncs (``.cpu()``, ``.numpy()``). Not a test:

    python benchmarks/profile_summary.py F [--top 40]
"""

from __future__ import annotations

import argparse
import io
import pstats


def summary(path: str, top: int) -> str:
    out = io.StringIO()
    stats = pstats.Stats(path, stream=out)
    stats.sort_stats("cumulative").print_stats(r"dhagrasp_warp|kernels|sim/", top)
    stats.sort_stats("tottime").print_stats(top)
    return out.getvalue()


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("profile", help="a cProfile output file")
    p.add_argument("--top", type=int, default=40, help="rows of each table (default: %(default)s)")
    a = p.parse_args()
    print(summary(a.profile, a.top))


if __name__ == "__main__":
    main()
