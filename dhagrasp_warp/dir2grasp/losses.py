"""Dir2Grasp training losses (DHAGrasp Sec. IV-B2).

    L_2 = lambda_con L_con + lambda_part L_part + lambda_hand L_hand + lambda_pen L_pen

- L_con = mean_i w_i |C_i - C^_i| with w_i = 1 + lambda_w C_i (ContactGen's weighted contact loss),
- L_part = cross-entropy of the part map P (7 classes: six hand parts and none),
- L_hand = |tau' - tau'^| + lambda_ori L_geo(R, R^) + lambda_pose |theta - theta^| + lambda_V mean |V - V^|
  (Euclidean norms per hand, per hand-surface point for V; L_geo the rotation angle of R^T R^),
- L_pen = E_pho(V_r + V_l) + E_phh(V_l in the right hand) (paper Eq. 1-2) on the predicted hands
  (:func:`dhagrasp_warp.terms.e_pho_phh`, which test-time adaptation's E_pen uses too).

Every term is averaged over the batch and the two hands.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
import torch.nn.functional as F

from ..dual_hands import DualHands
from ..energies import MeshSDF
from ..pose import JOINTS, ROT6D, TRANSLATION
from ..rotation import rot6d_to_matrix
from ..terms import e_pho_phh
from .model import N_CLASSES, Dir2GraspOutput


@dataclass(frozen=True)
class LossConfig:
    """Weights of L_2 and of L_hand's terms."""

    lambda_con: float = 1.0
    lambda_part: float = 1.0
    lambda_hand: float = 1.0
    lambda_pen: float = 0.1
    lambda_w: float = 5.0     # contact weight w_i = 1 + lambda_w c_i
    lambda_ori: float = 1.0
    lambda_pose: float = 1.0
    lambda_V: float = 10.0    # per metre of mean hand-point error

    def to_json(self) -> dict:
        return asdict(self)


def _norm(x: torch.Tensor) -> torch.Tensor:
    """Euclidean norm over the last axis with a finite gradient at 0."""
    return (x.square().sum(-1) + 1e-12).sqrt()


def geodesic(Ra: torch.Tensor, Rb: torch.Tensor) -> torch.Tensor:
    """(..., 3, 3) x 2 -> (...,) rotation angle of Ra^T Rb (rad)."""
    cos = ((Ra.transpose(-1, -2) @ Rb).diagonal(dim1=-2, dim2=-1).sum(-1) - 1.0) / 2.0
    return torch.acos(cos.clamp(-1.0 + 1e-6, 1.0 - 1e-6))


def l_con(contact: torch.Tensor, target: torch.Tensor, lambda_w: float) -> torch.Tensor:
    """L_con: weighted L1 contact-map error, contact and target (B, N, 2)."""
    return ((1.0 + lambda_w * target) * (contact - target).abs()).mean()


def l_part(logits: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """L_part: cross-entropy of part logits (B, N, 2, 7) against classes (B, N, 2)."""
    return F.cross_entropy(logits.reshape(-1, N_CLASSES), target.reshape(-1))


def hand_points(hands: DualHands, pred_pose: torch.Tensor, target_pose: torch.Tensor) -> tuple[tuple, tuple]:
    """Surface points V (right, left) of the predicted and V^ of the target poses (B, 2, 31), each hand's
    kinematics run once on both: ((B, Nh, 3) x 2, (B, Nh, 3) x 2)."""
    B = len(pred_pose)
    pr, pl = hands.points(torch.cat((pred_pose, target_pose)))
    return (pr[:B], pl[:B]), (pr[B:], pl[B:])


def l_hand(out: Dir2GraspOutput, target_pose: torch.Tensor, hands: DualHands, cfg: LossConfig,
           points=None) -> dict[str, torch.Tensor]:
    """L_hand's terms for target poses (B, 2, 31); translation compared as predicted (tau / d or tau);
    ``points``: :func:`hand_points` of the predicted and target poses (computed here when None)."""
    tau = target_pose[..., TRANSLATION]
    tau_t = tau / out.diameter[:, None, None] if out.scale_translation else tau
    pred, true = points if points is not None else hand_points(hands, out.poses(), target_pose)
    terms = {
        "trans": _norm(out.translation - tau_t).mean(),
        "geo": geodesic(out.rotation, rot6d_to_matrix(target_pose[..., ROT6D])).mean(),
        "joints": _norm(out.joints - target_pose[..., JOINTS]).mean(),
        "verts": 0.5 * sum(_norm(p - t).mean() for p, t in zip(pred, true)),
    }
    terms["hand"] = terms["trans"] + cfg.lambda_ori * terms["geo"] + cfg.lambda_pose * terms["joints"] \
        + cfg.lambda_V * terms["verts"]
    return terms


l_pen = e_pho_phh
"""L_pen = E_pho + E_phh (DHAGrasp Sec. IV-B2): :func:`dhagrasp_warp.terms.e_pho_phh`, per sample (B,)."""


def dir2grasp_loss(out: Dir2GraspOutput, contact: torch.Tensor, part: torch.Tensor, pose: torch.Tensor,
                   sdfs: list[MeshSDF], cloud: torch.Tensor, hands: DualHands,
                   cfg: LossConfig) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """L_2 of a batch: targets contact (B, N, 2), part (B, N, 2), pose (B, 2, 31); ``cloud`` (B,) picks
    each sample's object SDF from ``sdfs`` for L_pen (best on the host, see :func:`l_pen`). Returns the
    loss and its terms as detached 0-d tensors (no device sync here; reading them is one)."""
    pred_pose = out.poses()
    points = hand_points(hands, pred_pose, pose)
    terms = l_hand(out, pose, hands, cfg, points)
    terms["con"] = l_con(out.contact, contact, cfg.lambda_w)
    terms["part"] = l_part(out.part_logits, part)
    terms["pen"] = l_pen(hands, sdfs, cloud, pred_pose, points[0]).mean() if cfg.lambda_pen \
        else pred_pose.new_zeros(())
    total = cfg.lambda_con * terms["con"] + cfg.lambda_part * terms["part"] + cfg.lambda_hand * terms["hand"] \
        + cfg.lambda_pen * terms["pen"]
    terms["total"] = total
    return total, {k: v.detach() for k, v in terms.items()}
