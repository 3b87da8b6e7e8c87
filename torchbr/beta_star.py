"""β*, the inverse temperature that minimises the online cost (or the bound) for each σ²: one
function per method, each saying which it is in the returned record's ``method``.

- :func:`exact_beta_star`: bounded one-dimensional optimisation in log10 β of the exact online
  cost of LQBR (a grid brackets the global minimum, golden section refines it), with β = 0 and
  β = ∞ compared as well;
- :func:`bound_beta_star`: the same search on log10 of the Theorem 2 bound, with common random
  numbers (one seed) so that the Monte-Carlo bound is a smooth function of β;
- :func:`grid_beta_star`: the argmin over grid results, e.g. of a sampling controller.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch.distributions import MultivariateNormal

from torchbr.analytic import expected_cost
from torchbr.bounds import theorem_bound
from torchbr.estimation import GaussianError
from torchbr.optimize import grid_then_golden
from torchbr.policies.lq import LQBR
from torchbr.problem import Problem


@dataclass
class BetaStar:
    """β* minimising the exact online cost for each σ² (the error's batch shape).

    ``beta`` is inf where LQR (β = ∞) beats every finite β in the range, 0 where the prior does;
    ``cost`` the online cost there; ``log10_range`` the searched interval of log10 β.
    """

    beta: torch.Tensor
    cost: torch.Tensor
    log10_range: tuple[float, float]
    method: str = "grid in log10 beta, then golden section on the exact online cost"


def exact_beta_star(
    problem: Problem,
    prior: MultivariateNormal,
    x0: MultivariateNormal,
    error: GaussianError | None = None,
    log10_range: tuple[float, float] = (-6.0, 12.0),
    grid: int = 181,
    iterations: int = 80,
    edges=(math.inf, 0.0),
) -> BetaStar:
    """argmin_β J_on(β) per σ² by bounded one-dimensional optimisation in log10 β.

    The whole σ² batch is searched at once: a grid brackets the global minimum, golden section
    refines it (the exact cost is smooth in β). The β values in ``edges`` (default ∞ and 0) are
    compared as well; ``edges=(math.inf,)`` restricts the search to the range and LQR.
    """
    batch = torch.Size(() if error is None else error.batch_shape)
    dtype = problem.dynamics.A.dtype

    def cost(log_beta: torch.Tensor) -> torch.Tensor:
        return expected_cost(problem, LQBR(problem, prior, 10.0**log_beta), x0, error).expand(log_beta.shape)

    lo, hi = log10_range
    log_beta, best = grid_then_golden(cost, lo, hi, batch, grid, iterations, dtype, problem.dynamics.A.device)
    beta = 10.0**log_beta
    for edge in edges:
        edge_cost = expected_cost(problem, LQBR(problem, prior, edge), x0, error).expand(batch)
        wins = edge_cost < best
        beta = torch.where(wins, torch.full_like(beta, edge), beta)
        best = torch.where(wins, edge_cost, best)
    return BetaStar(beta, best, (lo, hi))


def bound_beta_star(
    problem: Problem,
    prior: MultivariateNormal,
    x0: MultivariateNormal,
    error: GaussianError,
    log10_range: tuple[float, float] = (-6.0, 12.0),
    num_trials: int = 2048,
    seed: int = 0,
) -> BetaStar:
    """argmin_β of log10 of the Theorem 2 bound per σ² (the value reported is the log10 bound)."""
    batch = torch.Size(error.batch_shape)

    def log_bound(log_beta: torch.Tensor) -> torch.Tensor:
        policy = LQBR(problem, prior, 10.0**log_beta)
        rec = theorem_bound(
            problem,
            policy,
            prior,
            x0,
            error,
            num_trials=num_trials,
            generator=torch.Generator(device=x0.mean.device).manual_seed(seed),
        )
        return rec.log10_bound.expand(log_beta.shape)

    lo, hi = log10_range
    log_beta, best = grid_then_golden(
        log_bound,
        lo,
        hi,
        batch,
        grid=37,
        iterations=40,
        dtype=problem.dynamics.A.dtype,
        device=problem.dynamics.A.device,
    )
    return BetaStar(
        10.0**log_beta,
        best,
        (lo, hi),
        "grid in log10 beta, then golden section on log10 of the Theorem 2 bound (value: log10 bound)",
    )


def grid_beta_star(betas: torch.Tensor, costs: torch.Tensor) -> BetaStar:
    """The argmin over dim 0 of grid results ``costs`` (B, ...) at ``betas`` (B,)."""
    if costs.shape[0] != betas.shape[0]:
        raise ValueError(
            f"costs: expected grid results of shape (B, ...) with betas of shape (B,), got costs "
            f"{tuple(costs.shape)} and betas {tuple(betas.shape)}"
        )
    idx = costs.argmin(0)
    finite = betas[(betas > 0) & torch.isfinite(betas)]
    span = (float(finite.min().log10()), float(finite.max().log10())) if finite.numel() else (math.nan, math.nan)
    return BetaStar(betas[idx], costs.gather(0, idx[None])[0], span, "argmin over the grid results")
