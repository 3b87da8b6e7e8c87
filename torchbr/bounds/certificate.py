"""A certificate on mean costs: the bootstrap-t upper confidence bound on a mean."""

from __future__ import annotations

import math

import torch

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
    is NaN. Every row uses the same resamples of the trial indices (common random numbers), so
    equal samples get equal bounds; zero-variance samples give their mean, and a resample without
    spread counts as t* = ±10⁶ (conservative). Rows go in chunks of at most ``max_elements``.

    Args:
        samples: i.i.d. samples (…, N) over the last dim, e.g. per-trial costs.
        level: the confidence level, in (0, 1).
        resamples: the number of bootstrap resamples.
        generator: the ``torch.Generator`` of the resampled indices, or None.
        max_elements: the most elements (rows × resamples × N) a chunk holds.

    Returns:
        The upper bound, shape (…); NaN everywhere when N < ``MIN_CERTIFICATE_TRIALS``.
    """
    N = samples.shape[-1]
    flat = samples.reshape(-1, N)
    if N < MIN_CERTIFICATE_TRIALS:
        return torch.full(samples.shape[:-1], math.nan, dtype=samples.dtype, device=samples.device)
    mean, se = flat.mean(-1), flat.std(-1) / math.sqrt(N)
    idx = torch.randint(N, (resamples, N), generator=generator, device=samples.device)
    q = []
    for part in flat.split(max(1, max_elements // (resamples * N))):
        boot = part[:, idx]  # (rows, resamples, N)
        t = (boot.mean(-1) - part.mean(-1, keepdim=True)) / (boot.std(-1) / math.sqrt(N))
        q.append(torch.quantile(torch.nan_to_num(t, nan=0.0, posinf=1e6, neginf=-1e6), 1.0 - level, dim=-1))
    return (mean - torch.cat(q) * se).reshape(samples.shape[:-1])
