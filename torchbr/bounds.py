"""The paper's theorem terms: the DP metric ρ, Lipschitz constants, γ, KL, the bound, and β*.

Theorem 2 (multi-step; Theorem 1 is its single-step case): with probability ≥ 1 − γ,

    ΔJ = J_on − J_off ≤ (1/β) E[exp(Σ_t 2β l_t ρ(X_t, X̂_t) + KL(T^β ‖ T̄))],
    γ = Σ_t γ_t,  γ_t = 1 − E[1{l_t(U_t) < l_t} exp(−2β l_t ρ(X_t, X̂_t))],

with every expectation over the *offline* closed loop (the policy sees X_t; X̂_t only measures
the estimation error). The bound is computed in log space and reported as log10; it is usually
astronomically loose, and γ ≥ 1 makes it vacuous, which the record says. Everything is batched
over the policy's β batch and the error's σ² batch.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch.distributions import MultivariateNormal

from torchbr.analytic import expected_cost, expected_kl
from torchbr.checks import check_shape
from torchbr.distributions import gaussian_kl, sample_mvn
from torchbr.estimation import GaussianError
from torchbr.inference import log_weights
from torchbr.policies.linear_gaussian import LinearGaussianPolicy
from torchbr.policies.sequence_prior import SequencePrior
from torchbr.problem import Problem
from torchbr.simulate import simulate

LN10 = math.log(10.0)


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
    """A value with its Monte-Carlo standard error (0 for closed forms) and how it was computed."""

    value: torch.Tensor
    se: torch.Tensor
    method: str


def trajectory_kl(problem: Problem, policy, prior: MultivariateNormal, x0: MultivariateNormal) -> Estimate:
    """E_{x₀}[KL(T^β ‖ T̄)], the KL of the closed-loop trajectory law to the prior's, in closed form
    for a linear-Gaussian policy on an LQ problem: Σ_t E[KL(π_t(·|X_t) ‖ p_t)] under the offline
    state distribution (:func:`torchbr.expected_kl`). Sampling controllers: :func:`sampled_trajectory_kl`."""
    if not (isinstance(policy, LinearGaussianPolicy) and problem.is_linear_quadratic):
        raise TypeError(
            f"policy: the closed-form KL needs a linear-Gaussian policy on an LQ problem, got "
            f"{type(policy).__name__}; use sampled_trajectory_kl for a sampling controller"
        )
    value = expected_kl(problem, policy, prior, x0)
    return Estimate(value, torch.zeros_like(value), "closed form (Gaussian KL per step, offline moments)")


def sampled_trajectory_kl(
    problem: Problem,
    policy,
    prior: MultivariateNormal,
    x0: MultivariateNormal,
    num_states: int = 512,
    num_samples: int = 4096,
    generator: torch.Generator | None = None,
) -> Estimate:
    """E_{x₀}[KL(T^β ‖ T̄)] for a controller that targets the sequence Gibbs measure
    p(U)e^{−βC(x₀,U)} (importance sampling, SV-MPC; deterministic dynamics make it the trajectory
    law), by importance sampling: KL ≈ −β Σ_i w_i C_i − log mean_i exp(−βC_i) over ``num_samples``
    prior sequences, averaged over ``num_states`` draws of x₀, with its standard error over x₀ (the
    estimator's own bias, O(1/ESS), is not included). At β = ∞ the estimate is log K, a lower bound
    of the infinite KL."""
    beta = getattr(policy, "beta", None)
    if beta is None:
        raise TypeError(
            f"policy: expected a Gibbs sampler with beta (ImportanceSampling, SVMPC), got {type(policy).__name__}"
        )
    seq = SequencePrior(prior, problem.horizon, problem.input_dim)
    like = prior.mean
    xs = sample_mvn(x0, num_states, generator)  # (N, n)
    U = seq.sample((num_states, num_samples), 0, generator, like)  # (N, K, T, m)
    costs = problem.sequence_cost(xs[:, None, :], U)  # (N, K)
    b = beta.to(like)
    costs = costs.reshape((num_states,) + (1,) * b.dim() + (num_samples,))  # (N, *β, K)
    lw = log_weights(costs, b, dim=-1)
    # Σ_i w_i log(K w_i) = −β Σ w C − log mean exp(−βC): the KL of the weighted empirical measure.
    w = lw.exp()
    kl_x = torch.special.xlogy(w, w).sum(-1) + math.log(num_samples)  # (N, *β)
    value = kl_x.mean(0)
    se = kl_x.std(0) / math.sqrt(num_states)
    return Estimate(
        value, se, f"self-normalised importance sampling, {num_samples} prior sequences x {num_states} initial states"
    )


def offline_error_samples(
    problem: Problem,
    policy,
    x0: MultivariateNormal,
    error: GaussianError | None,
    num_trials: int,
    generator: torch.Generator | None,
):
    """Offline closed loops and estimates of their states: the theorem's (X_t, U_t, X̂_t).

    Returns states (…, N, T+1, n), inputs (…, N, T, m), estimates (…, N, T, n) and ρ(X_t, X̂_t)
    (…, N, T): the policy acts on the true X_t; X̂_t = X_t + e_t with e_t drawn independently
    (one standard-normal draw shared across β and σ²).
    """
    xs = sample_mvn(x0, num_trials, generator)
    sim = simulate(problem, policy, xs, None, generator=generator)
    states = sim.states[..., :-1, :]
    if error is None:
        return sim.states, sim.inputs, states, torch.zeros(states.shape[:-1], dtype=states.dtype, device=states.device)
    xi = torch.randn(
        (num_trials, problem.horizon, problem.state_dim), dtype=states.dtype, device=states.device, generator=generator
    )
    # Align the error's batch (right-aligned over the policy's) ahead of the (N, T, n) dims.
    std = error.std.to(states)
    std = std.reshape(std.shape[:-1] + (1, 1) + std.shape[-1:])
    lead = torch.broadcast_shapes(states.shape[:-3], std.shape[:-3])
    states_b = states.expand(lead + states.shape[-3:])
    estimates = states_b + std * xi
    return sim.states, sim.inputs, estimates, rho(states_b, estimates)


def gamma_terms(l_u: torch.Tensor, l: torch.Tensor, beta: torch.Tensor, rho_t: torch.Tensor) -> torch.Tensor:
    """γ_t(l) = 1 − E[1{l_t(U_t) < l_t} exp(−2β l_t ρ_t)] per step, averaging over the trial dim −2.

    l_u (…, N, T) sampled constants l_t(U_t), l (…, T) the chosen l_t, ρ_t (…, N, T); β (…).
    """
    b = beta[..., None, None]
    inside = (l_u < l[..., None, :]).to(rho_t.dtype)
    return 1.0 - (inside * torch.exp(-2.0 * b * l[..., None, :] * rho_t)).mean(-2)


@dataclass
class BoundRecord:
    """Every term of the bound, batched over (β, σ²).

    ``log10_bound`` log10 of (1/β)E[exp(Σ 2βl_tρ_t + KL)] (+inf at β = 0 or ∞); ``gamma`` γ and
    ``gamma_t`` (…, T); ``vacuous`` where γ ≥ 1 (the statement then holds with probability 0);
    ``kl`` E[KL(T^β ‖ T̄)]; ``rho_beta`` E[Σ_t 2βl_tρ_t]; ``l`` the l_t used (…, T);
    ``delta_j`` the true gap J_on − J_off (exact for LQ policies) and ``log10_delta_j``;
    ``log10_slack`` = log10_bound − log10 ΔJ, how loose the bound is where ΔJ > 0.
    """

    log10_bound: torch.Tensor
    gamma: torch.Tensor
    gamma_t: torch.Tensor
    vacuous: torch.Tensor
    kl: torch.Tensor
    rho_beta: torch.Tensor
    l: torch.Tensor
    delta_j: torch.Tensor
    log10_delta_j: torch.Tensor
    log10_slack: torch.Tensor
    statement: str


def theorem_bound(
    problem: Problem,
    policy: LinearGaussianPolicy,
    prior: MultivariateNormal,
    x0: MultivariateNormal,
    error: GaussianError,
    statement: str = "multi",
    l_quantile: float = 0.9,
    l: torch.Tensor | None = None,
    num_trials: int = 4096,
    generator: torch.Generator | None = None,
) -> BoundRecord:
    """Theorem 2 (``statement="multi"``) or Theorem 1 (``"single"``, horizon 1) for an LQ policy.

    l_t is ``l`` if given (a tensor broadcasting to (…, T)), else the next float above the
    ``l_quantile`` quantile of l_t(U_t) over the offline samples (U_t(l) asks l_t(U_t) < l strictly,
    and on LQ problems l_t(U_t) often equals its constant Frobenius part for every sample).
    Theorem 1 keeps the per-state KL inside the expectation:
    (1/β)E[exp(2βlρ(X, X̂) + KL(π(·|X) ‖ p))]. Monte Carlo over ``num_trials`` offline closed loops;
    the log-mean-exp never overflows (β up to 1e12 and large ρ give finite log10 values).
    """
    _check_statement(problem, error, statement, l_quantile)
    beta = policy.beta if hasattr(policy, "beta") else torch.tensor(math.inf, dtype=policy.K.dtype)
    states, inputs, estimates, rho_t = offline_error_samples(problem, policy, x0, error, num_trials, generator)
    l_u = lipschitz(problem, policy, inputs.movedim(-3, 0)).movedim(0, -2)  # (…, N, T)
    batch = torch.broadcast_shapes(rho_t.shape[:-2], beta.shape, error.batch_shape)
    l_t = _levels(l_u, l, l_quantile).expand(batch + l_u.shape[-1:])
    rho_t, l_u = rho_t.expand(batch + rho_t.shape[-2:]), l_u.expand(batch + l_u.shape[-2:])
    b = beta.to(rho_t).expand(batch)
    finite = (b > 0) & torch.isfinite(b)
    b_safe = torch.where(finite, b, torch.ones_like(b))
    exponent = (2.0 * b_safe[..., None, None] * l_t[..., None, :] * rho_t).sum(-1)  # (…, N)
    kl = trajectory_kl(problem, policy, prior, x0).value.expand(batch)
    if statement == "multi":
        log_mean = torch.logsumexp(exponent, -1) - math.log(exponent.shape[-1])
        log_bound = log_mean + kl - torch.log(b_safe)
    else:
        kl_x = _per_state_kl(policy, prior, states[..., 0, :]).expand(batch + exponent.shape[-1:])
        log_bound = torch.logsumexp(exponent + kl_x, -1) - math.log(exponent.shape[-1]) - torch.log(b_safe)
    log10_bound = torch.where(finite, log_bound, torch.full_like(log_bound, math.inf)) / LN10
    gamma_t = gamma_terms(l_u, l_t, b, rho_t)
    gamma = gamma_t.sum(-1)
    delta, log10_delta = _exact_gap(problem, policy, x0, error, batch)
    return BoundRecord(
        log10_bound, gamma, gamma_t, gamma >= 1, kl, exponent.mean(-1), l_t, delta, log10_delta,
        log10_bound - log10_delta, statement,
    )  # fmt: skip


def _exact_gap(problem, policy, x0, error, batch) -> tuple[torch.Tensor, torch.Tensor]:
    """ΔJ = J(π; error) − J(π), exact, expanded to ``batch``, and its log10 (−∞ where ΔJ ≤ 0)."""
    delta = (expected_cost(problem, policy, x0, error) - expected_cost(problem, policy, x0)).expand(batch)
    tiny = torch.finfo(delta.dtype).tiny
    return delta, torch.where(delta > 0, delta.clamp_min(tiny).log10(), torch.full_like(delta, -math.inf))


def _check_statement(problem: Problem, error, statement: str, l_quantile: float) -> None:
    if statement not in ("multi", "single"):
        raise ValueError(f"statement: expected 'multi' or 'single', got {statement!r}")
    if statement == "single" and problem.horizon != 1:
        raise ValueError(
            f"problem: Theorem 1 ('single') is a single-step statement; expected horizon 1, got {problem.horizon}"
        )
    if not (0 < l_quantile <= 1):
        raise ValueError(f"l_quantile: expected a number in (0, 1], got {l_quantile!r}")
    if not isinstance(error, GaussianError):
        raise TypeError(f"error: expected a GaussianError, got {type(error).__name__}")
    problem.require_linear_quadratic("theorem_bound")


def _levels(l_u: torch.Tensor, l, l_quantile: float) -> torch.Tensor:
    """l_t (…, T): ``l`` broadcast, or the next float above the ``l_quantile`` quantile of l_t(U_t)
    (…, N, T) over the samples, since U_t(l) needs l_t(U_t) < l strictly."""
    if l is not None:
        return torch.as_tensor(l, dtype=l_u.dtype, device=l_u.device).expand(l_u.shape[:-2] + l_u.shape[-1:])
    q = torch.quantile(l_u, l_quantile, dim=-2)
    return torch.nextafter(q, torch.full_like(q, math.inf))


def _per_state_kl(policy: LinearGaussianPolicy, prior: MultivariateNormal, x: torch.Tensor) -> torch.Tensor:
    """KL(N(K_0x + η̄_0, Σ_0) ‖ p_0) at states x (…, N, n), shape (…, N); inf where Σ_0 is singular."""
    mean = (policy.K[..., None, 0, :, :] @ x[..., None])[..., 0] + policy.eta_mean[..., None, 0, :]
    prior_tril = torch.linalg.cholesky(prior.covariance_matrix[0].to(x))
    return gaussian_kl(mean, policy.eta_scale_tril[..., None, 0, :, :], prior.mean[0].to(x), prior_tril)
