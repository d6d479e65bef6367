"""Torch front end of the Warp forward kinematics (``kernels.kinematics``): float32 poses (B, 31) -> link
transforms (B, L, 4, 4), differentiable w.r.t. the poses, one thread a pose in both directions.

``ShadowHand.link_transforms`` uses it for float32 poses (the hot path of SymOpt, the full check and the
losses); float64 poses, ``link_frames`` and ``body_frames`` stay on the torch kinematics of
:class:`~dhagrasp_warp.hand.ShadowHand`, the reference it is tested against (tests/test_hand.py). Its point:
a pose's transforms and gradient are the same bits in any batch (torch's batched 3x3 products are not on a
GPU: cuBLAS picks its kernels by the batch's shape), and a handful of launches instead of ~60 products.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
import warp as wp

from .kernels import kinematics as _k
from .pose import POSE_DIM
from .warp_torch import warp_stream as _stream
from .warp_torch import warp_view as _wp


@dataclass
class HandKinematics:
    """A hand's kinematic tree on one device (``kernels.kinematics.HandTree``) and that device."""

    tree: _k.HandTree
    device: torch.device

    @classmethod
    def build(cls, tables, link_row, mirror, device) -> "HandKinematics":
        """From a :class:`~dhagrasp_warp._hand_assets.JointTables`, each link's FK row (L,), and the left hand's
        mirror diagonal (3,) (None: the right hand)."""
        d = wp.get_device(str(device))
        row_body = np.concatenate([[0]] + [np.asarray(ks) for ks, _ in tables.levels]).astype(np.int32)
        parent_row = np.full(len(row_body), -1, np.int32)
        for ks, parents in tables.levels:
            parent_row[[tables.row[int(k)] for k in ks]] = parents
        u = np.asarray(tables.axis, np.float64)
        K = np.zeros((len(u), 3, 3))
        K[:, 0, 1], K[:, 0, 2], K[:, 1, 0] = -u[:, 2], u[:, 1], u[:, 2]
        K[:, 1, 2], K[:, 2, 0], K[:, 2, 1] = -u[:, 0], -u[:, 1], u[:, 0]
        K[~np.asarray(tables.hinge)] = 0.0
        def arr(x, t):
            return wp.array(np.asarray(x).astype(np.float32 if t in (float, wp.vec3, wp.mat33) else np.int32),
                            dtype=t, device=d)

        tree = _k.HandTree()
        tree.row_body, tree.parent_row = arr(row_body, wp.int32), arr(parent_row, wp.int32)
        tree.jidx, tree.jref = arr(tables.jidx, wp.int32), arr(tables.jref, float)
        tree.hinge, tree.slide = arr(tables.hinge, wp.int32), arr(tables.slide, wp.int32)
        tree.rot0, tree.pos0 = arr(tables.rot0, wp.mat33), arr(tables.pos0, wp.vec3)
        tree.axis, tree.jpos = arr(tables.axis, wp.vec3), arr(tables.jpos, wp.vec3)
        tree.K, tree.K2 = arr(K, wp.mat33), arr(K @ K, wp.mat33)
        tree.link_row = arr(link_row, wp.int32)
        tree.mirror = wp.vec3(*(np.ones(3) if mirror is None else np.asarray(mirror, float)))
        tree.mirror_on = int(mirror is not None)
        return cls(tree, torch.device(wp.device_to_torch(d)))

    @property
    def rows(self) -> int:
        return int(self.tree.row_body.shape[0])

    @property
    def links(self) -> int:
        return int(self.tree.link_row.shape[0])

    def __call__(self, pose: torch.Tensor) -> torch.Tensor:
        """pose (B, 31) float32 on this device -> (B, L, 4, 4) float32 world transform of each link."""
        if pose.dim() != 2 or pose.shape[1] != POSE_DIM or pose.dtype != torch.float32 or pose.device != self.device:
            raise ValueError(f"HandKinematics: expected float32 poses (B, {POSE_DIM}) on {self.device}, got "
                             f"{tuple(pose.shape)} {pose.dtype} on {pose.device}")
        return _LinkTransforms.apply(pose.contiguous(), self)


class _LinkTransforms(torch.autograd.Function):
    @staticmethod
    def forward(ctx, pose, fk: HandKinematics):
        B, dev = pose.shape[0], pose.device
        R_rows = torch.empty(B, fk.rows, 3, 3, dtype=torch.float32, device=dev)
        p_rows = torch.empty(B, fk.rows, 3, dtype=torch.float32, device=dev)
        T = torch.empty(B, fk.links, 4, 4, dtype=torch.float32, device=dev)
        if B:
            _k.link_transforms(fk.tree, _wp(pose), _wp(R_rows, wp.mat33), _wp(p_rows, wp.vec3), _wp(T, wp.mat44),
                               stream=_stream(dev))
        ctx.fk = fk
        ctx.save_for_backward(pose, R_rows, p_rows)
        return T

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, grad_T):
        pose, R_rows, p_rows = ctx.saved_tensors
        fk, B, dev = ctx.fk, pose.shape[0], pose.device
        grad_pose = torch.zeros_like(pose)
        if B:
            dR = torch.zeros_like(R_rows)
            dp = torch.zeros_like(p_rows)
            _k.link_transforms_backward(fk.tree, _wp(pose), _wp(R_rows, wp.mat33), _wp(p_rows, wp.vec3),
                                        _wp(grad_T.to(torch.float32).contiguous(), wp.mat44), _wp(dR, wp.mat33),
                                        _wp(dp, wp.vec3), _wp(grad_pose), stream=_stream(dev))
        return grad_pose, None
