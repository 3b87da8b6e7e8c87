"""What every SV-MPC engine is: the problem, the prior, the Stein step and the optimiser
settings in; particles after the iterations out; and a statement of what it can serve."""

from __future__ import annotations

import abc
from dataclasses import dataclass

import torch

from torchbr import backends
from torchbr.policies.descent import cost_gradient, descend_unrolled
from torchbr.policies.sequence_prior import SequencePrior
from torchbr.policies.svgd.step import SteinStep, beta_masks
from torchbr.problem import Problem


@dataclass(frozen=True)
class Request:
    """What decides which engine can run an SV-MPC: the problem, the optimiser (a name, class or
    callable of :mod:`torchbr.policies.descent`), the device and the iterations per call."""

    problem: Problem
    optimizer: object = "adam"
    device: torch.device = torch.device("cpu")
    iterations: int | None = None


class Engine(backends.Engine):
    """Runs ``iterations`` optimiser steps of a :class:`SteinStep` on SV-MPC's particles.

    ``prior`` is the sequence prior the particles' score comes from (for the paper variant its
    padded version); ``optimizer`` a name, class or callable of :mod:`torchbr.policies.descent`.
    Subclasses set ``name`` and ``serves`` and implement ``unsupported(request)`` (a
    :class:`Request`) and :meth:`run`.
    """

    def __init__(
        self,
        problem: Problem,
        prior: SequencePrior,
        step: SteinStep,
        iterations: int,
        optimizer="adam",
        lr: float = 0.1,
        lr_decay: float = 1.0,
    ):
        self.problem, self.prior, self.step = problem, prior, step
        self.iterations, self.optimizer, self.lr, self.lr_decay = iterations, optimizer, lr, lr_decay

    @abc.abstractmethod
    def run(self, U: torch.Tensor, x: torch.Tensor, beta: torch.Tensor, t: int, remaining: int | None = None):
        """Particles after the iterations from U (*full, P, H, m) holding u_t … u_{t+H−1}, for
        estimates x (*lead, n) and β (*batch) broadcasting to ``full`` (0 and ∞ included). Only the
        first ``remaining`` steps (default H) enter the cost; the prior scores all H."""

    def run_unrolled(
        self,
        U: torch.Tensor,
        x: torch.Tensor,
        beta: torch.Tensor,
        t: int,
        remaining: int | None = None,
        last: int | None = None,
    ) -> torch.Tensor:
        """:meth:`run`'s particles with their graph, for Adam or SGD: the same recipe in torch ops,
        ∇C by autograd with its own graph, so that the particles are differentiable in the estimate,
        β, the prior's tensors and the problem's (exact for the iterations computed); ``last``: only
        the last iterations' graph (:func:`~torchbr.policies.descent.descend_unrolled`)."""
        remaining = U.shape[-2] if remaining is None else remaining
        xs = x[..., None, :]
        b, zero, infinite = beta_masks(beta)
        cost = lambda V: self.problem.sequence_cost(xs, V[..., :remaining, :])  # noqa: E731

        def direction(V, graph):
            grad_c = cost_gradient(cost, V, graph)  # zero on the padding past ``remaining``
            return self.step(V, grad_c, self.prior.grad_log_prob(V, t), b, zero, infinite)

        return descend_unrolled(U, direction, self.iterations, self.optimizer, self.lr, self.lr_decay, last)
