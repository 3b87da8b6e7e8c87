"""The per-iteration recipe of SV-MPC that every engine follows: from the cost gradient and the
prior's score to the clipped Stein direction, with β = 0 and β = ∞ exact."""

from __future__ import annotations

from dataclasses import dataclass

import torch

from torchbr.inference import clip, stein_direction


@dataclass(frozen=True)
class SteinStep:
    """The direction of one SVGD iteration for particles U (..., P, H, m).

    Finite β > 0: the Stein direction of log p − βC with an RBF kernel (``bandwidth`` a number or a
    rule of :func:`torchbr.inference.stein_direction`); β = 0: none (the particles stay prior
    draws); β = ∞: −∇C (independent descent). ``paper``: the paper code's rules instead, Stein on
    the prior at β = 0 and −∇C/P at β = ∞. Each particle's direction is then bounded by ``max_norm``
    in ``norm`` (:func:`torchbr.inference.clip`).
    """

    bandwidth: object = "median"
    max_norm: float | None = None
    norm: str = "inf"
    paper: bool = False

    def __call__(self, U, grad_c, grad_log_prior, beta, zero, infinite, stein=stein_direction) -> torch.Tensor:
        """U, ∇C and ∇log p (..., P, H, m); β (…, 1, 1, 1) with 0 where ``infinite``, and the masks
        ``zero`` and ``infinite`` of β = 0 and β = ∞. Returns the ascent direction, U's shape.
        ``stein``: the function that computes the Stein direction, with
        :func:`~torchbr.inference.stein_direction`'s signature."""
        grad = grad_log_prior - beta * grad_c
        phi = stein(U.flatten(-2), grad.flatten(-2), self.bandwidth).view_as(U)
        if self.paper:
            step = torch.where(infinite, -grad_c / U.shape[-3], phi)
        else:
            step = torch.where(zero, torch.zeros_like(phi), torch.where(infinite, -grad_c, phi))
        return clip(step.flatten(-2), self.max_norm, self.norm).view_as(U)


def beta_masks(beta: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(β with ∞ replaced by 0, β == 0, β == ∞), each with three trailing singleton dims so that
    they broadcast against particles (..., P, H, m)."""
    b = beta.reshape(beta.shape + (1, 1, 1))
    infinite = torch.isinf(b)
    return torch.where(infinite, torch.zeros_like(b), b), b == 0, infinite
