"""The set-up of an arm under joint-velocity control, shared by the planar arm and the Panda."""

from __future__ import annotations

import torch
from torch.distributions import MultivariateNormal

from torchbr.problem import Problem
from torchbr.setup import Setup


def joint_velocity_setup(problem: Problem, start, prior_std: float, dtype=torch.float64, device=None, **setup) -> Setup:
    """An arm's :class:`~torchbr.Setup` under joint-velocity control: the closed loops start at the
    joint angles ``start`` (n,) with no spread, the controllers' prior is N(0, prior_std² I) on the
    joint velocities per step, the encoders err with scale v = 1 on every joint; ``setup`` holds
    the other :class:`~torchbr.Setup` arguments (name, metrics, figure, process noise)."""
    n, horizon = problem.state_dim, problem.horizon
    eye = torch.eye(n, dtype=dtype, device=device)
    prior = MultivariateNormal(
        torch.zeros(horizon, n, dtype=dtype, device=device), prior_std**2 * eye.expand(horizon, n, n)
    )
    start = torch.tensor(start, dtype=dtype, device=device)
    x0 = MultivariateNormal(start, scale_tril=torch.zeros(n, n, dtype=dtype, device=device), validate_args=False)
    return Setup(problem, x0, prior, torch.ones(n, dtype=dtype, device=device), **setup)
