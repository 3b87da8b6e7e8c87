"""The paper's problems, built from the public API (shared by scripts, runner and tests)."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch.distributions import MultivariateNormal

from torchbr.costs import QuadraticCost
from torchbr.policies.prior import lqr_input_prior
from torchbr.problem import Problem
from torchbr.systems import PlanarQuadrotor, linearize

#: Per-coordinate variance scale v of the paper's estimation error, x̂ = x + N(0, σ² diag(v)).
ERROR_SCALE = (0.25, 0.25, 0.1, 0.25, 0.25, 0.1)
X0_MEAN = (1.0, -1.0, 0.0, 0.0, 0.0, 0.0)
X0_STD = (0.1, 0.1, 1e-3, 1e-2, 1e-2, 1e-4)


@dataclass
class LinearSetup:
    """The paper's linearised-quadrotor problem in deviation coordinates about hover."""

    problem: Problem
    x0: MultivariateNormal
    prior: MultivariateNormal
    error_scale: torch.Tensor


def paper_linear(dtype: torch.dtype = torch.float64, device=None, horizon: int = 12) -> LinearSetup:
    """Crazyflie, dt 0.3, horizon 12, Q = 0.1 I, R = 0.01 I, Qf = 10 I, x₀ ~ N(m₀, diag(std)²).

    The prior is the LQR input marginals (:func:`torchbr.lqr_input_prior`).
    """
    quad = PlanarQuadrotor()
    system = linearize(quad, torch.zeros(6, dtype=dtype), quad.hover_input(dtype)).to(device)
    eye = lambda k: torch.eye(k, dtype=dtype, device=device)  # noqa: E731
    problem = Problem(system, QuadraticCost(0.1 * eye(6), 0.01 * eye(2), 10 * eye(6)), horizon)
    std = torch.tensor(X0_STD, dtype=dtype, device=device)
    x0 = MultivariateNormal(torch.tensor(X0_MEAN, dtype=dtype, device=device), torch.diag(std ** 2))
    return LinearSetup(problem, x0, lqr_input_prior(problem, x0),
                       torch.tensor(ERROR_SCALE, dtype=dtype, device=device))
