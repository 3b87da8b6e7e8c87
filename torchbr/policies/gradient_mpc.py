"""Shooting MPC, the β = ∞ baseline: gradient steps on the open-loop cost of the remaining inputs."""

from __future__ import annotations

import torch
from torch import nn

from torchbr.checks import as_tensor, check_shape, check_time
from torchbr.policies.descent import check_optimizer, cost_gradient, descend, descend_unrolled, unrolls
from torchbr.policies.sampler import check_positive_int, gradient_asked, warn_detached
from torchbr.problem import Problem


class GradientMPC(nn.Module):
    """Shooting MPC, the β = ∞ baseline: minimise C_t(x̂, U) over U from ``init`` by gradient steps.

    ``init`` (T, m) is the initial full sequence (its steps t … T−1 are used at step t); default
    the cost's u_ref repeated (the hover input for a quadrotor cost about hover). Deterministic.
    When a gradient is asked (the estimate, ``init``, the cost or the dynamics requiring grad) and
    the optimiser is Adam or SGD, the steps are unrolled with their graph: the command's exact
    gradient, second derivatives of the cost included; otherwise the command is detached.

    Args:
        problem: the problem whose open-loop cost is minimised.
        iterations: the optimiser steps per call, a positive integer.
        lr: the learning rate, positive.
        optimizer: a ``torch.optim`` name (adam, adamw, sgd, rmsprop, adagrad), class, or callable
            ``(params, lr) -> Optimizer``.
        init: the initial sequence (T, m); None: the cost's ``u_ref`` repeated, or zeros without one.

    Raises:
        ValueError: ``iterations`` is not a positive integer, ``lr`` is not positive, the optimiser
            name is unknown, or ``init`` is not of shape (T, m).
        TypeError: ``optimizer`` is neither a name, a ``torch.optim`` class nor a callable, or
            ``init`` is neither a tensor nor convertible to one.
    """

    batch_shape = torch.Size()

    def __init__(self, problem: Problem, *, iterations: int, lr: float, optimizer="adam", init=None):
        super().__init__()
        self.problem = problem
        self.iterations = check_positive_int(iterations, "iterations")
        check_optimizer(optimizer, lr)
        self.lr, self.optimizer = float(lr), optimizer
        T, m = problem.horizon, problem.input_dim
        if init is None:
            u_ref = getattr(problem.cost, "u_ref", None)
            init = torch.zeros(T, m, dtype=torch.float64) if u_ref is None else u_ref.expand(T, m)
        init = as_tensor(init, "init")
        check_shape(init, "init", (T, m))
        self.register_buffer("init", init.clone())

    @property
    def horizon(self) -> int:
        """T, the problem's horizon."""
        return self.problem.horizon

    def forward(self, x_hat: torch.Tensor, t: int, generator: torch.Generator | None = None) -> torch.Tensor:
        """The first input of the descended remaining sequence for estimates x̂ (..., n) at step t.

        Args:
            x_hat: the estimates x̂ (..., n).
            t: the step, an integer in [0, T).
            generator: unused (the controller is deterministic); accepted as every policy takes it.

        Returns:
            u_t (..., m), saturated to the problem's bounds.

        Raises:
            ValueError: ``t`` is not a step in [0, T), or ``x_hat`` does not end in n entries.
        """
        t = check_time(t, self.horizon)
        check_shape(x_hat, "x_hat", (self.problem.state_dim,), batch=True)
        U0 = self.init[t:].to(x_hat).expand(x_hat.shape[:-1] + self.init[t:].shape)
        if gradient_asked(self.problem, x_hat, self.init):
            if unrolls(self.optimizer):  # unrolled through the steps, the graph kept
                cost = lambda U: self.problem.sequence_cost(x_hat, U)  # noqa: E731
                direction = lambda U, graph: -cost_gradient(cost, U, graph)  # noqa: E731
                U = descend_unrolled(U0, direction, self.iterations, self.optimizer, self.lr)
                return self.problem.saturate(U[..., 0, :])
            warn_detached("GradientMPC", f"optimizer={self.optimizer!r}")
        x = x_hat.detach()
        U = descend(U0, lambda U: -self.problem.cost_and_grad(x, U)[1], self.iterations, self.optimizer, self.lr)
        return self.problem.saturate(U[..., 0, :])
