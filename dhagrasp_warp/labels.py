"""DualHands-Sem labelling (DHAGrasp Sec. III-C): text affordance labels for dual-hand grasps on
part-segmented objects, and the command that turns a SymOpt dataset into a labelled one.

A hand's contact weight is its contact map C summed over the object points in contact (part map
not "none", :mod:`dhagrasp_warp.contact`); the hand is assigned the object part that holds more
than ``min_fraction`` (95 %) of that weight. A grasp is kept when both hands are assigned; its
labels are "<chirality> <category> <part>" per hand and "right <category> <part>, left
<category> <part>" for the pair, the affordance type.

Balancing (per category, over affordance types): with counts n1 >= n2 >= ... of the affordances,
when n1 > 2 n2 the most frequent type is cut to max(round(mean count), n2) grasps, drawn at
random with the run's seed; otherwise nothing is cut.

    python -m dhagrasp_warp.labels SYMOPT_DATASET OUT [--device cuda] [--points 2048]

writes OUT in the project's dataset layout (``dhagrasp_warp.dataset``) with, per grasp, the
source arrays ``right_pose``, ``left_pose``, ``scale``, plus ``source_index``, ``right_part`` /
``left_part`` (index into the object's ``part_names``), ``right_fraction`` / ``left_fraction``,
``right_label`` / ``left_label`` / ``label`` (text), and the affordance directions and masks
``right_directions`` (N, 6, 3), ``right_mask`` (N, 6), ``left_directions``, ``left_mask``
(computed on ``--points`` object samples drawn with ``--seed``). Objects without part labels are
listed as skipped in the manifest.
"""

from __future__ import annotations

import argparse
from collections import Counter
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np
import torch

from .contact import NO_PART, ContactConfig, ContactModel, HandContact
from .store.errors import DatasetError
from .store.layout import mesh_relpath
from .store.reader import Dataset
from .store.writer import DatasetWriter


@dataclass(frozen=True)
class LabelConfig:
    """Settings of one labelling run."""

    min_fraction: float = 0.95  # share of a hand's contact weight that must lie on one part
    n_points: int = 2048  # object surface samples for the contact maps
    seed: int = 0  # surface sampling and balancing draws
    balance: bool = True
    batch_size: int = 128  # grasps per contact batch
    contact: ContactConfig = field(default_factory=ContactConfig)

    def __post_init__(self):
        if not 0.5 <= self.min_fraction <= 1.0:
            raise ValueError(f"LabelConfig.min_fraction must lie in [0.5, 1], got {self.min_fraction}")
        if self.n_points < 1 or self.batch_size < 1:
            raise ValueError(f"LabelConfig.n_points and .batch_size must be >= 1, got {self.n_points}, "
                             f"{self.batch_size}")

    def to_json(self) -> dict:
        return asdict(self)


def part_fractions(hc: HandContact, point_part: torch.Tensor, n_parts: int) -> torch.Tensor:
    """(B, n_parts) share of each hand's contact weight (C over points in contact) on each object
    part, given the part (N,) or (B, N) of every object point; rows without contact are zero."""
    w = torch.where(hc.part != NO_PART, hc.contact, torch.zeros_like(hc.contact)).to(torch.float64)
    idx = point_part.to(hc.part.device).expand_as(hc.part)
    per_part = torch.zeros(w.shape[0], n_parts, dtype=torch.float64, device=w.device).scatter_add_(1, idx, w)
    return per_part / per_part.sum(1, keepdim=True).clamp_min(1e-300)


def assign_parts(fractions: torch.Tensor, min_fraction: float = 0.95) -> torch.Tensor:
    """(B,) int64 part holding more than ``min_fraction`` of the contact, -1 where none does."""
    share, part = fractions.max(dim=1)
    return torch.where(share > min_fraction, part, torch.full_like(part, -1))


def hand_label(side: str, category: str, part: str) -> str:
    """"<chirality> <category> <part>", e.g. "right bottle lid"."""
    return f"{side} {category} {part}"


def grasp_label(category: str, right_part: str, left_part: str) -> str:
    """The dual-hand affordance label, e.g. "right bottle lid, left bottle body"."""
    return f"{hand_label('right', category, right_part)}, {hand_label('left', category, left_part)}"


def balance(affordances: Sequence[str], seed: int = 0) -> np.ndarray:
    """Sorted indices kept by the paper's balancing of one category's affordance labels."""
    labels = np.asarray(affordances)
    keep = np.ones(len(labels), dtype=bool)
    counts = Counter(labels.tolist()).most_common()
    if len(counts) >= 2 and counts[0][1] > 2 * counts[1][1]:
        top, n1 = counts[0]
        target = max(int(round(np.mean([c for _, c in counts]))), counts[1][1])
        members = np.flatnonzero(labels == top)
        drop = np.random.default_rng(seed).choice(members, n1 - target, replace=False)
        keep[drop] = False
    return np.flatnonzero(keep)


class Labeller:
    """Contact models of a right and a left hand, built once for a labelling run."""

    def __init__(self, device="cpu", cfg: LabelConfig = LabelConfig()):
        from .hand import ShadowHand

        self.cfg = cfg
        self.device = torch.device(device)
        self.models = {side: ContactModel(ShadowHand(side, device=device), cfg.contact) for side in ("right", "left")}

    def label_object(self, obj, grasps: dict, category: str) -> dict[str, np.ndarray]:
        """Labels of every grasp (arrays of ``grasps``: ``right_pose``, ``left_pose``, ``scale``) of
        the segmented, normalised ``obj``; unassigned hands get part -1 and an empty label."""
        if obj.face_part is None:
            raise ValueError(f"{obj.code}: object has no part labels")
        if "left_pose" not in grasps:
            raise DatasetError(f"{obj.code}: grasps have no left_pose (not a dual-hand dataset)")
        cfg, dev = self.cfg, self.device
        pts, nrm, face = obj.sample_surface(cfg.n_points, seed=cfg.seed)
        unit = torch.as_tensor(pts, dtype=torch.float32, device=dev)
        normals = torch.as_tensor(nrm, dtype=torch.float32, device=dev)
        point_part = torch.as_tensor(obj.face_part[face], dtype=torch.long, device=dev)
        n, P = len(grasps["right_pose"]), len(obj.part_names)
        out = {f"{s}_{k}": [] for s in ("right", "left") for k in ("part", "fraction", "directions", "mask")}
        for i in range(0, n, cfg.batch_size):
            s = torch.as_tensor(grasps["scale"][i:i + cfg.batch_size], dtype=torch.float32, device=dev)
            points = unit[None] * s[:, None, None]
            for side, model in self.models.items():
                pose = torch.as_tensor(grasps[f"{side}_pose"][i:i + cfg.batch_size], dtype=torch.float32, device=dev)
                hc = model(pose, points, normals.expand_as(points))
                frac = part_fractions(hc, point_part, P)
                part = assign_parts(frac, cfg.min_fraction)
                out[f"{side}_part"].append(part.cpu().numpy())
                out[f"{side}_fraction"].append(frac.max(1).values.cpu().numpy().astype(np.float32))
                out[f"{side}_directions"].append(hc.directions.cpu().numpy())
                out[f"{side}_mask"].append(hc.mask.cpu().numpy())
        arrays = {k: np.concatenate(v) if v else np.zeros((0,)) for k, v in out.items()}
        names = np.asarray(obj.part_names + ("",))
        for side in ("right", "left"):
            arrays[f"{side}_label"] = np.array([hand_label(side, category, names[p]) if p >= 0 else ""
                                                for p in arrays[f"{side}_part"]], dtype=str)
        both = (arrays["right_part"] >= 0) & (arrays["left_part"] >= 0)
        arrays["label"] = np.array([grasp_label(category, names[r], names[l]) if ok else ""
                                    for r, l, ok in zip(arrays["right_part"], arrays["left_part"], both)], dtype=str)
        return arrays


def labels_writer(src: str | Path, dst: str | Path, cfg: LabelConfig, force: bool = False) -> DatasetWriter:
    """The writer of a labelled dataset folder ``dst`` made from ``src`` (applies the output rule)."""
    return DatasetWriter(dst, "dual-hand-labelled", "labels", config=cfg.to_json(), inputs={"dataset": str(src)},
                         input_paths=[src], force=force, count_key="kept")


def label_dataset(src: str | Path, dst: str | Path, cfg: LabelConfig = LabelConfig(), device="cpu",
                  codes: list[str] | None = None, progress: bool = True, force: bool = False) -> dict:
    """Label a dual-hand dataset folder ``src`` into ``dst`` (DualHands-Sem); returns the manifest.
    ``dst`` may not be ``src`` nor hold another dataset; one labelled with other settings is
    replaced only with ``force``."""
    from tqdm import tqdm

    writer = labels_writer(src, dst, cfg, force)
    source = Dataset(src)
    labeller = Labeller(device, cfg)
    kept, skipped = {}, []
    for code in tqdm(codes or source.codes, desc="labelling", unit="obj", disable=not progress):
        obj = source.load_object(code)
        category = obj.category or source.objects[code].get("category")
        if obj.face_part is None or not category:
            skipped.append({"code": code, "reason": "no part labels" if obj.face_part is None else "no category"})
            continue
        grasps = source.grasps(code)
        arrays = labeller.label_object(obj, grasps, category)
        good = np.flatnonzero(arrays["label"] != "")
        if len(good) == 0:
            skipped.append({"code": code, "reason": f"no grasp has > {cfg.min_fraction:.0%} of both hands' "
                                                    f"contact on one part ({len(grasps['right_pose'])} grasps)"})
            continue
        base = {k: grasps[k][good] for k in ("right_pose", "left_pose", "scale")}
        kept[code] = (obj, category, {**base, "source_index": good, **{k: v[good] for k, v in arrays.items()}},
                      len(grasps["right_pose"]))

    by_category: dict[str, list] = {}
    for code, (_, category, a, _) in kept.items():
        by_category.setdefault(category, []).extend((code, i) for i in range(len(a["label"])))
    selected = {code: [] for code in kept}
    for category, members in by_category.items():
        labels = [kept[c][2]["label"][i] for c, i in members]
        chosen = balance(labels, cfg.seed) if cfg.balance else np.arange(len(members))
        for j in chosen:
            selected[members[j][0]].append(members[j][1])

    entries = []
    for code, (obj, category, a, n_source) in kept.items():
        rows = np.asarray(sorted(selected[code]), dtype=np.int64)
        arrays = {k: v[rows] for k, v in a.items()}
        entry = {k: v for k, v in source.objects[code].items() if k not in ("mesh", "code")}
        entry = {**entry, "code": code, "mesh": mesh_relpath(code), "category": category,
                 "part_names": list(obj.part_names), "source_grasps": int(n_source),
                 "labelled": int(len(a["label"])), "kept": int(len(rows)),
                 "affordances": dict(Counter(arrays["label"].tolist()).most_common())}
        writer.write(code, obj, arrays, entry)
        entries.append(entry)
    return writer.finish(device=str(device), skipped=skipped, objects=entries,
                         totals={"objects": len(entries), "kept": int(sum(e["kept"] for e in entries)),
                                 "labelled": int(sum(e["labelled"] for e in entries))})


PROG = "python -m dhagrasp_warp.labels"


def build_parser() -> argparse.ArgumentParser:
    from . import cli

    p = cli.ArgumentParser(prog=PROG, description="Label a SymOpt dual-hand dataset of part-segmented objects "
                                                  "(DualHands-Sem).")
    p.add_argument("dataset", help="input dataset folder (manifest.json, objects/, grasps/ with left_pose)")
    p.add_argument("out", help="output folder for the labelled dataset")
    cli.add_device(p)
    p.add_argument("--points", type=cli.positive_int, default=LabelConfig.n_points, help="object surface samples")
    p.add_argument("--min-fraction", type=cli.positive_float, default=LabelConfig.min_fraction,
                   help="share of a hand's contact that must lie on one part")
    p.add_argument("--no-balance", action="store_true", help="keep every labelled grasp")
    p.add_argument("--seed", type=int, default=0, help="seed of the surface samples and the balancing draw")
    cli.add_objects(p, nargs="*")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.add_argument("--force", action="store_true", help="replace an output labelled with other settings")
    return p


def parse_args(argv=None) -> argparse.Namespace:
    return build_parser().parse_args(argv)


def _main(argv=None) -> int:
    from . import cli

    args = parse_args(argv)
    cli.start(args, args.device)
    cli.check_dataset(args.dataset, args.objects)
    cli.check_out_dir(args.out, "OUT")
    cfg = LabelConfig(min_fraction=args.min_fraction, n_points=args.points, seed=args.seed,
                      balance=not args.no_balance)
    manifest = label_dataset(args.dataset, args.out, cfg, args.device, args.objects, progress=not args.quiet,
                             force=args.force)
    t = manifest["totals"]
    print(f"{t['objects']} objects, {t['labelled']} grasps labelled, {t['kept']} kept after balancing "
          f"-> {args.out}; {len(manifest['skipped'])} objects skipped")
    for s in manifest["skipped"]:
        print(f"  skipped {s['code']}: {s['reason']}")
    return 0


def main(argv=None) -> int:
    """``python -m dhagrasp_warp.labels``; bad input: one line, exit code 2 (dhagrasp_warp.cli)."""
    from . import cli

    return cli.command(PROG)(_main)(argv)


if __name__ == "__main__":
    raise SystemExit(main())
