"""A certificate on mean costs: the bootstrap-t upper confidence bound on a mean."""

from __future__ import annotations

import math

import torch

from torchbr.chunking import chunk_slices

#: Fewer trials than this give no certificate (NaN): the bootstrap-t is unstable on a handful.
MIN_CERTIFICATE_TRIALS = 20


def mean_upper_bound(
    samples: torch.Tensor,
    *,
    level: float = 0.95,
    resamples: int = 1000,
    generator: torch.Generator | None = None,
    max_elements: int = 1 << 20,
) -> torch.Tensor:
    """A one-sided ``level`` upper confidence bound on the mean of i.i.d. samples (…, N), shape (…).

    By the studentised (bootstrap-t) bootstrap: mean − q·s/√N with q the (1 − level) quantile of
    t* = (mean* − mean)/(s*/√N) over ``resamples`` resamples. Its assumption: the trials are i.i.d.
    and N is large enough for the bootstrap's second-order accuracy (skewed closed-loop costs: a
    few hundred trials; tested for coverage on LQ problems); below ``MIN_CERTIFICATE_TRIALS`` it
    is NaN. Every row uses the same resamples of the trial indices (common random numbers), and
    equal rows are computed once (where no gradient is asked for: with one, every row is its own),
    so equal samples get equal bounds; zero-variance samples give
    their mean, and a resample without spread counts as t* = ±10⁶ (conservative).

    A resample enters through its counts c (how often it drew each trial): with the samples
    centred, d = x − x̄, it has mean* − x̄ = c·d/N and s*² = (c·d²/N − (c·d/N)²)·N/(N − 1), so
    all resamples of a chunk of rows are two matrix products, not gathers of (rows, resamples, N).

    Args:
        samples: i.i.d. samples (…, N) over the last dim, e.g. per-trial costs.
        level: the confidence level, in (0, 1).
        resamples: the number of bootstrap resamples.
        generator: the ``torch.Generator`` of the resampled indices, or None.
        max_elements: the most elements (rows × resamples) a chunk of rows holds.

    Returns:
        The upper bound, shape (…); NaN everywhere when N < ``MIN_CERTIFICATE_TRIALS``.
    """
    N = samples.shape[-1]
    if N < MIN_CERTIFICATE_TRIALS:
        return torch.full(samples.shape[:-1], math.nan, dtype=samples.dtype, device=samples.device)
    flat = samples.reshape(-1, N)
    if flat.requires_grad:  # each row its own (unique has no derivative, and a row's gradient is its own)
        row_of = torch.arange(flat.shape[0], device=flat.device)
    else:
        flat, row_of = torch.unique(flat, dim=0, return_inverse=True)
    mean, se = flat.mean(-1), flat.std(-1) / math.sqrt(N)
    idx = torch.randint(N, (resamples, N), generator=generator, device=samples.device)
    one = torch.ones((), dtype=samples.dtype, device=samples.device).expand(resamples, N)
    counts = torch.zeros(resamples, N, dtype=samples.dtype, device=samples.device).scatter_add_(1, idx, one)
    del idx  # of the size of the counts: not both beside the products
    counts = counts.div_(N).T  # (N, resamples)
    q = []
    for rows in chunk_slices(flat.shape[0], flat.shape[0] * resamples, max_elements):
        t = _studentised(flat[rows] - mean[rows, None], counts)
        q.append(torch.quantile(t, 1.0 - level, dim=-1))
    return (mean - torch.cat(q) * se)[row_of].reshape(samples.shape[:-1])


def _studentised(centred: torch.Tensor, counts: torch.Tensor) -> torch.Tensor:
    """The studentised statistic t* of every resample, from the centred samples and the counts.

    A resample whose s*² is rounding error (all its draws equal) has s* = 0, so t* = ±10⁶ (0 where
    mean* = mean too).

    Args:
        centred: the samples less their means, d (rows, N).
        counts: how often each resample drew each trial, over N, (N, resamples).

    Returns:
        t* = (mean* − mean)/(s*/√N), shape (rows, resamples).
    """
    N = centred.shape[-1]
    shift = centred @ counts  # mean* − mean
    second = centred.square() @ counts
    var = (second - shift.square()) * (N / (N - 1))
    spread_free = var <= 4 * N * torch.finfo(var.dtype).eps * second
    s = torch.where(spread_free, 0.0, var).sqrt() / math.sqrt(N)
    return torch.nan_to_num(shift / s, nan=0.0, posinf=1e6, neginf=-1e6)
