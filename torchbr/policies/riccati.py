"""The soft (free-energy) Riccati recursion of the linear-quadratic bounded-rational problem.

For x' = Ax + Bu, cost ½(x−x_r)ᵀQ(x−x_r) + ½(u−u_r)ᵀR(u−u_r), prior p_t = N(μ_t, S_t) and
V_{t+1}(x) = ½xᵀPx + bᵀx + d, the Gibbs policy π_t ∝ p_t·exp(−βH_t) is N(K_t x + η̄_t, Σ_t) with

    M = R + BᵀPB,  Σ = (βM + S⁻¹)⁻¹,  K = −βΣBᵀPA,  η̄ = Σ(S⁻¹μ − β(Bᵀb − Ru_r)),

and the free energy V_t = −(1/β) log E_p exp(−βH_t) is again quadratic:
P ← Q + AᵀPA + AᵀPBK, b ← −Qx_r + Aᵀb + AᵀPBη̄. No explicit inverse of S is formed: with
G = βΣ, η̄ = μ − G(Mμ + Bᵀb − Ru_r), and G is computed in one of two well-conditioned forms,
G = βL(I + βLᵀML)⁻¹Lᵀ (S = LLᵀ) for β ≤ 1 and G = N − τN(S + τN)⁻¹N (N = M⁻¹, τ = 1/β) for
β > 1, which gives β = 0 (the prior) and β = ∞ (finite-horizon LQR, Σ = 0) exactly.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from torchbr.distributions import gaussian_kl, symmetrize


@dataclass
class SoftRiccatiSolution:
    """Gains and value function; batch dims (...) broadcast β's shape with the prior's.

    K (..., T, m, n), eta_mean (..., T, m), eta_cov (..., T, m, m), eta_scale_tril (..., T, m, m),
    P (..., T+1, n, n), b (..., T+1, n), d (..., T+1): V_t(x) = ½xᵀP_t x + b_tᵀx + d_t.
    """

    K: torch.Tensor
    eta_mean: torch.Tensor
    eta_cov: torch.Tensor
    eta_scale_tril: torch.Tensor
    P: torch.Tensor
    b: torch.Tensor
    d: torch.Tensor


def _quad(v: torch.Tensor, W: torch.Tensor) -> torch.Tensor:
    return (v[..., None, :] @ W @ v[..., None])[..., 0, 0]


def soft_riccati(A, B, Q, R, Qf, x_ref, u_ref, horizon: int, beta: torch.Tensor,
                 prior_mean: torch.Tensor | None = None, prior_cov: torch.Tensor | None = None
                 ) -> SoftRiccatiSolution:
    """Solve the recursion backwards from P_T = Q_f, b_T = −Q_f x_r, d_T = ½x_rᵀQ_f x_r.

    ``beta`` (...) ≥ 0 with 0 and inf exact; ``prior_mean`` (..., T, m) and ``prior_cov``
    (..., T, m, m) positive definite. Without a prior, every β must be inf (plain LQR).
    """
    T, n, m = horizon, A.shape[-1], B.shape[-1]
    dtype, device = A.dtype, A.device
    eye_m = torch.eye(m, dtype=dtype, device=device)
    if prior_mean is None:
        prior_mean = torch.zeros(T, m, dtype=dtype, device=device)
        prior_cov = eye_m.expand(T, m, m)
    beta = beta.to(dtype=dtype, device=device)
    infinite = torch.isinf(beta)[..., None, None]
    small = (beta <= 1)[..., None, None]
    beta_small = beta.clamp(max=1.0)[..., None, None]
    tau_large = 1.0 / beta.clamp(min=1.0)[..., None, None]
    prior_tril = torch.linalg.cholesky(prior_cov)

    P, b, d = Qf, -(Qf @ x_ref), 0.5 * _quad(x_ref, Qf)
    Ks, means, covs, trils, Ps, bs, ds = [], [], [], [], [P], [b], [d]
    for t in reversed(range(T)):
        mu, S, L = prior_mean[..., t, :], prior_cov[..., t, :, :], prior_tril[..., t, :, :]
        M = symmetrize(R + B.mT @ P @ B)
        F = B.mT @ P @ A
        g = (B.mT @ b[..., None])[..., 0] - R @ u_ref
        # β ≤ 1: Σ = L (I + β LᵀML)⁻¹ Lᵀ.
        W_tril = torch.linalg.cholesky(eye_m + beta_small * (L.mT @ M @ L))
        sigma_small = symmetrize(L @ torch.cholesky_solve(L.mT, W_tril))
        # β > 1: G = N − τN(S + τN)⁻¹N with N = M⁻¹.
        M_tril = torch.linalg.cholesky(M)
        N = torch.cholesky_solve(eye_m.expand(M.shape), M_tril)
        Z_tril = torch.linalg.cholesky(symmetrize(S + tau_large * N))
        G_large = symmetrize(N - tau_large * (N @ torch.cholesky_solve(N, Z_tril)))
        G = torch.where(small, beta_small * sigma_small, G_large)
        sigma = torch.where(small, sigma_small, tau_large * G_large)
        K = -(G @ F)
        # η̄ = μ − G(Mμ + g); at β = ∞ (G = M⁻¹) the μ terms cancel, so drop them exactly.
        feedforward = -(G @ g[..., None])[..., 0]
        eta = torch.where(infinite[..., 0], feedforward, feedforward + mu - (G @ (M @ mu[..., None]))[..., 0])
        # Lower factor of Σ, exactly zero at β = ∞ (Σ = 0).
        tril = torch.linalg.cholesky(torch.where(infinite, eye_m, sigma))
        tril = torch.where(infinite, torch.zeros_like(tril), tril)
        # Free energy constant: V_t(0) = E_π[H_t(0, u)] + KL(π(·|0) ‖ p_t)/β.
        expected_h = (d + 0.5 * _quad(x_ref, Q) + 0.5 * _quad(u_ref, R) + 0.5 * _quad(eta, M)
                      + (eta * g).sum(-1) + 0.5 * (M * sigma).sum((-1, -2)))
        finite_pos = ((beta > 0) & ~torch.isinf(beta))
        safe_tril = torch.where(finite_pos[..., None, None], tril, L)
        kl = gaussian_kl(eta, safe_tril, mu, L)
        d = expected_h + torch.where(finite_pos, kl / torch.where(finite_pos, beta, 1.0), 0.0)
        P = symmetrize(Q + A.mT @ P @ A + F.mT @ K)
        b = -(Q @ x_ref) + (A.mT @ b[..., None])[..., 0] + (F.mT @ eta[..., None])[..., 0]
        for lst, v in ((Ks, K), (means, eta), (covs, sigma), (trils, tril), (Ps, P), (bs, b), (ds, d)):
            lst.append(v)
    return SoftRiccatiSolution(*(_stack_reversed(v, e) for v, e in
                                 ((Ks, 2), (means, 1), (covs, 2), (trils, 2), (Ps, 2), (bs, 1), (ds, 0))))


def _stack_reversed(tensors: list[torch.Tensor], event_ndim: int) -> torch.Tensor:
    shape = torch.broadcast_shapes(*(t.shape for t in tensors))
    return torch.stack([t.expand(shape) for t in reversed(tensors)], dim=-event_ndim - 1)
