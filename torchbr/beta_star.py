"""β*, the inverse temperature that minimises the online cost (or the bound) for each σ².

One function per method, each saying which it is in the returned record's ``method``.

- :func:`exact_beta_star`: bounded one-dimensional optimisation in log10 β of the exact online
  cost of LQBR (a grid brackets the global minimum, golden section refines it), with β = 0 and
  β = ∞ compared as well;
- :func:`bound_beta_star`: the same search on log10 of the Theorem 2 bound, with common random
  numbers (one seed) so that the Monte-Carlo bound is a smooth function of β;
- :func:`monte_carlo_beta_star`: the argmin over paired Monte Carlo results, with the tie rule
  that every report of β* uses (a finite β must beat β = ∞ and β = 0 beyond the Monte Carlo error);
- :func:`grid_beta_star`: the plain argmin over grid results (exact costs).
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

#: The one-sided level of the tie rule: a finite β* must beat β = ∞ (and β = 0) by more than the
#: one-sided 95% paired confidence bound of the Monte Carlo error.
TIE_LEVEL = 0.95
#: Where the costs are exact: a finite β* must beat β = ∞ (and β = 0) by more than this relative margin.
EXACT_TIE = 1e-12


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
    *,
    log10_range: tuple[float, float] = (-6.0, 12.0),
    grid: int = 181,
    iterations: int = 45,
    edges=(math.inf, 0.0),
) -> BetaStar:
    """argmin_β J_on(β) per σ² by bounded one-dimensional optimisation in log10 β.

    The whole σ² batch is searched at once: a grid brackets the global minimum, golden section
    refines it (the exact cost is smooth in β). The β values in ``edges`` (default ∞ and 0) are
    compared as well; ``edges=(math.inf,)`` restricts the search to the range and LQR.

    Args:
        problem: an unbounded linear-quadratic problem.
        prior: the LQBR prior, a ``MultivariateNormal`` of batch shape (T,) and event shape (m,).
        x0: the initial-state law, a ``MultivariateNormal`` of event shape (n,).
        error: a ``GaussianError`` (β* per cell of its σ² grid) or None (the offline cost: one β*).
        log10_range: the searched interval (lo, hi) of log10 β.
        grid: the number of grid points that bracket the minimum.
        iterations: the golden-section iterations: 45 shrink the bracket (two grid cells) to about
            1e-10 in log10 β, past where the flat minimum's cost differences are rounding.
        edges: the β values outside the range compared as well (a finite β* must beat each by more
            than the relative margin :data:`EXACT_TIE`).

    Returns:
        A :class:`BetaStar` with ``beta`` and ``cost`` of the error's batch shape.

    Raises:
        TypeError: the problem is not linear-quadratic, or ``prior`` or ``x0`` is not a
            ``MultivariateNormal``.
        ValueError: the problem has input bounds, the prior has the wrong shapes or covariances that
            are not positive definite, or ``error`` serves states of another size.
    """
    batch = torch.Size(() if error is None else error.batch_shape)
    dtype = problem.dynamics.A.dtype

    def cost(log_beta: torch.Tensor) -> torch.Tensor:
        return expected_cost(problem, LQBR(problem, prior, 10.0**log_beta), x0, error).expand(log_beta.shape)

    lo, hi = log10_range
    log_beta, best = grid_then_golden(
        cost, lo, hi, batch, grid=grid, iterations=iterations, dtype=dtype, device=problem.dynamics.A.device
    )
    beta = 10.0**log_beta
    for edge in edges:  # a finite β* must beat each edge by more than rounding (EXACT_TIE)
        edge_cost = expected_cost(problem, LQBR(problem, prior, edge), x0, error).expand(batch)
        wins = edge_cost - best <= EXACT_TIE * best.abs()
        beta = torch.where(wins, torch.full_like(beta, edge), beta)
        best = torch.where(wins, edge_cost, best)
    return BetaStar(beta, best, (lo, hi))


def bound_beta_star(
    problem: Problem,
    prior: MultivariateNormal,
    x0: MultivariateNormal,
    error: GaussianError,
    *,
    log10_range: tuple[float, float] = (-6.0, 12.0),
    num_trials: int = 2048,
    seed: int = 0,
) -> BetaStar:
    """argmin_β of log10 of the Theorem 2 bound per σ² (the value reported is the log10 bound).

    The same grid-then-golden search as :func:`exact_beta_star` (37 grid points, 40 iterations),
    with one seed for every β (common random numbers).

    Args:
        problem: an unbounded linear-quadratic problem.
        prior: the LQBR prior, a ``MultivariateNormal`` of batch shape (T,) and event shape (m,).
        x0: the initial-state law, a ``MultivariateNormal`` of event shape (n,).
        error: a ``GaussianError`` (β* per cell of its σ² grid).
        log10_range: the searched interval (lo, hi) of log10 β.
        num_trials: the offline closed loops of each bound.
        seed: the seed of every bound's generator.

    Returns:
        A :class:`BetaStar` with ``beta`` and ``cost`` (the log10 bound) of the error's batch shape.

    Raises:
        TypeError: the problem is not linear-quadratic, or ``prior`` or ``x0`` is not a
            ``MultivariateNormal``.
        ValueError: the problem has input bounds, or the prior has the wrong shapes or covariances
            that are not positive definite.
    """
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


def _paired_ucb(a: torch.Tensor, b: torch.Tensor, level: float) -> torch.Tensor:
    """One-sided upper confidence bound on E[a − b] from paired trials (…, N): mean + z·s.e.

    NaN-free: fewer than two trials give +inf, which never counts as strictly better.

    Returns:
        The bound, shape (…).
    """
    d = a - b
    N = d.shape[-1]
    if N < 2:
        return torch.full(d.shape[:-1], math.inf, dtype=d.dtype, device=d.device)
    z = float(torch.distributions.Normal(0.0, 1.0).icdf(torch.tensor(level, dtype=torch.float64)))
    return d.mean(-1) + z * d.std(-1) / math.sqrt(N)


def monte_carlo_beta_star(betas: torch.Tensor, totals: torch.Tensor, level: float = TIE_LEVEL) -> BetaStar:
    """β* per σ² from paired Monte Carlo totals (B, S, N) at ``betas``, with the tie rule.

    The β of the lowest mean online cost, except that a finite β > 0 is reported only if it is
    *strictly* better than β = ∞ and β = 0 (those of them in the grid) beyond the Monte Carlo error:
    its paired difference (the trials share their random numbers across β) must have a one-sided
    ``level`` upper confidence bound below 0. Otherwise β* is the edge it does not beat (∞ if it
    beats neither and ∞ costs less). The one rule every report of β* uses: the runner's
    ``summary.json``, its figures and TensorBoard runs, and :func:`torchbr.tune_beta`.

    Args:
        betas: the β grid (B,), which may hold ∞ and 0; or (B, S), a grid per σ² level whose
            β = ∞ and β = 0 rows, if any, are the same in every column.
        totals: per-trial totals (B, S, N), paired across β (common random numbers).
        level: the one-sided confidence level of the tie rule.

    Returns:
        A :class:`BetaStar` with ``beta`` and ``cost`` (the mean cost there) of shape (S,).

    Raises:
        ValueError: ``totals`` and ``betas`` have different lengths along dim 0.
    """
    if totals.shape[0] != betas.shape[0]:
        raise ValueError(
            f"totals: expected (B, ...) trials with betas of shape (B,) or (B, S), got totals "
            f"{tuple(totals.shape)} and betas {tuple(betas.shape)}"
        )
    mean = totals.mean(-1)  # (B, S)
    idx = mean.argmin(0)  # (S,)
    best = totals.gather(0, idx[None, :, None].expand((1,) + totals.shape[1:]))[0]  # (S, N)
    grid = betas[:, None].expand(mean.shape) if betas.dim() == 1 else betas  # (B, S)
    beta = grid.gather(0, idx[None])[0].clone()
    cost = mean.gather(0, idx[None])[0].clone()
    finite = (beta > 0) & torch.isfinite(beta)
    # Each edge in the grid: its mean cost, and where the best finite β does not beat it strictly.
    edges = {}
    for edge in (math.inf, 0.0):
        where = (grid == edge).all(-1).nonzero().flatten()
        if where.numel():
            edge_totals = totals[where[0]]
            edges[edge] = (edge_totals.mean(-1), finite & (_paired_ucb(best, edge_totals, level) >= 0))
    if len(edges) == 2:  # both unbeaten: the cheaper edge (∞ on a tie)
        (inf_cost, inf_tie), (zero_cost, zero_tie) = edges[math.inf], edges[0.0]
        edges[math.inf] = (inf_cost, inf_tie & (~zero_tie | (inf_cost <= zero_cost)))
        edges[0.0] = (zero_cost, zero_tie & (~inf_tie | (zero_cost < inf_cost)))
    for edge, (edge_cost, wins) in edges.items():
        beta = torch.where(wins, torch.full_like(beta, edge), beta)
        cost = torch.where(wins, edge_cost, cost)
    span = _span(grid.flatten())
    method = f"argmin over the grid; β = ∞ (or 0) unless beaten beyond the one-sided {level:.0%} paired MC bound"
    return BetaStar(beta, cost, span, method)


def _span(betas: torch.Tensor) -> tuple[float, float]:
    finite = betas[(betas > 0) & torch.isfinite(betas)]
    return (float(finite.min().log10()), float(finite.max().log10())) if finite.numel() else (math.nan, math.nan)


def grid_beta_star(betas: torch.Tensor, costs: torch.Tensor) -> BetaStar:
    """The argmin over dim 0 of grid results ``costs`` (B, ...) at ``betas`` (B,).

    Args:
        betas: the β grid (B,).
        costs: the grid's results (B, ...), e.g. exact costs from :func:`~torchbr.cost_table`.

    Returns:
        A :class:`BetaStar` with ``beta`` and ``cost`` of shape (...).

    Raises:
        ValueError: ``costs`` and ``betas`` have different lengths along dim 0.
    """
    if costs.shape[0] != betas.shape[0]:
        raise ValueError(
            f"costs: expected grid results of shape (B, ...) with betas of shape (B,), got costs "
            f"{tuple(costs.shape)} and betas {tuple(betas.shape)}"
        )
    idx = costs.argmin(0)
    return BetaStar(betas[idx], costs.gather(0, idx[None])[0], _span(betas), "argmin over the grid results")
