"""The soft (free-energy) Riccati recursion of the linear-quadratic bounded-rational problem.

For x' = Ax + Bu, cost ½(x−x_r)ᵀQ(x−x_r) + ½(u−u_r)ᵀR(u−u_r), prior p_t = N(μ_t, S_t) and
V_{t+1}(x) = ½xᵀPx + bᵀx + d, the Gibbs policy π_t ∝ p_t·exp(−βH_t) is N(K_t x + η̄_t, Σ_t) with

    M = R + BᵀPB,  Σ = (βM + S⁻¹)⁻¹,  K = −βΣBᵀPA,  η̄ = Σ(S⁻¹μ − β(Bᵀb − Ru_r)),

and the free energy V_t = −(1/β) log E_p exp(−βH_t) is again quadratic:
P ← Q + AᵀPA + AᵀPBK, b ← −Qx_r + Aᵀb + AᵀPBη̄. Each step is one Gaussian tilt
(:func:`torchbr.distributions.gaussian_gibbs`), which forms no inverse of S and gives β = 0
(the prior) and β = ∞ (finite-horizon LQR, Σ = 0) exactly.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from torchbr.distributions import gaussian_gibbs, gaussian_kl, symmetrize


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


@dataclass(frozen=True)
class LQModel:
    """x' = Ax + Bu, c = ½(x−x_r)ᵀQ(x−x_r) + ½(u−u_r)ᵀR(u−u_r), c_T = ½(x−x_r)ᵀQ_f(x−x_r) over
    ``horizon`` steps: A (n, n), B (n, m), Q and Qf (n, n), R (m, m), x_ref (n,), u_ref (m,)."""

    A: torch.Tensor
    B: torch.Tensor
    Q: torch.Tensor
    R: torch.Tensor
    Qf: torch.Tensor
    x_ref: torch.Tensor
    u_ref: torch.Tensor
    horizon: int


def soft_riccati(
    model: LQModel,
    beta: torch.Tensor,
    *,
    prior_mean: torch.Tensor | None = None,
    prior_cov: torch.Tensor | None = None,
) -> SoftRiccatiSolution:
    """Solve the recursion backwards from P_T = Q_f, b_T = −Q_f x_r, d_T = ½x_rᵀQ_f x_r.

    ``beta`` (...) ≥ 0 with 0 and inf exact; ``prior_mean`` (..., T, m) and ``prior_cov``
    (..., T, m, m) positive definite. Without a prior, every β must be inf (plain LQR).
    """
    Q, R, x_ref, u_ref = model.Q, model.R, model.x_ref, model.u_ref
    T, m = model.horizon, model.B.shape[-1]
    dtype, device = model.A.dtype, model.A.device
    eye_m = torch.eye(m, dtype=dtype, device=device)
    if prior_mean is None:
        prior_mean = torch.zeros(T, m, dtype=dtype, device=device)
        prior_cov = eye_m.expand(T, m, m)
    beta = beta.to(dtype=dtype, device=device)
    prior_tril = torch.linalg.cholesky(prior_cov)

    P, b, d = _terminal_value(model)
    Ks, means, covs, trils, Ps, bs, ds = [], [], [], [], [P], [b], [d]
    for t in reversed(range(T)):
        mu, S, L = prior_mean[..., t, :], prior_cov[..., t, :, :], prior_tril[..., t, :, :]
        M, F, g = _stage_terms(model, P, b)
        gibbs = gaussian_gibbs(M, g, mu, S, L, beta)
        K, eta, sigma, tril = -(gibbs.gain @ F), gibbs.mean, gibbs.cov, gibbs.scale_tril
        h0 = d + 0.5 * _quad(x_ref, Q) + 0.5 * _quad(u_ref, R)  # H_t(0, u) without its u terms
        d = _free_energy_constant(gibbs, h0=h0, M=M, g=g, prior_mean=mu, prior_tril=L, beta=beta)
        P, b = _backup(model, P, b, F, K, eta)
        for lst, v in ((Ks, K), (means, eta), (covs, sigma), (trils, tril), (Ps, P), (bs, b), (ds, d)):
            lst.append(v)
    return SoftRiccatiSolution(
        *(_stack_reversed(v, e) for v, e in ((Ks, 2), (means, 1), (covs, 2), (trils, 2), (Ps, 2), (bs, 1), (ds, 0)))
    )


def lqr_riccati(model: LQModel) -> SoftRiccatiSolution:
    """The plain Riccati recursion: :func:`soft_riccati` at β = ∞ without a prior, bit for bit, in a
    third of its operations (the terms that β = ∞ multiplies by zero are not formed).

    M = R + BᵀPB, F = BᵀPA, g = Bᵀb − Ru_r, G = M⁻¹ (symmetrised), K = −GF, k = −Gg;
    P ← Q + AᵀPA + FᵀK, b ← −Qx_r + Aᵀb + Fᵀk, d ← d + ½x_rᵀQx_r + ½u_rᵀRu_r + ½kᵀMk + gᵀk.

    Args:
        model: the linear-quadratic model.

    Returns:
        The :class:`SoftRiccatiSolution`, ``eta_cov`` and ``eta_scale_tril`` zero.
    """
    m = model.B.shape[-1]
    eye = torch.eye(m, dtype=model.A.dtype, device=model.A.device)
    hx, hu = 0.5 * _quad(model.x_ref, model.Q), 0.5 * _quad(model.u_ref, model.R)
    P, b, d = _terminal_value(model)
    Ks, ks, Ps, bs, ds = [], [], [P], [b], [d]
    for _ in range(model.horizon):
        M, F, g = _stage_terms(model, P, b)
        G = symmetrize(torch.cholesky_solve(eye.expand(M.shape), torch.linalg.cholesky(M)))
        K, k = -(G @ F), -(G @ g[..., None])[..., 0]
        d = d + hx + hu + 0.5 * _quad(k, M) + (k * g).sum(-1)
        P, b = _backup(model, P, b, F, K, k)
        for lst, v in ((Ks, K), (ks, k), (Ps, P), (bs, b), (ds, d)):
            lst.append(v)
    K, k = _stack_reversed(Ks, 2), _stack_reversed(ks, 1)
    zero = torch.zeros(k.shape + (m,), dtype=k.dtype, device=k.device)
    return SoftRiccatiSolution(K, k, zero, zero, _stack_reversed(Ps, 2), _stack_reversed(bs, 1), _stack_reversed(ds, 0))


def _terminal_value(model: LQModel):
    """V_T = ½(x − x_r)ᵀQ_f(x − x_r) as (P_T, b_T, d_T) = (Q_f, −Q_f x_r, ½x_rᵀQ_f x_r).

    Returns:
        (P_T, b_T, d_T).
    """
    Qf, x_ref = model.Qf, model.x_ref
    return Qf, -(Qf @ x_ref), 0.5 * _quad(x_ref, Qf)


def _stage_terms(model: LQModel, P: torch.Tensor, b: torch.Tensor):
    """H_t's u terms from V_{t+1} = ½xᵀPx + bᵀx: M = R + BᵀPB, F = BᵀPA, g = Bᵀb − Ru_r, the same
    operations in both recursions (so that LQR's is the soft one's at β = ∞ bit for bit).

    Returns:
        (M, F, g).
    """
    A, B, R = model.A, model.B, model.R
    return symmetrize(R + B.mT @ P @ B), B.mT @ P @ A, (B.mT @ b[..., None])[..., 0] - R @ model.u_ref


def _backup(model: LQModel, P, b, F, K, eta):
    """V_t's quadratic and linear terms for u = Kx + η: P ← Q + AᵀPA + FᵀK, b ← −Qx_r + Aᵀb + Fᵀη.

    Returns:
        (P, b).
    """
    A, Q = model.A, model.Q
    P_next = symmetrize(Q + A.mT @ P @ A + F.mT @ K)
    return P_next, -(Q @ model.x_ref) + (A.mT @ b[..., None])[..., 0] + (F.mT @ eta[..., None])[..., 0]


def _free_energy_constant(gibbs, *, h0, M, g, prior_mean, prior_tril, beta) -> torch.Tensor:
    """V_t(0) = E_π[H_t(0, u)] + KL(π(·|0) ‖ p_t)/β for π(·|0) = N(η, Σ = tril trilᵀ) (``gibbs``'s
    mean, cov and scale_tril), with H_t(0, u) = h0 + ½uᵀMu + gᵀu and p_t = N(prior_mean, L Lᵀ); the
    KL term is 0 at β = 0 (π = p) and β = ∞ (no entropy price)."""
    eta, sigma, tril, mu, L = gibbs.mean, gibbs.cov, gibbs.scale_tril, prior_mean, prior_tril
    expected_h = h0 + 0.5 * _quad(eta, M) + (eta * g).sum(-1) + 0.5 * (M * sigma).sum((-1, -2))
    finite_pos = (beta > 0) & ~torch.isinf(beta)
    kl = gaussian_kl(eta, torch.where(finite_pos[..., None, None], tril, L), mu, L)
    return expected_h + torch.where(finite_pos, kl / torch.where(finite_pos, beta, 1.0), 0.0)


def _stack_reversed(tensors: list[torch.Tensor], event_ndim: int) -> torch.Tensor:
    shape = torch.broadcast_shapes(*(t.shape for t in tensors))
    return torch.stack([t.expand(shape) for t in reversed(tensors)], dim=-event_ndim - 1)
