"""Inference primitives, batched over any leading dims: importance weights, resampling, SVGD.

Sample or particle dims are explicit arguments; everything else broadcasts like torch tensors.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch.distributions import MultivariateNormal

from torchbr.checks import batched


def log_weights(
    costs: torch.Tensor, beta: torch.Tensor, dim: int = -1, log_ratio: torch.Tensor | None = None
) -> torch.Tensor:
    """Self-normalised log-weights log w_i = −βC_i − logsumexp_j(−βC_j) along ``dim``.

    ``log_ratio`` (broadcasting to costs) adds log p(x_i) − log q(x_i) for samples drawn from a
    proposal q instead of the prior p (ignored at β = ∞, whose target is the minimiser).
    ``beta`` broadcasts against the dims of ``costs`` left of ``dim`` (right-aligned). Infinite costs (collisions) get
    weight 0 for every β, β = 0 included (the limit β → 0⁺); β = ∞ puts equal weight on the
    minimisers. If every cost along ``dim`` is infinite, the weights fall back to uniform (the
    prior) rather than NaN. A NaN cost (a NaN state estimate, say) makes every weight along
    ``dim`` NaN for β > 0: NaN in, NaN out, never a silent prior draw.
    """
    dim = dim % costs.dim()
    beta = torch.as_tensor(beta, dtype=costs.dtype, device=costs.device)
    beta = beta.reshape(beta.shape + (1,) * (costs.dim() - dim))
    # Every cost and β finite (their sums' product is; an overflow only takes the general path):
    # the common case, in a few kernels (compiled or under vmap: the general path, branch-free).
    fast = not (torch.compiler.is_compiling() or batched(costs, beta))
    if fast and bool(torch.isfinite(costs.sum() * beta.sum())):
        logits = -beta * (costs - costs.amin(dim, keepdim=True))
        logits = logits if log_ratio is None else logits + log_ratio.to(logits)
        return logits - torch.logsumexp(logits, dim, keepdim=True)
    finite = torch.isfinite(costs)
    safe = torch.where(finite, costs, torch.zeros_like(costs))
    best = torch.where(finite, safe, torch.full_like(safe, math.inf)).amin(dim, keepdim=True)
    shifted = safe - torch.where(torch.isfinite(best), best, torch.zeros_like(best))
    finite_beta = torch.where(torch.isinf(beta), torch.zeros_like(beta), beta)
    tilted = torch.where(torch.isinf(beta), torch.where(shifted <= 0, 0.0, -math.inf), -finite_beta * shifted)
    if log_ratio is not None:
        tilted = tilted + torch.where(torch.isinf(beta), torch.zeros_like(tilted), log_ratio.to(tilted))
    logits = torch.where(finite, tilted, torch.full_like(tilted, -math.inf))
    none = ~finite.any(dim, keepdim=True)
    logits = torch.where(none, torch.zeros_like(logits), logits)
    out = logits - torch.logsumexp(logits, dim, keepdim=True)
    nan = torch.isnan(costs).any(dim, keepdim=True) & (beta != 0)  # β = 0 ignores the costs
    return torch.where(nan, torch.full_like(out, math.nan), out)


def ess_temperature(
    costs: torch.Tensor,
    fraction: float,
    beta_max: torch.Tensor,
    *,
    log_ratio: torch.Tensor | None = None,
    iterations: int = 60,
) -> torch.Tensor:
    """The β (…) at which the weights of costs (…, K) keep an effective sample size of ``fraction``·K.

    An adaptive temperature (a heuristic of the MPPI literature): bisection in log β over twelve
    decades either side of 1/std(C), since the ESS falls as β grows; at most ``beta_max``
    (broadcasting to (…)), which is returned where even it keeps the ESS above the target.
    """
    finite = torch.isfinite(costs)
    safe = torch.where(finite, costs, torch.zeros_like(costs))
    count = finite.sum(-1).clamp_min(1)
    mean = safe.sum(-1, keepdim=True) / count[..., None]
    spread = ((torch.where(finite, safe - mean, 0.0) ** 2).sum(-1) / count).sqrt()
    scale = torch.where(spread > 0, spread, torch.ones_like(spread)).log10()
    lo, hi = -12.0 - scale, 12.0 - scale  # log10 β
    target = fraction * costs.shape[-1]
    for _ in range(iterations):
        mid = (lo + hi) / 2
        high = effective_sample_size(log_weights(costs, 10.0**mid, log_ratio=log_ratio)) >= target
        lo, hi = torch.where(high, mid, lo), torch.where(high, hi, mid)
    beta_max = torch.as_tensor(beta_max, dtype=costs.dtype, device=costs.device).expand(lo.shape)
    return torch.minimum(10.0**lo, beta_max)


def effective_sample_size(log_w: torch.Tensor, dim: int = -1) -> torch.Tensor:
    """ESS = 1 / Σ w_i² of normalised log-weights along ``dim``."""
    return torch.exp(-torch.logsumexp(2 * log_w, dim))


def resample(log_w: torch.Tensor, uniform: torch.Tensor, dim: int = -1) -> torch.Tensor:
    """Indices drawn from the weights by the inverse CDF of uniform draws in [0, 1).

    ``uniform`` has log_w's shape without ``dim`` (or broadcasts to it) plus a trailing number
    of draws per distribution; the result has that shape. Sharing ``uniform`` across a batch
    dim gives common random numbers.
    """
    w = torch.movedim(log_w, dim, -1).exp()
    cdf = torch.cumsum(w, -1)
    cdf = cdf / cdf[..., -1:]
    shape = torch.broadcast_shapes(cdf.shape[:-1], uniform.shape[:-1])
    idx = torch.searchsorted(
        cdf.expand(shape + cdf.shape[-1:]).contiguous(),
        uniform.to(cdf.dtype).expand(shape + uniform.shape[-1:]).contiguous(),
        right=True,
    )
    return idx.clamp(max=w.shape[-1] - 1)


def draw_uniform(shape, generator: torch.Generator | None, like: torch.Tensor) -> torch.Tensor:
    """Uniform [0, 1) draws of ``shape`` in like's dtype and device, through ``generator``."""
    return torch.rand(tuple(shape), dtype=like.dtype, device=like.device, generator=generator)


def pairwise_sq_dists(x: torch.Tensor) -> torch.Tensor:
    """‖x_i − x_j‖² for particles x (..., P, d), shape (..., P, P)."""
    sq = (x * x).sum(-1)
    d2 = sq[..., :, None] + sq[..., None, :] - 2 * (x @ x.mT)
    return d2.clamp_min(0)


def median_bandwidth(sq_dists: torch.Tensor, all_pairs: bool = False) -> torch.Tensor:
    """Median heuristic for an RBF kernel exp(−‖·‖²/h) from squared distances (..., P, P).

    Default: h = med{‖x_i − x_j‖², i < j} / log P, the lower median (torch's) of the P(P−1)/2
    pairs. ``all_pairs=True`` is the paper code's rule: h = med{‖x_i − x_j‖}² / log P over all P²
    distances, the P zeros of the diagonal included, with numpy's median (the mean of the two
    middle values for an even count).
    """
    P = sq_dists.shape[-1]
    if P < 2:
        return torch.ones(sq_dists.shape[:-2], dtype=sq_dists.dtype, device=sq_dists.device)
    if all_pairs:
        eye = torch.eye(P, dtype=torch.bool, device=sq_dists.device)
        dist = torch.where(eye, torch.zeros_like(sq_dists), sq_dists).sqrt().flatten(-2).sort(-1).values
        n = P * P
        med = (dist[..., (n - 1) // 2] + dist[..., n // 2]) / 2
        return (med * med / math.log(P)).clamp_min(torch.finfo(sq_dists.dtype).tiny)
    i, j = torch.triu_indices(P, P, 1, device=sq_dists.device)
    med = sq_dists[..., i, j].median(-1).values
    return (med / math.log(P)).clamp_min(torch.finfo(sq_dists.dtype).tiny)


#: Values of ``bandwidth`` that name a rule: the lower median of the pairs, the paper code's median.
BANDWIDTH_RULES = ("median", "median_all")


def check_bandwidth_rule(bandwidth) -> None:
    """A ``ValueError`` naming ``bandwidth`` when it is a string that names no rule."""
    if isinstance(bandwidth, str) and bandwidth not in BANDWIDTH_RULES:
        raise ValueError(f"bandwidth: expected a positive number or one of {BANDWIDTH_RULES}, got {bandwidth!r}")


def stein_direction(x: torch.Tensor, grad_log_p: torch.Tensor, bandwidth="median") -> torch.Tensor:
    """SVGD direction φ(x_i) = (1/P) Σ_j [k(x_j, x_i)∇log p(x_j) + ∇_{x_j} k(x_j, x_i)].

    x and ∇log p (..., P, d); k(x, y) = exp(−‖x − y‖²/h) with h a float or tensor (...), or a
    rule recomputed from x on each call: ``"median"`` or ``"median_all"`` (the paper code's; see
    :func:`median_bandwidth`). Returns (..., P, d).
    """
    check_bandwidth_rule(bandwidth)
    d2 = pairwise_sq_dists(x)
    h = (
        median_bandwidth(d2, bandwidth == "median_all")
        if isinstance(bandwidth, str)
        else torch.as_tensor(bandwidth, dtype=x.dtype, device=x.device)
    )
    k = torch.exp(-d2 / h[..., None, None])
    # One product gives both Σ_j k_ij ∇log p(x_j) and Σ_j k_ij x_j.
    both = k @ torch.cat((grad_log_p, x), -1)
    drive, pull = both[..., : x.shape[-1]], both[..., x.shape[-1] :]
    repulsion = (2.0 / h)[..., None, None] * (x * k.sum(-1, keepdim=True) - pull)
    return (drive + repulsion) / x.shape[-2]


#: Values of ``clip``'s ``norm``.
CLIP_NORMS = ("inf", "2", "inf_rescale")


def clip(direction: torch.Tensor, max_norm: float | None, norm: str = "inf") -> torch.Tensor:
    """Bound each row (..., d) by ``max_norm`` = c.

    ``norm="inf"`` clamps every coordinate to [−c, c] (the projection onto the ∞-norm ball);
    ``norm="2"`` rescales rows longer than c; ``norm="inf_rescale"`` (the paper code's) rescales
    the whole row, g ← c·g/‖g‖∞ when ‖g‖∞ ≥ c, so its largest entry sets every entry's scale.
    ``max_norm=None`` returns the direction unchanged.
    """
    if norm not in CLIP_NORMS:
        raise ValueError(f"norm: expected one of {CLIP_NORMS}, got {norm!r}")
    if max_norm is None:
        return direction
    if norm == "inf":
        return direction.clamp(-max_norm, max_norm)
    length = direction.norm(dim=-1, keepdim=True) if norm == "2" else direction.abs().amax(-1, keepdim=True)
    return direction * (max_norm / length.clamp_min(max_norm))


@dataclass
class Discrepancy:
    """How particles (..., P, d) compare with a Gaussian target N(μ, Σ), per coordinate i:
    ``mean_error`` |mean_i − μ_i| / sqrt(Σ_ii) (0: the target's mean), ``variance_ratio``
    var_i / Σ_ii (1: the target's spread), and ``whitened_spread`` the RMS of L⁻¹(u − mean) over
    particles and coordinates (Σ = LLᵀ; 1: as spread as the target in every direction)."""

    mean_error: torch.Tensor
    variance_ratio: torch.Tensor
    whitened_spread: torch.Tensor


def gibbs_discrepancy(particles: torch.Tensor, target: MultivariateNormal) -> Discrepancy:
    """Particles (..., P, d) against a Gaussian target of batch (...) and event (d,), for instance
    the exact Gibbs measure of an LQ problem (:func:`torchbr.gibbs_sequence`)."""
    if particles.shape[-1] != target.event_shape[-1]:
        raise ValueError(
            f"particles: expected {target.event_shape[-1]} coordinates (the target's), got shape "
            f"{tuple(particles.shape)}"
        )
    mean = particles.mean(-2)
    sd = target.covariance_matrix.diagonal(dim1=-2, dim2=-1).sqrt()
    dev = particles - mean[..., None, :]
    var = dev.square().sum(-2) / max(particles.shape[-2] - 1, 1)
    L = target.scale_tril
    white = torch.linalg.solve_triangular(L[..., None, :, :], dev[..., None], upper=False)[..., 0]
    return Discrepancy((mean - target.mean).abs() / sd, var / sd.square(), white.square().mean((-1, -2)).sqrt())


def kernel_stein_discrepancy(x: torch.Tensor, score: torch.Tensor, bandwidth="median") -> torch.Tensor:
    """The kernel Stein discrepancy (a V-statistic, squared) of particles x (..., P, d) against the
    density whose score ∇log p at the particles is ``score`` (..., P, d), with the RBF kernel
    k = exp(−‖x − y‖²/h) (``bandwidth`` a number or ``"median"``). 0 for an exact sample in the
    limit, larger the further the particles are from the target:

        KSD² = (1/P²) Σ_ij k_ij [s_iᵀs_j + (2/h)(s_i − s_j)ᵀ(x_i − x_j) + 2d/h − 4‖x_i − x_j‖²/h²].
    """
    d2 = pairwise_sq_dists(x)
    h = median_bandwidth(d2) if isinstance(bandwidth, str) else torch.as_tensor(bandwidth, dtype=x.dtype)
    h = h[..., None, None]
    k = torch.exp(-d2 / h)
    diff_s = score[..., :, None, :] - score[..., None, :, :]
    diff_x = x[..., :, None, :] - x[..., None, :, :]
    d = x.shape[-1]
    u = score @ score.mT + (2 / h) * (diff_s * diff_x).sum(-1) + 2 * d / h - 4 * d2 / h.square()
    return (k * u).mean((-1, -2))
