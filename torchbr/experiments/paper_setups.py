"""The paper's problems, built from the public API (shared by scripts, runner and tests)."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch.distributions import MultivariateNormal

from torchbr.costs import QuadraticCost
from torchbr.policies.prior import PAPER_FLOOR, lqr_input_prior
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


def paper_linear(dtype: torch.dtype = torch.float64, device=None, horizon: int = 12, floor=PAPER_FLOOR) -> LinearSetup:
    """Crazyflie, dt 0.3, horizon 12, Q = 0.1 I, R = 0.01 I, Qf = 10 I, x₀ ~ N(m₀, diag(std)²).

    The prior is the LQR input marginals (:func:`torchbr.lqr_input_prior`) with the paper code's
    variance floor 1e-11·I by default; ``floor=None`` gives the minimal prior (only the jitter the
    Cholesky factorisation needs), any other value that absolute floor.
    """
    quad = PlanarQuadrotor()
    system = linearize(quad, torch.zeros(6, dtype=dtype), quad.hover_input(dtype)).to(device)
    eye = lambda k: torch.eye(k, dtype=dtype, device=device)  # noqa: E731
    problem = Problem(system, QuadraticCost(0.1 * eye(6), 0.01 * eye(2), 10 * eye(6)), horizon)
    std = torch.tensor(X0_STD, dtype=dtype, device=device)
    x0 = MultivariateNormal(torch.tensor(X0_MEAN, dtype=dtype, device=device), torch.diag(std**2))
    return LinearSetup(
        problem, x0, lqr_input_prior(problem, x0, floor=floor), torch.tensor(ERROR_SCALE, dtype=dtype, device=device)
    )


@dataclass
class NonlinearSetup:
    """The paper's nonlinear quadrotor problem (mass = inertia = 1) about hover, as its code ran it."""

    problem: Problem
    linear_problem: Problem
    x0: MultivariateNormal
    prior: MultivariateNormal
    error_scale: torch.Tensor


def paper_quadrotor(dtype: torch.dtype = torch.float64, device=None, horizon: int = 12, floor=None) -> NonlinearSetup:
    """Planar quadrotor, mass 1, gravity 9.82, inertia 1, dt 0.3; Q = I, R = 0.1 I, Qf = 100 I about
    hover (u_ref = (9.82, 0)); x₀ as in the linear experiment.

    The prior is the LQR input marginals of the linearisation (deviation coordinates), shifted by
    the hover input, diagonal per step (the paper's code kept only the variances). ``floor`` as for
    :func:`torchbr.lqr_input_prior` (default the minimal prior; the paper's SV-MPC adds its own
    1e-12 to these variances, see ``SVMPC(variant="paper")``).
    """
    quad = PlanarQuadrotor(dt=0.3, mass=1.0, gravity=9.82, inertia=1.0)
    hover = quad.hover_input(dtype, device)
    eye = lambda k: torch.eye(k, dtype=dtype, device=device)  # noqa: E731
    problem = Problem(quad, QuadraticCost(eye(6), 0.1 * eye(2), 100 * eye(6), u_ref=hover), horizon)
    system = linearize(quad, torch.zeros(6, dtype=dtype, device=device), hover)
    linear = Problem(system, QuadraticCost(eye(6), 0.1 * eye(2), 100 * eye(6)), horizon)
    std = torch.tensor(X0_STD, dtype=dtype, device=device)
    x0 = MultivariateNormal(torch.tensor(X0_MEAN, dtype=dtype, device=device), torch.diag(std**2))
    lin_prior = lqr_input_prior(linear, x0, floor=floor)
    variances = lin_prior.covariance_matrix.diagonal(dim1=-2, dim2=-1)
    prior = MultivariateNormal(lin_prior.mean + hover, torch.diag_embed(variances))
    return NonlinearSetup(problem, linear, x0, prior, torch.tensor(ERROR_SCALE, dtype=dtype, device=device))
