"""The eager engine: any system, any ``torch.optim`` optimiser, any device."""

from __future__ import annotations

import torch

from torchbr.policies.descent import descend
from torchbr.policies.svgd.engine import Engine
from torchbr.policies.svgd.step import beta_masks


class EagerEngine(Engine):
    """Each iteration in plain torch: ``Problem.cost_and_grad`` (the hand adjoint where the modules
    have one, else autograd), the prior's score, the Stein step, then a ``torch.optim`` step."""

    name = "eager"
    serves = "any system, optimiser and device"

    @classmethod
    def unsupported(cls, request) -> str | None:
        return None

    def run(self, U, x, beta, t, remaining=None):
        H = U.shape[-2]
        remaining = H if remaining is None else remaining
        xs = x.detach()[..., None, :]
        b, zero, infinite = beta_masks(beta)

        def direction(U):
            _, grad_c = self.problem.cost_and_grad(xs, U[..., :remaining, :])
            if remaining < H:
                grad_c = torch.cat((grad_c, grad_c.new_zeros(grad_c.shape[:-2] + (H - remaining, U.shape[-1]))), -2)
            return self.step(U, grad_c, self.prior.grad_log_prob(U, t), b, zero, infinite)

        return descend(U, direction, self.iterations, self.optimizer, self.lr, self.lr_decay)
