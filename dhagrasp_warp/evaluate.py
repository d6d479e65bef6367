"""Evaluate a dual-hand dataset folder with the paper's metrics (DHAGrasp Tables III and IV).

    python -m dhagrasp_warp.evaluate DATASET [--out DIR] [--device cuda] [--grid-mm 1]

Prints Table III's columns (Q1r, Q1l, Q1t, pen_ro, pen_lo (cm), pen_rl vol (cm^3), sigma_r, sigma_l,
sigma_t/a (cm)) per split (the manifest entries' ``split`` field, e.g. seen / unseen) and over all
objects, and Table IV's semantic rates (dir_s, dir_d, grasp_s, grasp_d) where the objects carry
part labels and the grasps their target parts (``right_part`` / ``left_part``, as written by
``python -m dhagrasp_warp.labels``) and, for dir_*, predicted ``right_directions`` /
``right_mask`` (and the left ones). Writes ``table.csv``, ``table.json``, ``per_grasp.csv`` and
``distributions.png`` to ``--out`` (default ``DATASET/evaluation``). Definitions: docs/metrics.md.
"""

from __future__ import annotations

import argparse
import csv
import json
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch

from .dataset import Dataset, DatasetError
from .metrics import (MetricsConfig, diversity, directions_hitting, hand_object, part_areas, parts_touching,
                      penetration_volume, q1_batch, semantic_rule)

GRASP_COLUMNS = ("q1_r", "q1_l", "q1_t", "pen_ro", "pen_lo", "pen_rl_vol", "grasp_r", "grasp_l", "dir_r", "dir_l")
TABLE_COLUMNS = ("split", "objects", "grasps", "Q1r", "Q1l", "Q1t", "pen_ro", "pen_lo", "pen_rl_vol",
                 "sigma_r", "sigma_l", "sigma_t", "sigma_a", "dir_s", "dir_d", "grasp_s", "grasp_d")


@dataclass(frozen=True)
class EvalConfig:
    """Settings of an evaluation run."""

    metrics: MetricsConfig = field(default_factory=MetricsConfig)
    hand_points: int = 2048  # hand surface samples (penetration depth, Q1 contacts)
    object_points: int = 2048  # object surface samples (contact maps, part lookup)
    diversity_grasps: int = 100  # grasps per object drawn for sigma (pairs grow quadratically)
    max_grasps: int | None = None  # evaluate at most this many grasps per object (seeded draw)
    batch_size: int = 64
    seed: int = 0
    split_key: str = "split"

    def __post_init__(self):
        for name in ("hand_points", "object_points", "diversity_grasps", "batch_size"):
            if getattr(self, name) < 1:
                raise ValueError(f"EvalConfig.{name} must be >= 1, got {getattr(self, name)}")
        if self.max_grasps is not None and self.max_grasps < 1:
            raise ValueError(f"EvalConfig.max_grasps must be >= 1 or None, got {self.max_grasps}")

    def to_json(self) -> dict:
        return asdict(self)


def _draw(n: int, k: int | None, seed: int) -> np.ndarray:
    return np.arange(n) if k is None or n <= k else np.sort(np.random.default_rng(seed).choice(n, k, replace=False))


class Evaluator:
    """Both hands and their kernels' geometry, built once per run."""

    def __init__(self, device="cpu", cfg: EvalConfig = EvalConfig()):
        from .contact import ContactModel
        from .energies import HandSDF
        from .hand import ShadowHand

        self.cfg, self.device = cfg, torch.device(device)
        self.hands = {s: ShadowHand(s, device=device, n_surface_points=cfg.hand_points, seed=cfg.seed)
                      for s in ("right", "left")}
        self.hsdf = {s: HandSDF(h.link_meshes, device=device) for s, h in self.hands.items()}
        self.contact = {s: ContactModel(h, hand_sdf=self.hsdf[s]) for s, h in self.hands.items()}

    def evaluate_object(self, obj, grasps: dict) -> tuple[dict, dict]:
        """Per-grasp metrics (SI units; NaN where a semantic rate does not apply) and the object's
        diversity values (m) for the normalised ``obj`` and its grasp arrays."""
        from .energies import MeshSDF

        if "left_pose" not in grasps:
            raise DatasetError(f"{obj.code}: grasps have no left_pose (not a dual-hand dataset)")
        cfg, dev = self.cfg, self.device
        rows = _draw(len(grasps["right_pose"]), cfg.max_grasps, cfg.seed)
        pose = {s: torch.as_tensor(grasps[f"{s}_pose"][rows], dtype=torch.float32, device=dev) for s in self.hands}
        scale = torch.as_tensor(grasps["scale"][rows], dtype=torch.float32, device=dev)
        sdf = MeshSDF(obj.vertices, obj.faces, device=dev, name=obj.code)
        semantic = obj.face_part is not None and "right_part" in grasps and "left_part" in grasps
        if semantic:
            pts, nrm, face = obj.sample_surface(cfg.object_points, seed=cfg.seed)
            unit = torch.as_tensor(pts, dtype=torch.float32, device=dev)
            normals = torch.as_tensor(nrm, dtype=torch.float32, device=dev)
            point_part = torch.as_tensor(obj.face_part[face], dtype=torch.long, device=dev)
            areas = part_areas(obj)
            small = torch.as_tensor(areas < areas.max(), device=dev)
        out = {k: [] for k in GRASP_COLUMNS}
        for i in range(0, len(rows), cfg.batch_size):
            sl = slice(i, i + cfg.batch_size)
            ho = {s: hand_object(self.hands[s], sdf, pose[s][sl], scale[sl], cfg.metrics) for s in self.hands}
            out["q1_r"].append(q1_batch([ho["right"]], cfg.metrics))
            out["q1_l"].append(q1_batch([ho["left"]], cfg.metrics))
            out["q1_t"].append(q1_batch([ho["right"], ho["left"]], cfg.metrics))
            out["pen_ro"].append(ho["right"].penetration.cpu().numpy())
            out["pen_lo"].append(ho["left"].penetration.cpu().numpy())
            T = {s: self.hands[s].link_transforms(pose[s][sl]) for s in self.hands}
            out["pen_rl_vol"].append(penetration_volume(self.hsdf["right"], T["right"], self.hsdf["left"], T["left"],
                                                        cfg.metrics.grid_spacing).numpy())
            for s, key in (("right", "r"), ("left", "l")):
                nan = np.full(len(scale[sl]), np.nan)
                grasp_ok, dir_ok = nan, nan.copy()
                if semantic:
                    target = torch.as_tensor(grasps[f"{s}_part"][rows][sl], dtype=torch.long, device=dev)
                    valid = (target >= 0).cpu().numpy()
                    t = target.clamp_min(0)
                    hc = self.contact[s](pose[s][sl], unit[None] * scale[sl, None, None], normals.expand(len(t), -1, -1))
                    ok = semantic_rule(parts_touching(hc.part, point_part, t), small[t]).cpu().numpy()
                    grasp_ok = np.where(valid, ok, np.nan)
                    if f"{s}_directions" in grasps and f"{s}_mask" in grasps:
                        D = torch.as_tensor(grasps[f"{s}_directions"][rows][sl], dtype=torch.float32, device=dev)
                        M = torch.as_tensor(grasps[f"{s}_mask"][rows][sl], dtype=torch.bool, device=dev)
                        hit = directions_hitting(sdf, D, M, unit.mean(0).expand(len(t), 3), unit, point_part, t)
                        dir_ok = np.where(valid, semantic_rule(hit, small[t]).cpu().numpy(), np.nan)
                out[f"grasp_{key}"].append(grasp_ok)
                out[f"dir_{key}"].append(dir_ok)
        per_grasp = {k: np.concatenate(v) if v else np.zeros(0) for k, v in out.items()}
        return per_grasp, self.object_diversity(pose, grasps.get("label", None), rows)

    def object_diversity(self, pose: dict, labels, rows: np.ndarray) -> dict:
        """sigma_r, sigma_l, sigma_t (both hands) over drawn grasps, sigma_a within affordance labels."""
        cfg = self.cfg
        pick = _draw(len(rows), cfg.diversity_grasps, cfg.seed + 1)
        verts = {s: self.hands[s].mesh(pose[s][pick])[0] for s in self.hands}
        both = torch.cat((verts["right"], verts["left"]), dim=1)
        sig = {"sigma_r": diversity(verts["right"]), "sigma_l": diversity(verts["left"]), "sigma_t": diversity(both)}
        groups = []
        if labels is not None:
            lab = np.asarray(labels)[rows][pick]
            groups = [diversity(both[torch.as_tensor(lab == g)]) for g in np.unique(lab[lab != ""])
                      if (lab == g).sum() >= 2]
        sig["sigma_a"] = float(np.mean(groups)) if groups else float("nan")
        return sig


def _mean(x) -> float:
    x = np.asarray(x, dtype=np.float64)
    x = x[np.isfinite(x)]
    return float(x.mean()) if len(x) else float("nan")


def summarise(per_grasp: dict, per_object: list[dict]) -> list[dict]:
    """Table rows (paper units: cm, cm^3, fractions) per split and over ``all``."""
    splits = sorted({o["split"] for o in per_object if o["split"] is not None})
    rows = []
    for split in splits + ["all"]:
        objs = [o for o in per_object if split == "all" or o["split"] == split]
        m = np.isin(per_grasp["code"], [o["code"] for o in objs])
        g = {k: np.asarray(per_grasp[k])[m] for k in GRASP_COLUMNS}
        sem = {}
        for name in ("grasp", "dir"):
            r, l = g[f"{name}_r"], g[f"{name}_l"]
            have = np.isfinite(r) & np.isfinite(l)
            sem[f"{name}_s"] = float(((r == 1) | (l == 1))[have].mean()) if have.any() else float("nan")
            sem[f"{name}_d"] = float(((r == 1) & (l == 1))[have].mean()) if have.any() else float("nan")
        rows.append({
            "split": split, "objects": len(objs), "grasps": int(m.sum()),
            "Q1r": _mean(g["q1_r"]), "Q1l": _mean(g["q1_l"]), "Q1t": _mean(g["q1_t"]),
            "pen_ro": 100 * _mean(g["pen_ro"]), "pen_lo": 100 * _mean(g["pen_lo"]),
            "pen_rl_vol": 1e6 * _mean(g["pen_rl_vol"]),
            **{k: 100 * _mean([o[k] for o in objs]) for k in ("sigma_r", "sigma_l", "sigma_t", "sigma_a")},
            **sem,
        })
    return rows


def format_tables(rows: list[dict], title: str) -> str:
    """Table III's columns, then Table IV's semantic rates; '/' where a value does not apply."""
    def f(v, fmt):
        return "/" if v is None or (isinstance(v, float) and not np.isfinite(v)) else format(v, fmt)

    head = (f"{'split':<10}{'objects':>8}{'grasps':>8} | {'Q1r':>7}{'Q1l':>7}{'Q1t':>7}{'pen_ro':>8}{'pen_lo':>8}"
            f"{'pen_rl vol':>11} | {'sigma_r':>8}{'sigma_l':>8}{'sigma_t/a':>10}")
    lines = [f"Table III - {title}", "  pen in cm, vol in cm^3, sigma in cm; sigma_t/a: per affordance when labelled, "
             "else both hands", head, "-" * len(head)]
    for r in rows:
        sta = r["sigma_a"] if np.isfinite(r["sigma_a"]) else r["sigma_t"]
        lines.append(f"{r['split']:<10}{r['objects']:>8}{r['grasps']:>8} | {f(r['Q1r'], '.4f'):>7}{f(r['Q1l'], '.4f'):>7}"
                     f"{f(r['Q1t'], '.4f'):>7}{f(r['pen_ro'], '.3f'):>8}{f(r['pen_lo'], '.3f'):>8}"
                     f"{f(r['pen_rl_vol'], '.3f'):>11} | {f(r['sigma_r'], '.3f'):>8}{f(r['sigma_l'], '.3f'):>8}"
                     f"{f(sta, '.3f'):>10}")
    head = f"{'split':<10} | {'dir_s':>7}{'dir_d':>7}{'grasp_s':>9}{'grasp_d':>9}"
    lines += ["", "Table IV - semantic correctness", head, "-" * len(head)]
    for r in rows:
        pct = [f(100 * r[k], '.1f') + ("%" if np.isfinite(r[k]) else "") for k in ("dir_s", "dir_d", "grasp_s", "grasp_d")]
        lines.append(f"{r['split']:<10} | {pct[0]:>7}{pct[1]:>7}{pct[2]:>9}{pct[3]:>9}")
    return "\n".join(lines)


def plot_distributions(per_grasp: dict, path: Path) -> None:
    """Histograms of the per-grasp Q1 values, penetration depths (cm) and volumes (cm^3)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = [("q1_r", "Q1r", 1), ("q1_l", "Q1l", 1), ("q1_t", "Q1t", 1),
              ("pen_ro", "pen_ro (cm)", 100), ("pen_lo", "pen_lo (cm)", 100), ("pen_rl_vol", "pen_rl vol (cm^3)", 1e6)]
    fig, axes = plt.subplots(2, 3, figsize=(12, 6.5))
    for ax, (key, label, unit) in zip(axes.ravel(), panels):
        ax.hist(np.asarray(per_grasp[key], dtype=np.float64) * unit, bins=30, color="tab:blue")
        ax.set_xlabel(label)
        ax.set_ylabel("grasps")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def evaluate_dataset(folder, cfg: EvalConfig = EvalConfig(), device="cpu", codes=None, progress: bool = True):
    """Per-grasp metrics (dict of arrays with ``code`` and ``index`` columns), per-object entries,
    and the summary rows of a dataset folder."""
    from tqdm import tqdm

    ds = Dataset(folder)
    ev = Evaluator(device, cfg)
    columns = {k: [] for k in ("code", "index") + GRASP_COLUMNS}
    per_object = []
    for code in tqdm(codes or ds.codes, desc="evaluating", unit="obj", disable=not progress):
        if code not in ds.objects:
            raise DatasetError(f"{folder}: no object {code!r} in the manifest")
        grasps = ds.grasps(code)
        if len(grasps["right_pose"]) == 0:
            continue
        metrics, sigma = ev.evaluate_object(ds.load_object(code), grasps)
        n = len(metrics["q1_r"])
        columns["code"].append(np.full(n, code, dtype=object))
        columns["index"].append(_draw(len(grasps["right_pose"]), cfg.max_grasps, cfg.seed))
        for k in GRASP_COLUMNS:
            columns[k].append(metrics[k])
        per_object.append({"code": code, "split": ds.objects[code].get(cfg.split_key), "grasps": n, **sigma})
    if not per_object:
        raise DatasetError(f"{folder}: no grasps to evaluate")
    per_grasp = {k: np.concatenate(v) for k, v in columns.items()}
    return per_grasp, per_object, summarise(per_grasp, per_object)


def write_outputs(out: Path, rows: list[dict], per_grasp: dict, per_object: list[dict], meta: dict,
                  plot: bool = True) -> None:
    """table.csv, table.json, per_grasp.csv and (``plot``) distributions.png under ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    with open(out / "table.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=TABLE_COLUMNS)
        w.writeheader()
        w.writerows(rows)
    clean = [{k: (None if isinstance(v, float) and not np.isfinite(v) else v) for k, v in r.items()} for r in rows]
    objs = [{k: (None if isinstance(v, float) and not np.isfinite(v) else v) for k, v in o.items()} for o in per_object]
    (out / "table.json").write_text(json.dumps({**meta, "units": {"pen": "cm", "vol": "cm^3", "sigma": "cm"},
                                                "rows": clean, "objects": objs}, indent=2))
    units = {"pen_ro": ("pen_ro_cm", 100.0), "pen_lo": ("pen_lo_cm", 100.0), "pen_rl_vol": ("pen_rl_vol_cm3", 1e6)}
    with open(out / "per_grasp.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(("code", "index") + tuple(units.get(k, (k,))[0] for k in GRASP_COLUMNS))
        for i in range(len(per_grasp["code"])):
            w.writerow([per_grasp["code"][i], int(per_grasp["index"][i])]
                       + [float(per_grasp[k][i]) * units.get(k, (k, 1.0))[1] for k in GRASP_COLUMNS])
    if plot:
        plot_distributions(per_grasp, out / "distributions.png")


PROG = "python -m dhagrasp_warp.evaluate"


def build_parser() -> argparse.ArgumentParser:
    from . import cli

    p = cli.ArgumentParser(prog=PROG, description="The paper's grasp metrics (Tables III, IV) of a dual-hand dataset.")
    p.add_argument("dataset", help="dataset folder (manifest.json, objects/, grasps/ with left_pose)")
    p.add_argument("--out", help="output folder (default: DATASET/evaluation)")
    cli.add_device(p)
    p.add_argument("--grid-mm", type=cli.positive_float, default=1e3 * MetricsConfig.grid_spacing,
                   help="pen_rl vol grid step (mm)")
    p.add_argument("--hand-points", type=cli.positive_int, default=EvalConfig.hand_points,
                   help="surface points per hand")
    p.add_argument("--object-points", type=cli.positive_int, default=EvalConfig.object_points,
                   help="object surface points")
    cli.add_max_grasps(p, "evaluate at most this many grasps per object (seeded draw; default: all)")
    p.add_argument("--diversity-grasps", type=cli.positive_int, default=EvalConfig.diversity_grasps,
                   help="grasps per object drawn for the diversity metric")
    p.add_argument("--batch-size", type=cli.positive_int, default=EvalConfig.batch_size, help="grasps per batch")
    p.add_argument("--split-key", default="split", help="manifest object field that names the split")
    p.add_argument("--seed", type=int, default=0, help="seed of the draws")
    cli.add_objects(p, nargs="*")
    p.add_argument("--no-plot", action="store_true", help="no distributions.png")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    return p


def parse_args(argv=None) -> argparse.Namespace:
    return build_parser().parse_args(argv)


def _main(argv=None) -> int:
    from . import cli

    args = parse_args(argv)
    cli.start(args, args.device)
    cli.check_dataset(args.dataset, args.objects)
    out = Path(args.out) if args.out else Path(args.dataset) / "evaluation"
    cli.check_out_dir(out)
    cfg = EvalConfig(metrics=MetricsConfig(grid_spacing=args.grid_mm * 1e-3), hand_points=args.hand_points,
                     object_points=args.object_points, diversity_grasps=args.diversity_grasps,
                     max_grasps=args.max_grasps, batch_size=args.batch_size, seed=args.seed,
                     split_key=args.split_key)
    per_grasp, per_object, rows = evaluate_dataset(args.dataset, cfg, args.device, args.objects, not args.quiet)
    print(format_tables(rows, str(args.dataset)))
    write_outputs(out, rows, per_grasp, per_object, {"dataset": str(args.dataset), "config": cfg.to_json(),
                                                     "device": args.device}, plot=not args.no_plot)
    print(f"\nwrote {out}/table.csv, table.json, per_grasp.csv" + ("" if args.no_plot else ", distributions.png"))
    if not args.no_plot:
        print(f"plot: {out / 'distributions.png'}")
    return 0


def main(argv=None) -> int:
    """``python -m dhagrasp_warp.evaluate``; bad input: one line, exit code 2 (dhagrasp_warp.cli)."""
    from . import cli

    return cli.command(PROG)(_main)(argv)


if __name__ == "__main__":
    raise SystemExit(main())
