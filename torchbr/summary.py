"""Per-cell summaries of Monte Carlo totals: mean, standard error and quantiles over the trials."""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

#: The quantile levels a summary keeps unless told otherwise.
DEFAULT_QUANTILES = (0.05, 0.5, 0.95)


@dataclass
class CostSummary:
    """Statistics of N per-trial totals in every cell of a batch (...), e.g. (β, σ²).

    ``mean``, ``se`` (the standard error std/√N, Bessel-corrected) and ``std`` (...);
    ``quantiles`` (..., Q) at ``levels`` (linear interpolation between order statistics, as
    ``torch.quantile``); ``count`` = N.
    """

    count: int
    mean: torch.Tensor
    std: torch.Tensor
    se: torch.Tensor
    levels: tuple[float, ...]
    quantiles: torch.Tensor

    @classmethod
    def of(cls, totals: torch.Tensor, levels=DEFAULT_QUANTILES) -> "CostSummary":
        """The summary of ``totals`` (..., N) over its last dim."""
        levels = check_levels(levels)
        N = totals.shape[-1]
        std = totals.std(-1) if N > 1 else torch.full_like(totals[..., 0], math.nan)
        return cls(N, totals.mean(-1), std, std / math.sqrt(N), levels, order_quantiles(totals, levels))

    @classmethod
    def cat(cls, parts: list["CostSummary"]) -> "CostSummary":
        """Summaries of disjoint slices of the leading batch dim, joined along it."""
        first = parts[0]
        fields = (torch.cat([getattr(p, f) for p in parts]) for f in ("mean", "std", "se"))
        return cls(first.count, *fields, first.levels, torch.cat([p.quantiles for p in parts]))


def check_levels(levels) -> tuple[float, ...]:
    """Quantile levels (a number or a sequence) as a tuple of floats in [0, 1], or a ``ValueError``
    naming ``quantiles``."""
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
    """Quantiles (..., Q) of ``values`` (..., N) over the last dim by one sort: at position
    q(N − 1), interpolated linearly between its two order statistics (``torch.quantile``'s
    default, without its size limit)."""
    ordered = values.sort(-1).values
    pos = torch.tensor(levels, dtype=torch.float64) * (values.shape[-1] - 1)
    lo, hi = pos.floor().long(), pos.ceil().long()
    frac = (pos - lo).to(values.dtype).to(values.device)
    low, high = ordered[..., lo.to(values.device)], ordered[..., hi.to(values.device)]
    return low + frac * (high - low)
