"""Exact expected costs and KL divergences of linear-Gaussian policies on LQ problems."""

from __future__ import annotations

import torch
from torch.distributions import MultivariateNormal

from torchbr.checks import broadcast_batch
from torchbr.distributions import gaussian_kl
from torchbr.estimation import GaussianError
from torchbr.policies.linear_gaussian import LinearGaussianPolicy, Moments
from torchbr.problem import Problem


def _check(problem: Problem, policy, x0, who: str) -> None:
    problem.require_linear_quadratic(who)
    if not isinstance(policy, LinearGaussianPolicy):
        raise TypeError(f"policy: {who} needs a linear-Gaussian policy (LQR, LQBR), got {type(policy).__name__}")
    if policy.horizon != problem.horizon:
        raise ValueError(f"policy: expected horizon {problem.horizon}, got {policy.horizon}")
    if not isinstance(x0, MultivariateNormal):
        raise TypeError(f"x0: expected a torch.distributions.MultivariateNormal, got {type(x0).__name__}")
    if tuple(x0.event_shape) != (problem.state_dim,):
        raise ValueError(f"x0: expected event shape ({problem.state_dim},), got {tuple(x0.event_shape)}")


def _gaussian(error) -> GaussianError:
    if not isinstance(error, GaussianError):
        raise TypeError(
            f"error: the exact analytics need a GaussianError (x̂ = x + N(0, Σ_e)), got "
            f"{type(error).__name__}; simulate() takes any error model"
        )
    return error


def closed_loop_moments(
    problem: Problem, policy: LinearGaussianPolicy, x0: MultivariateNormal, error: GaussianError | None = None
) -> Moments:
    """State and input moments of the closed loop in which the policy sees x̂ = x + e.

    Batch dims broadcast the policy's, the error's and x₀'s batch shapes (right-aligned): β of
    shape (B, 1) and σ² of shape (S,) give (B, S).
    """
    _check(problem, policy, x0, "closed_loop_moments")
    dtype = policy.K.dtype
    A, B = problem.dynamics.A.to(dtype), problem.dynamics.B.to(dtype)
    if error is not None:
        broadcast_batch(policy=policy.batch_shape, error=_gaussian(error).batch_shape)
    error_cov = None if error is None else error.cov.to(dtype)
    return policy.moments(A, B, x0.mean.to(dtype), x0.covariance_matrix.to(dtype), error_cov)


def moments_cost(problem: Problem, moments: Moments) -> torch.Tensor:
    """E[Σ_t c_t + c_T] from closed-loop moments: ½(m−x_r)ᵀQ(m−x_r) + ½tr(QC) per term."""
    cost = problem.cost
    dtype = moments.state_mean.dtype
    Q, R, Qf = cost.Q.to(dtype), cost.R.to(dtype), cost.Qf.to(dtype)

    def quad(mean, cov, ref, W):
        dev = mean - ref.to(dtype)
        return 0.5 * ((dev @ W) * dev).sum(-1) + 0.5 * (W * cov).sum((-1, -2))

    stage = (
        quad(moments.state_mean[..., :-1, :], moments.state_cov[..., :-1, :, :], cost.x_ref, Q)
        + quad(moments.input_mean, moments.input_cov, cost.u_ref, R)
    ).sum(-1)
    return stage + quad(moments.state_mean[..., -1, :], moments.state_cov[..., -1, :, :], cost.x_ref, Qf)


def error_cost_weight(problem: Problem, policy: LinearGaussianPolicy) -> torch.Tensor:
    """G (policy batch, n, n) with J_on = J_off + tr(G Σ_e) for every error covariance Σ_e.

    The closed loop's covariances are affine in Σ_e and its means do not depend on it, so the
    expected cost is affine in Σ_e. By the adjoint of the covariance recursion,
    G = Σ_t K_tᵀ(½R + BᵀV_{t+1}B)K_t with V_T = ½Q_f, V_t = ½Q + ½K_tᵀRK_t + Φ_tᵀV_{t+1}Φ_t,
    Φ_t = A + BK_t: one backward pass per β serves a whole σ² grid.
    """
    problem.require_linear_quadratic("error_cost_weight")
    dtype = policy.K.dtype
    A, B = problem.dynamics.A.to(dtype), problem.dynamics.B.to(dtype)
    Q, R, Qf = (0.5 * w.to(dtype) for w in (problem.cost.Q, problem.cost.R, problem.cost.Qf))
    V, G = Qf, torch.zeros((), dtype=dtype, device=policy.K.device)
    for t in reversed(range(policy.horizon)):
        K = policy.K[..., t, :, :]
        KRK = K.mT @ R @ K
        BK = B @ K
        G = G + KRK + BK.mT @ V @ BK
        Phi = A + BK
        V = Q + KRK + Phi.mT @ V @ Phi
    return G


def expected_cost(
    problem: Problem, policy: LinearGaussianPolicy, x0: MultivariateNormal, error: GaussianError | None = None
) -> torch.Tensor:
    """Exact E[Σ_t c_t(x_t, u_t) + c_T(x_T)] when the policy acts on x̂ = x + e.

    Without ``error`` this is the offline cost J_off, from the closed loop's moments; with it the
    online cost J_on = J_off + tr(G Σ_e) (:func:`error_cost_weight`), so a σ² grid costs one
    trace per point. Shape: the broadcast of the policy's, the error's and x₀'s batch shapes.
    """
    offline = moments_cost(problem, closed_loop_moments(problem, policy, x0))
    if error is None:
        return offline
    G = error_cost_weight(problem, policy)
    broadcast_batch(policy=policy.batch_shape, error=_gaussian(error).batch_shape)
    Sigma = error.cov.to(G.dtype)
    return offline + (G * Sigma).sum((-1, -2))


def expected_kl(
    problem: Problem,
    policy: LinearGaussianPolicy,
    prior: MultivariateNormal,
    x0: MultivariateNormal,
    error: GaussianError | None = None,
) -> torch.Tensor:
    """Σ_t E[KL(N(K_t x̂_t + η̄_t, Σ_t) ‖ p_t)], the trajectory KL to the prior's trajectory.

    The expectation is over the closed loop's x̂_t (x_t itself without ``error``); per step it is
    the Gaussian KL at the mean plus ½tr(S_t⁻¹K_t Cov[x̂_t] K_tᵀ). Infinite where Σ_t is singular
    (β = ∞). Shape as in :func:`expected_cost`.
    """
    mom = closed_loop_moments(problem, policy, x0, error)
    dtype = policy.K.dtype
    mean_at_mean = (policy.K @ mom.state_mean[..., :-1, :, None])[..., 0] + policy.eta_mean
    spread = policy.K @ mom.estimate_cov @ policy.K.mT
    prior_tril = torch.linalg.cholesky(prior.covariance_matrix.to(dtype))
    kl = gaussian_kl(mean_at_mean, policy.eta_scale_tril, prior.mean.to(dtype), prior_tril, extra_cov_p=spread)
    return kl.sum(-1)
