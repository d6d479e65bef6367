"""The project's point encoder for Text2Dir (standing in for the paper's frozen PointBERT).

Interface (what :class:`~dhagrasp_warp.text2dir.model.Text2Dir` needs from any point encoder, a
pretrained PointBERT included): a ``torch.nn.Module`` with attribute ``dim`` whose
``forward(points (B, N, 3))`` returns ``(tokens (B, K, dim), global (B, dim))``, for normalised,
centred object points. PointBERT's patch tokens and CLS token fit this shape; pass such a module
as ``Text2Dir(cfg, point_encoder=...)`` and set ``freeze_points`` to keep its weights fixed.

:class:`PatchPointNet` groups the cloud into ``groups`` patches (farthest-point centres, ``k``
nearest neighbours each, as PointBERT's tokenizer does) and runs a shared PointNet on each patch's
local coordinates; a patch token is that feature plus an embedding of its centre.
"""

from __future__ import annotations

import torch
from torch import nn


def farthest_points(points: torch.Tensor, k: int) -> torch.Tensor:
    """(B, k) indices of farthest-point sampling from (B, N, 3), deterministic (starts at point 0)."""
    B, N, _ = points.shape
    idx = torch.zeros(B, k, dtype=torch.long, device=points.device)
    dist = torch.full((B, N), float("inf"), device=points.device, dtype=points.dtype)
    last = torch.zeros(B, dtype=torch.long, device=points.device)
    rows = torch.arange(B, device=points.device)
    for i in range(1, k):
        d = (points - points[rows, last][:, None]).square().sum(-1)
        dist = torch.minimum(dist, d)
        last = dist.argmax(dim=1)
        idx[:, i] = last
    return idx


class PatchPointNet(nn.Module):
    """PointNet over ``groups`` local patches of ``k`` points -> (B, groups, dim) tokens, (B, dim)."""

    def __init__(self, dim: int = 128, groups: int = 16, k: int = 32):
        super().__init__()
        self.dim, self.groups, self.k = dim, groups, k
        self.local = nn.Sequential(nn.Linear(3, 64), nn.GELU(), nn.Linear(64, 128), nn.GELU(), nn.Linear(128, dim))
        self.centre = nn.Sequential(nn.Linear(3, dim), nn.GELU(), nn.Linear(dim, dim))
        self.out = nn.Sequential(nn.LayerNorm(dim), nn.Linear(dim, dim))

    def forward(self, points: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        if points.ndim != 3 or points.shape[-1] != 3 or points.shape[1] < self.k:
            raise ValueError(f"PatchPointNet expects points (B, N >= {self.k}, 3), got {tuple(points.shape)}")
        B = points.shape[0]
        rows = torch.arange(B, device=points.device)[:, None]
        centres = points[rows, farthest_points(points, min(self.groups, points.shape[1]))]  # (B, G, 3)
        near = torch.cdist(centres, points).topk(self.k, dim=-1, largest=False).indices  # (B, G, k)
        local = points[rows[..., None], near] - centres[:, :, None]  # (B, G, k, 3)
        feat = self.local(local).max(dim=2).values + self.centre(centres)
        tokens = self.out(feat)
        return tokens, tokens.max(dim=1).values
