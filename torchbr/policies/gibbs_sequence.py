"""The exact sequence-level Gibbs target of an LQ problem: the oracle for the samplers."""

from __future__ import annotations

import torch
from torch.distributions import MultivariateNormal

from torchbr.checks import as_beta, as_tensor, check_shape, check_time
from torchbr.distributions import gaussian_gibbs, symmetrize
from torchbr.policies.sequence_prior import SequencePrior
from torchbr.problem import Problem


def open_loop_quadratic(problem: Problem, x: torch.Tensor, t: int = 0):
    """C_t(x, U) = ½UᵀHU + h(x)ᵀU + const over the flattened remaining sequence U ((T−t)·m,).

    Stacking x_t … x_T = Φx + ΓU, H = ΓᵀQ̄Γ + R̄ and h = ΓᵀQ̄(Φx − X_r) − R̄U_r with
    Q̄ = diag(Q, …, Q, Q_f).

    Args:
        problem: a linear-quadratic problem (A, B; Q, R, Qf, x_ref, u_ref).
        x: the states x (..., n) at step t.
        t: the step; the sequence U holds u_t … u_{T−1}.

    Returns:
        (H ((T−t)m, (T−t)m), h (..., (T−t)m)) for x (..., n).
    """
    dyn, cost = problem.dynamics, problem.cost
    A, B = dyn.A.to(x), dyn.B.to(x)
    n, m, r = problem.state_dim, problem.input_dim, problem.horizon - t
    powers = [torch.eye(n, dtype=x.dtype, device=x.device)]
    for _ in range(r):
        powers.append(A @ powers[-1])
    Phi = torch.cat(powers, 0)  # ((r+1)n, n)
    Gamma = x.new_zeros((r + 1) * n, r * m)
    for k in range(1, r + 1):
        for j in range(k):
            Gamma[k * n : (k + 1) * n, j * m : (j + 1) * m] = powers[k - 1 - j] @ B
    Qbar = torch.block_diag(*([cost.Q.to(x)] * r + [cost.Qf.to(x)]))
    Rbar = torch.block_diag(*([cost.R.to(x)] * r))
    H = symmetrize(Gamma.mT @ Qbar @ Gamma + Rbar)
    X_ref = cost.x_ref.to(x).repeat(r + 1)
    U_ref = cost.u_ref.to(x).repeat(r)
    h = (x @ Phi.mT - X_ref) @ Qbar @ Gamma - U_ref @ Rbar
    return H, h


def gibbs_sequence(problem: Problem, prior: MultivariateNormal, beta, x, t: int = 0) -> MultivariateNormal:
    """p_t(U)·exp(−β C_t(x, U)) over the remaining inputs U = (u_t, …, u_{T−1}), time-major.

    C_t is the open-loop cost of applying U from x at step t (stage costs, then the terminal
    cost), p_t the prior's product over steps t … T−1. For an LQ problem this is the Gaussian
    N(μ − G(Hμ + h), Σ) with Σ = (βH + S⁻¹)⁻¹, G = βΣ (see
    :func:`torchbr.distributions.gaussian_gibbs`), over vectors of length (T−t)·m. ``x``
    (..., n) and ``beta`` (a float, 0 and inf allowed, or a tensor) broadcast to the batch shape.

    This is what the sampling controllers (importance sampling, SV-MPC) sample at each step.
    How it relates to the closed-loop LQBR policy: with deterministic dynamics, as here, the
    free-energy recursion is the chain rule of this measure, exp(−βV_t(x)) = ∫p_t(U)e^{−βC_t(x,U)}dU,
    so its u_t-marginal *is* π_t(·|x) of :class:`torchbr.LQBR` at every horizon, and the whole
    sequence law equals the LQBR closed loop's input law from a known x (the tests check both).
    The two differ as controllers, not as measures: a receding-horizon sampler re-solves from each
    new estimate x̂ and discards the rest of the sequence, while its later inputs, read open-loop,
    ignore the feedback that LQBR applies; with process noise the measures differ too. At horizon
    1 every reading coincides. At β = ∞ the covariance is zero and the distribution is returned
    with ``validate_args=False``.

    Args:
        problem: an unbounded linear-quadratic problem.
        prior: the per-step input prior, a ``MultivariateNormal`` of batch shape (T,) and event
            shape (m,) with positive-definite covariances.
        beta: β, a non-negative float (0 and inf allowed) or a tensor of them.
        x: the states x (..., n) at step t (converted to the dynamics' dtype).
        t: the step, an integer in [0, T).

    Returns:
        The Gibbs measure, a ``MultivariateNormal`` of batch shape broadcast(β's shape, x's leading
        dims) and event shape ((T−t)·m,).

    Raises:
        TypeError: the problem is not linear-quadratic, ``prior`` is not a ``MultivariateNormal``, or
            ``x`` or ``beta`` is neither a tensor nor convertible to one.
        ValueError: the problem has input bounds, ``t`` is not a step in [0, T), the prior has the
            wrong shapes or covariances that are not positive definite, ``x`` does not end in n
            entries, or ``beta`` has negative or NaN entries.
        RuntimeError: β's shape and x's leading dims do not broadcast.
    """
    problem.require_linear_quadratic("gibbs_sequence")
    t = check_time(t, problem.horizon)
    seq = SequencePrior(prior, problem.horizon, problem.input_dim)
    x = as_tensor(x, "x").to(dtype=problem.dynamics.A.dtype)
    check_shape(x, "x", (problem.state_dim,), batch=True)
    beta = as_beta(beta).to(x)
    H, h = open_loop_quadratic(problem, x, t)
    mu = seq.mean[t:].to(x).reshape(-1)
    S = torch.block_diag(*seq.cov[t:].to(x))
    L = torch.block_diag(*seq.scale_tril[t:].to(x))
    batch = torch.broadcast_shapes(beta.shape, h.shape[:-1])
    gibbs = gaussian_gibbs(H, h, mu, S, L, beta.expand(batch))
    return MultivariateNormal(
        gibbs.mean.expand(batch + mu.shape), scale_tril=gibbs.scale_tril.expand(batch + S.shape), validate_args=False
    )
