"""Training runs side by side: chosen columns of several ``OUT.loss.csv`` files (Dir2Grasp's or Text2Dir's
per-epoch loss terms, written beside each checkpoint) against the epoch, in one figure.

    python benchmarks/plot_losses.py sem.loss.csv:"labelled set" full.loss.csv:"with the pool" \
        --columns total,val_total --out docs/img/x.png [--title "one H200, 2026-12-25"]

Each input is ``PATH[:LABEL]`` (label default: the file's name); each column gets a line style, each run a colour.
Prints every run's last epoch and, where ``val_total`` is a column, its lowest value and epoch.
"""

from __future__ import annotations

import argparse
import csv
from pathlib import Path

STYLES = ("-", "--", ":", "-.")


def read_losses(path) -> dict[str, list[float]]:
    """The columns of a loss CSV, as floats."""
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    if not rows:
        raise SystemExit(f"{path}: no epochs")
    return {k: [float(r[k]) for r in rows] for k in rows[0]}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("runs", nargs="+", help="PATH[:LABEL] of a loss CSV")
    p.add_argument("--columns", default="total,val_total", help="comma-separated columns (default: %(default)s)")
    p.add_argument("--out", required=True, help="PNG to write")
    p.add_argument("--title", default="", help="figure title")
    args = p.parse_args(argv)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    columns = args.columns.split(",")
    fig, ax = plt.subplots(figsize=(6.5, 3.8))
    for i, spec in enumerate(args.runs):
        path, _, label = spec.partition(":")
        data = read_losses(path)
        label = label or Path(path).name
        missing = [c for c in columns if c not in data]
        if missing:
            raise SystemExit(f"{path}: no column {', '.join(missing)}")
        for j, c in enumerate(columns):
            ax.plot(data["epoch"], data[c], STYLES[j % len(STYLES)], color=f"C{i}", label=f"{label}: {c}")
        best = ""
        if "val_total" in data:
            k = min(range(len(data["val_total"])), key=data["val_total"].__getitem__)
            best = f", lowest val_total {data['val_total'][k]:.4f} at epoch {int(data['epoch'][k])}"
        print(f"{label}: {len(data['epoch'])} epochs{best}")
    ax.set_yscale("log")
    ax.set_xlabel("epoch")
    ax.set_ylabel("mean loss over the epoch")
    ax.set_title(args.title)
    ax.legend(fontsize="small")
    fig.tight_layout()
    fig.savefig(args.out, dpi=120)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
