"""The zero-copy bridge from torch tensors to Warp launches, shared by the torch wrappers."""

from __future__ import annotations

import torch
import warp as wp


def warp_view(t: torch.Tensor, dtype=None) -> wp.array:
    """Warp view of a contiguous tensor (same memory, no autograd tracking on the Warp side)."""
    return wp.from_torch(t, dtype=dtype, requires_grad=False)


def warp_stream(device: torch.device):
    """The Warp stream of torch's current CUDA stream on ``device`` (None on the CPU), so launches order with
    torch's work."""
    return wp.stream_from_torch(device) if device.type == "cuda" else None
