"""Gaussian helpers computed through Cholesky factors."""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from torchbr.checks import broadcast_batch


def gaussian_kl(
    mean_p: torch.Tensor,
    tril_p: torch.Tensor,
    mean_q: torch.Tensor,
    tril_q: torch.Tensor,
    extra_cov_p: torch.Tensor | None = None,
) -> torch.Tensor:
    """KL(N(a, Σ_p) ‖ N(μ, Σ_q)) from lower Cholesky factors, over broadcast batch dims.

    ½[tr(Σ_q⁻¹Σ_p) + (a−μ)ᵀΣ_q⁻¹(a−μ) − k + log|Σ_q| − log|Σ_p|] with means (..., k) and factors
    (..., k, k). With ``extra_cov_p`` X (..., k, k) the mean a is itself Gaussian around
    ``mean_p`` with covariance X, and the result is the expected KL, which adds ½tr(Σ_q⁻¹X).
    Where Σ_p is singular (a zero on the diagonal of its factor, as at β = ∞) the KL is +inf,
    computed without NaN values or gradients.
    """
    singular = (tril_p.diagonal(dim1=-2, dim2=-1) <= 0).any(-1)
    eye = torch.eye(tril_p.shape[-1], dtype=tril_p.dtype, device=tril_p.device)
    tril_p = torch.where(singular[..., None, None], eye, tril_p)
    k = mean_p.shape[-1]
    batch = torch.broadcast_shapes(tril_p.shape[:-2], tril_q.shape[:-2], mean_p.shape[:-1], mean_q.shape[:-1])
    tq = tril_q.expand(batch + (k, k))
    whitened = torch.linalg.solve_triangular(tq, tril_p.expand(batch + (k, k)), upper=False)
    diff = torch.linalg.solve_triangular(tq, (mean_p - mean_q).expand(batch + (k,))[..., None], upper=False)
    trace = whitened.square().sum((-1, -2))
    if extra_cov_p is not None:
        trace = trace + torch.cholesky_solve(extra_cov_p.expand(batch + (k, k)), tq).diagonal(dim1=-2, dim2=-1).sum(-1)
    logdet = 2 * (tq.diagonal(dim1=-2, dim2=-1).log().sum(-1) - tril_p.diagonal(dim1=-2, dim2=-1).log().sum(-1))
    kl = 0.5 * (trace + diff.square().sum((-1, -2)) - k + logdet)
    return torch.where(singular.expand(kl.shape), torch.full_like(kl, float("inf")), kl)


def uniform_pairs(shape, generator: torch.Generator | None, like: torch.Tensor) -> torch.Tensor:
    """The uniforms [0, 1) behind :func:`box_muller`'s normals of ``shape``: (B, 2, ⌈c/2⌉) for B =
    shape[0] blocks (one per leading index) of c = the rest's size each, in like's dtype and device."""
    shape = tuple(shape)
    blocks, count = (shape[0], math.prod(shape[1:])) if len(shape) > 1 else (1, math.prod(shape))
    return torch.rand((blocks, 2, (count + 1) // 2), dtype=like.dtype, device=like.device, generator=generator)


def box_muller(uniforms: torch.Tensor, shape) -> torch.Tensor:
    """Standard normals of ``shape`` from :func:`uniform_pairs`: per block, r cos 2πu₂ then r sin 2πu₂
    with r = √(−2 log(1 − u₁)) (exact). Each leading index has its own block of uniforms, so a
    batch's first rows equal a draw of those rows alone. A few vector kernels (fusable by
    torch.compile), where ``torch.randn`` on a CPU draws float64 normals one at a time, slower."""
    radius = (-2.0 * torch.log1p(-uniforms[:, 0])).sqrt()
    angle = (2.0 * math.pi) * uniforms[:, 1]
    z = torch.cat((radius * torch.cos(angle), radius * torch.sin(angle)), -1)
    return z[:, : math.prod(shape) // uniforms.shape[0]].reshape(shape)


def standard_normal(shape, generator: torch.Generator | None, like: torch.Tensor) -> torch.Tensor:
    """Standard normals of ``shape`` by :func:`box_muller`, in like's dtype and device."""
    return box_muller(uniform_pairs(shape, generator, like), tuple(shape))


def step_draws(
    steps: int, trials: int, batch_dims: int, size: int, like: torch.Tensor, generator: torch.Generator | None
) -> torch.Tensor:
    """Standard normals ξ (steps, trials, *(1,)·batch_dims, size), in like's dtype and device: the
    draws of an error model, a filter's measurement noise or the plant's process noise, made up
    front for a closed loop and shared across the batch dims."""
    shape = (steps, trials) + (1,) * batch_dims + (size,)
    return torch.randn(shape, dtype=like.dtype, device=like.device, generator=generator)


def broadcast_stack(tensors: list[torch.Tensor], dim: int) -> torch.Tensor:
    """``torch.stack`` along ``dim`` after broadcasting the tensors to one shape (a ``ValueError``
    naming the shapes if they do not broadcast)."""
    shape = broadcast_batch(**{f"tensor {i}": t.shape for i, t in enumerate(tensors)})
    return torch.stack([t.expand(shape) for t in tensors], dim=dim)


def symmetrize(S: torch.Tensor) -> torch.Tensor:
    """(S + Sᵀ)/2 for (..., k, k)."""
    return 0.5 * (S + S.mT)


@dataclass
class GaussianGibbs:
    """The Gibbs measure N(μ, S)·exp(−β(½uᵀMu + gᵀu)) = N(mean, cov), with G = β·cov.

    ``gain`` G = (M + S⁻¹/β)⁻¹ (..., k, k), ``cov`` Σ = (βM + S⁻¹)⁻¹, ``scale_tril`` its lower
    factor (exactly zero at β = ∞), ``mean`` μ − G(Mμ + g) (−M⁻¹g at β = ∞).
    """

    gain: torch.Tensor
    cov: torch.Tensor
    scale_tril: torch.Tensor
    mean: torch.Tensor


def gaussian_gibbs(
    M: torch.Tensor, g: torch.Tensor, mu: torch.Tensor, S: torch.Tensor, S_tril: torch.Tensor, beta: torch.Tensor
) -> GaussianGibbs:
    """Tilt the Gaussian prior N(μ, S) by exp(−β(½uᵀMu + gᵀu)), M positive definite.

    No inverse of S is formed (it may be nearly singular): G = βL(I + βLᵀML)⁻¹Lᵀ (S = LLᵀ) for
    β ≤ 1 and G = N − τN(S + τN)⁻¹N (N = M⁻¹, τ = 1/β) for β > 1, so β = 0 gives the prior and
    β = ∞ the minimiser −M⁻¹g with zero covariance, both exactly. ``beta`` (...) broadcasts with
    the batch dims of M (..., k, k), g and μ (..., k), S and its factor (..., k, k).
    """
    k = M.shape[-1]
    eye = torch.eye(k, dtype=M.dtype, device=M.device)
    infinite = torch.isinf(beta)[..., None, None]
    small = (beta <= 1)[..., None, None]
    beta_small = beta.clamp(max=1.0)[..., None, None]
    tau_large = 1.0 / beta.clamp(min=1.0)[..., None, None]
    W_tril = torch.linalg.cholesky(eye + beta_small * (S_tril.mT @ M @ S_tril))
    cov_small = symmetrize(S_tril @ torch.cholesky_solve(S_tril.mT, W_tril))
    N = torch.cholesky_solve(eye.expand(M.shape), torch.linalg.cholesky(M))
    Z_tril = torch.linalg.cholesky(symmetrize(S + tau_large * N))
    gain_large = symmetrize(N - tau_large * (N @ torch.cholesky_solve(N, Z_tril)))
    gain = torch.where(small, beta_small * cov_small, gain_large)
    cov = torch.where(small, cov_small, tau_large * gain_large)
    # At β = ∞ (G = M⁻¹) the μ terms of μ − G(Mμ + g) cancel: drop them exactly.
    feedforward = -(gain @ g[..., None])[..., 0]
    mean = torch.where(infinite[..., 0], feedforward, feedforward + mu - (gain @ (M @ mu[..., None]))[..., 0])
    tril = torch.linalg.cholesky(torch.where(infinite, eye, cov))
    return GaussianGibbs(gain, cov, torch.where(infinite, torch.zeros_like(tril), tril), mean)


def sample_mvn(dist, n: int, generator: torch.Generator | None = None) -> torch.Tensor:
    """n draws (n, *batch, k) of a ``MultivariateNormal`` through an explicit generator."""
    shape = (n,) + tuple(dist.batch_shape) + tuple(dist.event_shape)
    xi = torch.randn(shape, dtype=dist.mean.dtype, device=dist.mean.device, generator=generator)
    return dist.mean + (dist.scale_tril @ xi[..., None])[..., 0]
