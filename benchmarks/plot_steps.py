"""SymOpt's step against its batch (the curve of `bash benchmarks/gpu.sh step_sizes`): a step's milliseconds and
its microseconds a pair-step over the number of pairs, from the bench_step logs of a results folder.

    python benchmarks/plot_steps.py RES --out docs/img/symopt-step.png [--title "one H100, 2026-12-24"]
    python benchmarks/plot_steps.py RES/step_grids.txt --grids --out docs/img/symopt-object-grid.png

With ``--grids`` the input is one log of ``bench_step.py --object-grids`` (``gpu.sh step_grids``): ms a step at the
start poses and mid-run, and the grids' build seconds, over the objects' grid size.

RES holds ``step_<pairs>.txt`` (bench_step's output, one file a batch size); the row "after 20 steps" (the
step with the box tests, the default) is plotted. Prints the table it plots.
"""

from __future__ import annotations

import argparse
import re
from pathlib import Path


def read_steps(folder) -> list[tuple[int, float]]:
    """(pairs, ms a step) of every ``step_<pairs>.txt`` in ``folder``, by pairs."""
    rows = []
    for path in Path(folder).glob("step_*.txt"):
        match = re.fullmatch(r"step_(\d+)\.txt", path.name)
        line = next((s for s in path.read_text().splitlines() if s.startswith("after")), None) if match else None
        if line is None:
            continue
        rows.append((int(match.group(1)), float(line.split()[3])))
    return sorted(rows)


def read_grids(path) -> dict:
    """{poses label: [(nodes, build s, ms a step)]} of a ``bench_step.py --object-grids`` log."""
    rows: dict = {}
    for line in Path(path).read_text().splitlines():
        match = re.fullmatch(r"(start|after \d+ steps)\s+(\d+)\s+([\d.]+)\s+([\d.]+)\s+[\d.]+\s+\w+", line.strip())
        if match:
            rows.setdefault(match.group(1), []).append((int(match.group(2)), float(match.group(3)),
                                                        float(match.group(4))))
    return rows


def plot_grids(rows: dict, out: str, title: str) -> None:
    """Draw :func:`read_grids`' rows (two poses, two grid sizes at least) into ``out``."""
    labels = list(rows)
    nodes = [n for n, _, _ in rows[labels[0]]]
    build = [b for _, b, _ in rows[labels[0]]]
    print("| nodes | build s | " + " | ".join(f"{k} ms" for k in labels) + " |")
    for i, n in enumerate(nodes):
        print(f"| {n} | {build[i]:.2f} | " + " | ".join(f"{rows[k][i][2]:.2f}" for k in labels) + " |")
    fig, ax, twin = two_axis_figure(nodes, [t for _, _, t in rows[labels[-1]]], build,
                                    "nodes along the object's longest side", "ms a step", "grids' build s",
                                    f"SymOpt's step by the objects' grid{': ' + title if title else ''}")
    ax.plot(nodes, [t for _, _, t in rows[labels[0]]], "o:", color="tab:blue")
    ax.set_ylim(0, max(t for r in rows.values() for _, _, t in r) * 1.15)
    ax.legend([labels[-1], labels[0]], fontsize=8, loc="lower left")
    ax.set_xscale("log", base=2)
    ax.set_xticks(nodes, [str(n) for n in nodes])
    save_figure(fig, out)
    print(f"wrote {out}")


def two_axis_figure(x, left, right, xlabel: str, left_label: str, right_label: str, title: str):
    """A figure of ``left`` (solid, blue, its axis from 0) and ``right`` (dashed, red, an axis of its own) over ``x``:
    (figure, left axis, right axis), for the caller to set scales before :func:`save_figure`."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 3.5))
    ax.plot(x, left, "o-", color="tab:blue")
    ax.set_xlabel(xlabel)
    ax.set_ylabel(left_label, color="tab:blue")
    ax.set_ylim(0, max(max(left) * 1.15, 1e-3))
    twin = ax.twinx()
    twin.plot(x, right, "s--", color="tab:red")
    twin.set_ylabel(right_label, color="tab:red")
    ax.set_title(title, fontsize=9)
    ax.grid(alpha=0.3)
    return fig, ax, twin


def save_figure(fig, path) -> None:
    fig.tight_layout()
    fig.savefig(path, dpi=150)


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("results", help="a folder of bench_step logs (step_<pairs>.txt), or with --grids one log")
    p.add_argument("--grids", action="store_true", help="plot a bench_step --object-grids log instead")
    p.add_argument("--out", required=True, help="the PNG to write")
    p.add_argument("--title", default="", help="the card and date, for the figure's title")
    a = p.parse_args(argv)
    if a.grids:
        rows = read_grids(a.results) if Path(a.results).is_file() else {}
        if len(rows) < 2 or any(len(r) < 2 for r in rows.values()):
            p.error(f"{a.results}: not a bench_step --object-grids log with two poses and two grid sizes")
        return plot_grids(rows, a.out, a.title)
    rows = read_steps(a.results)
    if len(rows) < 2:
        p.error(f"{a.results}: fewer than two step_<pairs>.txt logs with an 'after' row")
    import matplotlib.ticker

    pairs = [n for n, _ in rows]
    ms = [t for _, t in rows]
    per = [1e3 * t / n for n, t in rows]
    print("| pairs | ms a step | us a pair-step |\n|---:|---:|---:|")
    for n, t, u in zip(pairs, ms, per):
        print(f"| {n} | {t:.2f} | {u:.1f} |")
    fig, ax, twin = two_axis_figure(pairs, ms, per, "pairs in the batch", "ms a step", "us a pair-step",
                                    f"SymOpt's step against its batch{': ' + a.title if a.title else ''}")
    ax.set_xscale("log", base=2)
    ax.set_xticks(pairs, [f"{n:,}" for n in pairs])
    twin.set_yscale("log")
    twin.yaxis.set_major_formatter(matplotlib.ticker.ScalarFormatter())
    save_figure(fig, a.out)
    print(f"wrote {a.out}")


if __name__ == "__main__":
    main()
