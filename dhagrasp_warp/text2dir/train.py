"""Training Text2Dir on a labelled dataset (``python -m dhagrasp_warp.labels`` output, DualHands-Sem).

Per object: ``n_surface`` surface samples of the normalised mesh (seeded); per grasp: the label
text (the template), log(scale), D = [right_directions, left_directions] and M from the masks.
Each step draws a batch of grasps and ``cfg.n_points`` of its object's samples at random.
The run writes ``OUT/text2dir.pt`` (weights, config, vocabulary), ``OUT/config.json``,
``OUT/loss.csv`` and ``OUT/loss.png``, and keeps ``OUT/resume.pt`` (every ``checkpoint_minutes`` and
at the end) so that ``resume=True`` goes on from there after a kill or a ``max_minutes`` stop.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch

from ..store.atomic import atomic_write_text
from ..store.errors import DatasetError
from ..store.layout import grasps_path, mesh_relpath
from ..store.reader import Dataset
from ..store.writer import DatasetWriter
from ..resume import TrainingState, write_loss_history
from .model import Text2Dir, Text2DirConfig
from .parser import Vocabulary

GRASP_KEYS = ("label", "scale", "right_directions", "right_mask", "left_directions", "left_mask")


@dataclass(frozen=True)
class TrainConfig:
    """Optimisation settings of one run."""

    epochs: int = 200
    batch_size: int = 64
    lr: float = 3e-4
    weight_decay: float = 1e-4
    n_surface: int = 2048  # surface samples kept per object
    seed: int = 0
    max_minutes: float | None = None  # stop after the epoch that passes this wall time (None: run all epochs)
    checkpoint_minutes: float = 5.0  # how often OUT/resume.pt is rewritten
    stretch: float = 0.0  # augmentation: each sample's object stretched by exp(U(-a, a)) along each axis (0: off)
    ema: float = 0.0  # decay of an exponential moving average of the weights, saved as the model (0: off)

    def __post_init__(self):
        if self.epochs < 1 or self.batch_size < 1 or self.lr <= 0 or self.n_surface < 1:
            raise ValueError(f"TrainConfig: epochs, batch_size, n_surface must be >= 1 and lr > 0, got {self}")
        if not 0.0 <= self.stretch <= 1.0 or not 0.0 <= self.ema < 1.0:
            raise ValueError(f"TrainConfig: need 0 <= stretch <= 1 and 0 <= ema < 1, got {self.stretch}, {self.ema}")
        if self.max_minutes is not None and not self.max_minutes > 0:
            raise ValueError(f"TrainConfig: max_minutes must be > 0 (or None), got {self.max_minutes}")


@dataclass
class LabelledData:
    """Training arrays of a labelled dataset, all on one device."""

    surface: torch.Tensor  # (O, S, 3) normalised object samples
    obj: torch.Tensor  # (G,) object index of each grasp
    log_scale: torch.Tensor  # (G,)
    texts: list[str]  # (G,) formatted labels
    D: torch.Tensor  # (G, 2, 6, 3)
    M: torch.Tensor  # (G, 2, 6) float 0/1
    vocabulary: Vocabulary
    codes: list[str]

    def __len__(self) -> int:
        return len(self.texts)


def load_labelled(folder: str | Path, n_surface: int = 2048, seed: int = 0, codes: list[str] | None = None,
                  device="cpu") -> LabelledData:
    """Read the labelled grasps of ``folder`` (only ``codes`` if given); raises DatasetError on missing keys."""
    ds = Dataset(folder)
    codes = list(codes or ds.codes)
    surface, obj, log_scale, texts, D, M, parts = [], [], [], [], [], [], {}
    for i, code in enumerate(codes):
        g = ds.grasps(code)
        missing = [k for k in GRASP_KEYS if k not in g]
        if missing:
            raise DatasetError(f"{grasps_path(ds.folder, code)}: missing {', '.join(missing)} "
                               f"(not a labelled dataset: run python -m dhagrasp_warp.labels)")
        keep = np.flatnonzero(g["label"] != "")
        o = ds.load_object(code)
        entry = ds.objects[code]
        category = entry.get("category") or o.category
        if not category or not o.part_names:
            raise DatasetError(f"{ds.folder}: object {code!r} has no category or part names")
        parts.setdefault(category, tuple(o.part_names))
        surface.append(o.sample_surface(n_surface, seed=seed)[0])
        obj.append(np.full(len(keep), i))
        log_scale.append(np.log(g["scale"][keep]))
        texts += [str(t) for t in g["label"][keep]]
        D.append(np.stack((g["right_directions"][keep], g["left_directions"][keep]), axis=1))
        M.append(np.stack((g["right_mask"][keep], g["left_mask"][keep]), axis=1))
    if not texts:
        raise DatasetError(f"{ds.folder}: no labelled grasps")
    t = lambda a, dt=torch.float32: torch.as_tensor(np.concatenate(a) if isinstance(a, list) else a, dtype=dt, device=device)
    return LabelledData(t(np.stack(surface)), t(obj, torch.long), t(log_scale), texts, t(D), t(M),
                        Vocabulary(parts), codes)


def _radius(points: torch.Tensor) -> torch.Tensor:
    """(B,) largest distance of each cloud's points (B, N, 3) from its bounding-box centre."""
    centre = 0.5 * (points.amax(dim=1) + points.amin(dim=1))
    return (points - centre[:, None]).norm(dim=-1).amax(dim=1)


def stretch_batch(points: torch.Tensor, log_scale: torch.Tensor, D: torch.Tensor, amount: float,
                  generator: torch.Generator) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Each sample's object stretched about its point mean by exp(U(-amount, amount)) along each axis,
    then scaled back to its radius (the normalised frame), log_scale moved by that scaling: the
    object is another of plausible proportions, physically as large along its longest extent.
    Affordance directions (from the point mean, as the labels measure them) map as the surface does:
    d -> normalise(a * d) (zero rows stay zero)."""
    B, dev = len(points), points.device
    a = torch.exp((2 * torch.rand(B, 1, 3, device=dev, generator=generator) - 1) * amount)
    centre = points.mean(dim=1, keepdim=True)
    stretched = centre + (points - centre) * a
    k = _radius(points) / _radius(stretched)
    stretched = centre + (stretched - centre) * k[:, None, None]
    return stretched, log_scale - torch.log(k), torch.nn.functional.normalize(D * a[:, None], dim=-1)


class WeightAverage:
    """Exponential moving average of a model's trainable weights (``decay`` a step); what is saved
    as the trained model when on. ``state_dict`` / ``load_state_dict`` let a resumed run keep it."""

    def __init__(self, model: torch.nn.Module, decay: float):
        self.decay = decay
        self.shadow = {n: p.detach().clone() for n, p in model.named_parameters() if p.requires_grad}

    @torch.no_grad()
    def update(self, model: torch.nn.Module) -> None:
        for n, p in model.named_parameters():
            if n in self.shadow:
                self.shadow[n].lerp_(p, 1.0 - self.decay)

    def state_dict(self) -> dict[str, torch.Tensor]:
        return dict(self.shadow)

    def load_state_dict(self, state: dict[str, torch.Tensor]) -> None:
        for n, v in self.shadow.items():
            v.copy_(state[n])

    @torch.no_grad()
    def copy_to(self, model: torch.nn.Module) -> None:
        for n, p in model.named_parameters():
            if n in self.shadow:
                p.copy_(self.shadow[n])


def train(data: LabelledData, out: str | Path, model_cfg: Text2DirConfig = Text2DirConfig(),
          cfg: TrainConfig = TrainConfig(), progress: bool = True, resume: bool = False) -> tuple[Text2Dir, list[dict]]:
    """Train a Text2Dir model on ``data``; writes the checkpoint, config, loss log and plot to ``out``.
    ``resume``: go on from ``out/resume.pt`` (same settings; ``max_minutes`` counts from the restart)."""
    from tqdm import tqdm

    dev = data.D.device
    torch.manual_seed(cfg.seed)
    model = Text2Dir(model_cfg, data.vocabulary).to(dev)
    opt = torch.optim.AdamW([p for p in model.parameters() if p.requires_grad], lr=cfg.lr,
                            weight_decay=cfg.weight_decay)
    g = torch.Generator(device=dev).manual_seed(cfg.seed)
    steps_per_epoch = math.ceil(len(data) / cfg.batch_size)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, cfg.epochs * steps_per_epoch)
    settings = {"model": asdict(model_cfg), "train": {**asdict(cfg), "max_minutes": None, "checkpoint_minutes": None},
                "codes": data.codes, "grasps": len(data)}
    average = WeightAverage(model, cfg.ema) if cfg.ema > 0 else None
    saver = TrainingState(Path(out) / "resume.pt", settings, g, cfg.checkpoint_minutes,
                          model=model, optimiser=opt, scheduler=sched, **({"average": average} if average else {}))
    history = saver.load() if resume and saver.path.exists() else []
    start = time.perf_counter()
    bar = tqdm(range(len(history), cfg.epochs), desc="text2dir", unit="epoch", disable=not progress,
               initial=len(history), total=cfg.epochs)
    for epoch in bar:
        order = torch.randperm(len(data), device=dev, generator=g)
        sums = {"loss": 0.0, "dir": 0.0, "mask": 0.0}
        for b in range(steps_per_epoch):
            idx = order[b * cfg.batch_size:(b + 1) * cfg.batch_size]
            pick = torch.randint(0, data.surface.shape[1], (len(idx), model_cfg.n_points), device=dev, generator=g)
            points, log_scale, D = data.surface[data.obj[idx][:, None], pick], data.log_scale[idx], data.D[idx]
            if cfg.stretch > 0:
                points, log_scale, D = stretch_batch(points, log_scale, D, cfg.stretch, g)
            losses = model.loss(points, log_scale, [data.texts[i] for i in idx.tolist()], D, data.M[idx], generator=g)
            opt.zero_grad(set_to_none=True)
            losses["loss"].backward()
            opt.step()
            sched.step()
            if average is not None:
                average.update(model)
            for k in sums:
                sums[k] += losses[k].item() * len(idx) / len(data)
        history.append({"epoch": epoch, **sums})
        bar.set_postfix(loss=f"{sums['loss']:.4f}")
        if cfg.max_minutes is not None and time.perf_counter() - start > 60 * cfg.max_minutes:
            break
        saver.save_if_due(history)
    saver.save(history)
    if average is not None:
        average.copy_to(model)
    write_run(model, out, model_cfg, cfg, data, history)
    return model, history


def write_run(model: Text2Dir, out, model_cfg: Text2DirConfig, cfg: TrainConfig, data: LabelledData,
              history: list[dict]) -> None:
    out = Path(out)
    info = {"train": asdict(cfg), "epochs_run": len(history), "codes": data.codes, "grasps": len(data),
            "final_loss": history[-1]["loss"]}
    model.save(out / "text2dir.pt", extra=info)
    atomic_write_text(out / "config.json", json.dumps({"model": asdict(model_cfg), **info}, indent=2))
    write_loss_history(history, out / "loss", {"loss": "L1", "dir": "direction branch", "mask": "mask branch"},
                       "Text2Dir training")


def predict_writer(src: str | Path, dst: str | Path, settings: dict, force: bool = False,
                   checkpoint: str | Path | None = None) -> DatasetWriter:
    """The writer of Text2Dir's predictions ``dst`` of the labelled dataset ``src`` (output rule at once)."""
    return DatasetWriter(dst, "text2dir-predictions", "text2dir", config=settings, inputs={"dataset": str(src)},
                         input_paths=[src, checkpoint], force=force, count_key="grasps")


def predict_dataset(model: Text2Dir, src: str | Path, dst: str | Path, codes: list[str] | None = None,
                    guidance: float | None = None, seed: int = 0, force: bool = False,
                    writer: DatasetWriter | None = None, candidates: int = 1) -> dict:
    """Copy the labelled dataset ``src`` to ``dst`` with ``right/left_directions`` and ``_mask``
    replaced by Text2Dir samples for each grasp's label (one draw per grasp, at the median log scale
    of the grasps sharing that label; ``candidates``: :meth:`Text2Dir.sample`'s), so
    ``python -m dhagrasp_warp.evaluate DST`` reports dir_s / dir_d."""
    writer = writer or predict_writer(src, dst, {"guidance": guidance, "seed": seed, "codes": codes,
                                                 "candidates": candidates}, force)
    ds = Dataset(src)
    entries = []
    for code in codes or ds.codes:
        g, obj = ds.grasps(code), ds.load_object(code)
        missing = [k for k in GRASP_KEYS if k not in g]
        if missing:
            raise DatasetError(f"{grasps_path(ds.folder, code)}: missing {', '.join(missing)}")
        points = obj.sample_surface(4 * model.cfg.n_points, seed=seed)[0]
        arrays = dict(g)
        for label in sorted(set(g["label"].tolist()) - {""}):
            rows = np.flatnonzero(g["label"] == label)
            D, M = model.sample(points, float(np.median(np.log(g["scale"][rows]))), label, len(rows), guidance, seed,
                                candidates)
            for h, side in enumerate(("right", "left")):
                arrays[f"{side}_directions"][rows] = D[:, h].cpu().numpy()
                arrays[f"{side}_mask"][rows] = M[:, h].cpu().numpy() >= 0.5
        entry = {**ds.objects[code], "mesh": mesh_relpath(code)}
        writer.write(code, obj, arrays, entry)
        entries.append(entry)
    return writer.finish(objects=entries)
