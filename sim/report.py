"""Outputs of a validation run: per-trial npz, a Table-II-style summary, a plot, and a JSON record."""

from __future__ import annotations

import json
from dataclasses import asdict
from pathlib import Path

import numpy as np

from dhagrasp_warp.dataset import versions

from .scene import DIRECTION_NAMES
from .validate import ValidationResult


def success_rates(result: ValidationResult) -> dict[str, list[float]]:
    """Success % per friction under both rules (a grasp succeeds if all six directions pass)."""
    return {rule: (100.0 * result.success(rule).mean(axis=0)).tolist() for rule in ("ours", "anchors")}


def summary_table(result: ValidationResult) -> str:
    """Markdown table like the paper's Table II: success % per friction, our rule and the anchors'."""
    rates = success_rates(result)
    head = "| rule | " + " | ".join(f"mu={f:g}" for f in result.frictions) + " |"
    rule = "|---|" + "---|" * len(result.frictions)
    rows = [
        "| ours (moved < {:g} cm, turned < {:g} deg) | ".format(100 * result.settings.max_translation,
                                                              result.settings.max_rotation_deg)
        + " | ".join(f"{r:.2f}" for r in rates["ours"]) + " |",
        "| anchors (contact remains) | " + " | ".join(f"{r:.2f}" for r in rates["anchors"]) + " |",
    ]
    return "\n".join([head, rule, *rows]) + f"\n\n{len(result.codes)} grasps, {result.trial_count} trials"


def save_plot(result: ValidationResult, path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rates = success_rates(result)
    fig, ax = plt.subplots(figsize=(5, 3.5))
    ax.plot(result.frictions, rates["ours"], "o-", label="ours: moved < 2 cm, turned < 15 deg")
    ax.plot(result.frictions, rates["anchors"], "s--", label="anchors: contact remains")
    ax.set_xlabel("friction coefficient")
    ax.set_ylabel("success rate (%)")
    ax.set_ylim(0, 100)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def write_report(result: ValidationResult, folder) -> str:
    """Write trials.npz, summary.md, success.png and validation.json into ``folder``; return the table."""
    from ..dataset import atomic_save_npz, atomic_write_text

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    atomic_save_npz(
        folder / "trials.npz", codes=np.array(result.codes), grasp_index=result.grasp_index,
        frictions=result.frictions, directions=np.array(DIRECTION_NAMES), displacement=result.displacement,
        rotation_deg=result.rotation_deg, contact=result.contact, ours=result.ours, anchors=result.anchors,
    )
    table = summary_table(result)
    atomic_write_text(folder / "summary.md", table + "\n")
    save_plot(result, folder / "success.png")
    record = {
        "settings": asdict(result.settings) | {"dt": result.settings.dt, "steps": result.settings.steps},
        "frictions": result.frictions.tolist(),
        "success_percent": success_rates(result),
        "grasps": len(result.codes),
        "trials": result.trial_count,
        "device": result.device,
        "wall_time_s": result.wall_time,
        "trials_per_s": result.trial_count / result.wall_time if result.wall_time > 0 else None,
        "versions": versions(("dhagrasp-warp", "newton", "warp-lang", "mujoco", "mujoco-warp", "numpy")),
    }
    atomic_write_text(folder / "validation.json", json.dumps(record, indent=2))
    return table
