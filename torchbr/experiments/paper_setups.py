"""The paper's constants and its planar-quadrotor problems, built from the public API: one
constructor, :func:`quadrotor_setup`, for any quadrotor, weights and initial distribution, the
paper's two set-ups on top of it, and its linear experiment's β grid. The runner's set-up options
name these functions; the presets' sweeps (``conf/sweep``) hold the paper's grids."""

from __future__ import annotations

import torch
from torch.distributions import MultivariateNormal

from torchbr.checks import as_tensor
from torchbr.costs import QuadraticCost
from torchbr.policies.prior import PAPER_FLOOR, lqr_input_prior
from torchbr.problem import Problem
from torchbr.setup import Setup
from torchbr.systems import PlanarQuadrotor, linearize

#: Per-coordinate variance scale v of the paper's estimation error, x̂ = x + N(0, σ² diag(v)).
ERROR_SCALE = (0.25, 0.25, 0.1, 0.25, 0.25, 0.1)
X0_MEAN = (1.0, -1.0, 0.0, 0.0, 0.0, 0.0)
X0_STD = (0.1, 0.1, 1e-3, 1e-2, 1e-2, 1e-4)
#: The paper's linear experiment: β ∈ 10^linspace(1, 2.7, 50).
LINEAR_LOG10_BETA = (1.0, 2.7, 50)
#: Values of ``quadrotor_setup(dynamics=...)``.
DYNAMICS = ("linearized", "nonlinear")


def quadrotor_setup(
    dynamics: str = "linearized",
    *,
    dt: float = 0.3,
    mass: float = 0.03,
    gravity: float = 9.82,
    inertia: float = 1.43e-5,
    horizon: int = 12,
    q: float = 0.1,
    r: float = 0.01,
    qf: float = 10.0,
    x0_mean: list[float] = X0_MEAN,
    x0_std: list[float] = X0_STD,
    error_scale: list[float] = ERROR_SCALE,
    floor: float | None = None,
    process_noise: float | None = None,
    name: str | None = None,
    dtype: torch.dtype = torch.float64,
    device=None,
) -> Setup:
    """A planar quadrotor (:class:`~torchbr.PlanarQuadrotor`; the defaults are the Crazyflie 2.0 of
    the paper) about hover, as a :class:`~torchbr.Setup`.

    Args:
        dynamics: "linearized" (the plant is the linearisation about hover, in deviation
            coordinates: linear-quadratic) or "nonlinear" (the quadrotor itself, its cost about the
            hover input; the linearisation serves the LQ controllers).
        dt, mass, gravity, inertia: the quadrotor (SI units).
        horizon: T, the number of inputs.
        q, r, qf: cost weights Q = q I, R = r I, Q_f = qf I.
        x0_mean, x0_std: x₀ ~ N(x0_mean, diag(x0_std)²), 6 values each.
        error_scale: v (6 values) of x̂ = x + N(0, σ² diag(v)).
        floor: the prior's absolute variance floor (:func:`torchbr.lqr_input_prior`; the paper's
            code: 1e-11), or None for the minimal prior.
        process_noise: w, the plant's process noise N(0, w·I), or None.
        name: the set-up's name (titles, files); None: the experiment's.
        dtype, device: of every tensor.

    Returns:
        The set-up; its prior is the LQR input marginals of the linearisation, for the nonlinear
        plant shifted by the hover input and kept diagonal per step (the paper's code kept only
        the variances), with the unshifted one as ``linear_prior``.

    Raises:
        ValueError: a value out of range or of the wrong length, named.
    """
    if dynamics not in DYNAMICS:
        raise ValueError(f"dynamics: expected one of {', '.join(DYNAMICS)}, got {dynamics!r}")
    quad = PlanarQuadrotor(dt, mass, gravity, inertia)
    mean = as_tensor(x0_mean, "x0_mean", dtype=dtype, device=device)
    std = as_tensor(x0_std, "x0_std", dtype=dtype, device=device)
    scale = as_tensor(error_scale, "error_scale", dtype=dtype, device=device)
    for key, value in (("x0_mean", mean), ("x0_std", std), ("error_scale", scale)):
        if tuple(value.shape) != (6,):
            raise ValueError(f"{key}: expected 6 values, got {tuple(value.shape)}")
    if bool((std < 0).any()) or not bool(torch.isfinite(std).all()):
        raise ValueError(f"x0_std: expected non-negative standard deviations, got {std.tolist()}")
    if process_noise is not None and not process_noise >= 0:
        raise ValueError(f"process_noise: expected a non-negative variance or None, got {process_noise!r}")
    hover = quad.hover_input(dtype, device)
    eye = lambda k: torch.eye(k, dtype=dtype, device=device)  # noqa: E731
    system = linearize(quad, torch.zeros(6, dtype=dtype, device=device), hover).to(device)
    linear = Problem(system, QuadraticCost(q * eye(6), r * eye(2), qf * eye(6)), horizon)
    x0 = MultivariateNormal(mean, torch.diag(std**2))
    prior = lqr_input_prior(linear, x0, floor=floor)
    W = None if process_noise is None else process_noise * eye(6)
    if dynamics == "linearized":
        return Setup(linear, x0, prior, scale, name=name, process_noise=W)
    problem = Problem(quad, QuadraticCost(q * eye(6), r * eye(2), qf * eye(6), u_ref=hover), horizon)
    variances = prior.covariance_matrix.diagonal(dim1=-2, dim2=-1)
    shifted = MultivariateNormal(prior.mean + hover, torch.diag_embed(variances))
    return Setup(problem, x0, shifted, scale, linear, prior, name=name, process_noise=W)


def paper_linear(dtype: torch.dtype = torch.float64, device=None, horizon: int = 12, floor=PAPER_FLOOR) -> Setup:
    """Crazyflie, dt 0.3, horizon 12, Q = 0.1 I, R = 0.01 I, Qf = 10 I, x₀ ~ N(m₀, diag(std)²).

    The prior is the LQR input marginals with the paper code's variance floor 1e-11·I by default;
    ``floor=None`` gives the minimal prior (only the jitter the Cholesky factorisation needs), any
    other value that absolute floor.
    """
    return quadrotor_setup(horizon=horizon, floor=floor, dtype=dtype, device=device)


def paper_quadrotor(dtype: torch.dtype = torch.float64, device=None, horizon: int = 12, floor=None) -> Setup:
    """Planar quadrotor, mass 1, gravity 9.82, inertia 1, dt 0.3; Q = I, R = 0.1 I, Qf = 100 I about
    hover (u_ref = (9.82, 0)); x₀ as in the linear experiment, as the paper's SV-MPC code ran it.

    ``floor`` as for :func:`torchbr.lqr_input_prior` (default the minimal prior; the paper's SV-MPC
    adds its own 1e-12 to these variances, see ``SVMPC(variant="paper")``).
    """
    return quadrotor_setup(
        "nonlinear",
        mass=1.0,
        inertia=1.0,
        horizon=horizon,
        q=1.0,
        r=0.1,
        qf=100.0,
        floor=floor,
        dtype=dtype,
        device=device,
    )


def paper_beta_grid(num: int = LINEAR_LOG10_BETA[2], dtype=torch.float64) -> torch.Tensor:
    """β ∈ 10^linspace(1, 2.7, num), the paper's linear grid, shape (num,)."""
    start, stop, _ = LINEAR_LOG10_BETA
    return 10.0 ** torch.linspace(start, stop, num, dtype=dtype)
