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


def _line_plot(path, x, curves, xlabel: str, ylabel: str, ymax: float) -> None:
    """One figure of ``curves`` [(y, matplotlib format, label, extra keywords)] over ``x``, saved to ``path``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 3.5))
    for y, fmt, label, kw in curves:
        ax.plot(x, y, fmt, label=label, **kw)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_ylim(0, ymax)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def save_plot(result: ValidationResult, path) -> None:
    rates = success_rates(result)
    _line_plot(path, result.frictions, [(rates["ours"], "o-", "ours: moved < 2 cm, turned < 15 deg", {}),
                                        (rates["anchors"], "s--", "anchors: contact remains", {})],
               "friction coefficient", "success rate (%)", 100)


BALANCE_THRESHOLDS = (0.1, 0.15, 0.2, 0.25, 0.3, 0.4, 0.5)   # mu_balance cut-offs of the balance table


def balance_rows(result: ValidationResult, mu_balance: np.ndarray, thresholds=BALANCE_THRESHOLDS) -> list[dict]:
    """Success % per friction (both rules) of the grasps whose ``mu_balance`` (SymOpt's balance test,
    one per grasp of ``result``) is at most each threshold, and of all (``max_mu_balance`` None): what a stricter ``--balance-friction``
    would have kept, and how those grasps held (the same trials; no grasp is simulated again)."""
    mu = np.asarray(mu_balance, np.float64)
    if mu.shape != (len(result.codes),):
        raise ValueError(f"mu_balance must hold one value per grasp ({len(result.codes)}), got shape {mu.shape}")
    rows = []
    for t in (*thresholds, None):
        keep = np.ones(len(mu), bool) if t is None else mu <= t
        rates = {rule: (100.0 * result.success(rule)[keep].mean(axis=0)).tolist() if keep.any() else None
                 for rule in ("ours", "anchors")}
        rows.append({"max_mu_balance": t, "grasps": int(keep.sum()), **rates})
    return rows


def balance_table(rows: list[dict], frictions) -> str:
    """Markdown of :func:`balance_rows`: per cut-off, the grasps it keeps and 'ours / anchors' % per friction."""
    head = "| mu_balance at most | grasps | " + " | ".join(f"mu={f:g} ours / anchors" for f in frictions) + " |"
    lines = [head, "|---|---:|" + "---|" * len(frictions)]
    for r in rows:
        cut = "any" if r["max_mu_balance"] is None else f"{r['max_mu_balance']:g}"
        cells = (["-"] * len(frictions) if r["ours"] is None else
                 [f"{o:.1f} / {a:.1f}" for o, a in zip(r["ours"], r["anchors"])])
        lines.append(f"| {cut} | {r['grasps']} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def save_balance_plot(rows: list[dict], frictions, path) -> None:
    """Success at the lowest friction (both rules) and the share of grasps kept, against the mu_balance cut-off."""
    cut = [r for r in rows if r["max_mu_balance"] is not None and r["ours"] is not None]
    total = rows[-1]["grasps"]
    _line_plot(path, [r["max_mu_balance"] for r in cut],
               [([r["ours"][0] for r in cut], "o-", f"ours at mu={frictions[0]:g}", {}),
                ([r["anchors"][0] for r in cut], "s--", f"anchors at mu={frictions[0]:g}", {}),
                ([100.0 * r["grasps"] / total for r in cut], "^:", "grasps kept (% of all)", {"color": "gray"})],
               "balance cut-off: mu_balance at most", "%", 102)


def save_trials(result: ValidationResult, path) -> None:
    atomic_save_npz(
        path, codes=np.array(result.codes), grasp_index=result.grasp_index,
        frictions=result.frictions, directions=np.array(DIRECTION_NAMES), displacement=result.displacement,
        rotation_deg=result.rotation_deg, contact=result.contact, ours=result.ours, anchors=result.anchors,
        overflow=np.zeros(result.contact.shape, bool) if result.overflow is None else result.overflow,
    )


def write_report(result: ValidationResult, folder, baseline: ValidationResult | None = None,
                 mu_balance: np.ndarray | None = None) -> str:
    """Write trials.npz, summary.md, success.png and validation.json into ``folder`` (with
    ``baseline``: also sources-trials.npz and its rows; with ``mu_balance``, one per grasp: balance.md and
    balance.png, :func:`balance_rows`); return the table."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    save_trials(result, folder / "trials.npz")
    if baseline is not None:
        save_trials(baseline, folder / "sources-trials.npz")
    table = summary_table(result, baseline)
    atomic_write_text(folder / "summary.md", table + "\n")
    save_plot(result, folder / "success.png")
    by_balance = None
    if mu_balance is not None:
        by_balance = balance_rows(result, mu_balance)
        atomic_write_text(folder / "balance.md", balance_table(by_balance, result.frictions) + "\n")
        save_balance_plot(by_balance, result.frictions, folder / "balance.png")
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
        "overflowed_trials": result.overflow_count,  # solver out of contact / constraint room (trials.npz: overflow)
        "sources_success_percent": None if baseline is None else success_rates(baseline),
        "sources_grasps": None if baseline is None else len(baseline.codes),
        "by_mu_balance": by_balance,
        "versions": versions(("dhagrasp-warp", "newton", "warp-lang", "mujoco", "mujoco-warp", "numpy")),
    }
    atomic_write_text(folder / "validation.json", json.dumps(record, indent=2))
    return table
