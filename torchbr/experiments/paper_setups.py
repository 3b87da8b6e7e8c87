"""The paper's planar-quadrotor problems, built from the public API (shared by the scripts, the
runner and the tests): one constructor, :func:`quadrotor_setup`, for any quadrotor, weights and
initial distribution, and the paper's two set-ups on top of it."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch.distributions import MultivariateNormal

from torchbr.checks import as_tensor
from torchbr.costs import QuadraticCost
from torchbr.policies.prior import PAPER_FLOOR, lqr_input_prior
from torchbr.problem import Problem
from torchbr.systems import PlanarQuadrotor, linearize

#: Per-coordinate variance scale v of the paper's estimation error, x̂ = x + N(0, σ² diag(v)).
ERROR_SCALE = (0.25, 0.25, 0.1, 0.25, 0.25, 0.1)
X0_MEAN = (1.0, -1.0, 0.0, 0.0, 0.0, 0.0)
X0_STD = (0.1, 0.1, 1e-3, 1e-2, 1e-2, 1e-4)


@dataclass
class QuadrotorSetup:
    """A planar-quadrotor problem about hover: ``problem`` the plant (the linearisation in
    deviation coordinates, or the nonlinear quadrotor with the cost about the hover input),
    ``linear_problem`` the linearisation, x₀'s distribution, the input ``prior`` for ``problem``
    and the error scale v."""

    problem: Problem
    linear_problem: Problem
    x0: MultivariateNormal
    prior: MultivariateNormal
    error_scale: torch.Tensor

    @property
    def linear(self) -> bool:
        return self.problem is self.linear_problem


def quadrotor_setup(
    quad: PlanarQuadrotor,
    q: float,
    r: float,
    qf: float,
    horizon: int,
    x0_mean=X0_MEAN,
    x0_std=X0_STD,
    error_scale=ERROR_SCALE,
    floor=None,
    nonlinear: bool = False,
    dtype: torch.dtype = torch.float64,
    device=None,
) -> QuadrotorSetup:
    """Cost weights Q = q I, R = r I, Q_f = qf I; x₀ ~ N(x0_mean, diag(x0_std)²).

    The prior is the LQR input marginals of the linearisation (:func:`torchbr.lqr_input_prior`
    with ``floor``); for the nonlinear plant it is shifted by the hover input and kept diagonal per
    step (the paper's code kept only the variances).
    """
    mean = as_tensor(x0_mean, "x0_mean", dtype=dtype, device=device)
    std = as_tensor(x0_std, "x0_std", dtype=dtype, device=device)
    for name, value in (("x0_mean", mean), ("x0_std", std)):
        if tuple(value.shape) != (6,):
            raise ValueError(f"{name}: expected 6 values, got {tuple(value.shape)}")
    if bool((std < 0).any()) or not bool(torch.isfinite(std).all()):
        raise ValueError(f"x0_std: expected non-negative standard deviations, got {std.tolist()}")
    scale = as_tensor(error_scale, "error_scale", dtype=dtype, device=device)
    if tuple(scale.shape) != (6,):
        raise ValueError(f"error_scale: expected 6 values, got {tuple(scale.shape)}")
    hover = quad.hover_input(dtype, device)
    eye = lambda k: torch.eye(k, dtype=dtype, device=device)  # noqa: E731
    system = linearize(quad, torch.zeros(6, dtype=dtype, device=device), hover).to(device)
    linear = Problem(system, QuadraticCost(q * eye(6), r * eye(2), qf * eye(6)), horizon)
    x0 = MultivariateNormal(mean, torch.diag(std**2))
    prior = lqr_input_prior(linear, x0, floor=floor)
    if not nonlinear:
        return QuadrotorSetup(linear, linear, x0, prior, scale)
    problem = Problem(quad, QuadraticCost(q * eye(6), r * eye(2), qf * eye(6), u_ref=hover), horizon)
    variances = prior.covariance_matrix.diagonal(dim1=-2, dim2=-1)
    shifted = MultivariateNormal(prior.mean + hover, torch.diag_embed(variances))
    return QuadrotorSetup(problem, linear, x0, shifted, scale)


def paper_linear(
    dtype: torch.dtype = torch.float64, device=None, horizon: int = 12, floor=PAPER_FLOOR
) -> QuadrotorSetup:
    """Crazyflie, dt 0.3, horizon 12, Q = 0.1 I, R = 0.01 I, Qf = 10 I, x₀ ~ N(m₀, diag(std)²).

    The prior is the LQR input marginals with the paper code's variance floor 1e-11·I by default;
    ``floor=None`` gives the minimal prior (only the jitter the Cholesky factorisation needs), any
    other value that absolute floor.
    """
    quad = PlanarQuadrotor()
    return quadrotor_setup(quad, 0.1, 0.01, 10.0, horizon, floor=floor, dtype=dtype, device=device)


def paper_quadrotor(dtype: torch.dtype = torch.float64, device=None, horizon: int = 12, floor=None) -> QuadrotorSetup:
    """Planar quadrotor, mass 1, gravity 9.82, inertia 1, dt 0.3; Q = I, R = 0.1 I, Qf = 100 I about
    hover (u_ref = (9.82, 0)); x₀ as in the linear experiment, as the paper's SV-MPC code ran it.

    ``floor`` as for :func:`torchbr.lqr_input_prior` (default the minimal prior; the paper's SV-MPC
    adds its own 1e-12 to these variances, see ``SVMPC(variant="paper")``).
    """
    quad = PlanarQuadrotor(dt=0.3, mass=1.0, gravity=9.82, inertia=1.0)
    return quadrotor_setup(quad, 1.0, 0.1, 100.0, horizon, floor=floor, nonlinear=True, dtype=dtype, device=device)
