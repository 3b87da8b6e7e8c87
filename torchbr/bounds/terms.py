"""The theorem's terms in closed form: the DP metric ρ, the Lipschitz constants l_t, the trajectory
KL of a linear-Gaussian policy, and γ.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch.distributions import MultivariateNormal

from torchbr.analytic import expected_kl
from torchbr.checks import check_shape
from torchbr.problem import Problem
from torchbr.protocols import is_linear_gaussian


def rho(x: torch.Tensor, x_hat: torch.Tensor) -> torch.Tensor:
    """ρ(x, x̂) = ½‖xxᵀ − x̂x̂ᵀ‖_F + ‖x − x̂‖₂ over leading dims; x, x̂ (..., n) → (...).

    With d = x − x̂ and s = x + x̂, xxᵀ − x̂x̂ᵀ = ½(dsᵀ + sdᵀ), so ‖xxᵀ − x̂x̂ᵀ‖_F² =
    ½(‖d‖²‖s‖² + (dᵀs)²): no n × n matrices and no cancellation when x̂ is close to x.
    """
    check_shape(x, "x", (None,), batch=True)
    check_shape(x_hat, "x_hat", (x.shape[-1],), batch=True)
    d, s = x - x_hat, x + x_hat
    dd, ss, ds = (d * d).sum(-1), (s * s).sum(-1), (d * s).sum(-1)
    outer = (0.5 * (dd * ss + ds * ds)).sqrt()
    return 0.5 * outer + (x - x_hat).norm(dim=-1)


def _value_function(policy, t: int):
    P, b = getattr(policy, "P", None), getattr(policy, "b", None)
    if P is None or b is None:
        raise TypeError(
            f"policy: the closed-form Lipschitz constant needs an LQR or LQBR policy (P, b), "
            f"got {type(policy).__name__}"
        )
    return P[..., t + 1, :, :], b[..., t + 1, :]


def lipschitz(problem: Problem, policy, u: torch.Tensor, t: int | None = None) -> torch.Tensor:
    """l_t(u), the Lipschitz constant of x ↦ H_t(x, u) with respect to ρ, in closed form for an
    LQ problem with an LQR/LQBR policy (its value function P, b).

    H_t = c_t + V_{t+1}(Ax + Bu) is ½xᵀ(Q + AᵀP_{t+1}A)x + xᵀg + const with
    g = AᵀP_{t+1}Bu + Aᵀb_{t+1} − Qx_r, so l_t(u) = max(‖Q + AᵀP_{t+1}A‖_F, ‖g‖₂). ``u`` (..., m) at
    step ``t``, or (..., T, m) for every step with ``t=None``; u's leading dims broadcast with the
    policy's batch (right-aligned, so trial dims go in front, as for policy calls). Other problems:
    :func:`local_lipschitz`.
    """
    if not (problem.is_linear_quadratic and hasattr(policy, "P")):
        raise TypeError(
            f"policy: the closed-form l_t needs an LQ problem and an LQR/LQBR policy, got "
            f"{type(policy).__name__}; use local_lipschitz for any other"
        )
    dyn, cost = problem.dynamics, problem.cost
    dtype = policy.K.dtype
    A, B, Q, x_ref = (v.to(dtype) for v in (dyn.A, dyn.B, cost.Q, cost.x_ref))
    steps = range(problem.horizon) if t is None else [t]
    out = []
    for s in steps:
        P, b = _value_function(policy, s)
        u_s = u[..., s, :] if t is None else u
        quad = torch.linalg.matrix_norm(Q + A.mT @ P @ A)
        PBu = (P @ (u_s.to(dtype) @ B.mT)[..., None])[..., 0]
        g = PBu @ A + b @ A - x_ref @ Q
        out.append(torch.maximum(quad.expand(g.shape[:-1]), g.norm(dim=-1)))
    return torch.stack(out, -1) if t is None else out[0]


def local_lipschitz(problem: Problem, U: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    """A *local estimate* ‖∇ₓC_t(x, U)‖₂ of the Lipschitz constant of the open-loop cost of the
    remaining sequence U (..., T−t, m) at the states x (..., n), by autograd, shape (...). Since
    ρ ≥ ‖x − x̂‖ it bounds |ΔC| ≤ l·ρ to first order near x; it is not a global constant."""
    with torch.enable_grad():
        xs = x.detach().requires_grad_(True)
        (grad,) = torch.autograd.grad(problem.sequence_cost(xs, U.detach()).sum(), xs)
    return grad.norm(dim=-1)


@dataclass
class Estimate:
    """A value with its Monte-Carlo standard error (0 for closed forms), how it was computed, and
    for importance sampling the mean effective sample size (∞ for closed forms): near 1 the
    weights have collapsed onto one sample and a KL estimate saturates at log K, a lower bound."""

    value: torch.Tensor
    se: torch.Tensor
    method: str
    ess: torch.Tensor | None = None


def trajectory_kl(problem: Problem, policy, prior: MultivariateNormal, x0: MultivariateNormal) -> Estimate:
    """E_{x₀}[KL(T^β ‖ T̄)], the KL of the closed-loop trajectory law to the prior's, in closed form
    for a linear-Gaussian policy on an LQ problem: Σ_t E[KL(π_t(·|X_t) ‖ p_t)] under the offline
    state distribution (:func:`torchbr.expected_kl`). Sampling controllers: :func:`sampled_trajectory_kl`."""
    if not (is_linear_gaussian(policy) and problem.is_linear_quadratic):
        raise TypeError(
            f"policy: the closed-form KL needs a linear-Gaussian policy on an LQ problem, got "
            f"{type(policy).__name__}; use sampled_trajectory_kl for a sampling controller"
        )
    value = expected_kl(problem, policy, prior, x0)
    method = "closed form (Gaussian KL per step, offline moments)"
    return Estimate(value, torch.zeros_like(value), method, torch.full_like(value, math.inf))


def gamma_terms(l_u: torch.Tensor, l: torch.Tensor, beta: torch.Tensor, rho_t: torch.Tensor) -> torch.Tensor:
    """γ_t(l) = 1 − E[1{l_t(U_t) < l_t} exp(−2β l_t ρ_t)] per step, averaging over the trial dim −2.

    l_u (…, N, T) sampled constants l_t(U_t), l (…, T) the chosen l_t, ρ_t (…, N, T); β (…).
    """
    b = beta[..., None, None]
    inside = (l_u < l[..., None, :]).to(rho_t.dtype)
    decay = torch.where(rho_t == 0, 0.0, -2.0 * b * l[..., None, :] * rho_t)  # no error: exp(0), even at β = ∞
    return 1.0 - (inside * torch.exp(decay)).mean(-2)
