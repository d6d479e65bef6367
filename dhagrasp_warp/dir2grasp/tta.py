"""Test-time adaptation (DHAGrasp Sec. IV-B3): a few Adam steps on the generated poses of one object,

    E_T = lambda_pen E_pen + lambda_con E_con + lambda_D E_D                      (paper Eq. 6)

with the terms of :mod:`dhagrasp_warp.terms` (``e_pho_phh``, ``e_con``, ``e_d``):

- E_pen = E_pho + E_phh, as L_pen (Warp kernels: winding-number object SDF, per-link hand SDF),
- E_con = sum over hands of the mean unsigned distance of the fingertip surface points to the object,
- E_D = sum over hands of the mean, over the parts k with M_k, of the distance from V^I(D_k) (where the
  ray from the object centre along D_k first hits the surface, ``MeshSDF.ray_hits``) to the nearest
  surface point of hand part k (a one-sided average distance between the hit points and the hand).

Joints are projected onto their limits after every step; each grasp returns the lowest-E_T pose it
visited, so adaptation never makes a grasp worse in E_T.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch

from ..energies import MeshSDF
from ..pose import JOINTS, ROT6D, TRANSLATION
from ..rotation import matrix_to_rot6d, rot6d_to_matrix
from ..dual_hands import DualHands
from ..terms import e_con, e_d, e_pho_phh


@dataclass(frozen=True)
class TTAConfig:
    """Adam steps and the weights of E_T (lengths in metres)."""

    steps: int = 400   # chosen on held-out objects of the training side (docs/results.md, "Test-time adaptation")
    lr: float = 4e-3
    lambda_pen: float = 1.0
    lambda_con: float = 1.0
    lambda_D: float = 1.0

    def __post_init__(self):
        if self.steps < 0 or not self.lr > 0:
            raise ValueError(f"TTAConfig: need steps >= 0 and lr > 0, got {self.steps}, {self.lr}")

    def to_json(self) -> dict:
        return asdict(self)


@dataclass
class TTAResult:
    poses: torch.Tensor  # (B, 2, 31) lowest-E_T poses, rot6d orthonormal, joints within limits
    e_t_init: torch.Tensor  # (B,) E_T of the input poses (joints clamped)
    e_t: torch.Tensor  # (B,) E_T of ``poses``
    terms: dict  # E_pen, E_con, E_D (B,) of ``poses``


class TTAEnergy:
    """E_T of dual-hand poses on one object at its physical size, for given affordance directions."""

    def __init__(self, hands: DualHands, sdf: MeshSDF, centre: torch.Tensor, cfg: TTAConfig = TTAConfig()):
        self.hands, self.sdf, self.cfg = hands, sdf, cfg
        self.centre = centre.to(sdf.device, torch.float32).reshape(3)
        self.tips = hands.right.fingertip_index  # the same points on both hands
        self.part_of_point = hands.right.point_part  # (Nh,)

    def targets(self, directions: torch.Tensor, mask: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """V^I(D): ray hits (B, 2, 6, 3) from the centre along D (B, 2, 6, 3) and their validity (B, 2, 6)."""
        d = directions.to(torch.float32)
        hit, t = self.sdf.ray_hits(self.centre.expand_as(d).contiguous(), d.contiguous())
        return hit, mask.bool() & torch.isfinite(t)

    def __call__(self, poses: torch.Tensor, hit: torch.Tensor, valid: torch.Tensor) -> dict[str, torch.Tensor]:
        """Per-grasp E_T and its terms, (B,) each, of poses (B, 2, 31)."""
        pr, pl = self.hands.points(poses)
        one_object = torch.zeros(len(poses), dtype=torch.long)
        terms = {"E_pen": e_pho_phh(self.hands, [self.sdf], one_object, poses, (pr, pl))}
        both = torch.stack((pr, pl), 1)  # (B, 2, Nh, 3)
        terms["E_con"] = e_con(self.sdf, both, self.tips)
        terms["E_D"] = e_d(hit, valid, both, self.part_of_point)
        cfg = self.cfg
        terms["E_T"] = cfg.lambda_pen * terms["E_pen"] + cfg.lambda_con * terms["E_con"] + cfg.lambda_D * terms["E_D"]
        return terms


def add_cli_arguments(parser) -> None:
    """``--no-tta``, ``--tta-steps`` and ``--tta-lr`` on an argparse parser (the CLIs that generate grasps)."""
    from .. import cli

    parser.add_argument("--no-tta", action="store_true", help="skip test-time adaptation")
    parser.add_argument("--tta-steps", type=cli.positive_int, default=TTAConfig.steps,
                        help=f"test-time adaptation: Adam steps (default {TTAConfig.steps})")
    parser.add_argument("--tta-lr", type=cli.positive_float, default=TTAConfig.lr,
                        help=f"test-time adaptation: Adam step size (default {TTAConfig.lr:g})")


def config_from_cli(args) -> TTAConfig | None:
    """The :class:`TTAConfig` of parsed :func:`add_cli_arguments` options; None with ``--no-tta``."""
    return None if args.no_tta else TTAConfig(steps=args.tta_steps, lr=args.tta_lr)


def _project(x: torch.Tensor, hands: DualHands) -> None:
    """Clamp both hands' joints of (B, 2, 31) poses onto their limits, in place."""
    x[..., JOINTS].clamp_(hands.right.joint_lower, hands.right.joint_upper)


def adapt(energy: TTAEnergy, poses: torch.Tensor, directions: torch.Tensor, mask: torch.Tensor) -> TTAResult:
    """Run ``energy.cfg.steps`` Adam steps on E_T from poses (B, 2, 31); see the module docstring."""
    cfg = energy.cfg
    hit, valid = energy.targets(directions, mask)
    x = poses.detach().to(torch.float32).clone()
    _project(x, energy.hands)
    x.requires_grad_(True)
    opt = torch.optim.Adam([x], lr=cfg.lr)
    best = x.detach().clone()
    best_e = torch.full((len(x),), float("inf"), device=x.device)
    for step in range(cfg.steps + 1):
        terms = energy(x, hit, valid)
        e = terms["E_T"]
        with torch.no_grad():
            better = e.detach() < best_e
            best[better] = x.detach()[better]
            best_e = torch.where(better, e.detach(), best_e)
            if step == 0:
                e_init = e.detach().clone()
        if step == cfg.steps:
            break
        opt.zero_grad(set_to_none=True)
        e.sum().backward()
        opt.step()
        with torch.no_grad():
            _project(x, energy.hands)
    best = torch.cat((best[..., TRANSLATION], matrix_to_rot6d(rot6d_to_matrix(best[..., ROT6D])), best[..., JOINTS]), -1)
    with torch.no_grad():
        final = energy(best, hit, valid)
    return TTAResult(poses=best, e_t_init=e_init, e_t=final["E_T"], terms={k: v for k, v in final.items()})
