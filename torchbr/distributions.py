"""Gaussian helpers computed through Cholesky factors."""

from __future__ import annotations

import torch


def gaussian_kl(mean_p: torch.Tensor, tril_p: torch.Tensor, mean_q: torch.Tensor,
                tril_q: torch.Tensor, extra_cov_p: torch.Tensor | None = None) -> torch.Tensor:
    """KL(N(a, Σ_p) ‖ N(μ, Σ_q)) from lower Cholesky factors, over broadcast batch dims.

    ½[tr(Σ_q⁻¹Σ_p) + (a−μ)ᵀΣ_q⁻¹(a−μ) − k + log|Σ_q| − log|Σ_p|] with means (..., k) and factors
    (..., k, k). With ``extra_cov_p`` X (..., k, k) the mean a is itself Gaussian around
    ``mean_p`` with covariance X, and the result is the expected KL, which adds ½tr(Σ_q⁻¹X).
    """
    k = mean_p.shape[-1]
    batch = torch.broadcast_shapes(tril_p.shape[:-2], tril_q.shape[:-2], mean_p.shape[:-1], mean_q.shape[:-1])
    tq = tril_q.expand(batch + (k, k))
    whitened = torch.linalg.solve_triangular(tq, tril_p.expand(batch + (k, k)), upper=False)
    diff = torch.linalg.solve_triangular(tq, (mean_p - mean_q).expand(batch + (k,))[..., None], upper=False)
    trace = whitened.square().sum((-1, -2))
    if extra_cov_p is not None:
        trace = trace + torch.cholesky_solve(extra_cov_p.expand(batch + (k, k)), tq).diagonal(dim1=-2, dim2=-1).sum(-1)
    logdet = 2 * (tq.diagonal(dim1=-2, dim2=-1).log().sum(-1) - tril_p.diagonal(dim1=-2, dim2=-1).log().sum(-1))
    return 0.5 * (trace + diff.square().sum((-1, -2)) - k + logdet)


def symmetrize(S: torch.Tensor) -> torch.Tensor:
    """(S + Sᵀ)/2 for (..., k, k)."""
    return 0.5 * (S + S.mT)
