"""Outputs of a validation run: per-trial npz, a Table-II-style summary, a plot, and a JSON record."""

from __future__ import annotations

import json
from dataclasses import asdict
from pathlib import Path

import numpy as np

from ..store.atomic import atomic_save_npz, atomic_write_text
from ..store.layout import versions
from .scene import DIRECTION_NAMES
from .validate import ValidationResult


def success_rates(result: ValidationResult) -> dict[str, list[float]]:
    """Success % per friction under both rules (a grasp succeeds if all six directions pass)."""
    return {rule: (100.0 * result.success(rule).mean(axis=0)).tolist() for rule in ("ours", "anchors")}


def _rule_rows(result: ValidationResult, label: str = "") -> list[str]:
    rates = success_rates(result)
    ours = "ours (moved < {:g} cm, turned < {:g} deg)".format(100 * result.settings.max_translation,
                                                            result.settings.max_rotation_deg)
    return [f"| {label}{name} | " + " | ".join(f"{r:.2f}" for r in rates[key]) + " |"
            for key, name in (("ours", ours), ("anchors", "anchors (contact remains)"))]


def summary_table(result: ValidationResult, baseline: ValidationResult | None = None) -> str:
    """Markdown table like the paper's Table II: success % per friction, our rule and the anchors';
    with ``baseline`` (the single-hand sources) its rows below the dataset's."""
    head = "| rule | " + " | ".join(f"mu={f:g}" for f in result.frictions) + " |"
    rule = "|---|" + "---|" * len(result.frictions)
    rows = _rule_rows(result, "dual-hand, " if baseline is not None else "")
    foot = f"\n\n{len(result.codes)} grasps, {result.trial_count} trials"
    if baseline is not None:
        rows += _rule_rows(baseline, "single-hand sources, ")
        foot += f"; single-hand sources: {len(baseline.codes)} grasps, {baseline.trial_count} trials"
    return "\n".join([head, rule, *rows]) + foot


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


def save_trials(result: ValidationResult, path) -> None:
    atomic_save_npz(
        path, codes=np.array(result.codes), grasp_index=result.grasp_index,
        frictions=result.frictions, directions=np.array(DIRECTION_NAMES), displacement=result.displacement,
        rotation_deg=result.rotation_deg, contact=result.contact, ours=result.ours, anchors=result.anchors,
    )


def write_report(result: ValidationResult, folder, baseline: ValidationResult | None = None) -> str:
    """Write trials.npz, summary.md, success.png and validation.json into ``folder`` (with
    ``baseline``: also sources-trials.npz and its rows); return the table."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    save_trials(result, folder / "trials.npz")
    if baseline is not None:
        save_trials(baseline, folder / "sources-trials.npz")
    table = summary_table(result, baseline)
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
        "build_time_s": result.build_time,  # of wall_time: building models and solvers, capturing graphs
        "peak_device_mib": result.peak_device_bytes / 2**20,
        "sources_success_percent": None if baseline is None else success_rates(baseline),
        "sources_grasps": None if baseline is None else len(baseline.codes),
        "versions": versions(("dhagrasp-warp", "newton", "warp-lang", "mujoco", "mujoco-warp", "numpy")),
    }
    atomic_write_text(folder / "validation.json", json.dumps(record, indent=2))
    return table
