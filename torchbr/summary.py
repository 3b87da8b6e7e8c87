"""Per-cell summaries of Monte Carlo totals: mean, standard error and quantiles over the trials."""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from torchbr.chunking import chunk_slices

#: The quantile levels a summary keeps unless told otherwise.
DEFAULT_QUANTILES = (0.05, 0.5, 0.95)


@dataclass
class CostSummary:
    """Statistics of N per-trial totals in every cell of a batch (...), e.g. (β, σ²).

    ``mean``, ``se`` (the standard error std/√N, Bessel-corrected) and ``std`` (...);
    ``quantiles`` (..., Q) at ``levels`` (linear interpolation between order statistics, as
    ``torch.quantile``); ``count`` = N.

    Attributes:
        count: N, the trials per cell.
        mean: the mean total per cell (...).
        std: the Bessel-corrected standard deviation (...), NaN for N = 1.
        se: the standard error std/√N (...).
        levels: the quantile levels, Q floats in [0, 1].
        quantiles: the quantiles (..., Q) at ``levels``.
    """

    count: int
    mean: torch.Tensor
    std: torch.Tensor
    se: torch.Tensor
    levels: tuple[float, ...]
    quantiles: torch.Tensor

    @classmethod
    def of(cls, totals: torch.Tensor, levels=DEFAULT_QUANTILES) -> "CostSummary":
        """The summary of ``totals`` (..., N) over its last dim.

        Args:
            totals: per-trial totals (..., N).
            levels: the quantile levels, a number or a sequence in [0, 1].

        Returns:
            The :class:`CostSummary` per cell (...); ``std`` and ``se`` are NaN for N = 1, and
            every statistic is NaN for N = 0.

        Raises:
            ValueError: ``levels`` is empty or has a level outside [0, 1].
        """
        levels = check_levels(levels)
        N = totals.shape[-1]
        if N == 0:  # no trials: nothing to summarise
            nan = totals.new_full(totals.shape[:-1], math.nan)
            return cls(0, nan, nan, nan, levels, totals.new_full(totals.shape[:-1] + (len(levels),), math.nan))
        rows = totals.reshape(-1, N)
        blocks = chunk_slices(rows.shape[0], rows.numel() * rows.element_size(), ROW_BYTES)
        parts = [_row_stats(rows[block], levels) for block in blocks]  # a sort's copy of a block of rows
        mean, std, quantiles = (torch.cat(p).reshape(totals.shape[:-1] + p[0].shape[1:]) for p in zip(*parts))
        return cls(N, mean, std, std / math.sqrt(N), levels, quantiles)

    @classmethod
    def cat(cls, parts: list["CostSummary"]) -> "CostSummary":
        """Summaries of disjoint slices of the leading batch dim, joined along it.

        Args:
            parts: the slices' summaries, in order, with the same count and levels.

        Returns:
            The joined :class:`CostSummary`.
        """
        first = parts[0]
        fields = (torch.cat([getattr(p, f) for p in parts]) for f in ("mean", "std", "se"))
        return cls(first.count, *fields, first.levels, torch.cat([p.quantiles for p in parts]))


#: The most bytes of totals summarised at once: the sort of the quantiles copies its block with
#: the indices, so a block of rows at a time keeps that copy small whatever the trials.
ROW_BYTES = 16 * 2**20


def _row_stats(rows: torch.Tensor, levels: tuple[float, ...]) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The statistics of rows (R, N) of totals.

    Returns:
        The mean (R,), the standard deviation (R,) (NaN for N = 1) and the quantiles (R, Q).
    """
    std = rows.std(-1) if rows.shape[-1] > 1 else torch.full_like(rows[:, 0], math.nan)
    return rows.mean(-1), std, order_quantiles(rows, levels)


def check_levels(levels) -> tuple[float, ...]:
    """Quantile levels (a number or a sequence) as a tuple of floats in [0, 1].

    Args:
        levels: a number or a sequence of numbers.

    Returns:
        The levels as a tuple of floats.

    Raises:
        ValueError: naming ``quantiles``, when ``levels`` is empty, not numbers, or has a level
            outside [0, 1].
    """
    if isinstance(levels, (int, float)):
        levels = (levels,)
    try:
        out = tuple(float(q) for q in levels)
    except (TypeError, ValueError):
        out = ()
    if not out or not all(0.0 <= q <= 1.0 for q in out):
        raise ValueError(f"quantiles: expected a non-empty sequence of levels in [0, 1], got {levels!r}")
    return out


def order_quantiles(values: torch.Tensor, levels: tuple[float, ...]) -> torch.Tensor:
    """Quantiles (..., Q) of ``values`` (..., N) over the last dim by one sort.

    At position q(N − 1), interpolated linearly between its two order statistics
    (``torch.quantile``'s default, without its size limit).

    Args:
        values: samples (..., N).
        levels: the Q quantile levels in [0, 1].

    Returns:
        The quantiles, shape (..., Q).
    """
    ordered = values.sort(-1).values
    pos = torch.tensor(levels, dtype=torch.float64) * (values.shape[-1] - 1)
    lo, hi = pos.floor().long(), pos.ceil().long()
    frac = (pos - lo).to(values.dtype).to(values.device)
    low, high = ordered[..., lo.to(values.device)], ordered[..., hi.to(values.device)]
    return low + frac * (high - low)
