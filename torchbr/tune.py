"""Which β? An adaptive search for β* from closed loops alone, for any problem and controller.

:func:`tune_beta` evaluates a grid of β for every σ² level as one batch (a column of β per σ²),
with common random numbers across β within a round, zooms in on the best finite β while it is
separated from its neighbours, adds trials where it is not, and spends a reserved part of the
budget on fresh draws of the chosen β beside β = ∞ and β = 0 (no winner's curse). β* is reported
by the package's one tie rule (:func:`torchbr.beta_star.monte_carlo_beta_star`): a finite β only
if it beats β = ∞ and β = 0 beyond the Monte Carlo error.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import torch
from torch.distributions import MultivariateNormal

from torchbr.beta_star import TIE_LEVEL, monte_carlo_beta_star
from torchbr.checks import check_shape
from torchbr.closed_loop import simulate
from torchbr.distributions import sample_mvn
from torchbr.problem import Problem

#: Two-sided 95% normal quantile, for the intervals of the record.
Z95 = 1.959963984540054


@dataclass(frozen=True)
class Interval:
    """A mean with its standard error and two-sided 95% interval, each (S,)."""

    mean: torch.Tensor
    se: torch.Tensor

    @property
    def low(self) -> torch.Tensor:
        """The interval's lower end, mean − 1.96·se (S,)."""
        return self.mean - Z95 * self.se

    @property
    def high(self) -> torch.Tensor:
        """The interval's upper end, mean + 1.96·se (S,)."""
        return self.mean + Z95 * self.se

    @classmethod
    def of(cls, samples: torch.Tensor) -> Interval:
        """The mean and standard error over the last dim.

        Args:
            samples: independent samples (..., N), N ≥ 2.

        Returns:
            The :class:`Interval` of their mean, shapes (...).
        """
        return cls(samples.mean(-1), samples.std(-1) / math.sqrt(samples.shape[-1]))


@dataclass
class Tuning:
    """What :func:`tune_beta` found, per σ² level (S,).

    Attributes:
        beta: β* (S,): the searched β, or ∞ / 0 where it does not beat them beyond the Monte
            Carlo error (one-sided ``confidence`` on paired differences).
        candidate: the best finite β of the search (S,), before that rule.
        cost: the online cost at β* on fresh draws, with its 95% interval.
        gain_vs_inf: J(β = ∞) − J(β*) on the same fresh draws (paired), 0 where β* = ∞; positive
            where bounded rationality pays.
        gain_vs_zero: J(β = 0) − J(β*), paired likewise; None where β = 0 was left out (``edges``).
        closed_loops: the closed loops simulated, over every β and σ² (at most the budget).
        history: one dict per evaluated (round, σ² index, β): mean cost, its s.e. and the trials.
    """

    beta: torch.Tensor
    candidate: torch.Tensor
    cost: Interval
    gain_vs_inf: Interval
    gain_vs_zero: Interval | None
    closed_loops: int
    history: list[dict] = field(default_factory=list)


@dataclass(frozen=True)
class _Search:
    """The fixed parts of one search: how to run a round and the budget's split."""

    problem: Problem
    controller: Callable
    x0: MultivariateNormal | torch.Tensor
    error: object
    generator: torch.Generator
    steps: int | None
    process_noise: object
    levels: int
    edges: tuple[float, ...]

    def totals(self, beta: torch.Tensor, trials: int) -> torch.Tensor:
        """One round's closed loops, sharing x₀ and the error's draws across β.

        Args:
            beta: β (K, S), a column per σ² level.
            trials: the closed loops per (β, σ²).

        Returns:
            Their total costs (K, S, trials).
        """
        x0 = _starts(self.x0, trials, self.generator)
        policy = self.controller(beta)
        sim = simulate(
            self.problem,
            policy,
            x0,
            self.error,
            self.generator,
            keep="totals",
            steps=self.steps,
            process_noise=self.process_noise,
        )
        return sim.total_cost.expand(beta.shape + (trials,))


def tune_beta(
    problem: Problem,
    controller: Callable[[torch.Tensor], object],
    x0: MultivariateNormal | torch.Tensor,
    error=None,
    *,
    budget: int,
    generator: torch.Generator,
    confidence: float = TIE_LEVEL,
    log10_range: tuple[float, float] = (-2.0, 6.0),
    coarse: int = 9,
    refine: int = 5,
    final_fraction: float = 0.25,
    resolution: float = 0.01,
    steps: int | None = None,
    process_noise=None,
    edges: tuple[float, ...] = (0.0, math.inf),
) -> Tuning:
    """β* per σ² from closed-loop Monte Carlo: argmin_β E[J_on(β)] over a batched, adaptive search.

    A coarse round evaluates β = 0, β = ∞ and ``coarse`` values of log10 β evenly over
    ``log10_range`` for every σ² level at once. Each later round evaluates β = 0, β = ∞ and
    ``refine`` points spaced h apart around each level's best finite β (common random numbers
    within the round), the best being the vertex of the parabola through the round's lowest point
    and its neighbours: where that point is interior (the minimum bracketed) h halves and the next
    round's trials double; where it is at the grid's edge the grid moves there. The search stops
    at h < ``resolution`` decades or when its share of the budget is spent; the rest evaluates the
    best β, β = ∞ and β = 0 on fresh draws, and the tie rule (one-sided ``confidence``) decides β*.

    Args:
        problem: the plant and cost the closed loops run on.
        controller: β (K, S) → a policy of batch shape (K, S) (a column of β per σ² level; S = 1
            for an error model without a grid), e.g.
            ``lambda beta: br.ImportanceSampling(problem, prior, beta, num_samples=256)``.
        x0: the initial state: a ``MultivariateNormal`` with event (n,), or samples (M, n) drawn
            from with replacement.
        error: an error model or estimator with batch shape () or (S,) (the σ² levels), or None.
        budget: the most closed loops (whole episodes) to simulate, over every β and σ².
        generator: the only source of randomness (the same seed, the same answer).
        confidence: of the one-sided paired comparisons (separation and the tie rule).
        log10_range: the interval of log10 β searched (β = 0 and ∞ beside it, see ``edges``).
        coarse: the coarse grid's number of finite β.
        refine: the points of each later round around the best (odd, at least 3).
        final_fraction: the budget's share kept for the fresh evaluation of the answer.
        resolution: the spacing in decades below which the search stops zooming.
        steps: receding-horizon steps, as for :func:`torchbr.simulate` (None: the horizon).
        process_noise: as for :func:`torchbr.simulate`.
        edges: the β evaluated beside the search in every round and in the final evaluation:
            ∞ and 0, or ``(math.inf,)`` to leave β = 0 out (β* is then ∞ or a searched β).

    Returns:
        A :class:`Tuning`: β*, the candidate, the cost and the paired gains with 95% intervals,
        the closed loops used and the history.

    Raises:
        ValueError: a budget too small for the coarse round and the final evaluation (named with
            the least that works), a bad ``x0`` or ``error`` shape, or settings out of range.
    """
    levels = _levels(error)
    _check_settings(
        budget=budget,
        confidence=confidence,
        log10_range=log10_range,
        coarse=coarse,
        refine=refine,
        final_fraction=final_fraction,
        resolution=resolution,
    )
    if not isinstance(x0, MultivariateNormal):
        check_shape(x0, "x0", (None, problem.state_dim))  # samples (M, n)
    edges = tuple(float(e) for e in edges)
    if math.inf not in edges or not set(edges) <= {0.0, math.inf} or len(set(edges)) != len(edges):
        raise ValueError(f"edges: expected (0.0, inf) or (inf,), got {edges!r}")
    search = _Search(problem, controller, x0, error, generator, steps, process_noise, levels, edges)
    final_budget = int(budget * final_fraction)
    coarse_rows, final_rows = coarse + len(edges), 1 + len(edges)
    least = 2 * coarse_rows * levels + 2 * final_rows * levels
    if budget < least or final_budget < 2 * final_rows * levels:
        raise ValueError(
            f"budget: expected at least {max(least, math.ceil(2 * final_rows * levels / final_fraction))} closed "
            "loops for "
            f"{levels} σ² level(s) (a coarse round of {coarse_rows} β and the final evaluation), got {budget}"
        )
    zoom = _Zoom(log10_range, coarse, refine, resolution)
    history: list[dict] = []
    best, used = _zoom(search, zoom, budget - final_budget, history)
    return _final(search, 10.0**best, budget - used, confidence, used, history)


@dataclass(frozen=True)
class _Zoom:
    """How the search zooms.

    The coarse grid (``coarse`` points over ``log10_range``), the points of each later round and the
    spacing in decades at which it stops.
    """

    log10_range: tuple[float, float]
    coarse: int
    refine: int
    resolution: float


def _zoom(search: _Search, zoom: _Zoom, budget: int, history: list) -> tuple[torch.Tensor, int]:
    """The rounds of the search, each ``refine`` points around the best with β = 0 and ∞.

    Returns:
        The best log10 β (S,) and the closed loops used (at most ``budget``).

    Raises:
        ValueError: ``budget`` leaves fewer than two trials for the coarse round.
    """
    levels, dtype = search.levels, _dtype(search.problem)
    lo, hi = zoom.log10_range
    grid = torch.linspace(lo, hi, zoom.coarse, dtype=dtype)[:, None].expand(zoom.coarse, levels)
    E = len(search.edges)
    trials = max(2, (budget // 3) // ((zoom.coarse + E) * levels))
    spacing = torch.full((levels,), (hi - lo) / (zoom.coarse - 1), dtype=dtype)  # decades, per σ² level
    offsets = torch.linspace(-(zoom.refine // 2), zoom.refine // 2, zoom.refine, dtype=dtype)[:, None]
    used, rounds, best = 0, 0, None
    while True:
        rows = grid.shape[0] + E
        trials = min(trials, (budget - used) // (rows * levels))
        if trials < 2:
            break
        beta = _with_edges(10.0**grid, search.edges)
        totals = search.totals(beta, trials)
        used += rows * levels * trials
        _record(history, rounds, beta, totals)
        rounds += 1
        best, interior = _vertex(grid, totals[E:].mean(-1))
        spacing = torch.where(interior, spacing / 2, spacing)  # zoom where the minimum is bracketed
        if bool((spacing < zoom.resolution).all()):
            break
        trials *= 2 if bool(interior.any()) else 1
        grid = (best[None, :] + spacing[None, :] * offsets).clamp(lo, hi)
    if best is None:
        raise ValueError(f"budget: {budget} closed loops for the search leave too few trials for its coarse round")
    return best, used


def _final(search: _Search, candidate: torch.Tensor, left: int, confidence: float, used: int, history) -> Tuning:
    """Evaluate the candidate (S,), β = ∞ and β = 0 on fresh draws with what is left, then the tie rule.

    Returns:
        The search's :class:`Tuning`.
    """
    rows = len(search.edges) + 1
    trials = left // (rows * search.levels)
    beta = _with_edges(candidate[None, :], search.edges)  # rows: the edges, then the candidate
    totals = search.totals(beta, trials)
    used += rows * search.levels * trials
    _record(history, history[-1]["round"] + 1 if history else 0, beta, totals, final=True)
    star = monte_carlo_beta_star(beta, totals, confidence)
    pick = (beta == star.beta[None, :]).to(torch.int8).argmax(0)  # (S,): the row of β*
    row = {edge: i for i, edge in enumerate(search.edges)}
    at_star = totals.gather(0, pick[None, :, None].expand((1,) + totals.shape[1:]))[0]  # (S, N)
    return Tuning(
        beta=star.beta,
        candidate=candidate,
        cost=Interval.of(at_star),
        gain_vs_inf=Interval.of(totals[row[math.inf]] - at_star),
        gain_vs_zero=Interval.of(totals[row[0.0]] - at_star) if 0.0 in row else None,
        closed_loops=used,
        history=history,
    )


def _vertex(grid: torch.Tensor, mean: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The minimiser in log10 β of a round's mean costs (K, S) over its finite grid (K, S).

    The parabola through the lowest point and its two neighbours (the costs share their random
    numbers across β, so the curve is smooth), kept within one spacing of that point.

    Returns:
        The minimiser (S,) and whether the lowest point is interior (S,): a bracketed minimum.
    """
    K, S = mean.shape
    idx = mean.argmin(0)  # (S,)
    interior = (idx > 0) & (idx < K - 1)
    columns = torch.arange(S)
    at = lambda i: mean[i.clamp(0, K - 1), columns]  # noqa: E731
    left, mid, right = at(idx - 1), at(idx), at(idx + 1)
    h = grid[1] - grid[0]  # (S,): the round's spacing
    curvature = left - 2 * mid + right
    shift = torch.where(curvature > 0, 0.5 * h * (left - right) / curvature.clamp_min(1e-300), 0.0)
    shift = torch.where(interior, shift.clamp(-h, h), 0.0)
    return grid[idx, columns] + shift, interior


def _with_edges(beta: torch.Tensor, edges: tuple[float, ...]) -> torch.Tensor:
    """β (K, S) with a row per edge (β = 0, β = ∞) in front.

    Returns:
        β (E + K, S).
    """
    rows = torch.tensor(edges, dtype=beta.dtype)[:, None].expand(len(edges), beta.shape[1])
    return torch.cat([rows, beta])


def _record(history: list, round_: int, beta: torch.Tensor, totals: torch.Tensor, final: bool = False) -> None:
    mean, se = totals.mean(-1), totals.std(-1) / math.sqrt(totals.shape[-1])
    for k, s in torch.cartesian_prod(torch.arange(beta.shape[0]), torch.arange(beta.shape[1])).tolist():
        history.append(
            {
                "round": round_,
                "final": final,
                "sigma2_index": s,
                "beta": float(beta[k, s]),
                "cost": float(mean[k, s]),
                "se": float(se[k, s]),
                "trials": totals.shape[-1],
            }
        )


def _starts(x0, trials: int, generator: torch.Generator) -> torch.Tensor:
    if isinstance(x0, MultivariateNormal):
        return sample_mvn(x0, trials, generator)
    pick = torch.randint(x0.shape[0], (trials,), generator=generator, device=generator.device)
    return x0[pick.to(x0.device)]


def _levels(error) -> int:
    shape = torch.Size(getattr(error, "batch_shape", ()) or ())
    if len(shape) > 1:
        raise ValueError(f"error: expected batch shape () or (S,) (the σ² levels), got {tuple(shape)}")
    return shape.numel() if shape else 1


def _dtype(problem: Problem) -> torch.dtype:
    cost = problem.cost
    return cost.Q.dtype if hasattr(cost, "Q") else torch.get_default_dtype()


def _check_settings(*, budget, confidence, log10_range, coarse, refine, final_fraction, resolution) -> None:
    if not isinstance(budget, int) or budget <= 0:
        raise ValueError(f"budget: expected a positive integer number of closed loops, got {budget!r}")
    if not 0.5 < confidence < 1:
        raise ValueError(f"confidence: expected a level in (0.5, 1), got {confidence!r}")
    lo, hi = log10_range
    if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
        raise ValueError(f"log10_range: expected finite (low, high) with low < high, got {log10_range!r}")
    if coarse < 3:
        raise ValueError(f"coarse: expected at least 3 grid points, got {coarse!r}")
    if refine < 3 or refine % 2 == 0:
        raise ValueError(f"refine: expected an odd number of points, at least 3, got {refine!r}")
    if not 0 < final_fraction < 1:
        raise ValueError(f"final_fraction: expected a fraction in (0, 1), got {final_fraction!r}")
    if not resolution > 0:
        raise ValueError(f"resolution: expected a positive spacing in decades, got {resolution!r}")


__all__ = ["Interval", "Tuning", "tune_beta"]
