"""The noise-free closed loop of LQR or of LQBR's mean policy, differentiated through its KKT conditions.

With τ_t = (x_t, u_t) the trajectory minimises Σ_t ½τ_tᵀC_tτ_t + c_tᵀτ_t + ½x_TᵀC_T x_T + c_Tᵀx_T
subject to x_{t+1} = Fτ_t = Ax_t + Bu_t and x_0 given; its costates are λ_t = P_t x_t + p_t. The
gradient of a loss ℓ(τ, x_T) comes from one more such problem with the same C and F, the linear
terms ∇ℓ and x_0 = 0, whose solution (d_τ, d_λ) gives ∇C_t = sym(d_τ τ_tᵀ), ∇c_t = d_τ,
∇F = Σ_t d_λ_{t+1}τ_tᵀ + λ_{t+1}d_τᵀ and ∇x_0 = d_λ_0 (the construction of Amos et al., 2018,
"Differentiable MPC for end-to-end planning and control"). A gradient step thus costs two passes
of the recursion, not an unrolled graph, and nothing is recorded per operation.
"""

from __future__ import annotations

import math

import torch
from torch.autograd.function import once_differentiable
from torch.distributions import MultivariateNormal

from torchbr.checks import as_beta, check_finite, check_shape
from torchbr.distributions import broadcast_stack, symmetrize
from torchbr.policies.lq import check_lqbr
from torchbr.problem import Problem


def _gains(C: torch.Tensor, C_T: torch.Tensor, F: torch.Tensor):
    """The Riccati pass of ½τᵀC_tτ subject to x' = Fτ, from P_T = C_T.

    H = C_t + FᵀPF, G_t = H_uu⁻¹, K_t = −G_t H_ux, P ← H_xx + H_uxᵀK_t.

    Args:
        C: stage weights (..., T, n+m, n+m).
        C_T: the terminal weight (..., n, n).
        F: [A B] (..., n, n+m).

    Returns:
        K (..., T, m, n), G (..., T, m, m) and P (..., T+1, n, n).

    Raises:
        ValueError: some H_uu is not positive definite (the problem has no unique minimiser).
    """
    n, FT = F.shape[-2], F.mT
    P, Ks, Gs, Ps, infos = C_T, [], [], [C_T], []
    for C_t in reversed(C.unbind(-3)):
        H = C_t + FT @ P @ F
        H_ux = H[..., n:, :n]
        L, info = torch.linalg.cholesky_ex(H[..., n:, n:])  # reads the lower triangle only
        G = torch.cholesky_inverse(L)
        K = -(G @ H_ux)
        P = symmetrize(H[..., :n, :n] + H_ux.mT @ K)
        Ks.append(K), Gs.append(G), Ps.append(P), infos.append(info)
    if bool(broadcast_stack(infos, 0).any()):
        raise ValueError("problem: R + BᵀPB is not positive definite at some step (no unique LQ minimiser)")
    return tuple(broadcast_stack(v[::-1], -3) for v in (Ks, Gs, Ps))


def _vm(v: torch.Tensor, M: torch.Tensor) -> torch.Tensor:
    """The row vectors v (..., i) times the matrices M (..., i, j).

    Returns:
        (..., j).
    """
    return v @ M if M.dim() == 2 else (v[..., None, :] @ M)[..., 0, :]


def _solve(K, G, P, F, c, c_T, x0):
    """The trajectory and costates for linear terms (c, c_T) from x0, with the gains of :func:`_gains`.

    Backwards q = c_t + Fᵀp, k_t = −G_t q_u, p ← q_x + K_tᵀq_u from p_T = c_T; then
    forwards u_t = K_t x_t + k_t, x_{t+1} = Fτ_t; λ_t = P_t x_t + p_t (row vectors throughout).

    Returns:
        τ (..., T, n+m), x (..., T+1, n), λ (..., T+1, n).
    """
    n = F.shape[-2]
    A_T, B_T = F[..., :n].mT, F[..., n:].mT
    p, ks, ps = c_T, [], [c_T]
    for c_t, K_t, G_t in zip(reversed(c.unbind(-2)), reversed(K.unbind(-3)), reversed(G.unbind(-3))):
        q = c_t + _vm(p, F)
        q_u = q[..., n:]
        p = q[..., :n] + _vm(q_u, K_t)
        ks.append(-_vm(q_u, G_t)), ps.append(p)
    x, xs, us = x0, [x0], []
    for K_t, k_t in zip(K.unbind(-3), reversed(ks)):
        u = _vm(x, K_t.mT) + k_t
        x = _vm(x, A_T) + _vm(u, B_T)
        xs.append(x), us.append(u)
    x, u, p = (broadcast_stack(v, -2) for v in (xs, us, ps[::-1]))
    return torch.cat([x[..., :-1, :], u], -1), x, _vm(x, P) + p


def _sum_to(grad: torch.Tensor, shape: torch.Size) -> torch.Tensor:
    """``grad`` summed over the dims that broadcasting added to a tensor of ``shape``.

    Returns:
        The sum, of ``shape``.
    """
    lead = grad.dim() - len(shape)
    dims = tuple(range(lead)) + tuple(i + lead for i, s in enumerate(shape) if s == 1 and grad.shape[i + lead] != 1)
    return grad.sum(dims, keepdim=True).reshape(shape) if dims else grad


class _KKTTrajectory(torch.autograd.Function):
    """(C, c, C_T, c_T, F, x0) ↦ (τ, x_T) of the LQ problem, its backward from the KKT conditions."""

    @staticmethod
    def forward(C, c, C_T, c_T, F, x0):
        K, G, P = _gains(C, C_T, F)
        tau, x, lam = _solve(K, G, P, F, c, c_T, x0)
        return tau, x[..., -1, :], K, G, P, lam

    @staticmethod
    def setup_context(ctx, inputs, output):
        C, c, C_T, c_T, F, x0 = inputs
        tau, x_T, K, G, P, lam = output
        ctx.save_for_backward(K, G, P, F, tau, x_T, lam)
        ctx.shapes = [t.shape for t in inputs]
        ctx.mark_non_differentiable(K, G, P, lam)

    @staticmethod
    @once_differentiable
    def backward(ctx, g_tau, g_xT, *_):
        K, G, P, F, tau, x_T, lam = ctx.saved_tensors
        g_tau = torch.zeros_like(tau) if g_tau is None else g_tau
        g_xT = torch.zeros_like(x_T) if g_xT is None else g_xT
        d_tau, d_x, d_lam = _solve(K, G, P, F, g_tau, g_xT, torch.zeros_like(x_T))
        d_xT = d_x[..., -1, :]
        outer = lambda a, b: a[..., :, None] * b[..., None, :]  # noqa: E731
        grads = (
            symmetrize(outer(d_tau, tau)),
            d_tau,
            symmetrize(outer(d_xT, x_T)),
            d_xT,
            (outer(d_lam[..., 1:, :], tau) + outer(lam[..., 1:, :], d_tau)).sum(-3),
            d_lam[..., 0, :],
        )
        return tuple(
            _sum_to(g, shape) if need else None for g, shape, need in zip(grads, ctx.shapes, ctx.needs_input_grad)
        )


def lq_trajectory(
    problem: Problem,
    x0: torch.Tensor,
    *,
    prior: MultivariateNormal | None = None,
    beta=math.inf,
) -> tuple[torch.Tensor, torch.Tensor]:
    """The noise-free closed loop from x0 of LQR (β = ∞) or of LQBR's mean policy (β > 0, a prior).

    LQBR's mean policy with ``prior`` N(μ_t, S_t) is LQR's on the LQ problem with
    R_t = R + S_t⁻¹/β and the input term −Ru_r − S_t⁻¹μ_t/β.

    Equal to rolling out :class:`~torchbr.policies.lq.LQR`'s (or :class:`LQBR`'s) gains, and
    differentiable in x0, the dynamics' A and B, the cost's tensors, β and the prior through the
    KKT conditions (module docstring): a backward pass is one more Riccati pass, not an unrolled
    graph (no second derivatives).

    Args:
        problem: an unbounded linear-quadratic problem (dynamics A (n, n), B (n, m)).
        x0: start states (..., n); their leading dims broadcast with β's shape (right-aligned).
        prior: LQBR's per-step prior, batch shape (T,) and event shape (m,); None: LQR.
        beta: β > 0, a float or a tensor (...) (∞: LQR); only with a prior when finite.

    Returns:
        The states (..., T+1, n) and the inputs (..., T, m).

    Raises:
        TypeError: the problem is not linear-quadratic, or ``prior`` not a ``MultivariateNormal``.
        ValueError: input bounds, ``x0`` of the wrong shape or not finite, β ≤ 0 or NaN, a finite β
            without a prior, or a prior of the wrong shapes or not positive definite.
    """
    problem.require_linear_quadratic("lq_trajectory")
    n, m, T = problem.state_dim, problem.input_dim, problem.horizon
    check_shape(x0, "x0", (n,), batch=True)
    check_finite(x0, "x0")
    beta = as_beta(beta, positive=True)  # at β = 0 LQBR's mean inputs are the prior's means
    dyn, cost = problem.dynamics, problem.cost
    dtype = torch.promote_types(torch.promote_types(dyn.A.dtype, cost.Q.dtype), x0.dtype)
    A, B, Q, R, Qf, x_ref, u_ref = (
        t.to(dtype) for t in (dyn.A, dyn.B, cost.Q, cost.R, cost.Qf, cost.x_ref, cost.u_ref)
    )
    R_t, r_t = R.expand(T, m, m), (-(R @ u_ref)).expand(T, m)
    if prior is not None:
        if isinstance(prior, MultivariateNormal) and prior.batch_shape != (T,):
            raise ValueError(f"prior: expected one prior per step, batch shape ({T},), got {tuple(prior.batch_shape)}")
        check_lqbr(problem, prior, "lq_trajectory")
        inv_beta = torch.where(torch.isinf(beta), 0.0, 1.0 / beta).to(dtype)[..., None, None]
        S_inv = torch.cholesky_inverse(torch.linalg.cholesky(prior.covariance_matrix.to(dtype)))
        R_t = R_t + inv_beta[..., None] * S_inv
        r_t = r_t - inv_beta * (S_inv @ prior.mean.to(dtype)[..., None])[..., 0]
    elif not bool(torch.isinf(beta).all()):
        raise ValueError("beta: a finite β needs LQBR's prior (prior=...); without one the policy is LQR's")
    batch = R_t.shape[:-3]
    zeros = torch.zeros(batch + (T, n, m), dtype=dtype, device=A.device)
    C = torch.cat([torch.cat([Q.expand(batch + (T, n, n)), zeros], -1), torch.cat([zeros.mT, R_t], -1)], -2)
    c = torch.cat([(-(Q @ x_ref)).expand(batch + (T, n)), r_t.expand(batch + (T, m))], -1)
    tau, x_T, *_ = _KKTTrajectory.apply(C, c, Qf, -(Qf @ x_ref), torch.cat([A, B], -1), x0.to(dtype))
    return torch.cat([tau[..., :n], x_T[..., None, :]], -2), tau[..., n:]
