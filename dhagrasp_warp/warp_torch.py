"""The zero-copy bridge from torch tensors to Warp launches, shared by the torch wrappers."""

from __future__ import annotations

import torch
import warp as wp


def warp_view(t: torch.Tensor, dtype=None) -> wp.array:
    """Warp view of a contiguous tensor (same memory, no autograd tracking on the Warp side)."""
    return wp.from_torch(t, dtype=dtype, requires_grad=False)


def warp_tensor(a: wp.array) -> torch.Tensor:
    """Torch view of a Warp array (same memory, no gradient)."""
    return wp.to_torch(a, requires_grad=False)


_STREAMS: dict = {}   # torch's CUDA stream handle -> the one Warp stream that wraps it (made when first asked)


def warp_stream(device: torch.device):
    """The Warp stream of torch's current CUDA stream on ``device`` (None on the CPU), so launches order with
    torch's work. One wrapper a torch stream, kept: a Warp wrapper of an outside stream unregisters that stream in
    Warp when it is destroyed (its event, a capture begun on it, the radix sort's scratch memory kept for it), so a
    wrapper made afresh for every launch would drop all three after each one."""
    if device.type != "cuda":
        return None
    stream = torch.cuda.current_stream(device)
    found = _STREAMS.get(stream.cuda_stream)
    if found is None:
        found = _STREAMS[stream.cuda_stream] = wp.stream_from_torch(stream)   # holds ``stream`` alive
    return found
