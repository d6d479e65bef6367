"""Both hands of a dual-hand grasp: the right ShadowHand, its exact mirror and their geometry for
the kernels (built once, shared by SymOpt, Dir2Grasp's losses and test-time adaptation)."""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import torch

from .collision import HandCollision
from .energies import HandSDF, LinkPoints
from .hand import ShadowHand
from .kernels.hand_sdf import GRID_SPACING


GRID_SPACING_CUDA = 1.0e-3   # the hand links' grid step on a GPU (GRID_SPACING, 2 mm, on the CPU)


def hand_grid_spacing(device) -> float:
    """The step of the hand links' distance grids for ``device``: 1 mm on CUDA, where the grids (887,000 nodes a
    hand) build in about a second and prove more points' signs (fewer winding-number queries: SymOpt's step
    faster, docs/performance.md), 2 mm on the CPU, where a 1 mm grid takes about 5 s more to build (coarse first),
    more than a short run's faster steps give back. The results are the same for any step (``kernels.hand_sdf``)."""
    return GRID_SPACING_CUDA if str(device).startswith("cuda") else GRID_SPACING


@dataclass
class DualHands:
    """Right hand, its mirrored left hand (same surface points index by index) and both hands' SDFs.

    The SDFs and the capsules are built on first use (Dir2Grasp needs only the right hand's SDF);
    the SDFs skip the per-call NaN check (each one is a host-device sync): their link transforms
    come from the forward kinematics of poses checked where they enter.
    """

    right: ShadowHand
    left: ShadowHand
    grid_spacing: float | None = GRID_SPACING  # of the SDFs' distance grids (None: none; same results, slower)

    @classmethod
    def build(cls, n_points: int = 1024, device="cpu", seed: int = 0,
              grid_spacing: float | None | str = "auto") -> "DualHands":
        """``grid_spacing`` "auto": :func:`hand_grid_spacing` of ``device``."""
        if grid_spacing == "auto":
            grid_spacing = hand_grid_spacing(device)
        return cls(ShadowHand("right", device=device, n_surface_points=n_points, seed=seed),
                   ShadowHand("left", device=device, n_surface_points=n_points, seed=seed), grid_spacing)

    def with_points(self, n_points: int, seed: int = 0) -> "DualHands":
        """The same hands with ``n_points`` surface points each, sharing this pair's SDFs and capsules."""
        other = DualHands.build(n_points, self.right.device, seed, self.grid_spacing)
        other.__dict__["right_sdf"], other.__dict__["left_sdf"] = self.right_sdf, self.left_sdf
        for key in ("collision", "left_collision"):
            if key in self.__dict__:
                other.__dict__[key] = self.__dict__[key]
        return other

    @cached_property
    def right_sdf(self) -> HandSDF:
        return self._sdf(self.right)

    @cached_property
    def left_sdf(self) -> HandSDF:
        return self._sdf(self.left)

    @cached_property
    def right_points(self) -> LinkPoints:
        """The right hand's surface points on the device: ``right_points(T)`` (B, Nh, 3) from link transforms."""
        return self._link_points(self.right)

    @cached_property
    def left_points(self) -> LinkPoints:
        return self._link_points(self.left)

    def posed_points(self, right_T: torch.Tensor, left_T: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Both hands' world surface points (B, Nh, 3) from their link transforms (B, L, 4, 4), as
        ``surface_points`` of the poses (float32 rounding), differentiable w.r.t. the transforms."""
        return self.right_points(right_T), self.left_points(left_T)

    @cached_property
    def fingertip_split(self) -> tuple[torch.Tensor, torch.Tensor]:
        """(order, back) of both hands' surface points concatenated, right then left: ``order`` (2 Nh,) the
        fingertip points first (right's, then left's), then the others, each in its points' order; ``back`` its
        inverse permutation (index tensors on the device, made once: no host sync in a step)."""
        n = self.right.local_points.shape[0]
        tips = torch.cat((self.right.fingertip_index, self.left.fingertip_index + n))
        others = torch.ones(2 * n, dtype=torch.bool, device=tips.device)
        others[tips] = False
        order = torch.cat((tips, torch.arange(2 * n, device=tips.device)[others]))
        return order, torch.argsort(order)

    @cached_property
    def collision(self) -> HandCollision:
        """The right hand's collision capsules (DexGraspNet's E_pen)."""
        return HandCollision(self.right)

    @cached_property
    def left_collision(self) -> HandCollision:
        """The left hand's collision primitives (the mirror of the right's)."""
        return HandCollision(self.left)

    @staticmethod
    def _link_points(hand: ShadowHand) -> LinkPoints:
        return LinkPoints(hand.local_points, hand.point_link, hand.n_links, hand.device)

    def _sdf(self, hand: ShadowHand) -> HandSDF:
        return HandSDF(hand.link_meshes, device=hand.device, check_finite=False, grid_spacing=self.grid_spacing)

    def points(self, poses: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(B, 2, 31) -> right and left surface points, (B, Nh, 3) each."""
        return self.right.surface_points(poses[:, 0]), self.left.surface_points(poses[:, 1])
