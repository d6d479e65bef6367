"""SymOpt: dual-hand grasps from single right-hand grasps (paper Sec. III).

For one object: drop source grasps that sink too deep to repair, find the pseudo-symmetry plane
(:mod:`dhagrasp_warp.mirror`), mirror every right grasp into a left proposal, pair every right with
every left grasp of the same scale, discard pairs whose hands interpenetrate too much, and
optimise the rest of all scales together, in shared batches, with Adam on

    E = lambda_phh E_phh + lambda_pho E_pho                      (paper Eq. 1-3)

with both hands free, joints projected onto their limits after every step, and a per-pair early
stop once no hand point is deeper than ``depth_threshold`` in the object or in the other hand.
E_phh is summed both ways (left points in the right hand and right points in the left hand), so the
output threshold holds for either hand. The dataset driver is :mod:`dhagrasp_warp.symopt.run`.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
import torch

from ..collision import e_pen
from ..dual_hands import DualHands
from ..energies import MeshSDF
from ..hand import ShadowHand, mirror_pose
from ..mirror import MirrorPlane, find_mirror_plane, surface_centroid
from ..rotation import matrix_to_rot6d, rot6d_to_matrix


@dataclass(frozen=True)
class SymOptConfig:
    """Settings of one SymOpt run (lengths in metres)."""

    lambda_phh: float = 1.0
    lambda_pho: float = 1.0
    lr: float = 1e-3                     # Adam step on pose entries (m, rot6d units, rad)
    max_steps: int = 200
    depth_threshold: float = 1.5e-3      # keep: max depth of any hand point in the object / other hand
    discard_depth: float = 1.0e-2        # drop pairs whose initial hand-hand depth exceeds this
    source_pen: float = 1e-3             # drop sources with DexGraspNet's E_pen above this (capsules, sum)
    n_object_points: int = 2000          # object surface samples (source filter, mirror plane)
    hand_points: int = 1024              # surface points per hand (E_phh, E_pho)
    batch_size: int = 1024               # pairs per optimisation batch
    seed: int = 0
    max_sources: int | None = None       # use only the first N source grasps of an object

    def to_json(self) -> dict:
        return asdict(self)


def _points(hand: ShadowHand, T: torch.Tensor) -> torch.Tensor:
    """World surface points (B, N, 3) from link transforms (B, L, 4, 4)."""
    Tp = T[:, hand.point_link]
    return (Tp[..., :3, :3] @ hand.local_points[:, :, None])[..., 0] + Tp[..., :3, 3]


class PairEnergy:
    """E_phh, E_pho and the maximum depths of dual-hand proposals against one object at per-pair scales.

    ``sdf`` is the object's unit-scale (normalised) mesh; pair b's object is that mesh times scale[b].
    """

    def __init__(self, hands: DualHands, sdf: MeshSDF, cfg: SymOptConfig):
        self.hands, self.sdf, self.cfg = hands, sdf, cfg

    def hand_hand(self, Tr, Tl, pr, pl):
        """Per-pair E_phh (both ways) and the deepest point of either hand in the other."""
        d_lr = self.hands.right_sdf.depth(pl, Tr)
        d_rl = self.hands.left_sdf.depth(pr, Tl)
        e = d_lr.sum(-1) + d_rl.sum(-1)
        return e, torch.maximum(d_lr.amax(-1), d_rl.amax(-1))

    def hand_object(self, points: torch.Tensor, scale: torch.Tensor) -> torch.Tensor:
        """Depth (B, N) of points (B, N, 3) in the object scaled by scale (B,): sdf_s(p) = s sdf_1(p / s)."""
        s = scale[:, None]
        return (-(s * self.sdf(points / s[..., None]))).clamp_min(0)

    def __call__(self, right_pose: torch.Tensor, left_pose: torch.Tensor, scale: torch.Tensor):
        """E (Eq. 1-3), E_phh, E_pho, depth_hh, depth_ho (each (B,)) of pose pairs (B, 31) at object scales (B,)."""
        Tr = self.hands.right.link_transforms(right_pose)
        Tl = self.hands.left.link_transforms(left_pose)
        pr, pl = _points(self.hands.right, Tr), _points(self.hands.left, Tl)
        e_phh, depth_hh = self.hand_hand(Tr, Tl, pr, pl)
        d_o = self.hand_object(torch.cat((pr, pl), 1), scale)
        e_pho, depth_ho = d_o.sum(-1), d_o.amax(-1)
        energy = self.cfg.lambda_phh * e_phh + self.cfg.lambda_pho * e_pho
        return energy, e_phh, e_pho, depth_hh, depth_ho


def _normalise(pose: torch.Tensor) -> torch.Tensor:
    """Re-orthonormalise the rot6d block of (B, 31) poses."""
    return torch.cat((pose[:, :3], matrix_to_rot6d(rot6d_to_matrix(pose[:, 3:9])), pose[:, 9:]), 1)


def optimise_pairs(energy: PairEnergy, right_pose: torch.Tensor, left_pose: torch.Tensor, scale: torch.Tensor,
                   cfg: SymOptConfig) -> dict:
    """Adam on E of each pair (poses (B, 31), object scales (B,)) with a per-pair early stop (paper
    Sec. III-B). Returns numpy arrays.

    Only the pairs still running are evaluated; a pair stops, frozen, at the first step where no
    hand point is deeper than ``depth_threshold`` in the object or the other hand. Adam is
    element-wise and a pair's E depends only on its own poses and scale, so its trajectory does not
    depend on its batch-mates.
    """
    lo, hi = energy.hands.right.joint_lower, energy.hands.right.joint_upper
    x = torch.cat((right_pose, left_pose), 1).detach().clone().requires_grad_(True)
    opt = torch.optim.Adam([x], lr=cfg.lr)
    B = len(x)
    terms = torch.zeros(4, B, device=x.device)           # e_phh, e_pho, depth_hh, depth_ho at the last evaluation
    init = torch.zeros(2, B, device=x.device)
    steps = torch.zeros(B, dtype=torch.int64, device=x.device)
    active = torch.arange(B, device=x.device)
    for step in range(cfg.max_steps + 1):
        e, e_phh, e_pho, d_hh, d_ho = energy(x[active, :31], x[active, 31:], scale[active])
        terms[:, active] = torch.stack((e_phh, e_pho, d_hh, d_ho)).detach()
        if step == 0:
            init[:] = terms[:2]
        running = ~((d_hh <= cfg.depth_threshold) & (d_ho <= cfg.depth_threshold))
        if step == cfg.max_steps or not bool(running.any()):
            break
        opt.zero_grad(set_to_none=True)
        (e * running).sum().backward()
        active = active[running]
        frozen = x.detach().clone()
        opt.step()
        with torch.no_grad():
            keep = torch.ones(B, dtype=torch.bool, device=x.device)
            keep[active] = False
            x[keep] = frozen[keep]
            x[:, 9:31].clamp_(lo, hi)
            x[:, 40:62].clamp_(lo, hi)
        steps[active] += 1
    x = x.detach()
    kept = (terms[2] <= cfg.depth_threshold) & (terms[3] <= cfg.depth_threshold)
    out = {
        "right_pose": _normalise(x[:, :31]), "left_pose": _normalise(x[:, 31:]), "kept": kept, "steps": steps,
        "e_phh_init": init[0], "e_pho_init": init[1], "e_phh": terms[0], "e_pho": terms[1],
        "depth_hh": terms[2], "depth_ho": terms[3],
    }
    return {k: v.cpu().numpy() for k, v in out.items()}


def filter_sources(hands: DualHands, object_points: torch.Tensor, right_pose: torch.Tensor, cfg: SymOptConfig):
    """DexGraspNet's own source check: E_pen (object points inside the hand's capsules) < source_pen."""
    T = hands.right.link_transforms(right_pose)
    pen = e_pen(hands.collision, object_points.expand(len(T), -1, -1), T)
    return (pen < cfg.source_pen).cpu().numpy(), pen.cpu().numpy()


def score_pairs(energy: PairEnergy, right_pose: torch.Tensor, left_pose: torch.Tensor, cfg: SymOptConfig):
    """Initial hand-hand depth of all N x N (right i, left j) pairs, in batches -> (N, N) numpy."""
    hands = energy.hands
    with torch.no_grad():
        Tr, Tl = hands.right.link_transforms(right_pose), hands.left.link_transforms(left_pose)
        pr, pl = _points(hands.right, Tr), _points(hands.left, Tl)
        n = len(right_pose)
        i, j = torch.meshgrid(torch.arange(n), torch.arange(n), indexing="ij")
        i, j = i.reshape(-1).to(Tr.device), j.reshape(-1).to(Tr.device)
        depth = torch.cat([
            energy.hand_hand(Tr[i[k:k + cfg.batch_size]], Tl[j[k:k + cfg.batch_size]],
                             pr[i[k:k + cfg.batch_size]], pl[j[k:k + cfg.batch_size]])[1]
            for k in range(0, n * n, cfg.batch_size)
        ])
    return depth.reshape(n, n).cpu().numpy()


def symopt_object(obj, right_pose: np.ndarray, scale: np.ndarray, hands: DualHands, cfg: SymOptConfig,
                  device: str = "cpu", progress=None) -> tuple[dict, dict, MirrorPlane]:
    """Run SymOpt on one object's right-hand grasps (N, 31) with their scales (N,).

    ``obj`` is a normalised :class:`~dhagrasp_warp.objects.ObjectMesh`; grasp k lives in the frame of
    ``obj.vertices * scale[k]``. Sources are filtered and paired per scale; the surviving pairs of
    all scales are then optimised in shared batches. Returns the kept pairs' arrays, counts, and
    the mirror plane. ``progress(n)`` is told of every same-scale pair as it is dropped, discarded
    or optimised (:func:`pair_total` of them in all).
    """
    tick = progress or (lambda n: None)
    right_pose, scale = right_pose[:cfg.max_sources], scale[:cfg.max_sources]
    surface, _, _ = obj.sample_surface(cfg.n_object_points, seed=cfg.seed)
    plane = find_mirror_plane(surface, device=device, center=surface_centroid(obj.vertices, obj.faces))
    normal = torch.as_tensor(plane.normal, dtype=torch.float32, device=device)
    counts = dict(sources=len(right_pose), sources_dropped=0, proposals=0, discarded=0, optimised=0, kept=0)
    energy = PairEnergy(hands, MeshSDF(obj.vertices, obj.faces, device=device, check_finite=False), cfg)
    rp = torch.as_tensor(right_pose, dtype=torch.float32, device=device)
    lp = torch.zeros_like(rp)                            # mirrors of the sources that pass the filter
    pairs = [np.zeros((2, 0), np.int64)]                 # (2, P_s) source rows (right, left) of each scale
    for s in np.unique(scale):
        idx = np.flatnonzero(scale == s)
        pts = torch.as_tensor(surface * s, dtype=torch.float32, device=device)[None]
        ok, _ = filter_sources(hands, pts, rp[idx], cfg)
        counts["sources_dropped"] += int((~ok).sum())
        tick(len(idx) ** 2 - int(ok.sum()) ** 2)
        idx = idx[ok]
        if len(idx) == 0:
            continue
        lp[idx] = mirror_pose(rp[idx], normal, torch.as_tensor(plane.center * s, dtype=torch.float32, device=device))
        depth = score_pairs(energy, rp[idx], lp[idx], cfg)
        ii, jj = np.nonzero(depth <= cfg.discard_depth)
        counts["proposals"] += depth.size
        counts["discarded"] += depth.size - len(ii)
        tick(depth.size - len(ii))
        pairs.append(np.stack((idx[ii], idx[jj])))
    arrays = _optimise_batches(energy, rp, lp, scale, np.concatenate(pairs, 1), cfg, counts, tick)
    counts["kept"] = int(len(arrays["right_pose"]))
    counts["mean_steps"] = float(arrays["steps"].mean()) if counts["kept"] else 0.0
    return arrays, counts, plane


def _optimise_batches(energy: PairEnergy, rp: torch.Tensor, lp: torch.Tensor, scale: np.ndarray, pairs: np.ndarray,
                      cfg: SymOptConfig, counts: dict, tick) -> dict:
    """Optimise pairs (2, P) of source rows, of any scales, in batches of ``batch_size``; the kept pairs' arrays.

    Mixing scales in a batch changes no result (see :func:`optimise_pairs`) and saves the GPU the
    per-step latency of one batch per scale.
    """
    scale_t = torch.as_tensor(scale, dtype=torch.float32, device=rp.device)
    parts = []
    for k in range(0, pairs.shape[1], cfg.batch_size):
        bi, bj = pairs[:, k:k + cfg.batch_size]
        res = optimise_pairs(energy, rp[bi], lp[bj], scale_t[bi], cfg)
        counts["optimised"] += int((res["steps"] > 0).sum())
        keep = res.pop("kept")
        res.update(right_source=bi, left_source=bj, scale=scale[bi].astype(np.float32))
        parts.append({key: v[keep] for key, v in res.items()})
        tick(len(bi))
    return {key: np.concatenate([p[key] for p in parts]) for key in parts[0]} if parts else _empty_arrays()


def pair_total(scale: np.ndarray, cfg: SymOptConfig) -> int:
    """Same-scale (right, left) pairs of an object's sources, before any filter."""
    _, n = np.unique(np.asarray(scale)[:cfg.max_sources], return_counts=True)
    return int((n.astype(np.int64) ** 2).sum())


def _empty_arrays() -> dict:
    f = np.zeros(0, dtype=np.float32)
    return {"right_pose": np.zeros((0, 31), np.float32), "left_pose": np.zeros((0, 31), np.float32),
            "steps": np.zeros(0, np.int64), "e_phh_init": f, "e_pho_init": f, "e_phh": f, "e_pho": f,
            "depth_hh": f, "depth_ho": f, "right_source": np.zeros(0, np.int64),
            "left_source": np.zeros(0, np.int64), "scale": f}
