"""Build the problem, prior, error model, β grid and controller of a job from its config."""

from __future__ import annotations

import math

import torch

from torchbr.checks import as_beta
from torchbr.estimation import GaussianError, ReplayError
from torchbr.experiments import kalman
from torchbr.experiments.paper_setups import QuadrotorSetup, quadrotor_setup
from torchbr.policies.gradient_mpc import GradientMPC
from torchbr.policies.importance_sampling import ImportanceSampling
from torchbr.policies.lq import LQBR, LQR
from torchbr.policies.svgd import BACKENDS, Request, choose_backend
from torchbr.policies.svmpc import SVMPC, VARIANTS
from torchbr.runner.errors import ConfigError
from torchbr.systems import PlanarQuadrotor

SYSTEMS = ("linear_quadrotor", "quadrotor", "quadrotor_paper")
DYNAMICS = ("linearized", "nonlinear")
CONTROLLERS = ("lqr", "lqbr", "importance_sampling", "svmpc", "mpc")
LINEAR_ONLY = ("lqr", "lqbr")


#: The config key behind each argument of ``quadrotor_setup``, for its error messages.
CONFIG_KEYS = {
    "floor": "prior.floor",
    "x0_std": "system.x0_std",
    "x0_mean": "system.x0_mean",
    "error_scale": "error.scale",
}


def setup(cfg, dtype: torch.dtype, device) -> QuadrotorSetup:
    """The planar-quadrotor problem of ``cfg.system`` (:func:`~torchbr.experiments.paper_setups.quadrotor_setup`)
    with the prior floor ``cfg.prior.floor``."""
    s = cfg.system
    if s.name not in SYSTEMS:
        raise ConfigError(f"system.name: expected one of {', '.join(SYSTEMS)}, got {s.name!r}")
    if s.dynamics not in DYNAMICS:
        raise ConfigError(f"system.dynamics: expected one of {', '.join(DYNAMICS)}, got {s.dynamics!r}")
    scale = cfg.error.scale if cfg.error.scale is not None else s.error_scale
    args = dict(x0_mean=list(s.x0_mean), x0_std=list(s.x0_std), error_scale=list(scale))
    try:
        return quadrotor_setup(
            PlanarQuadrotor(s.dt, s.mass, s.gravity, s.inertia),
            s.q,
            s.r,
            s.qf,
            s.horizon,
            floor=cfg.prior.floor,
            nonlinear=s.dynamics == "nonlinear",
            dtype=dtype,
            device=device,
            **args,
        )
    except ValueError as exc:
        key, _, rest = str(exc).partition(":")
        raise ConfigError(f"{CONFIG_KEYS.get(key, key)}:{rest}") from exc


def beta_grid(cfg, dtype) -> torch.Tensor:
    """The job's β values: explicit values, the logspace, 0 and inf as asked, then its chunk."""
    sw = cfg.sweep
    values = list(sw.beta)
    if sw.beta_logspace is not None:
        values += (
            10.0
            ** torch.linspace(sw.beta_logspace.start, sw.beta_logspace.stop, sw.beta_logspace.num, dtype=torch.float64)
        ).tolist()
    if sw.include_zero and 0.0 not in values:
        values = [0.0] + values
    if sw.include_inf and math.inf not in values:
        values.append(math.inf)
    if cfg.controller.name in ("lqr", "mpc"):
        values = [math.inf]
    if not values:
        raise ConfigError("sweep.beta: the β grid is empty; give sweep.beta, sweep.beta_logspace or include_inf")
    try:
        beta = as_beta(torch.tensor(values, dtype=dtype), "sweep.beta")
    except ValueError as exc:
        raise ConfigError(str(exc)) from exc
    if not (sw.chunks >= 1 and 0 <= sw.chunk < sw.chunks):
        raise ConfigError(f"sweep.chunk: expected 0 <= chunk < chunks, got chunk={sw.chunk}, chunks={sw.chunks}")
    return beta.tensor_split(sw.chunks)[sw.chunk] if sw.chunks > 1 else beta


def sigma2_grid(cfg, dtype) -> torch.Tensor:
    """The job's σ² values: ``error.sigma2`` if set (one σ²), else ``sweep.sigma2``."""
    key = "error.sigma2" if cfg.error.sigma2 is not None else "sweep.sigma2"
    values = [cfg.error.sigma2] if cfg.error.sigma2 is not None else list(cfg.sweep.sigma2)
    if not values:
        raise ConfigError(f"{key}: expected at least one σ²")
    if any(not (v >= 0 and math.isfinite(v)) for v in values):
        raise ConfigError(f"{key}: expected non-negative finite variances, got {values}")
    return torch.tensor(values, dtype=dtype)


def steps(cfg) -> int | None:
    """``sweep.steps``, checked: None (the shrinking horizon) or a positive number of receding steps."""
    n = cfg.sweep.steps
    if n is not None and n < 1:
        raise ConfigError(f"sweep.steps: expected null or a positive number of receding-horizon steps, got {n}")
    return n


def trials(cfg) -> int:
    """``sweep.trials``, checked."""
    n = cfg.sweep.trials
    if n < 1:
        raise ConfigError(f"sweep.trials: expected a positive number of closed loops, got {n}")
    return n


ERRORS = ("gaussian", "replay", "kalman", "ekf")
FILTERS = ("kalman", "ekf")


def error_model(cfg, setup_: QuadrotorSetup, sigma2: torch.Tensor):
    """GaussianError(σ², scale), or ReplayError(errors of ``error.file``, gain σ)."""
    e = cfg.error
    if e.name not in ERRORS:
        raise ConfigError(f"error.name: expected one of {', '.join(ERRORS)}, got {e.name!r}")
    sigma2 = sigma2.to(setup_.error_scale.device)
    if e.name == "gaussian":
        return GaussianError(sigma2, setup_.error_scale)
    if e.name in FILTERS:
        return measurement_filter(cfg, setup_, sigma2)
    if e.file is None:
        raise ConfigError("error.file: error=replay needs a file of errors (.pt or .npy, shape (T, n) or (N, T, n))")
    errors = load_errors(e.file).to(setup_.error_scale)
    n, T, N = setup_.problem.state_dim, setup_.problem.horizon, cfg.sweep.trials
    if (
        errors.dim() not in (2, 3)
        or errors.shape[-1] != n
        or errors.shape[-2] < T
        or (errors.dim() == 3 and errors.shape[0] != N)
    ):
        raise ConfigError(
            f"error.file: expected errors of shape ({T}, {n}) or (sweep.trials={N}, {T}, {n}) (more "
            f"steps are replayed from the start), got {tuple(errors.shape)} in {e.file}"
        )
    try:
        return ReplayError(errors, sigma2.sqrt())
    except ValueError as exc:
        raise ConfigError(f"error.file: {exc} in {e.file}") from exc


def process_noise(cfg, setup_: QuadrotorSetup) -> torch.Tensor | None:
    """W = w·I of ``error.process_noise`` w (the plant's and a filter's), or None."""
    w = cfg.error.process_noise if cfg.error.name in FILTERS else None
    if w is None:
        return None
    if not w >= 0:
        raise ConfigError(f"error.process_noise: expected a non-negative variance, got {w!r}")
    return w * torch.eye(setup_.problem.state_dim, dtype=setup_.error_scale.dtype, device=setup_.error_scale.device)


def measurement_filter(cfg, setup_: QuadrotorSetup, sigma2: torch.Tensor):
    """The ``kalman`` or ``ekf`` filter measuring ``error.measured`` with noise σ² diag(scale) there."""
    e, n = cfg.error, setup_.problem.state_dim
    measured = list(range(n)) if e.measured is None else list(e.measured)
    if not measured or any(not 0 <= i < n for i in measured) or len(set(measured)) != len(measured):
        raise ConfigError(f"error.measured: expected distinct state coordinates in 0..{n - 1}, got {measured}")
    if e.name == "kalman" and not setup_.linear:
        raise ConfigError(
            "error=kalman needs a linear system (system.dynamics=linearized); error=ekf filters a nonlinear one"
        )
    if bool((sigma2 <= 0).any()):
        raise ConfigError(
            f"sweep.sigma2: error={e.name} needs positive measurement noise, got {sigma2.tolist()} (drop the 0)"
        )
    scale = setup_.error_scale[measured]
    if not bool((scale > 0).all()):
        raise ConfigError(
            f"error.scale: a filter needs positive variances on the measured {measured}, got {scale.tolist()}"
        )
    W = process_noise(cfg, setup_)
    return kalman.measurement_filter(setup_, sigma2, measured, W, extended=e.name == "ekf")


def load_errors(path: str) -> torch.Tensor:
    """An error array from a .pt (a tensor) or .npy file."""
    from pathlib import Path

    file = Path(path)
    if not file.is_file():
        raise ConfigError(f"error.file: no such file {path!r}")
    try:
        if file.suffix == ".npy":
            import numpy as np

            return torch.from_numpy(np.load(file)).to(torch.float64)
        value = torch.load(file, map_location="cpu", weights_only=True) if file.suffix == ".pt" else None
    except Exception as exc:  # a corrupt file: numpy and torch raise many kinds
        raise ConfigError(f"error.file: cannot read {path!r} ({type(exc).__name__})") from exc
    if isinstance(value, torch.Tensor):
        return value.to(torch.float64)
    raise ConfigError(f"error.file: expected a .npy array or a .pt file holding one tensor, got {path!r}")


def _check_controller(cfg, setup_: QuadrotorSetup) -> None:
    c = cfg.controller
    if c.name not in CONTROLLERS:
        raise ConfigError(f"controller.name: expected one of {', '.join(CONTROLLERS)}, got {c.name!r}")
    if c.variant not in VARIANTS:
        raise ConfigError(f"controller.variant: expected one of {', '.join(VARIANTS)}, got {c.variant!r}")
    if c.backend not in BACKENDS:
        raise ConfigError(f"controller.backend: expected one of {', '.join(BACKENDS)}, got {c.backend!r}")
    if c.name == "svmpc":
        try:
            choose_backend(c.backend, Request(setup_.problem, c.optimizer, setup_.x0.mean.device, c.variant))
        except ValueError as exc:
            raise ConfigError(f"controller.{exc}") from exc
    if c.name in LINEAR_ONLY and not setup_.linear:
        raise ConfigError(
            f"controller {c.name} needs a linear system; system {cfg.system.name} is nonlinear "
            f"(use system.dynamics=linearized or a sampling controller)"
        )


def controller(cfg, setup_: QuadrotorSetup, beta: torch.Tensor):
    """The controller with β as a (B, 1) batch, so that it broadcasts against the σ² grid."""
    _check_controller(cfg, setup_)
    c = cfg.controller
    b = beta[:, None].to(setup_.x0.mean.device)
    problem, prior = setup_.problem, setup_.prior
    if c.name == "lqr":
        return LQR(problem)
    if c.name == "lqbr":
        return LQBR(problem, prior, b)
    if c.name == "importance_sampling":
        try:
            return ImportanceSampling(
                problem, prior, b, c.num_samples, c.mode, warm_start=c.warm_start, backend=c.backend
            )
        except ValueError as exc:
            raise ConfigError(f"controller.{exc}") from exc
    try:
        bandwidth = c.bandwidth if c.bandwidth == "median" else float(c.bandwidth)
    except ValueError:
        bandwidth = -1.0
    if not (bandwidth == "median" or bandwidth > 0):
        raise ConfigError(f"controller.bandwidth: expected 'median' or a positive number, got {c.bandwidth!r}")
    if c.name == "svmpc":
        return SVMPC(
            problem,
            prior,
            b,
            c.num_particles,
            c.iterations,
            c.lr,
            c.optimizer,
            bandwidth,
            c.clip,
            c.warm_start,
            backend=c.backend,
            variant=c.variant,
        )
    hover = problem.cost.u_ref.expand(problem.horizon, problem.input_dim)
    return GradientMPC(problem, c.iterations, c.lr, c.optimizer, init=hover)
