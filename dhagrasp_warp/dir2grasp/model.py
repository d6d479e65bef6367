"""Dir2Grasp (DHAGrasp Sec. IV-B2): object points + affordance directions -> part map, contact map, two hands.

Input: the scaled (physical, metres) object point cloud with normals, O (B, N, 6), and the affordance
directions D (B, 2, 6, 3) with their mask M (B, 2, 6) (right hand first). Every point also carries
the cosines between its direction from the object centre and each D_k, so the encoder sees where
each direction points. A PointNet++-style encoder (two set-abstraction levels on farthest-point
centres with k-nearest-neighbour groups, a global level, and feature propagation back to the N
points) feeds three decoders in sequence, each seeing the previous one's output:

    part map P (B, N, 2, 7) logits -> contact map C (B, N, 2) -> hand parameters (B, 2, 31)

The hand parameters are tau' (3), a 6D rotation (6) and 22 joints per hand; tau' = tau / d with d
the object diameter (paper Sec. IV-B2), or tau itself with ``scale_translation=False`` (the paper's
ablation). Geometry is grouped in units of d, so the encoder sees shape independent of size, and
log d as a feature, so it still knows the size.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from ..contact import NUM_PARTS
from ..pose import JOINTS, POSE_DIM, ROT6D, TRANSLATION
from ..rotation import matrix_to_rot6d, rot6d_to_matrix

CHECKPOINT_FORMAT = "dhagrasp-warp-dir2grasp"
CHECKPOINT_VERSION = 1
N_CLASSES = NUM_PARTS + 1  # six hand parts and "no contact"
POINT_FEATURES = 3 + 3 + 1 + 2 * NUM_PARTS * (1 + 3 + 1)  # xyz/d, normal, log d, per (hand, part): cos, D, M


@dataclass(frozen=True)
class Dir2GraspConfig:
    """Network sizes and the translation scaling switch."""

    n_points: int = 2048                  # object points per sample
    width: int = 128                      # base channel count
    centres: tuple[int, int] = (512, 128)  # set-abstraction centres, level 1 and 2
    neighbours: int = 32                  # k of the k-nearest-neighbour groups
    scale_translation: bool = True        # predict tau / d (paper) or tau (ablation)

    def __post_init__(self):
        if not (self.n_points >= self.centres[0] >= self.centres[1] >= 1):
            raise ValueError(f"Dir2GraspConfig: need n_points >= centres[0] >= centres[1] >= 1, got "
                             f"{self.n_points}, {self.centres}")
        if self.width < 1 or self.neighbours < 1:
            raise ValueError(f"Dir2GraspConfig: width and neighbours must be >= 1, got {self.width}, {self.neighbours}")

    def to_json(self) -> dict:
        return asdict(self)


def object_diameter(vertices) -> float:
    """Largest distance between two points of a physical vertex array (V, 3): the diameter d."""
    from scipy.spatial import ConvexHull

    v = np.asarray(vertices, dtype=np.float64)
    hull = v[ConvexHull(v).vertices]
    return float(np.sqrt(((hull[:, None] - hull[None]) ** 2).sum(-1)).max())


def mlp(*sizes: int, last_relu: bool = True) -> nn.Sequential:
    layers = []
    for i, (a, b) in enumerate(zip(sizes[:-1], sizes[1:])):
        layers.append(nn.Linear(a, b))
        if last_relu or i < len(sizes) - 2:
            layers.append(nn.ReLU())
    return nn.Sequential(*layers)


def split_first_layer(seq: nn.Sequential, local: torch.Tensor, shared: torch.Tensor, at: int) -> torch.Tensor:
    """``seq`` applied to each row of ``cat(local[..., :at], shared expanded over the rows, local[..., at:])``
    without building that concatenation: ``shared`` (B, G) is one vector per sample, ``local`` (B, N, C).
    The first layer's weight columns ``at:at+G`` act on ``shared`` once per sample instead of once per
    row; the same parameters (and checkpoints), the same values up to float rounding."""
    first, G = seq[0], shared.shape[-1]
    w = first.weight
    y = F.linear(local, torch.cat((w[:, :at], w[:, at + G:]), 1), first.bias) + F.linear(shared, w[:, at:at + G])[:, None]
    return seq[1:](y)


def farthest_points(xyz: torch.Tensor, m: int) -> torch.Tensor:
    """(B, N, 3) -> (B, m) indices of farthest-point samples, starting from point 0 (deterministic)."""
    B, N, _ = xyz.shape
    idx = torch.zeros(B, m, dtype=torch.long, device=xyz.device)
    dist = torch.full((B, N), float("inf"), device=xyz.device, dtype=xyz.dtype)
    rows = torch.arange(B, device=xyz.device)
    for i in range(1, m):
        last = xyz[rows, idx[:, i - 1]]
        dist = torch.minimum(dist, ((xyz - last[:, None]) ** 2).sum(-1))
        idx[:, i] = dist.argmax(dim=1)
    return idx


def gather(x: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """x (B, N, C), idx (B, ...) -> (B, ..., C)."""
    B = x.shape[0]
    flat = idx.reshape(B, -1)
    out = torch.gather(x, 1, flat[..., None].expand(-1, -1, x.shape[-1]))
    return out.reshape(*idx.shape, x.shape[-1])


class SetAbstraction(nn.Module):
    """PointNet++ set abstraction: k nearest neighbours of each centre, shared MLP, max pool."""

    def __init__(self, c_in: int, c_out: int):
        super().__init__()
        self.mlp = mlp(3 + c_in, c_out, c_out)

    def forward(self, xyz, feat, centres: torch.Tensor, k: int, d: torch.Tensor):
        cxyz = gather(xyz, centres)
        nn_idx = torch.cdist(cxyz, xyz).topk(min(k, xyz.shape[1]), dim=-1, largest=False).indices
        rel = (gather(xyz, nn_idx) - cxyz[:, :, None]) / d[:, None, None, None]
        # the first layer on [rel, feat] is W_rel rel + W_feat feat: W_feat feat once per point, then
        # gathered into the groups (k times fewer products than on the grouped features)
        first, w = self.mlp[0], self.mlp[0].weight
        y = F.linear(rel, w[:, :3], first.bias) + gather(F.linear(feat, w[:, 3:]), nn_idx)
        return cxyz, self.mlp[1:](y).amax(dim=2)


class FeaturePropagation(nn.Module):
    """PointNet++ feature propagation: inverse-distance interpolation from 3 coarse neighbours, skip, MLP."""

    def __init__(self, c_coarse: int, c_skip: int, c_out: int):
        super().__init__()
        self.mlp = mlp(c_coarse + c_skip, c_out, c_out)

    def forward(self, xyz, skip, cxyz, cfeat):
        dist, idx = torch.cdist(xyz, cxyz).topk(min(3, cxyz.shape[1]), dim=-1, largest=False)
        w = 1.0 / dist.clamp_min(1e-8)
        w = w / w.sum(-1, keepdim=True)
        up = (gather(cfeat, idx) * w[..., None]).sum(2)
        return self.mlp(torch.cat((up, skip), -1))


@dataclass
class Dir2GraspOutput:
    """One forward pass for B objects; hands ordered (right, left)."""

    part_logits: torch.Tensor  # (B, N, 2, 7)
    contact: torch.Tensor  # (B, N, 2) in (0, 1)
    translation: torch.Tensor  # (B, 2, 3) tau' = tau / d (or tau without translation scaling)
    rot6d: torch.Tensor  # (B, 2, 6) raw, Gram-Schmidt gives the rotation
    joints: torch.Tensor  # (B, 2, 22) rad, not clamped
    diameter: torch.Tensor  # (B,) d (m)
    scale_translation: bool

    @property
    def tau(self) -> torch.Tensor:
        """(B, 2, 3) palm translations in the object frame (m)."""
        return self.translation * self.diameter[:, None, None] if self.scale_translation else self.translation

    @property
    def rotation(self) -> torch.Tensor:
        """(B, 2, 3, 3) palm rotations."""
        return rot6d_to_matrix(self.rot6d)

    def poses(self) -> torch.Tensor:
        """(B, 2, 31) physical poses [tau, rot6d (orthonormal), joints], differentiable, joints unclamped."""
        return torch.cat((self.tau, matrix_to_rot6d(self.rotation), self.joints), -1)


class Dir2Grasp(nn.Module):
    """The Dir2Grasp network; see the module docstring."""

    def __init__(self, cfg: Dir2GraspConfig = Dir2GraspConfig()):
        super().__init__()
        self.cfg = cfg
        w, c0, hp = cfg.width, POINT_FEATURES, 2 * N_CLASSES
        self.sa1 = SetAbstraction(c0, w)
        self.sa2 = SetAbstraction(w, 2 * w)
        self.glob = mlp(3 + 2 * w, 4 * w)
        self.fp2 = FeaturePropagation(2 * w, w, 2 * w)
        self.fp1 = FeaturePropagation(2 * w, c0, w)
        per_point = w + 4 * w
        self.part_head = mlp(per_point, w, hp, last_relu=False)
        self.contact_head = mlp(per_point + hp, w, 2, last_relu=False)
        self.hand_points = mlp(per_point + hp + 2, 2 * w, 4 * w)
        self.hand_head = mlp(8 * w, 2 * w, 2 * POSE_DIM, last_relu=False)
        with torch.no_grad():  # start from identity palms and zero joints
            bias = torch.zeros(2, POSE_DIM)
            bias[:, 3] = bias[:, 7] = 1.0
            self.hand_head[-1].bias.copy_(bias.reshape(-1))

    @staticmethod
    def point_features(points, normals, directions, mask, diameter) -> torch.Tensor:
        """(B, N, 67) per-point input: xyz / d, normal, log d, and per (hand, part) cos(p - c, D_k), D_k, M_k."""
        B, N, _ = points.shape
        rel = points - points.mean(dim=1, keepdim=True)
        unit = rel / rel.norm(dim=-1, keepdim=True).clamp_min(1e-9)
        D = directions.reshape(B, 2 * NUM_PARTS, 3)
        cos = torch.einsum("bnc,bkc->bnk", unit, D)
        const = torch.cat((D.reshape(B, -1), mask.reshape(B, -1).to(points.dtype)), -1)
        return torch.cat((rel / diameter[:, None, None], normals, diameter.log()[:, None, None].expand(B, N, 1),
                          cos, const[:, None].expand(B, N, -1)), -1)

    def centres(self, points: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Farthest-point centres of both set-abstraction levels of clouds (B, N, 3): (B, m1) indices into
        the points and (B, m2) into the level-1 centres. They depend on the cloud only, so a trainer that
        sees each object cloud many times computes them once (FPS is m1 + m2 sequential steps)."""
        m1 = min(self.cfg.centres[0], points.shape[1])
        c1 = farthest_points(points, m1)
        return c1, farthest_points(gather(points, c1), min(self.cfg.centres[1], m1))

    def forward(self, points, normals, directions, mask, diameter, centres=None) -> Dir2GraspOutput:
        """points, normals (B, N, 3), directions (B, 2, 6, 3), mask (B, 2, 6), diameter (B,) -> output;
        ``centres``: :meth:`centres` of these points (computed here when None)."""
        check_inputs(points, normals, directions, mask, diameter)
        cfg = self.cfg
        B, N, _ = points.shape
        c1, c2 = self.centres(points) if centres is None else centres
        f0 = self.point_features(points, normals, directions, mask, diameter)
        x1, f1 = self.sa1(points, f0, c1, cfg.neighbours, diameter)
        x2, f2 = self.sa2(x1, f1, c2, cfg.neighbours, diameter)
        rel2 = (x2 - points.mean(dim=1, keepdim=True)) / diameter[:, None, None]
        g = self.glob(torch.cat((rel2, f2), -1)).amax(dim=1)  # (B, 4w)
        h = self.fp1(points, f0, x1, self.fp2(x1, f1, x2, f2))  # (B, N, w)
        # each head sees [h, g, ...] per point, g the global feature (split_first_layer: g once per sample)
        w = h.shape[-1]
        part = split_first_layer(self.part_head, h, g, w)  # (B, N, 14)
        part_p = part.reshape(B, N, 2, N_CLASSES).softmax(-1).reshape(B, N, -1)
        contact = torch.sigmoid(split_first_layer(self.contact_head, torch.cat((h, part_p), -1), g, w))
        pooled = split_first_layer(self.hand_points, torch.cat((h, part_p, contact), -1), g, w).amax(dim=1)
        hand = self.hand_head(torch.cat((pooled, g), -1)).reshape(B, 2, POSE_DIM)
        return Dir2GraspOutput(part_logits=part.reshape(B, N, 2, N_CLASSES), contact=contact,
                               translation=hand[..., TRANSLATION], rot6d=hand[..., ROT6D], joints=hand[..., JOINTS],
                               diameter=diameter, scale_translation=cfg.scale_translation)

    def save(self, path, meta: dict | None = None) -> None:
        """Write a checkpoint (config, weights, ``meta``) atomically."""
        from ..store.atomic import atomic_write

        state = {"format": CHECKPOINT_FORMAT, "version": CHECKPOINT_VERSION, "config": self.cfg.to_json(),
                 "state_dict": self.state_dict(), "meta": meta or {}}
        atomic_write(Path(path), lambda f: torch.save(state, f))

    @classmethod
    def load(cls, path, device="cpu") -> "Dir2Grasp":
        """Read a checkpoint written by :meth:`save` (no pickles: ``weights_only``); eval mode on ``device``."""
        path = Path(path)
        if not path.is_file():
            raise ValueError(f"{path}: Dir2Grasp checkpoint not found")
        try:
            state = torch.load(path, map_location=device, weights_only=True)
        except Exception as e:  # torch raises many types for corrupt files
            raise ValueError(f"{path}: unreadable Dir2Grasp checkpoint ({type(e).__name__}: {e})") from e
        if not isinstance(state, dict) or state.get("format") != CHECKPOINT_FORMAT:
            raise ValueError(f"{path}: not a Dir2Grasp checkpoint (format {state.get('format') if isinstance(state, dict) else None!r})")
        if state.get("version") != CHECKPOINT_VERSION:
            raise ValueError(f"{path}: Dir2Grasp checkpoint version {state.get('version')!r} is not supported")
        cfg = dict(state["config"])
        cfg["centres"] = tuple(cfg["centres"])
        model = cls(Dir2GraspConfig(**cfg))
        model.load_state_dict(state["state_dict"])
        model.meta = state.get("meta", {})
        return model.to(device).eval()


def check_inputs(points, normals, directions, mask, diameter) -> None:
    """Shape, dtype, device and finiteness of a Dir2Grasp batch; ValueError naming the input."""
    if not isinstance(points, torch.Tensor) or points.dim() != 3 or points.shape[-1] != 3 or points.shape[1] == 0:
        raise ValueError(f"points: expected a (B, N, 3) tensor with N > 0, got "
                         f"{tuple(points.shape) if isinstance(points, torch.Tensor) else type(points).__name__}")
    B, N = points.shape[:2]
    want = {"normals": (normals, (B, N, 3)), "directions": (directions, (B, 2, NUM_PARTS, 3)),
            "mask": (mask, (B, 2, NUM_PARTS)), "diameter": (diameter, (B,))}
    for name, (x, shape) in want.items():
        if not isinstance(x, torch.Tensor) or tuple(x.shape) != shape:
            got = tuple(x.shape) if isinstance(x, torch.Tensor) else type(x).__name__
            raise ValueError(f"{name}: expected shape {shape}, got {got}")
        if x.device != points.device:
            raise ValueError(f"{name}: on {x.device}, points on {points.device}")
    finite = {"points": points, "normals": normals, "directions": directions, "diameter": diameter}
    ok = torch.stack([torch.isfinite(x).all() for x in finite.values()] + [(diameter > 0).all()]).tolist()
    for name, good in zip(finite, ok):  # one device read for all the value checks
        if not good:
            raise ValueError(f"{name}: contains NaN or inf")
    if not ok[-1]:
        raise ValueError("diameter: must be > 0")
