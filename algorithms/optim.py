"""Adam on one flat parameter buffer (see ``algorithms.networks.FlatParameters``).

The arithmetic is ``torch.optim.Adam``'s single-tensor path operation for operation (default betas
and eps, no weight decay, as in the public code), so the trajectories agree bit for bit; the test
suite checks it. What differs is the cost: ``torch.optim.Adam.step`` spends ~130 us per call in
Python on this CPU whatever the parameter count, against ~15 us for the six tensor operations here.
"""

from __future__ import annotations

import torch

from algorithms.networks import FlatParameters


class FlatAdam:
    """Adam (Kingma & Ba 2015) over one ``FlatParameters`` buffer, with optional global-norm clipping.

    ``seed_positions`` (``[seeds, P]``, set by ``algorithms.seeds`` on a seed ensemble's engine):
    where each seed's ``P`` parameters lie in the buffer, in that seed's own order. Clipping then
    takes each seed's norm over its own gradients, so no seed's step depends on another's.
    """

    def __init__(
        self,
        params: FlatParameters,
        lr: float,
        betas: tuple[float, float] = (0.9, 0.999),
        eps: float = 1e-8,
        max_grad_norm: float | None = None,
    ):
        self.params = params
        self.lr = lr
        self.beta1, self.beta2 = betas
        self.eps = eps
        self.max_grad_norm = max_grad_norm
        self.exp_avg = torch.zeros_like(params.data)
        self.exp_avg_sq = torch.zeros_like(params.data)
        self.step_count = 0
        self.seed_positions: torch.Tensor | None = None

    def zero_grad(self) -> None:
        self.params.zero_grad()

    def step(self) -> None:
        """One Adam update from the gradients accumulated in ``params.grad``."""
        grad = self.params.grad
        if self.max_grad_norm is not None and self.seed_positions is None:
            # clip_grad_norm_'s rule: scale by max_norm / (norm + 1e-6) when that is below 1.
            scale = (self.max_grad_norm / (grad.norm() + 1e-6)).clamp_(max=1.0)
            grad.mul_(scale)
        elif self.max_grad_norm is not None:
            per_seed = grad[self.seed_positions]  # [seeds, P], each row in its seed's order
            scale = (self.max_grad_norm / (per_seed.norm(dim=1, keepdim=True) + 1e-6)).clamp_(max=1.0)
            grad.index_copy_(0, self.seed_positions.view(-1), (per_seed * scale).view(-1))
        self.step_count += 1
        self.exp_avg.lerp_(grad, 1.0 - self.beta1)
        self.exp_avg_sq.mul_(self.beta2).addcmul_(grad, grad, value=1.0 - self.beta2)
        bias_correction1 = 1.0 - self.beta1**self.step_count
        bias_correction2_sqrt = (1.0 - self.beta2**self.step_count) ** 0.5
        denom = (self.exp_avg_sq.sqrt() / bias_correction2_sqrt).add_(self.eps)
        self.params.data.addcdiv_(self.exp_avg, denom, value=-self.lr / bias_correction1)

    def state_dict(self) -> dict:
        return {"exp_avg": self.exp_avg.clone(), "exp_avg_sq": self.exp_avg_sq.clone(), "step": self.step_count}

    def load_state_dict(self, state: dict) -> None:
        self.exp_avg.copy_(state["exp_avg"])
        self.exp_avg_sq.copy_(state["exp_avg_sq"])
        self.step_count = int(state["step"])
