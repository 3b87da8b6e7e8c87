"""The theorem's terms in closed form.

The DP metric ρ, the Lipschitz constants l_t, the trajectory KL of a linear-Gaussian policy, and γ.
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

    Args:
        x: states (..., n).
        x_hat: estimates (..., n), broadcasting with x.

    Returns:
        ρ(x, x̂), shape the broadcast of the leading dims (...).

    Raises:
        ValueError: ``x`` is a scalar, or ``x_hat`` does not end in x's n entries.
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
    """l_t(u), the Lipschitz constant of x ↦ H_t(x, u) with respect to ρ, in closed form.

    For an LQ problem with an LQR/LQBR policy (its value function P, b).
    H_t = c_t + V_{t+1}(Ax + Bu) is ½xᵀ(Q + AᵀP_{t+1}A)x + xᵀg + const with
    g = AᵀP_{t+1}Bu + Aᵀb_{t+1} − Qx_r, so l_t(u) = max(‖Q + AᵀP_{t+1}A‖_F, ‖g‖₂). ``u`` (..., m) at
    step ``t``, or (..., T, m) for every step with ``t=None``; u's leading dims broadcast with the
    policy's batch (right-aligned, so trial dims go in front, as for policy calls). Other problems:
    :func:`local_lipschitz`.

    Args:
        problem: a linear-quadratic problem.
        policy: an LQR or LQBR policy (its value function P, b).
        u: inputs (..., m) at step ``t``, or (..., T, m) for every step.
        t: the step, or None for every step.

    Returns:
        l_t(u), shape (...) at one step, or (..., T) with ``t=None``.

    Raises:
        TypeError: the problem is not linear-quadratic, or the policy has no value function (P, b).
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
    """A *local estimate* ‖∇ₓC_t(x, U)‖₂ of the Lipschitz constant of the remaining sequence's cost.

    The open-loop cost of the remaining sequence U (..., T−t, m) at the states x (..., n), by
    autograd, shape (...). Since ρ ≥ ‖x − x̂‖ it bounds |ΔC| ≤ l·ρ to first order near x; it is not
    a global constant.

    Args:
        problem: the problem (any dynamics and cost).
        U: the remaining sequences (..., T−t, m).
        x: the states (..., n).

    Returns:
        ‖∇ₓC_t(x, U)‖₂, shape the broadcast of the leading dims (...).
    """
    with torch.enable_grad():
        xs = x.detach().requires_grad_(True)
        (grad,) = torch.autograd.grad(problem.sequence_cost(xs, U.detach()).sum(), xs)
    return grad.norm(dim=-1)


@dataclass
class Estimate:
    """A value with its Monte-Carlo standard error, how it was computed, and an effective sample size.

    The standard error is 0 for closed forms. For importance sampling the mean effective sample size
    (∞ for closed forms): near 1 the weights have collapsed onto one sample and a KL estimate
    saturates at log K, a lower bound.

    Attributes:
        value: the estimate.
        se: its standard error (0 for closed forms).
        method: how it was computed, in words.
        ess: the mean effective sample size (∞ for closed forms), or None.
    """

    value: torch.Tensor
    se: torch.Tensor
    method: str
    ess: torch.Tensor | None = None


def trajectory_kl(problem: Problem, policy, prior: MultivariateNormal, x0: MultivariateNormal) -> Estimate:
    """E_{x₀}[KL(T^β ‖ T̄)], the KL of the closed-loop trajectory law to the prior's, in closed form.

    For a linear-Gaussian policy on an LQ problem: Σ_t E[KL(π_t(·|X_t) ‖ p_t)] under the offline
    state distribution (:func:`torchbr.expected_kl`). Sampling controllers:
    :func:`sampled_trajectory_kl`.

    Args:
        problem: a linear-quadratic problem.
        policy: a linear-Gaussian policy (LQR, LQBR).
        prior: the per-step input prior, a ``MultivariateNormal`` of batch shape (T,) and event
            shape (m,).
        x0: the initial-state law, a ``MultivariateNormal`` of event shape (n,).

    Returns:
        An :class:`Estimate` of the policy's batch shape, with ``se`` 0 and ``ess`` ∞.

    Raises:
        TypeError: the policy is not linear-Gaussian, the problem not linear-quadratic, or ``x0`` not
            a ``MultivariateNormal``.
        ValueError: the problem has input bounds, the policy another horizon, or ``x0`` another event
            shape.
    """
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

    Args:
        l_u: the sampled constants l_t(U_t) (…, N, T).
        l: the chosen levels l_t (…, T).
        beta: β (…).
        rho_t: ρ(X_t, X̂_t) (…, N, T).

    Returns:
        γ_t, shape (…, T).
    """
    b = beta[..., None, None]
    # One (…, N, T) tensor changed in place (autograd-safe: mul's backward keeps its inputs, exp's its
    # output, which the masked product reads), where every step would form one of its own.
    decay = (-2.0 * b * l[..., None, :]) * rho_t
    decay = decay.masked_fill_(rho_t == 0, 0.0).exp_()  # no error: exp(0), even at β = ∞
    return 1.0 - decay.where(l_u < l[..., None, :], 0.0).mean(-2)
