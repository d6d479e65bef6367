"""The paper's Table III / IV rows of several ``python -m dhagrasp_warp.evaluate`` outputs, as one markdown table.

    python benchmarks/table3.py "SymOpt data=res/eval_symopt" "Dir2Grasp + TTA=res/eval_d2g_tta" ...

Each argument is NAME=EVALUATION_FOLDER (its table.json, the "all" row); the evaluated dataset's manifest
says how each row was made (generator, the model's epochs and translation scaling, TTA steps).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

COLUMNS = ("grasps", "Q1r", "Q1l", "Q1t", "pen_ro", "pen_lo", "pen_rl_vol", "sigma_t", "grasp_s", "grasp_d",
           "dir_s", "dir_d")
HEADER = ("grasps", "Q1_r", "Q1_l", "Q1_t", "pen_ro cm", "pen_lo cm", "pen_rl vol cm^3", "sigma_t cm",
          "grasp_s %", "grasp_d %", "dir_s %", "dir_d %")


def _cell(key: str, v) -> str:
    if v is None:
        return "/"
    if key in ("grasp_s", "grasp_d", "dir_s", "dir_d"):
        return f"{100 * v:.1f}"
    return str(v) if key == "grasps" else f"{v:.3f}" if key.startswith("Q1") else f"{v:.2f}"


def _made(table: dict) -> str:
    """How the evaluated dataset was made, from its manifest (empty when it has none)."""
    path = Path(table["dataset"]) / "manifest.json"
    if not path.is_file():
        return ""
    m = json.loads(path.read_text())
    parts = [m.get("generator") or m.get("kind", "?")]
    if m.get("model"):
        parts.append(f"{m['model'].get('epochs_run')} epochs, tau/d {m['model']['config'].get('scale_translation')}")
    if m.get("generator") == "dir2grasp":
        parts.append(f"TTA {m['tta']['steps']} steps" if m.get("tta") else "no TTA")
        parts.append("given directions" if (m.get("inputs") or {}).get("directions") else "own directions")
    return "; ".join(parts)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("rows", nargs="+", metavar="NAME=FOLDER")
    args = p.parse_args(argv)
    print("| row | " + " | ".join(HEADER) + " | made by |")
    print("|---|" + "---:|" * len(HEADER) + "---|")
    for item in args.rows:
        name, _, folder = item.partition("=")
        f = Path(folder) / "table.json"
        if not f.is_file():
            print(f"| {name} | " + " | ".join(["-"] * len(HEADER)) + f" | {f} missing |")
            continue
        t = json.loads(f.read_text())
        row = next(r for r in t["rows"] if r["split"] == "all")
        print(f"| {name} | " + " | ".join(_cell(k, row[k]) for k in COLUMNS) + f" | {_made(t)} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
