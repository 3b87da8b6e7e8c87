"""Per-trial totals of linear-Gaussian closed loops, computed for a whole σ grid at once.

With linear dynamics, a linear-Gaussian policy and the Gaussian error x̂ = x + σDξ (D = diag √v),
every closed loop splits as x_t = a_t + σ b_t and u_t = c_t + σ d_t, where

    a_{t+1} = A a_t + B c_t + w_t,  c_t = K_t a_t + η̄_t + L_t ζ_t,  a_0 = x_0,
    b_{t+1} = A b_t + B d_t,        d_t = K_t (b_t + Dξ_t),          b_0 = 0,

do not depend on σ. A quadratic cost is then α₀ + σα₁ + σ²α₂ per trial, so one pair of roll-outs
per β and trial gives the totals of every σ² on the grid, from the same draws (ξ, w, ζ) that
:func:`torchbr.closed_loop` makes, in its order: equal to its totals up to rounding. States are
stored feature-first, (*β, n, N), so each product is one matrix times a long row of trials, in
blocks of β and of trials that keep the working set under the memory budget.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from torchbr.costs import QuadraticCost
from torchbr.estimation import GaussianError
from torchbr.policies.linear_gaussian import LinearGaussianPolicy, noise_shape
from torchbr.systems.linear import LinearSystem

#: The most working memory of one block: blocks that stay in cache run several times faster than
#: large ones, whatever the budget allows.
BLOCK_BYTES = 32 * 2**20


def _plain(obj, cls, *methods) -> bool:
    """``obj`` is a ``cls`` whose ``methods`` are ``cls``'s own (not overridden)."""
    return isinstance(obj, cls) and all(getattr(type(obj), m) is getattr(cls, m) for m in methods)


def serves(problem, policy, error, noise_batch: torch.Size) -> bool:
    """Whether :func:`linear_blocks` computes this simulation: a plain ``LinearSystem``,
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


def linear_blocks(loop, receding: bool):
    """Totals of the closed-loop steps :func:`torchbr.simulate` would run for ``loop`` (its problem,
    policy, x0 (N, n), error model, generator, run and draws), one block of the policy's leading
    batch dim (β) at a time (``receding``: every step plans at t = 0): yields (b, *batch[1:], N)
    tensors that join along dim 0 to (*batch, N).

    The loop's draws ξ and w are the error's and the plant's standard draws, (T, N, 1…, n) each or
    None; the policy's normals ζ_t follow, step by step, as its ``forward`` draws them. Blocks of β
    and of trials keep the working set under the run's budget.
    """
    problem, policy, x0, error, generator = loop.problem, loop.policy, loop.x0, loop.error, loop.generator
    steps, budget, (xi, w) = loop.steps, loop.run.budget, loop.draws
    N, n, m = x0.shape[0], x0.shape[-1], policy.K.shape[-2]
    batch = torch.broadcast_shapes(policy.batch_shape, torch.Size() if error is None else error.batch_shape)
    ones = (1,) * len(batch)
    zeta = [_policy_noise(policy, x0, ones, generator) for _ in range(steps)] if policy.stochastic else None
    # Feature-first views (T, n, N) of the draws; a block of trials is a slice of their last dim.
    xi, w = (None if v is None else v.reshape(steps, N, n).transpose(1, 2) for v in (xi, w))
    lead = batch[0] if batch and policy.batch_shape[0] == batch[0] else 1
    cells = math.prod(batch) // lead  # totals per β and trial
    per = x0.element_size() * (8 * n + 4 * m + 4 + 2 * cells)  # working numbers per β and trial
    budget = min(budget, BLOCK_BYTES)
    b_block = max(1, min(lead, budget // max(N * per, 1)))
    n_block = max(N, 1) if b_block * N * per <= budget else max(1, budget // (per * b_block))
    for i in range(0, lead, b_block):
        part = policy.batch_slice(slice(i, i + b_block)) if lead > 1 else policy
        pieces = []
        for j in range(0, max(N, 1), n_block):  # an empty batch of trials still gives its (…, 0) totals
            idx = slice(j, j + n_block)
            block = _Block(
                *(None if v is None else v[..., idx] for v in (xi, w)),
                None if zeta is None else [z[:, idx] for z in zeta],
            )
            pieces.append(_totals(problem, part, x0[idx], error, steps, receding, block))
        yield torch.cat(pieces, -1)


@dataclass(frozen=True)
class _Block:
    """One block's feature-first draws: the error's ξ and the plant's w (T, n, N) or None, and the
    policy's normals ζ_t (m, N) per step or None."""

    xi: torch.Tensor | None
    w: torch.Tensor | None
    zeta: list[torch.Tensor] | None


def _totals(problem, policy, x0, error, T: int, receding: bool, block: _Block) -> torch.Tensor:
    """Totals (*batch, N) of one block of trials x0 (N, n) from its draws."""
    N, dtype = x0.shape[0], x0.dtype
    xi, w, zeta = block.xi, block.w, block.zeta
    batch = torch.broadcast_shapes(policy.batch_shape, torch.Size() if error is None else error.batch_shape)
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
            e = D * xi[t]
            d = K @ (e if b is None else b + e)
        _add_terms(alpha, a - x_ref, b, Q)
        _add_terms(alpha, c - u_ref, d, R)
        a = A @ a + B @ c if w is None else A @ a + B @ c + w[t]
        b = None if d is None else (B @ d if b is None else A @ b + B @ d)
    _add_terms(alpha, a - x_ref, b, Qf)
    sigma = None if error is None else error.sigma2.to(dtype).sqrt()[..., None]
    total = alpha[0] if sigma is None else alpha[0] + sigma * alpha[1] + sigma.square() * alpha[2]
    return total.expand(batch + (N,))


def _add_terms(alpha: list, dev: torch.Tensor, resp: torch.Tensor | None, W: torch.Tensor) -> None:
    """Add ½(dev + σ resp)ᵀW(dev + σ resp)'s coefficients of 1, σ and σ² to ``alpha``; dev and
    resp (..., k, N), sums over the feature dim −2."""
    alpha[0] = alpha[0] + 0.5 * (dev * (W @ dev)).sum(-2)
    if resp is not None:
        W_resp = W @ resp  # serves both the σ and the σ² term
        alpha[1] = alpha[1] + (dev * W_resp).sum(-2)
        alpha[2] = alpha[2] + 0.5 * (resp * W_resp).sum(-2)


def _policy_noise(policy, x0: torch.Tensor, ones: tuple, generator) -> torch.Tensor:
    """The policy's standard normals of one step, drawn as its ``forward`` draws them, (m, N)."""
    m = policy.K.shape[-2]
    like = x0.reshape((x0.shape[0],) + ones + x0.shape[-1:])
    shape = noise_shape(like, policy.batch_shape, m)
    xi = torch.randn(shape, dtype=x0.dtype, device=x0.device, generator=generator)
    return xi.reshape(x0.shape[0], m).mT
