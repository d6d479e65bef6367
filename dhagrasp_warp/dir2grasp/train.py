"""Dir2Grasp training on a dual-hand dataset folder (a SymOpt output; no text needed).

:func:`build_training_set` samples each object (at each grasp scale) once and labels every grasp
with its contact map C, part map P and affordance directions D, M (:mod:`dhagrasp_warp.contact`);
:func:`train` fits the model with Adam on L_2 (:mod:`.losses`); given a ``state`` file it keeps
the run's full state there (every ``checkpoint_minutes`` and at the end), and ``resume=True`` goes on
from it after a kill or a ``max_minutes`` stop. Given a held-out set (``val``: other objects, never other
grasps of the training objects) it measures L_2 there after every epoch and returns the weights of the epoch
where it was lowest (model selection; ``patience`` stops a run that has not improved for that many epochs).
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from ..contact import ContactConfig, ContactModel
from ..dataset import Dataset, DatasetError
from ..dual_hands import DualHands
from ..energies import MeshSDF
from ..resume import TrainingState
from .losses import LossConfig, dir2grasp_loss
from .model import Dir2Grasp, Dir2GraspConfig, object_diameter


@dataclass(frozen=True)
class TrainConfig:
    """Optimiser settings."""

    epochs: int = 100
    batch_size: int = 32
    lr: float = 1e-3
    hand_points: int = 1024  # hand surface points for L_hand's V and L_pen
    seed: int = 0
    max_minutes: float | None = None  # stop after the epoch that passes this wall time (None: run all epochs)
    checkpoint_minutes: float = 5.0  # how often the state file is rewritten
    patience: int | None = None  # with a held-out set: stop after this many epochs without a lower held-out L_2

    def __post_init__(self):
        if self.epochs < 1 or self.batch_size < 1 or self.lr <= 0 or self.hand_points < 1:
            raise ValueError(f"TrainConfig: epochs, batch_size, hand_points must be >= 1 and lr > 0, got {self}")
        if self.patience is not None and self.patience < 1:
            raise ValueError(f"TrainConfig: patience must be >= 1 (or None), got {self.patience}")
        if self.max_minutes is not None and not self.max_minutes > 0:
            raise ValueError(f"TrainConfig: max_minutes must be > 0 (or None), got {self.max_minutes}")

    def to_json(self) -> dict:
        return asdict(self)


@dataclass
class TrainingSet:
    """S object clouds (one per object and scale) and G labelled dual-hand grasps on them."""

    codes: list[str]  # (S,) object code of each cloud
    scale: list[float]  # (S,) object scale of each cloud
    meshes: list[tuple[np.ndarray, np.ndarray]]  # (S,) physical vertices, faces
    points: torch.Tensor  # (S, N, 3) physical surface samples
    normals: torch.Tensor  # (S, N, 3)
    diameter: torch.Tensor  # (S,) d
    cloud: torch.Tensor  # (G,) int64 cloud of each grasp
    row: torch.Tensor  # (G,) int64 row of each grasp in its object's grasp file
    pose: torch.Tensor  # (G, 2, 31) right, left
    contact: torch.Tensor  # (G, N, 2)
    part: torch.Tensor  # (G, N, 2) int64
    directions: torch.Tensor  # (G, 2, 6, 3)
    mask: torch.Tensor  # (G, 2, 6) bool
    meta: dict = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.cloud)


def build_training_set(folder, n_points: int = 2048, device="cpu", codes=None, seed: int = 0,
                       contact_cfg: ContactConfig = ContactConfig(), chunk: int = 256,
                       progress: bool = False) -> TrainingSet:
    """Label every dual-hand grasp of the dataset folder (objects ``codes``, default all)."""
    ds = Dataset(folder)
    codes = list(codes) if codes else ds.codes
    hands = DualHands.build(n_points=64, device=device, seed=seed)  # the contact model needs no surface points
    right, left = ContactModel(hands.right, contact_cfg), ContactModel(hands.left, contact_cfg)
    out = {k: [] for k in ("codes", "scale", "meshes", "points", "normals", "diameter", "cloud", "row", "pose",
                           "contact", "part", "directions", "mask")}
    for code in tqdm(codes, desc="labelling", unit="obj", disable=not progress):
        grasps = ds.grasps(code)
        if "left_pose" not in grasps:
            raise DatasetError(f"{folder}: object {code} has no left_pose (Dir2Grasp needs a dual-hand dataset)")
        obj = ds.load_object(code)
        pts, nrm, _ = obj.sample_surface(n_points, seed=seed)
        for s in np.unique(grasps["scale"]):
            idx = np.flatnonzero(grasps["scale"] == s)
            p = torch.as_tensor(pts * s, dtype=torch.float32, device=device)
            n = torch.as_tensor(nrm, dtype=torch.float32, device=device)
            c = len(out["codes"])
            out["codes"].append(code)
            out["scale"].append(float(s))
            out["meshes"].append((obj.vertices * s, obj.faces))
            out["points"].append(p)
            out["normals"].append(n)
            out["diameter"].append(object_diameter(obj.vertices * s))
            for k in range(0, len(idx), chunk):
                rp = torch.as_tensor(grasps["right_pose"][idx[k:k + chunk]], dtype=torch.float32, device=device)
                lp = torch.as_tensor(grasps["left_pose"][idx[k:k + chunk]], dtype=torch.float32, device=device)
                hr, hl = right(rp, p, n), left(lp, p, n)
                out["cloud"].append(torch.full((len(rp),), c, dtype=torch.long, device=device))
                out["row"].append(torch.as_tensor(idx[k:k + chunk], dtype=torch.long, device=device))
                out["pose"].append(torch.stack((rp, lp), 1))
                out["contact"].append(torch.stack((hr.contact, hl.contact), -1))
                out["part"].append(torch.stack((hr.part, hl.part), -1))
                out["directions"].append(torch.stack((hr.directions, hl.directions), 1))
                out["mask"].append(torch.stack((hr.mask, hl.mask), 1))
    if not out["cloud"]:
        raise DatasetError(f"{folder}: no grasps to train on (objects {codes})")
    return TrainingSet(
        codes=out["codes"], scale=out["scale"], meshes=out["meshes"], points=torch.stack(out["points"]),
        normals=torch.stack(out["normals"]),
        diameter=torch.tensor(out["diameter"], dtype=torch.float32, device=device),
        **{k: torch.cat(out[k]) for k in ("cloud", "row", "pose", "contact", "part", "directions", "mask")},
        meta={"dataset": Path(folder).name, "n_points": n_points, "seed": seed, "contact": contact_cfg.to_json()})


def held_out_split(folder, codes=None, fraction: float = 0.1, seed: int = 0) -> tuple[list[str], list[str]]:
    """(training codes, held-out codes) of the dataset folder's objects ``codes`` (default all) with grasps: per
    category a share ``fraction`` of the objects held out (:func:`~dhagrasp_warp.splits.split_objects`), by
    object, never by grasp."""
    from ..splits import split_objects

    ds = Dataset(folder)
    entries = ds.objects
    codes = [c for c in (list(codes) if codes else ds.codes) if entries.get(c, {}).get("kept", 1)]
    if len(codes) < 2:
        raise DatasetError(f"{folder}: a held-out set needs at least 2 objects with grasps, got {len(codes)}")
    return split_objects(codes, {c: entries[c].get("category", "") for c in codes}, fraction, seed)


def given_held_out(folder, codes, held) -> tuple[list[str], list[str]]:
    """(training codes, held-out codes): the dataset folder's objects ``codes`` (default all) less ``held``, and
    ``held`` (objects chosen elsewhere, e.g. a validation split, so that runs on other data hold out the same)."""
    drop = set(held)
    if not drop:
        raise DatasetError(f"{folder}: no held-out objects given")
    train = [c for c in (list(codes) if codes else Dataset(folder).codes) if c not in drop]
    if not train:
        raise DatasetError(f"{folder}: every training object is held out")
    return train, sorted(drop)


class BestEpoch:
    """The held-out set's best epoch so far: its number, held-out L_2 and the model weights then (on the CPU);
    a part of the :class:`~dhagrasp_warp.resume.TrainingState`, so that a resumed run keeps its best."""

    def __init__(self):
        self.epoch, self.loss, self.weights = -1, float("inf"), None

    def offer(self, epoch: int, loss: float, model: torch.nn.Module) -> bool:
        """Keep ``model``'s weights if ``loss`` is lower than the best so far; True if it was."""
        if not loss < self.loss:
            return False
        self.epoch, self.loss = epoch, loss
        self.weights = {k: v.detach().cpu().clone() for k, v in model.state_dict().items()}
        return True

    def state_dict(self) -> dict:
        return {"epoch": self.epoch, "loss": self.loss, "weights": self.weights}

    def load_state_dict(self, state: dict) -> None:
        self.epoch, self.loss, self.weights = int(state["epoch"]), float(state["loss"]), state["weights"]


class LossBatches:
    """What an epoch over a training set needs, made once: the set, its clouds' FPS centres and object SDFs."""

    def __init__(self, ts: TrainingSet, model: Dir2Grasp, device):
        self.ts, self.centres = ts, model.centres(ts.points)   # (S, m1), (S, m2)
        self.sdfs = [MeshSDF(v, f, device=device, check_finite=False) for v, f in ts.meshes]
        self.cloud = ts.cloud.cpu()

    def loss(self, model: Dir2Grasp, b_host: torch.Tensor, b: torch.Tensor, hands: DualHands, loss_cfg: LossConfig):
        """L_2 and its terms on the grasps ``b`` (host copy ``b_host``) of the set."""
        ts, c = self.ts, self.ts.cloud[b]
        out = model(ts.points[c], ts.normals[c], ts.directions[b], ts.mask[b], ts.diameter[c],
                    tuple(x[c] for x in self.centres))
        return dir2grasp_loss(out, ts.contact[b], ts.part[b], ts.pose[b], self.sdfs, self.cloud[b_host], hands, loss_cfg)


def held_out_loss(model: Dir2Grasp, batches: LossBatches, hands: DualHands, loss_cfg: LossConfig,
                  batch_size: int) -> dict:
    """Mean L_2 terms over every grasp of a held-out set, in order, without gradients (one read back)."""
    n, sums, terms = len(batches.ts), 0.0, None
    with torch.no_grad():
        order = torch.arange(n)
        for b_host, b in zip(order.split(batch_size), order.to(batches.ts.cloud.device).split(batch_size)):
            _, terms = batches.loss(model, b_host, b, hands, loss_cfg)
            sums = sums + torch.stack(list(terms.values())).double() * len(b)
    return dict(zip(terms, (sums / n).tolist()))


def train(ts: TrainingSet, model_cfg: Dir2GraspConfig = Dir2GraspConfig(), loss_cfg: LossConfig = LossConfig(),
          cfg: TrainConfig = TrainConfig(), device="cpu", progress: bool = False, state: str | Path | None = None,
          resume: bool = False, val: TrainingSet | None = None) -> tuple[Dir2Grasp, list[dict]]:
    """Fit a Dir2Grasp on ``ts`` (its tensors must live on ``device``). Returns the model and the
    mean loss terms of every epoch. ``state``: the resumable-state file (:class:`TrainingState`);
    ``resume``: go on from it (same settings; ``max_minutes`` counts from the restart). ``val``: a held-out
    set of other objects; each epoch's row then also has its mean terms (``val_total``, ...), and the model
    returned has the weights of the epoch with the lowest ``val_total`` (``meta["best_epoch"]``).

    A step reads nothing back from the device but the input check (one sync): the clouds' FPS centres
    are computed once, batches are grouped by object on the host, and the terms are summed on the
    device and read once per epoch."""
    if ts.points.shape[1] != model_cfg.n_points:
        raise ValueError(f"training set has {ts.points.shape[1]} points per object, model expects {model_cfg.n_points}")
    torch.manual_seed(cfg.seed)
    model = Dir2Grasp(model_cfg).to(device)
    hands = DualHands.build(cfg.hand_points, device=device, seed=cfg.seed)
    data = LossBatches(ts, model, device)
    held = None if val is None else LossBatches(val, model, device)
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr)
    g = torch.Generator().manual_seed(cfg.seed)
    settings = {"model": model_cfg.to_json(), "loss": loss_cfg.to_json(), "data": ts.meta, "grasps": len(ts),
                "train": {**cfg.to_json(), "max_minutes": None, "checkpoint_minutes": None}}
    best = BestEpoch()
    parts = {"model": model, "optimiser": opt}
    if val is not None:
        settings["held_out"] = {"codes": sorted(set(val.codes)), "grasps": len(val)}
        parts["best"] = best
    saver = None if state is None else TrainingState(state, settings, g, cfg.checkpoint_minutes, **parts)
    history = saver.load() if resume and saver is not None and saver.path.exists() else []
    start = time.perf_counter()
    for epoch in tqdm(range(len(history), cfg.epochs), desc="epochs", disable=not progress, initial=len(history),
                      total=cfg.epochs):
        order = torch.randperm(len(ts), generator=g)
        sums = 0.0
        for b_host, b in zip(order.split(cfg.batch_size), order.to(device).split(cfg.batch_size)):
            loss, terms = data.loss(model, b_host, b, hands, loss_cfg)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            sums = sums + torch.stack(list(terms.values())).double() * len(b)
        history.append({"epoch": epoch, **dict(zip(terms, (sums / len(ts)).tolist()))})
        if held is not None:
            history[-1].update({f"val_{k}": v for k, v in held_out_loss(model, held, hands, loss_cfg,
                                                                      cfg.batch_size).items()})
            best.offer(epoch, history[-1]["val_total"], model)
        if cfg.max_minutes is not None and time.perf_counter() - start > 60 * cfg.max_minutes:
            break
        if held is not None and cfg.patience is not None and epoch - best.epoch >= cfg.patience:
            break
        if saver is not None:
            saver.save_if_due(history)
    if saver is not None:
        saver.save(history)
    model.meta = {"train": cfg.to_json(), "epochs_run": len(history), "loss": loss_cfg.to_json(), "data": ts.meta,
                  "history": history[-1:]}
    if held is not None and best.weights is not None:
        model.load_state_dict(best.weights)
        model.meta.update(best_epoch=best.epoch, best_val_total=best.loss, held_out=settings["held_out"],
                          history=[h for h in history if h["epoch"] == best.epoch])
    model.eval()
    return model, history
