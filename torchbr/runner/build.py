"""Build a control job's parts from its config: the set-up, the β and σ² grids, the controller and
the error model, each through its ``_target_`` (:mod:`torchbr.runner.targets`)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from omegaconf import OmegaConf

from torchbr.checks import as_beta
from torchbr.problem import Problem
from torchbr.protocols import Policy, is_linear_gaussian
from torchbr.runner import targets
from torchbr.runner.errors import ConfigError
from torchbr.setup import Setup


@dataclass
class Parts:
    """What a control job runs: ``setup`` (named ``name``), the controller option ``controller``
    built as ``policy`` for the β grid ``beta`` (B,) on the ``plant`` (the set-up's problem, or its
    linear problem for an LQ controller) with its ``prior``; the error model ``error`` of the σ²
    grid ``sigma2`` (S,), ``no_error`` the same model at σ² = 0 for the offline run (paired: the
    same draws), or None (the offline run sees the state); ``process_noise`` W or None."""

    setup: Setup
    name: str
    controller: str
    plant: Problem
    prior: object
    beta: torch.Tensor
    sigma2: torch.Tensor
    policy: object
    error: object
    no_error: object

    @property
    def process_noise(self):
        return self.setup.process_noise

    @property
    def exact(self) -> bool:
        """Whether the closed forms serve this job: a linear-Gaussian policy on an LQ plant."""
        return is_linear_gaussian(self.policy) and self.plant.is_linear_quadratic


def setup(cfg, dtype: torch.dtype, device) -> Setup:
    """The set-up that ``cfg.setup`` names, in the job's dtype and on its device."""
    if cfg.setup is None:
        raise ConfigError("setup: missing; pick one (setup=linear_quadrotor) or give setup._target_ in an experiment")
    made = targets.build(cfg.setup, "setup", {"dtype": dtype, "device": device})
    if not isinstance(made, Setup):
        raise ConfigError(
            f"setup._target_: {targets.target_name(cfg.setup)} returned {type(made).__name__}; expected a torchbr.Setup"
        )
    if made.x0.mean.dtype != dtype or made.x0.mean.device != torch.device(device):
        made = made.to(dtype, device)
    return made


def beta_grid(cfg, dtype, sweeps_beta: bool = True) -> torch.Tensor:
    """The job's β values: explicit values, the logspace, 0 and inf as asked, then its chunk; only
    inf for a controller without β (it runs once, as the β = ∞ reference)."""
    sw = cfg.sweep
    values = list(sw.beta)
    if sw.beta_logspace is not None:
        space = sw.beta_logspace
        values += (10.0 ** torch.linspace(space.start, space.stop, space.num, dtype=torch.float64)).tolist()
    if sw.include_zero and 0.0 not in values:
        values = [0.0] + values
    if sw.include_inf and math.inf not in values:
        values.append(math.inf)
    if not sweeps_beta:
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
    """The job's σ² values: ``error.sigma2`` if the error node sets it (a number or a list), else
    ``sweep.sigma2``."""
    given = cfg.error.get("sigma2") if cfg.error is not None else None
    key = "error.sigma2" if given is not None else "sweep.sigma2"
    values = list(given) if OmegaConf.is_list(given) else [given] if given is not None else list(cfg.sweep.sigma2)
    if not values:
        raise ConfigError(f"{key}: expected at least one σ²")
    if any(not (isinstance(v, (int, float)) and v >= 0 and math.isfinite(v)) for v in values):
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


def controller(cfg, st: Setup, beta: torch.Tensor, option: str):
    """(policy, plant, prior): the controller of ``cfg.controller`` with β as a (B, 1) batch, so that
    it broadcasts against the σ² grid; a controller that declares ``needs_linear_quadratic`` (LQR,
    LQBR) is built on, and runs on, the set-up's linear problem with its LQ prior."""
    if cfg.controller is None:
        raise ConfigError("controller: missing; pick one, for instance controller=importance_sampling")
    fn = targets.locate(cfg.controller, "controller")
    lq = bool(getattr(fn, "needs_linear_quadratic", False))
    plant, prior = (st.linear_problem, st.lq_prior) if lq else (st.problem, st.prior)
    if plant is None:
        raise ConfigError(
            f"controller={option}: {targets.target_name(cfg.controller)} needs a linear-quadratic problem; set-up "
            f"{st.name} is {type(st.problem.dynamics).__name__} with {type(st.problem.cost).__name__} and gives no "
            f"linear_problem (use a sampling controller: controller=importance_sampling or controller=svmpc)"
        )
    provided = {"problem": plant, "prior": prior, "beta": beta[:, None], "x0": st.x0, "setup": st}
    policy = targets.build(cfg.controller, "controller", provided)
    if not isinstance(policy, Policy):
        raise ConfigError(
            f"controller._target_: {targets.target_name(cfg.controller)} gave a {type(policy).__name__}, which does "
            f"not follow torchbr.protocols.Policy (a batch_shape and a call policy(x_hat, t, generator))"
        )
    return policy, plant, prior


def error_model(cfg, st: Setup, plant: Problem, sigma2: torch.Tensor):
    """The error model or estimator of ``cfg.error`` for the σ² grid."""
    if cfg.error is None:
        raise ConfigError("error: missing; pick one, for instance error=gaussian")
    node = {k: v for k, v in cfg.error.items() if k != "sigma2"}  # the grid is the runner's
    provided = {"sigma2": sigma2, "scale": st.error_scale, "problem": plant, "x0": st.x0, "setup": st}
    return targets.build(node, "error", provided)


def parts(cfg, dtype: torch.dtype, device, controller_option: str) -> Parts:
    """Every part of a control job, built in its dtype and on its device."""
    st = setup(cfg, dtype, device)
    name = st.name or cfg.name
    st.name = name
    sweeps_beta = cfg.controller is not None and targets.takes(cfg.controller, "controller", "beta")
    beta = beta_grid(cfg, dtype, sweeps_beta).to(device)
    sigma2 = sigma2_grid(cfg, dtype).to(device)
    policy, plant, prior = controller(cfg, st, beta, controller_option)
    error = error_model(cfg, st, plant, sigma2)
    check = getattr(error, "check_draws", None)  # what the closed loops will draw, checked before any work
    if callable(check):
        T, N = steps(cfg) or plant.horizon, trials(cfg)
        try:
            check(T, N, plant.state_dim)
        except ValueError as exc:
            raise ConfigError(f"error: {exc} (sweep.trials={N}, {T} steps)") from exc
    paired = callable(getattr(error, "perturb", None)) and targets.takes(
        {k: v for k, v in cfg.error.items()}, "error", "sigma2"
    )
    no_error = error_model(cfg, st, plant, torch.zeros_like(sigma2[:1])) if paired else None
    return Parts(st, name, controller_option, plant, prior, beta, sigma2, policy, error, no_error)
