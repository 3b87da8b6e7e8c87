"""The paper's theorem terms: the DP metric ρ, Lipschitz constants, γ, KL and the bound, and a
confidence bound on mean costs (β* is in :mod:`torchbr.beta_star`).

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
from torchbr.closed_loop import simulate
from torchbr.distributions import broadcast_stack, gaussian_kl, sample_mvn
from torchbr.estimation import GaussianError
from torchbr.filters import KalmanFilter
from torchbr.inference import log_weights
from torchbr.policies.linear_gaussian import LinearGaussianPolicy
from torchbr.policies.sequence_prior import SequencePrior
from torchbr.problem import Problem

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


def free_energy_lipschitz(
    problem: Problem,
    prior: MultivariateNormal,
    beta: torch.Tensor,
    states: torch.Tensor,
    inputs: torch.Tensor,
    num_samples: int = 256,
    generator: torch.Generator | None = None,
) -> torch.Tensor:
    """Estimates of l_t(U_t) along closed loops for any problem: ‖∇ₓĤ_t(X_t, U_t)‖₂, shape (…, T).

    H_t(x, u) = c(x, u) + V_{t+1}(f(x, u)) with V_{t+1} the free energy of the remaining sequence,
    V_{t+1}(y) = −(1/β) log E_p[exp(−βC_{t+1}(y, U))] (V_T = c_T). V̂ replaces the expectation by
    the mean over ``num_samples`` prior sequences, whose gradient ∇V̂ = Σ_k w_k ∇C_{t+1}(y, U_k)
    (the weights of :func:`torchbr.inference.log_weights`) is the self-normalised importance-sampling
    estimate of E_Gibbs[∇C], consistent as K grows (β = 0: the plain mean; β = ∞: the best sample).
    ``states`` (…, T+1, n) and ``inputs`` (…, T, m) of offline closed loops; β broadcasts against
    their leading dims. This is a *local* constant: it bounds |H_t(x̂, u) − H_t(x, u)| ≤ l·ρ(x, x̂)
    to first order near x, since ρ ≥ ‖x − x̂‖₂.
    """
    seq = SequencePrior(prior, problem.horizon, problem.input_dim)
    T = problem.horizon
    out = []
    for t in range(T):
        with torch.enable_grad():
            x = states[..., t, :].detach().requires_grad_(True)
            u = inputs[..., t, :].detach()
            y = problem.dynamics(x, u)
            if t == T - 1:
                value = problem.cost.terminal(y)
            else:
                U = seq.sample((num_samples,), t + 1, generator, states)  # (K, T−t−1, m)
                costs = problem.sequence_cost(y[..., None, :], U)  # (…, K)
                # Σ_k w_k C_k with the weights held fixed has the gradient Σ_k w_k ∇C_k = ∇V̂.
                value = (log_weights(costs, beta.to(states), dim=-1).exp().detach() * costs).sum(-1)
            h = problem.cost.stage(x, u) + value
            (grad,) = torch.autograd.grad(h.sum(), x)
        out.append(grad.norm(dim=-1))
    return torch.stack(out, -1)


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
    if not (isinstance(policy, LinearGaussianPolicy) and problem.is_linear_quadratic):
        raise TypeError(
            f"policy: the closed-form KL needs a linear-Gaussian policy on an LQ problem, got "
            f"{type(policy).__name__}; use sampled_trajectory_kl for a sampling controller"
        )
    value = expected_kl(problem, policy, prior, x0)
    method = "closed form (Gaussian KL per step, offline moments)"
    return Estimate(value, torch.zeros_like(value), method, torch.full_like(value, math.inf))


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
    estimator's own bias, O(1/ESS), is not included; where the mean ESS is below 2 the weights have
    collapsed, the estimate is only a lower bound, and its s.e. is reported as ∞). At β = ∞ the
    estimate is log K, a lower bound of the infinite KL."""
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
    ess = (1.0 / (w * w).sum(-1)).mean(0)
    se = torch.where(ess < 2.0, math.inf, se)  # collapsed weights: a lower bound of unknown error
    method = f"self-normalised importance sampling, {num_samples} prior sequences x {num_states} initial states"
    return Estimate(value, se, method, ess)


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
    (…, N, T): the policy acts on the true X_t; X̂_t = X_t + e_t (:func:`estimation_samples`).
    """
    xs = sample_mvn(x0, num_trials, generator)
    sim = simulate(problem, policy, xs, None, generator=generator)
    return (sim.states, sim.inputs, *estimation_samples(sim.states, error, generator))


def estimation_samples(
    states: torch.Tensor, error, generator: torch.Generator | None, inputs: torch.Tensor | None = None
):
    """Estimates X̂_t of offline states (…, N, T+1, n) at steps t < T and ρ(X_t, X̂_t) (…, N, T);
    the error's batch goes right-aligned over the states' leading dims.

    A ``GaussianError``: X̂_t = X_t + e_t with e_t drawn independently (one standard-normal draw
    shared across β and σ²). A filter (an estimator with ``start``/``step``, e.g.
    ``KalmanFilter``): its estimates along the loops, measuring X_t and told the applied
    ``inputs`` (…, N, T, m) (:func:`filtered_estimates`); that error depends on the past.
    """
    if error is not None and not isinstance(error, GaussianError):
        if inputs is None:
            raise ValueError("inputs: a filter's estimates along the offline loops need their inputs (…, N, T, m)")
        estimates = filtered_estimates(states, inputs, error, generator)
        lead = torch.broadcast_shapes(states.shape[:-3], estimates.shape[:-3])
        states_b = states[..., :-1, :].expand(lead + states.shape[-3:-2] + (states.shape[-2] - 1, states.shape[-1]))
        return estimates.expand(states_b.shape), rho(states_b, estimates)
    states = states[..., :-1, :]
    if error is None:
        return states, torch.zeros(states.shape[:-1], dtype=states.dtype, device=states.device)
    N, T, n = states.shape[-3:]
    xi = torch.randn((N, T, n), dtype=states.dtype, device=states.device, generator=generator)
    std = error.std.to(states)
    std = std.reshape(std.shape[:-1] + (1, 1) + std.shape[-1:])
    lead = torch.broadcast_shapes(states.shape[:-3], std.shape[:-3])
    states_b = states.expand(lead + states.shape[-3:])
    estimates = states_b + std * xi
    return estimates, rho(states_b, estimates)


def filtered_estimates(states: torch.Tensor, inputs: torch.Tensor, estimator, generator) -> torch.Tensor:
    """A filter's estimates x̂_t (…, N, T, n) along closed loops, states (…, N, T+1, n) and inputs
    (…, N, T, m): it measures x_t (its noise drawn up front, shared across β) and is told u_t.
    Trials lead while it runs, as in :func:`torchbr.closed_loop`, so its grid broadcasts right-aligned
    over the states' leading dims."""
    xs, us = states.movedim(-3, 0), inputs.movedim(-3, 0)  # (N, …, T+1, n), (N, …, T, m)
    T, N = us.shape[-2], xs.shape[0]
    xi = estimator.draw(T, N, xs.dim() - 3, xs, generator)
    x_hat, belief = estimator.start(xs[..., 0, :], xi[0])
    out = [x_hat]
    for t in range(T - 1):
        x_hat, belief = estimator.step(belief, us[..., t, :], xs[..., t + 1, :], xi[t + 1])
        out.append(x_hat)
    return broadcast_stack(out, -2).movedim(0, -3)


def gamma_terms(l_u: torch.Tensor, l: torch.Tensor, beta: torch.Tensor, rho_t: torch.Tensor) -> torch.Tensor:
    """γ_t(l) = 1 − E[1{l_t(U_t) < l_t} exp(−2β l_t ρ_t)] per step, averaging over the trial dim −2.

    l_u (…, N, T) sampled constants l_t(U_t), l (…, T) the chosen l_t, ρ_t (…, N, T); β (…).
    """
    b = beta[..., None, None]
    inside = (l_u < l[..., None, :]).to(rho_t.dtype)
    decay = torch.where(rho_t == 0, 0.0, -2.0 * b * l[..., None, :] * rho_t)  # no error: exp(0), even at β = ∞
    return 1.0 - (inside * torch.exp(decay)).mean(-2)


@dataclass
class BoundRecord:
    """Every term of the bound, batched over (β, σ²).

    ``log10_bound`` log10 of (1/β)E[exp(Σ 2βl_tρ_t + KL)] (+inf at β = 0 or ∞); ``gamma`` γ and
    ``gamma_t`` (…, T); ``vacuous`` where γ ≥ 1 (the statement then holds with probability 0);
    ``kl`` E[KL(T^β ‖ T̄)], ``kl_se`` its standard error (0 in closed form) and ``kl_ess`` the
    importance sampler's mean effective sample size (∞ in closed form; near 1 the KL is only a
    lower bound, log K); ``rho_beta``
    E[Σ_t 2βl_tρ_t]; ``l`` the l_t used (…, T); ``delta_j`` the true gap J_on − J_off (exact for LQ
    policies, NaN where no closed form exists) and ``log10_delta_j``; ``log10_slack`` =
    log10_bound − log10 ΔJ, how loose the bound is where ΔJ > 0; ``method`` "closed form" (exact
    KL and l_t) or "estimated" (sampled KL and free-energy l_t); ``independent_error`` whether the
    theorem's assumption holds that X̂_t's error is drawn afresh at every step (False for a filter,
    whose error depends on the past: the terms are computed, but the statement does not cover it).
    """

    log10_bound: torch.Tensor
    gamma: torch.Tensor
    gamma_t: torch.Tensor
    vacuous: torch.Tensor
    kl: torch.Tensor
    kl_se: torch.Tensor
    kl_ess: torch.Tensor
    rho_beta: torch.Tensor
    l: torch.Tensor
    delta_j: torch.Tensor
    log10_delta_j: torch.Tensor
    log10_slack: torch.Tensor
    statement: str
    method: str
    independent_error: bool = True


def theorem_bound(
    problem: Problem,
    policy,
    prior: MultivariateNormal,
    x0: MultivariateNormal,
    error: GaussianError,
    statement: str = "multi",
    l_quantile: float = 0.9,
    l: torch.Tensor | None = None,
    num_trials: int = 4096,
    generator: torch.Generator | None = None,
    offline: tuple[torch.Tensor, torch.Tensor] | None = None,
    num_samples: int = 256,
) -> BoundRecord:
    """Theorem 2 (``statement="multi"``) or Theorem 1 (``"single"``, horizon 1), in log space.

    LQR/LQBR on an LQ problem: closed forms (:func:`lipschitz`, :func:`trajectory_kl`, exact ΔJ).
    ``ImportanceSampling``/``SVMPC``, Theorem 2: estimates (:func:`free_energy_lipschitz`,
    :func:`sampled_trajectory_kl`, ``num_samples`` prior sequences each). ``error``: a
    ``GaussianError``, or a filter (ρ along its estimates, ΔJ exact for a ``KalmanFilter``, the
    theorem's independence assumption fails: ``independent_error``). ``offline`` = (states, inputs)
    reuses the offline closed loops, else ``num_trials`` are simulated. l_t is ``l`` (…, T) or the
    next float above the ``l_quantile`` quantile of l_t(U_t) (U_t(l) asks l_t(U_t) < l strictly).
    Theorem 1 keeps the per-state KL inside the expectation. Finite for β up to 1e12 and large ρ.
    """
    closed = isinstance(policy, LinearGaussianPolicy)
    _check_statement(problem, policy, error, statement, l_quantile, closed)
    beta = policy.beta if hasattr(policy, "beta") else torch.tensor(math.inf, dtype=policy.K.dtype)
    states, inputs = offline or offline_error_samples(problem, policy, x0, None, num_trials, generator)[:2]
    rho_t = estimation_samples(states, error, generator, inputs)[1]
    l_u, kl = _lipschitz_and_kl(problem, policy, prior, x0, states, inputs, num_samples, generator)
    batch = torch.broadcast_shapes(rho_t.shape[:-2], beta.shape, error.batch_shape)
    l_t = _levels(l_u, l, l_quantile).expand(batch + l_u.shape[-1:])
    rho_t, l_u = rho_t.expand(batch + rho_t.shape[-2:]), l_u.expand(batch + l_u.shape[-2:])
    b = beta.to(rho_t).expand(batch)
    finite, b_safe = (b > 0) & torch.isfinite(b), torch.where((b > 0) & torch.isfinite(b), b, 1.0)
    exponent = (2.0 * b_safe[..., None, None] * l_t[..., None, :] * rho_t).sum(-1)  # (…, N)
    kl_value, kl_se, kl_ess = (v.to(rho_t).expand(batch) for v in (kl.value, kl.se, kl.ess))
    # Theorem 2: log E[exp(Σ 2βl_tρ_t)] + KL − log β; Theorem 1 keeps the per-state KL inside.
    inside = exponent if statement == "multi" else exponent + _per_state_kl(policy, prior, states[..., 0, :])
    log_bound = torch.logsumexp(inside, -1) - math.log(exponent.shape[-1]) - torch.log(b_safe)
    log_bound = log_bound + kl_value if statement == "multi" else log_bound
    log10_bound = torch.where(finite, log_bound, torch.full_like(log_bound, math.inf)) / LN10
    gamma_t = gamma_terms(l_u, l_t, b, rho_t)
    delta, log10_delta = _exact_gap(problem, policy, x0, error, batch, closed)
    return BoundRecord(
        log10_bound, gamma_t.sum(-1), gamma_t, gamma_t.sum(-1) >= 1, kl_value, kl_se, kl_ess, exponent.mean(-1), l_t,
        delta, log10_delta, log10_bound - log10_delta, statement, "closed form" if closed else "estimated",
        isinstance(error, GaussianError),
    )  # fmt: skip


def _lipschitz_and_kl(problem, policy, prior, x0, states, inputs, num_samples, generator):
    """l_t(U_t) (…, N, T) along the offline closed loops and the trajectory KL: closed forms for an
    LQ policy, else the free-energy and importance-sampling estimates."""
    if isinstance(policy, LinearGaussianPolicy):
        l_u = lipschitz(problem, policy, inputs.movedim(-3, 0)).movedim(0, -2)
        return l_u, trajectory_kl(problem, policy, prior, x0)
    b = policy.beta.to(states)[..., None]  # (…, 1): the trials dim of the states
    l_u = free_energy_lipschitz(problem, prior, b, states, inputs, num_samples, generator)
    return l_u, sampled_trajectory_kl(problem, policy, prior, x0, states.shape[-3], num_samples, generator)


def _exact_gap(problem, policy, x0, error, batch, closed: bool) -> tuple[torch.Tensor, torch.Tensor]:
    """ΔJ = J(π; error) − J(π), exact, expanded to ``batch``, and its log10 (−∞ where ΔJ ≤ 0); NaN
    where no closed form exists (a sampling controller, or a filter other than the Kalman filter)."""
    if not (closed and isinstance(error, (GaussianError, KalmanFilter))):
        nan = torch.full(batch, math.nan, dtype=x0.mean.dtype, device=x0.mean.device)
        return nan, nan
    delta = (expected_cost(problem, policy, x0, error) - expected_cost(problem, policy, x0)).expand(batch)
    tiny = torch.finfo(delta.dtype).tiny
    return delta, torch.where(delta > 0, delta.clamp_min(tiny).log10(), torch.full_like(delta, -math.inf))


def _check_statement(problem: Problem, policy, error, statement: str, l_quantile: float, closed: bool) -> None:
    if not closed and getattr(policy, "beta", None) is None:
        raise TypeError(f"policy: expected an LQ policy or a Gibbs sampler with beta, got {type(policy).__name__}")
    if statement not in ("multi", "single"):
        raise ValueError(f"statement: expected 'multi' or 'single', got {statement!r}")
    if statement == "single" and problem.horizon != 1:
        raise ValueError(
            f"problem: Theorem 1 ('single') is a single-step statement; expected horizon 1, got {problem.horizon}"
        )
    if not (0 < l_quantile <= 1):
        raise ValueError(f"l_quantile: expected a number in (0, 1], got {l_quantile!r}")
    if not (isinstance(error, GaussianError) or callable(getattr(error, "step", None))):
        raise TypeError(f"error: expected a GaussianError or a filter (start/step), got {type(error).__name__}")
    if closed:
        problem.require_linear_quadratic("theorem_bound")
    elif statement == "single":
        raise ValueError("statement: a sampling controller's bound is estimated for Theorem 2 ('multi') only")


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


#: Fewer trials than this give no certificate (NaN): the bootstrap-t is unstable on a handful.
MIN_CERTIFICATE_TRIALS = 20


def mean_upper_bound(
    samples: torch.Tensor,
    level: float = 0.95,
    resamples: int = 1000,
    generator: torch.Generator | None = None,
    max_elements: int = 1 << 24,
) -> torch.Tensor:
    """A one-sided ``level`` upper confidence bound on the mean of i.i.d. samples (…, N), shape (…),
    by the studentised (bootstrap-t) bootstrap: mean − q·s/√N with q the (1 − level) quantile of
    t* = (mean* − mean)/(s*/√N) over ``resamples`` resamples. Its assumption: the trials are i.i.d.
    and N is large enough for the bootstrap's second-order accuracy (skewed closed-loop costs: a
    few hundred trials; tested for coverage on LQ problems); below ``MIN_CERTIFICATE_TRIALS`` it
    is NaN. Every row uses the same resamples of the trial indices (common random numbers), so
    equal samples get equal bounds; zero-variance samples give their mean, and a resample without
    spread counts as t* = ±10⁶ (conservative). Rows go in chunks of at most ``max_elements``."""
    N = samples.shape[-1]
    flat = samples.reshape(-1, N)
    if N < MIN_CERTIFICATE_TRIALS:
        return torch.full(samples.shape[:-1], math.nan, dtype=samples.dtype, device=samples.device)
    mean, se = flat.mean(-1), flat.std(-1) / math.sqrt(N)
    idx = torch.randint(N, (resamples, N), generator=generator, device=samples.device)
    q = []
    for part in flat.split(max(1, max_elements // (resamples * N))):
        boot = part[:, idx]  # (rows, resamples, N)
        t = (boot.mean(-1) - part.mean(-1, keepdim=True)) / (boot.std(-1) / math.sqrt(N))
        q.append(torch.quantile(torch.nan_to_num(t, nan=0.0, posinf=1e6, neginf=-1e6), 1.0 - level, dim=-1))
    return (mean - torch.cat(q) * se).reshape(samples.shape[:-1])
