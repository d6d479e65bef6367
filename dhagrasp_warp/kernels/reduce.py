"""A Warp kernel for per-row sums that do not depend on the batch. No torch here.

One thread a row adds the row's values in index order, so a row's sum is the same bits whatever rows
are beside it (torch's CUDA reductions pick their split of a row by the tensor's shape).
"""

from __future__ import annotations

import warp as wp


@wp.kernel
def row_sum_kernel(x: wp.array2d(dtype=float), out: wp.array(dtype=float)):
    b = wp.tid()
    s = float(0.0)
    for n in range(x.shape[1]):
        s += x[b, n]
    out[b] = s


def row_sum(x, out, stream=None):
    """out[b] = x[b, 0] + x[b, 1] + ... (in that order) of a (B, N) float32 array."""
    wp.launch(row_sum_kernel, dim=x.shape[0], inputs=[x], outputs=[out], device=x.device, stream=stream)
