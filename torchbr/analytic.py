"""Exact expected costs and KL divergences of linear-Gaussian policies on LQ problems."""

from __future__ import annotations

import torch
from torch.distributions import MultivariateNormal

from torchbr.checks import as_covariance, broadcast_batch
from torchbr.distributions import gaussian_kl, symmetrize
from torchbr.estimation import check_state_dim
from torchbr.policies.linear_gaussian import Moments
from torchbr.problem import Problem
from torchbr.protocols import (
    AdditiveGaussian,
    LinearFilter,
    LinearGaussian,
    is_additive_gaussian,
    is_linear_filter,
    is_linear_gaussian,
)


def _check(problem: Problem, policy, x0, who: str) -> None:
    problem.require_linear_quadratic(who)
    if not is_linear_gaussian(policy):
        raise TypeError(
            f"policy: {who} needs a linear-Gaussian policy (LQR, LQBR; torchbr.protocols.LinearGaussian), got "
            f"{type(policy).__name__}"
        )
    if policy.horizon != problem.horizon:
        raise ValueError(f"policy: expected horizon {problem.horizon}, got {policy.horizon}")
    if not isinstance(x0, MultivariateNormal):
        raise TypeError(f"x0: expected a torch.distributions.MultivariateNormal, got {type(x0).__name__}")
    if tuple(x0.event_shape) != (problem.state_dim,):
        raise ValueError(f"x0: expected event shape ({problem.state_dim},), got {tuple(x0.event_shape)}")


def _gaussian(error) -> AdditiveGaussian:
    if not is_additive_gaussian(error):
        raise TypeError(
            f"error: the exact analytics need a GaussianError (x̂ = x + N(0, Σ_e)) or a KalmanFilter, got "
            f"{type(error).__name__}; simulate() takes any error model"
        )
    return error


def _process_cov(process_noise, n: int, dtype) -> torch.Tensor | None:
    return None if process_noise is None else as_covariance(process_noise, "process_noise", n, dtype)


def closed_loop_moments(
    problem: Problem,
    policy: LinearGaussian,
    x0: MultivariateNormal,
    error: AdditiveGaussian | LinearFilter | None = None,
    process_noise=None,
) -> Moments:
    """State and input moments of the closed loop in which the policy sees x̂ = x + e or a filter's mean.

    The estimate is x̂ = x + e, or the mean of a Kalman filter (:func:`filtered_moments`); the plant
    has process noise W (n, n) or none. Batch dims broadcast the policy's, the error's and x₀'s batch
    shapes (right-aligned): β of shape (B, 1) and σ² of shape (S,) give (B, S).

    Args:
        problem: an unbounded linear-quadratic problem (A (n, n), B (n, m) and a quadratic cost).
        policy: a linear-Gaussian policy (LQR, LQBR; :class:`~torchbr.protocols.LinearGaussian`) of
            the problem's horizon T.
        x0: the initial-state law, a ``MultivariateNormal`` of event shape (n,).
        error: None (the policy sees x), a ``GaussianError`` (x̂ = x + e, e ~ N(0, Σ_e)) or a
            ``KalmanFilter`` (then :func:`filtered_moments`).
        process_noise: W (n, n) or (..., n, n), positive semi-definite, of the plant's
            w_t ~ N(0, W); None: none.

    Returns:
        :class:`~torchbr.policies.linear_gaussian.Moments`: ``state_mean`` (..., T+1, n),
        ``state_cov`` (..., T+1, n, n), ``input_mean`` (..., T, m), ``input_cov`` (..., T, m, m) and
        ``estimate_cov`` (..., T, n, n), (...) the broadcast batch.

    Raises:
        TypeError: the problem is not linear-quadratic, the policy not linear-Gaussian, ``x0`` not a
            ``MultivariateNormal``, or ``error`` neither a ``GaussianError`` nor a Kalman filter.
        ValueError: the problem has input bounds, the policy another horizon, ``x0`` another event
            shape, the batch shapes do not broadcast, or ``process_noise`` is not a positive
            semi-definite (..., n, n) matrix.
    """
    if is_linear_filter(error):
        return filtered_moments(problem, policy, x0, error, process_noise)
    _check(problem, policy, x0, "closed_loop_moments")
    dtype = policy.K.dtype
    A, B = problem.dynamics.A.to(dtype), problem.dynamics.B.to(dtype)
    if error is not None:
        broadcast_batch(policy=policy.batch_shape, error=_gaussian(error).batch_shape)
    error_cov = None if error is None else error.cov.to(dtype)
    W = _process_cov(process_noise, problem.state_dim, dtype)
    return policy.moments(A, B, x0.mean.to(dtype), x0.covariance_matrix.to(dtype), error_cov, W)


def filtered_moments(
    problem: Problem, policy: LinearGaussian, x0: MultivariateNormal, kf: LinearFilter, process_noise=None
) -> Moments:
    """Exact moments when the policy acts on a Kalman filter's estimate x̂_t = E[x_t | y_0 … y_t].

    The loop is linear-Gaussian in z = (x, x̂). The plant is x' = Ax + Bu + w (the problem's A, B;
    w ~ N(0, ``process_noise``)); the filter predicts with its own model Â, B̂ and gains L_t
    (:meth:`KalmanFilter.gains`, from its V and W): with u = Kx̂ + η,
    x̂_{t+1} = LCAx + ((I − LC)(Â + B̂K) + LCBK)x̂ + ((I − LC)B̂ + LCB)η + LCw + Lv and
    x̂_0 = (I − L_0C)m_0 + L_0C x_0 + L_0v_0, so z's mean and covariance propagate exactly (with
    Â = A, B̂ = B: x̂' = LCAx + (A + BK − LCA)x̂ + Bη + LCw + Lv). x₀ is the true initial
    distribution (the filter's prior may differ). ``estimate_cov`` holds Cov[x̂_t].
    Differentiable in β (through the policy) and in the filter's V and W.

    Args:
        problem: an unbounded linear-quadratic problem: the plant's A (n, n), B (n, m) and the cost.
        policy: a linear-Gaussian policy (LQR, LQBR) of the problem's horizon T.
        x0: the true initial-state law, a ``MultivariateNormal`` of event shape (n,).
        kf: a Kalman filter (:class:`~torchbr.protocols.LinearFilter`: its model A, B, C (p, n),
            V (..., p, p), its prior's mean m_0 and its gains).
        process_noise: W (n, n) or (..., n, n), positive semi-definite, of the plant's
            w_t ~ N(0, W); None: none.

    Returns:
        :class:`~torchbr.policies.linear_gaussian.Moments` as in :func:`closed_loop_moments`, with
        ``estimate_cov`` (..., T, n, n) = Cov[x̂_t].

    Raises:
        TypeError: the problem is not linear-quadratic, the policy not linear-Gaussian, or ``x0`` not
            a ``MultivariateNormal``.
        ValueError: the problem has input bounds, the policy another horizon, ``x0`` another event
            shape, the policy's and the filter's batch shapes do not broadcast, or ``process_noise``
            is not a positive semi-definite (..., n, n) matrix.
    """
    _check(problem, policy, x0, "filtered_moments")
    broadcast_batch(policy=policy.batch_shape, error=kf.batch_shape)
    dtype, n, T = policy.K.dtype, problem.state_dim, problem.horizon
    A, B = problem.dynamics.A.to(dtype), problem.dynamics.B.to(dtype)
    A_f, B_f, C, V = kf.A.to(dtype), kf.B.to(dtype), kf.C.to(dtype), kf.V.to(dtype)
    L = kf.gains(T + 1, dtype)[0]
    W = _process_cov(process_noise, n, dtype)
    W = torch.zeros(n, n, dtype=dtype, device=A.device) if W is None else W
    eye = torch.eye(n, dtype=dtype, device=A.device)
    mu, S0, m0 = x0.mean.to(dtype), x0.covariance_matrix.to(dtype), kf.m0.to(dtype)
    LC = L[0] @ C
    mean = torch.cat(torch.broadcast_tensors(mu, m0 + (LC @ (mu - m0)[..., None])[..., 0]), -1)
    cov = _blocks(S0, S0 @ LC.mT, LC @ S0, LC @ S0 @ LC.mT + L[0] @ V @ L[0].mT)
    means, covs, u_means, u_covs, e_covs = [mean], [cov], [], [], []
    for t in range(T):
        K, eta, S_eta = policy.K[..., t, :, :], policy.eta_mean[..., t, :], policy.eta_cov[..., t, :, :]
        h_mean, h_cov = mean[..., n:], cov[..., n:, n:]
        u_means.append((K @ h_mean[..., None])[..., 0] + eta)
        u_covs.append(symmetrize(K @ h_cov @ K.mT + S_eta))
        e_covs.append(h_cov)
        LC = L[t + 1] @ C
        F = _blocks(A, B @ K, LC @ A, (eye - LC) @ (A_f + B_f @ K) + LC @ B @ K)
        G_eta, G_w = _stack_rows(B, (eye - LC) @ B_f + LC @ B), _stack_rows(eye, LC)
        G_v = _stack_rows(torch.zeros_like(L[t + 1]), L[t + 1])
        mean = (F @ mean[..., None])[..., 0] + (G_eta @ eta[..., None])[..., 0]
        cov = symmetrize(F @ cov @ F.mT + G_eta @ S_eta @ G_eta.mT + G_w @ W @ G_w.mT + G_v @ V @ G_v.mT)
        means.append(mean)
        covs.append(cov)
    state_means = [m[..., :n] for m in means]
    state_covs = [c[..., :n, :n] for c in covs]
    return Moments.from_steps(state_means, state_covs, u_means, u_covs, e_covs)


def _stack_rows(top: torch.Tensor, bottom: torch.Tensor) -> torch.Tensor:
    """[top; bottom] along the rows, broadcasting the blocks' batch dims.

    Returns:
        The stacked matrix (*batch, k_top + k_bottom, j).
    """
    batch = torch.broadcast_shapes(top.shape[:-2], bottom.shape[:-2])
    return torch.cat((top.expand(batch + top.shape[-2:]), bottom.expand(batch + bottom.shape[-2:])), -2)


def _blocks(a, b, c, d) -> torch.Tensor:
    """The block matrix [[a, b], [c, d]], broadcasting the blocks' batch dims.

    Returns:
        The block matrix, shape (*batch, rows of a + rows of c, columns of a + columns of b).
    """
    batch = torch.broadcast_shapes(*(m.shape[:-2] for m in (a, b, c, d)))
    a, b, c, d = (m.expand(batch + m.shape[-2:]) for m in (a, b, c, d))
    return torch.cat((torch.cat((a, b), -1), torch.cat((c, d), -1)), -2)


def moments_cost(problem: Problem, moments: Moments) -> torch.Tensor:
    """E[Σ_t c_t + c_T] from closed-loop moments: ½(m−x_r)ᵀQ(m−x_r) + ½tr(QC) per term.

    Args:
        problem: a problem with a quadratic cost (Q, R, Qf, x_ref, u_ref).
        moments: the closed loop's :class:`~torchbr.policies.linear_gaussian.Moments`: state means
            (..., T+1, n) and covariances (..., T+1, n, n), input means (..., T, m) and covariances
            (..., T, m, m).

    Returns:
        The expected total cost, shape (...).
    """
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


def error_cost_weight(problem: Problem, policy: LinearGaussian) -> torch.Tensor:
    """G (policy batch, n, n) with J_on = J_off + tr(G Σ_e) for every error covariance Σ_e.

    The closed loop's covariances are affine in Σ_e and its means do not depend on it, so the
    expected cost is affine in Σ_e. By the adjoint of the covariance recursion,
    G = Σ_t K_tᵀ(½R + BᵀV_{t+1}B)K_t with V_T = ½Q_f, V_t = ½Q + ½K_tᵀRK_t + Φ_tᵀV_{t+1}Φ_t,
    Φ_t = A + BK_t: one backward pass per β serves a whole σ² grid.

    Args:
        problem: an unbounded linear-quadratic problem.
        policy: a linear-Gaussian policy with gains K (..., T, m, n).

    Returns:
        G, shape (*policy.batch_shape, n, n).

    Raises:
        TypeError: the problem is not linear-quadratic.
        ValueError: the problem has input bounds.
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
    problem: Problem,
    policy: LinearGaussian,
    x0: MultivariateNormal,
    error: AdditiveGaussian | LinearFilter | None = None,
    process_noise=None,
) -> torch.Tensor:
    """Exact E[Σ_t c_t(x_t, u_t) + c_T(x_T)] when the policy acts on x̂ = x + e or a Kalman filter's estimate.

    The plant may have process noise W (n, n). Without ``error`` this is the offline cost J_off, from
    the closed loop's moments; with a ``GaussianError`` the online cost J_on = J_off + tr(G Σ_e)
    (:func:`error_cost_weight`), so a σ² grid costs one trace per point; with a ``KalmanFilter`` the
    moments of the loop in (x, x̂) (:func:`filtered_moments`).

    Args:
        problem: an unbounded linear-quadratic problem.
        policy: a linear-Gaussian policy (LQR, LQBR) of the problem's horizon T.
        x0: the initial-state law, a ``MultivariateNormal`` of event shape (n,).
        error: None (the offline cost), a ``GaussianError`` (the online cost over its σ² grid) or a
            ``KalmanFilter``.
        process_noise: W (n, n) or (..., n, n), positive semi-definite, of the plant's
            w_t ~ N(0, W); None: none.

    Returns:
        The expected cost, shape the broadcast of the policy's, the error's and x₀'s batch shapes.

    Raises:
        TypeError: the problem is not linear-quadratic, the policy not linear-Gaussian, ``x0`` not a
            ``MultivariateNormal``, or ``error`` neither a ``GaussianError`` nor a Kalman filter.
        ValueError: the problem has input bounds, the policy another horizon, ``x0`` another event
            shape, ``error`` serves states of another size, the batch shapes do not broadcast, or
            ``process_noise`` is not a positive semi-definite (..., n, n) matrix.
    """
    check_state_dim(error, problem.state_dim)
    if is_linear_filter(error):
        return moments_cost(problem, filtered_moments(problem, policy, x0, error, process_noise))
    offline = moments_cost(problem, closed_loop_moments(problem, policy, x0, process_noise=process_noise))
    if error is None:
        return offline
    G = error_cost_weight(problem, policy)
    broadcast_batch(policy=policy.batch_shape, error=_gaussian(error).batch_shape)
    Sigma = error.cov.to(G.dtype)
    return offline + (G * Sigma).sum((-1, -2))


def expected_kl(
    problem: Problem,
    policy: LinearGaussian,
    prior: MultivariateNormal,
    x0: MultivariateNormal,
    error: AdditiveGaussian | LinearFilter | None = None,
) -> torch.Tensor:
    """Σ_t E[KL(N(K_t x̂_t + η̄_t, Σ_t) ‖ p_t)], the trajectory KL to the prior's trajectory.

    The expectation is over the closed loop's x̂_t (x_t itself without ``error``); per step it is
    the Gaussian KL at the mean plus ½tr(S_t⁻¹K_t Cov[x̂_t] K_tᵀ). Infinite where Σ_t is singular
    (β = ∞).

    Args:
        problem: an unbounded linear-quadratic problem.
        policy: a linear-Gaussian policy (LQR, LQBR) of the problem's horizon T.
        prior: the per-step input prior p_t, a ``MultivariateNormal`` of batch shape (T,) and event
            shape (m,).
        x0: the initial-state law, a ``MultivariateNormal`` of event shape (n,).
        error: a ``GaussianError``, a ``KalmanFilter`` or None (the policy sees x).

    Returns:
        The KL summed over the steps, shape as in :func:`expected_cost`.

    Raises:
        TypeError: the problem is not linear-quadratic, the policy not linear-Gaussian, ``x0`` not a
            ``MultivariateNormal``, or ``error`` neither a ``GaussianError`` nor a Kalman filter.
        ValueError: the problem has input bounds, the policy another horizon, ``x0`` another event
            shape, or the batch shapes do not broadcast.
    """
    mom = closed_loop_moments(problem, policy, x0, error)
    dtype = policy.K.dtype
    mean_at_mean = (policy.K @ mom.state_mean[..., :-1, :, None])[..., 0] + policy.eta_mean
    spread = policy.K @ mom.estimate_cov @ policy.K.mT
    prior_tril = torch.linalg.cholesky(prior.covariance_matrix.to(dtype))
    kl = gaussian_kl(mean_at_mean, policy.eta_scale_tril, prior.mean.to(dtype), prior_tril, extra_cov_p=spread)
    return kl.sum(-1)
