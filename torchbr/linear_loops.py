"""Per-trial totals of linear-Gaussian closed loops, computed for a whole σ grid at once.

With linear dynamics, a linear-Gaussian policy and the Gaussian error x̂ = x + σDξ (D = diag √v),
every closed loop splits as x_t = a_t + σ b_t and u_t = c_t + σ d_t, where

    a_{t+1} = A a_t + B c_t + w_t,  c_t = K_t a_t + η̄_t + L_t ζ_t,  a_0 = x_0,
    b_{t+1} = A b_t + B d_t,        d_t = K_t (b_t + Dξ_t),          b_0 = 0,

do not depend on σ. A quadratic cost is then α₀ + σα₁ + σ²α₂ per trial, so one pair of roll-outs
per β and trial gives the totals of every σ² on the grid, from the same draws (ξ, w, ζ) that
:func:`torchbr.simulate` makes, in its order: equal to its totals up to rounding. States are
stored feature-first, (*β, n, N), so each product is one matrix times a long row of trials.
"""

from __future__ import annotations

import torch

from torchbr.costs import QuadraticCost
from torchbr.estimation import GaussianError
from torchbr.policies.linear_gaussian import LinearGaussianPolicy, noise_shape
from torchbr.systems.linear import LinearSystem


def _plain(obj, cls, *methods) -> bool:
    """``obj`` is a ``cls`` whose ``methods`` are ``cls``'s own (not overridden)."""
    return isinstance(obj, cls) and all(getattr(type(obj), m) is getattr(cls, m) for m in methods)


def serves(problem, policy, error, noise_batch: torch.Size) -> bool:
    """Whether :func:`linear_totals` computes this simulation: a plain ``LinearSystem``,
    ``QuadraticCost`` and ``LinearGaussianPolicy`` without input bounds, a ``GaussianError`` or
    none, and a policy batch that spans the whole batch (its noise is then shared across σ²)."""
    if problem.bounded or len(noise_batch) > 0:
        return False
    if not (
        _plain(problem.dynamics, LinearSystem, "forward")
        and _plain(problem.cost, QuadraticCost, "stage", "terminal")
        and _plain(policy, LinearGaussianPolicy, "forward")
        and (error is None or _plain(error, GaussianError, "perturb", "draw"))
    ):
        return False
    error_batch = torch.Size() if error is None else error.batch_shape
    return len(policy.batch_shape) >= len(error_batch)


def _quad(d: torch.Tensor, W: torch.Tensor, e: torch.Tensor | None = None) -> torch.Tensor:
    """dᵀWe (e = d by default) over the feature dim −2: (..., k, N) → (..., N)."""
    e = d if e is None else e
    return (d * (W @ e)).sum(-2)


def linear_totals(problem, policy, x0, error, steps: int, receding: bool, xi, w, generator) -> torch.Tensor:
    """Totals (*batch, N) of the ``steps`` closed-loop steps :func:`torchbr.simulate` would run
    from x0 (N, n) (``receding``: every step plans at t = 0).

    ``xi`` and ``w`` are the error's and the plant's standard draws, (T, N, 1…, n) each or None,
    made as :func:`torchbr.simulate` makes them; the policy's normals ζ_t follow, step by step.
    """
    T, N, n = steps, x0.shape[0], x0.shape[-1]
    dtype = x0.dtype
    batch = torch.broadcast_shapes(policy.batch_shape, torch.Size() if error is None else error.batch_shape)
    ones = (1,) * len(batch)
    zeta = [_policy_noise(policy, x0, ones, generator) for _ in range(T)] if policy.stochastic else None
    cost, dyn = problem.cost, problem.dynamics
    A, B = dyn.A.to(dtype), dyn.B.to(dtype)
    Q, R, Qf = (w_.to(dtype) for w_ in (cost.Q, cost.R, cost.Qf))
    x_ref, u_ref = cost.x_ref.to(dtype)[:, None], cost.u_ref.to(dtype)[:, None]
    D = None if error is None else error.scale.to(dtype).sqrt()[:, None]
    a, b = x0.mT, None
    alpha = [0.0, 0.0, 0.0]
    for t in range(T):
        k = 0 if receding else t
        K, eta = policy.K[..., k, :, :].to(dtype), policy.eta_mean[..., k, :, None].to(dtype)
        c = K @ a + eta
        if zeta is not None:
            c = c + policy.eta_scale_tril[..., k, :, :].to(dtype) @ zeta[t]
        d = None
        if D is not None:
            e = D * xi[t].reshape(N, n).mT
            d = K @ (e if b is None else b + e)
        _add_terms(alpha, a - x_ref, b, Q)
        _add_terms(alpha, c - u_ref, d, R)
        a = A @ a + B @ c if w is None else A @ a + B @ c + w[t].reshape(N, n).mT
        b = None if d is None else (B @ d if b is None else A @ b + B @ d)
    _add_terms(alpha, a - x_ref, b, Qf)
    sigma = None if error is None else error.sigma2.to(dtype).sqrt()[..., None]
    total = alpha[0] if sigma is None else alpha[0] + sigma * alpha[1] + sigma.square() * alpha[2]
    return total.expand(batch + (N,))


def _add_terms(alpha: list, dev: torch.Tensor, resp: torch.Tensor | None, W: torch.Tensor) -> None:
    """Add ½(dev + σ resp)ᵀW(dev + σ resp)'s coefficients of 1, σ and σ² to ``alpha``."""
    alpha[0] = alpha[0] + 0.5 * _quad(dev, W)
    if resp is not None:
        alpha[1] = alpha[1] + _quad(dev, W, resp)
        alpha[2] = alpha[2] + 0.5 * _quad(resp, W)


def _policy_noise(policy, x0: torch.Tensor, ones: tuple, generator) -> torch.Tensor:
    """The policy's standard normals of one step, drawn as its ``forward`` draws them, (m, N)."""
    m = policy.K.shape[-2]
    like = x0.reshape((x0.shape[0],) + ones + x0.shape[-1:])
    shape = noise_shape(like, policy.batch_shape, m)
    xi = torch.randn(shape, dtype=x0.dtype, device=x0.device, generator=generator)
    return xi.reshape(x0.shape[0], m).mT
