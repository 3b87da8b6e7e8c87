"""The bound of the paper's theorems from its terms, in log space (:func:`theorem_bound`)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch.distributions import MultivariateNormal

from torchbr.analytic import expected_cost
from torchbr.bounds.sampled import (
    estimation_samples,
    free_energy_lipschitz,
    offline_error_samples,
    sampled_trajectory_kl,
)
from torchbr.bounds.terms import Estimate, gamma_terms, lipschitz, trajectory_kl
from torchbr.distributions import gaussian_kl
from torchbr.problem import Problem
from torchbr.protocols import (
    AdditiveGaussian,
    Estimator,
    LinearGaussian,
    is_additive_gaussian,
    is_gibbs_sampler,
    is_linear_filter,
    is_linear_gaussian,
)

LN10 = math.log(10.0)


@dataclass
class BoundRecord:
    """Every term of the bound, batched over (β, σ²).

    ``log10_bound`` log10 of (1/β)E[exp(Σ 2βl_tρ_t + KL)] (+inf at β = 0 or ∞); ``gamma`` γ and
    ``gamma_t`` (…, T); ``vacuous`` where γ ≥ 1 (the statement then holds with probability 0);
    ``kl`` E[KL(T^β ‖ T̄)], ``kl_se`` its standard error (0 in closed form) and ``kl_ess`` the
    importance sampler's mean effective sample size (∞ in closed form; near 1 the KL is only a
    lower bound, log K); ``rho_beta`` E[Σ_t 2βl_tρ_t]; ``l`` the l_t used (…, T); ``delta_j`` the
    true gap J_on − J_off (exact for LQ policies, NaN where no closed form exists) and
    ``log10_delta_j``; ``log10_slack`` = log10_bound − log10 ΔJ, how loose the bound is where
    ΔJ > 0; ``method`` "closed form" (exact KL and l_t) or "estimated" (sampled KL and free-energy
    l_t); ``independent_error`` whether the theorem's assumption holds that X̂_t's error is drawn
    afresh at every step (False for a filter, whose error depends on the past: the terms are
    computed, but the statement does not cover it).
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


@dataclass
class _Inputs:
    """What the bound's terms are computed from.

    The problem and policy, the prior and x₀ law, the error, and the offline closed loops (states
    (…, N, T+1, n), inputs (…, N, T, m)).
    """

    problem: Problem
    policy: object
    prior: MultivariateNormal
    x0: MultivariateNormal
    error: AdditiveGaussian | Estimator
    states: torch.Tensor
    inputs: torch.Tensor

    @property
    def beta(self) -> torch.Tensor:
        """The policy's β batch (∞ for an LQ policy without one, LQR)."""
        policy = self.policy
        return policy.beta if hasattr(policy, "beta") else torch.tensor(math.inf, dtype=policy.K.dtype)

    @property
    def closed(self) -> bool:
        """Whether the closed forms serve: a linear-Gaussian policy (on an LQ problem, checked)."""
        return is_linear_gaussian(self.policy)


def theorem_bound(
    problem: Problem,
    policy,
    prior: MultivariateNormal,
    x0: MultivariateNormal,
    error: AdditiveGaussian | Estimator,
    *,
    statement: str = "multi",
    l_quantile: float = 0.9,
    l: torch.Tensor | None = None,
    num_trials: int = 4096,
    generator: torch.Generator | None = None,
    offline: tuple[torch.Tensor, torch.Tensor] | None = None,
    num_samples: int = 256,
) -> BoundRecord:
    """Theorem 2 (``statement="multi"``) or Theorem 1 (``"single"``, horizon 1), in log space.

    LQR/LQBR on an LQ problem: closed forms (:func:`~torchbr.bounds.lipschitz`,
    :func:`~torchbr.bounds.trajectory_kl`, exact ΔJ). ``ImportanceSampling``/``SVMPC``, Theorem 2:
    estimates (:func:`~torchbr.bounds.free_energy_lipschitz`,
    :func:`~torchbr.bounds.sampled_trajectory_kl`). Theorem 1 keeps the per-state KL inside the
    expectation. Finite for β up to 1e12 and large ρ.

    Args:
        problem: the problem the policy controls (LQ for the closed forms).
        policy: an LQ policy (LQR, LQBR, any linear-Gaussian policy) or a Gibbs sampler (β batch).
        prior: the per-step input prior N(μ_t, Σ_t), batch (T,).
        x0: the initial-state law N(m₀, S₀).
        error: a ``GaussianError`` (additive, independent per step) or a filter; with a filter ρ is
            taken along its estimates, ΔJ is exact for a ``KalmanFilter``, and the theorem's
            independence assumption fails (``independent_error`` False).
        statement: ``"multi"`` (Theorem 2) or ``"single"`` (Theorem 1, horizon 1, LQ policies).
        l_quantile: l_t is the next float above this quantile of l_t(U_t) over the trials (U_t(l)
            asks l_t(U_t) < l strictly), unless ``l`` is given.
        l: the levels l_t (…, T) themselves.
        num_trials: offline closed loops simulated when ``offline`` is not given.
        generator: seeds every draw.
        offline: (states (…, N, T+1, n), inputs (…, N, T, m)) of offline closed loops to reuse.
        num_samples: prior sequences per estimate of a sampling controller's terms.

    Returns:
        A :class:`BoundRecord` batched over the policy's β and the error's σ².

    Raises:
        TypeError: the policy is neither linear-Gaussian nor a Gibbs sampler, the error is
            neither additive Gaussian nor a filter, or an LQ policy is on a problem that is not
            linear-quadratic.
        ValueError: an unknown ``statement``, ``l_quantile`` outside (0, 1], a single-step
            statement on a longer horizon or for a sampling controller, or an LQ policy on a
            problem with input bounds.
    """
    _check_statement(problem, policy, error, statement, l_quantile)
    if offline is None:
        loops = offline_error_samples(problem, policy, x0, None, num_trials=num_trials, generator=generator)
        offline = loops[:2]
    given = _Inputs(problem, policy, prior, x0, error, *offline)
    rho_t, l_u, l_t, kl = _aligned_terms(
        given, l=l, l_quantile=l_quantile, num_samples=num_samples, generator=generator
    )
    b = given.beta.to(rho_t).expand(rho_t.shape[:-2])
    b_safe = torch.where((b > 0) & torch.isfinite(b), b, 1.0)
    exponent = (2.0 * b_safe[..., None, None] * l_t[..., None, :] * rho_t).sum(-1)  # (…, N)
    kl_value, kl_se, kl_ess = (v.to(rho_t).expand(b.shape) for v in (kl.value, kl.se, kl.ess))
    log10_bound = _log10_bound(given, exponent=exponent, kl=kl_value, beta=b, single=statement == "single")
    gamma_t = gamma_terms(l_u, l_t, b, rho_t)
    delta, log10_delta = _exact_gap(given, b.shape)
    return BoundRecord(
        log10_bound=log10_bound,
        gamma=gamma_t.sum(-1),
        gamma_t=gamma_t,
        vacuous=gamma_t.sum(-1) >= 1,
        kl=kl_value,
        kl_se=kl_se,
        kl_ess=kl_ess,
        rho_beta=exponent.mean(-1),
        l=l_t,
        delta_j=delta,
        log10_delta_j=log10_delta,
        log10_slack=log10_bound - log10_delta,
        statement=statement,
        method="closed form" if given.closed else "estimated",
        independent_error=is_additive_gaussian(error),
    )


def _log10_bound(given: _Inputs, *, exponent, kl, beta, single: bool) -> torch.Tensor:
    """log10 of the bound of Theorem 2 or Theorem 1 from the exponents (…, N); +inf at β = 0 or ∞.

    Theorem 2: (1/β)E[exp(Σ 2βl_tρ_t)]·exp(KL); Theorem 1: (1/β)E[exp(Σ 2βl_tρ_t + KL_x)], the
    per-state KL inside.

    Returns:
        log10 of the bound, shape (…).
    """
    finite = (beta > 0) & torch.isfinite(beta)
    inside = exponent + _per_state_kl(given.policy, given.prior, given.states[..., 0, :]) if single else exponent
    log_bound = torch.logsumexp(inside, -1) - math.log(exponent.shape[-1]) - torch.log(torch.where(finite, beta, 1.0))
    log_bound = log_bound if single else log_bound + kl
    return torch.where(finite, log_bound, torch.full_like(log_bound, math.inf)) / LN10


def _aligned_terms(given: _Inputs, *, l, l_quantile: float, num_samples: int, generator):
    """ρ_t (…, N, T), l_t(U_t) (…, N, T), the levels l_t (…, T) and the KL estimate, over one batch.

    The batch is the broadcast of the policy's β, the error's σ² and the loops' leading dims.

    Returns:
        (ρ_t, l_t(U_t), l_t, the KL :class:`Estimate`).
    """
    rho_t = estimation_samples(given.states, given.error, generator, given.inputs, keep_estimates=False)[1]
    l_u, kl = _lipschitz_and_kl(given, num_samples=num_samples, generator=generator)
    batch = torch.broadcast_shapes(rho_t.shape[:-2], given.beta.shape, given.error.batch_shape)
    l_t = _levels(l_u, l, l_quantile).expand(batch + l_u.shape[-1:])
    return rho_t.expand(batch + rho_t.shape[-2:]), l_u.expand(batch + l_u.shape[-2:]), l_t, kl


def _levels(l_u: torch.Tensor, l, l_quantile: float) -> torch.Tensor:
    """l_t (…, T): ``l`` broadcast, or the next float above the ``l_quantile`` quantile of l_t(U_t).

    The quantile of l_t(U_t) (…, N, T) is over the samples, since U_t(l) needs l_t(U_t) < l
    strictly.

    Returns:
        l_t, shape (…, T).
    """
    if l is not None:
        return torch.as_tensor(l, dtype=l_u.dtype, device=l_u.device).expand(l_u.shape[:-2] + l_u.shape[-1:])
    q = torch.quantile(l_u, l_quantile, dim=-2)
    return torch.nextafter(q, torch.full_like(q, math.inf))


def _lipschitz_and_kl(given: _Inputs, *, num_samples: int, generator) -> tuple[torch.Tensor, Estimate]:
    """l_t(U_t) (…, N, T) along the offline closed loops and the trajectory KL.

    Closed forms for an LQ policy, else the free-energy and importance-sampling estimates.

    Returns:
        (l_t(U_t), the KL :class:`Estimate`).
    """
    problem, policy, prior = given.problem, given.policy, given.prior
    if given.closed:
        l_u = lipschitz(problem, policy, given.inputs.movedim(-3, 0)).movedim(0, -2)
        return l_u, trajectory_kl(problem, policy, prior, given.x0)
    b = policy.beta.to(given.states)[..., None]  # (…, 1): the trials dim of the states
    l_u = free_energy_lipschitz(
        problem, prior, b, given.states, given.inputs, num_samples=num_samples, generator=generator
    )
    num_states = given.states.shape[-3]
    kl = sampled_trajectory_kl(
        problem, policy, prior, given.x0, num_states=num_states, num_samples=num_samples, generator=generator
    )
    return l_u, kl


def _exact_gap(given: _Inputs, batch: torch.Size) -> tuple[torch.Tensor, torch.Tensor]:
    """ΔJ = J(π; error) − J(π), exact, expanded to ``batch``, and its log10 (−∞ where ΔJ ≤ 0).

    NaN where no closed form exists (a sampling controller, or a filter other than a Kalman filter).

    Returns:
        (ΔJ, log10 ΔJ), each of shape ``batch``.
    """
    problem, policy, x0, error = given.problem, given.policy, given.x0, given.error
    if not (given.closed and (is_additive_gaussian(error) or is_linear_filter(error))):
        nan = torch.full(batch, math.nan, dtype=x0.mean.dtype, device=x0.mean.device)
        return nan, nan
    delta = (expected_cost(problem, policy, x0, error) - expected_cost(problem, policy, x0)).expand(batch)
    tiny = torch.finfo(delta.dtype).tiny
    return delta, torch.where(delta > 0, delta.clamp_min(tiny).log10(), torch.full_like(delta, -math.inf))


def _check_statement(problem: Problem, policy, error, statement: str, l_quantile: float) -> None:
    closed = is_linear_gaussian(policy)
    if not (closed or is_gibbs_sampler(policy)):
        raise TypeError(f"policy: expected an LQ policy or a Gibbs sampler with beta, got {type(policy).__name__}")
    if statement not in ("multi", "single"):
        raise ValueError(f"statement: expected 'multi' or 'single', got {statement!r}")
    if statement == "single" and problem.horizon != 1:
        raise ValueError(
            f"problem: Theorem 1 ('single') is a single-step statement; expected horizon 1, got {problem.horizon}"
        )
    if not (0 < l_quantile <= 1):
        raise ValueError(f"l_quantile: expected a number in (0, 1], got {l_quantile!r}")
    if not (is_additive_gaussian(error) or callable(getattr(error, "step", None))):
        raise TypeError(f"error: expected a GaussianError or a filter (start/step), got {type(error).__name__}")
    if closed:
        problem.require_linear_quadratic("theorem_bound")
    elif statement == "single":
        raise ValueError("statement: a sampling controller's bound is estimated for Theorem 2 ('multi') only")


def _per_state_kl(policy: LinearGaussian, prior: MultivariateNormal, x: torch.Tensor) -> torch.Tensor:
    """KL(N(K_0x + η̄_0, Σ_0) ‖ p_0) at states x (…, N, n), shape (…, N); inf where Σ_0 is singular.

    Returns:
        The KL per state, shape (…, N).
    """
    mean = (policy.K[..., None, 0, :, :] @ x[..., None])[..., 0] + policy.eta_mean[..., None, 0, :]
    prior_tril = torch.linalg.cholesky(prior.covariance_matrix[0].to(x))
    return gaussian_kl(mean, policy.eta_scale_tril[..., None, 0, :, :], prior.mean[0].to(x), prior_tril)
