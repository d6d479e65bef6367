"""Adam with a step count per row: SymOpt's optimiser, so that a pair's trajectory depends on nothing but
its own poses (not on when it entered its batch, nor on its batch-mates).

``torch.optim.Adam`` keeps one step count per tensor, which is right only when every row of a batch
started together (the per-object path). A batch that pairs join and leave (the stream,
:mod:`dhagrasp_warp.symopt.stream`) needs each row's own count for the bias corrections. The update is
torch's single-tensor Adam (Kingma & Ba 2015, Alg. 1; ``torch.optim.adam._single_tensor_adam``, no weight
decay, no amsgrad) written out op for op, with the two bias-corrected scalars looked up per row, so on
the CPU it equals ``torch.optim.Adam`` bit for bit (tests/test_stream.py checks it).
"""

from __future__ import annotations

import torch


class RowAdam:
    """Adam on rows of a (R, D) parameter with per-row moments and step counts, ``lr`` and ``betas`` as
    ``torch.optim.Adam``'s, for counts 1 .. ``max_steps``."""

    def __init__(self, lr: float, max_steps: int, device, betas: tuple[float, float] = (0.9, 0.999),
                 eps: float = 1e-8):
        self.beta1, self.beta2, self.eps = betas[0], betas[1], eps
        # torch computes these in Python floats from the count and casts them to float32 in the ops
        k = [float(n) for n in range(max_steps + 1)]
        self.neg_step_size = torch.tensor([0.0] + [-(lr / (1 - self.beta1 ** n)) for n in k[1:]],
                                          dtype=torch.float32, device=device)[:, None]
        self.bias2_sqrt = torch.tensor([1.0] + [(1 - self.beta2 ** n) ** 0.5 for n in k[1:]],
                                       dtype=torch.float32, device=device)[:, None]

    def step(self, x: torch.Tensor, grad: torch.Tensor, m: torch.Tensor, v: torch.Tensor, count) -> None:
        """One update, in place, of parameters ``x`` (A, D) with gradients ``grad``, first and second moments
        ``m``, ``v`` (A, D); ``count``: the step number of this update (int, or (A,) int64 per row, >= 1)."""
        m.lerp_(grad, 1 - self.beta1)
        v.mul_(self.beta2).addcmul_(grad, grad, value=1 - self.beta2)
        denom = (v.sqrt() / self.bias2_sqrt[count]).add_(self.eps)
        x.addcdiv_(m * self.neg_step_size[count], denom)
