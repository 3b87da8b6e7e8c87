"""The theorem's terms estimated for any problem and sampling controller.

Free-energy Lipschitz constants, the importance-sampling trajectory KL, and the offline closed
loops with their estimates X̂_t.
"""

from __future__ import annotations

import math

import torch
from torch.distributions import MultivariateNormal

from torchbr.bounds.terms import Estimate, rho
from torchbr.chunking import chunk_slices
from torchbr.closed_loop import simulate
from torchbr.distributions import broadcast_stack, sample_mvn
from torchbr.inference import log_weights
from torchbr.policies.sequence_prior import SequencePrior
from torchbr.problem import Problem
from torchbr.protocols import AdditiveGaussian, Estimator, is_additive_gaussian, is_gibbs_sampler


def free_energy_lipschitz(
    problem: Problem,
    prior: MultivariateNormal,
    beta: torch.Tensor,
    states: torch.Tensor,
    inputs: torch.Tensor,
    *,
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

    Args:
        problem: the problem (any dynamics and cost).
        prior: the per-step input prior, a ``MultivariateNormal`` of batch shape (T,) and event
            shape (m,).
        beta: β (a tensor), broadcasting against the closed loops' leading dims (…).
        states: the offline closed loops' states (…, T+1, n).
        inputs: their inputs (…, T, m).
        num_samples: K, the prior sequences per estimate of V̂.
        generator: the ``torch.Generator`` of the prior sequences, or None.

    Returns:
        l_t(U_t), shape (…, T).

    Raises:
        TypeError: ``prior`` is not a ``MultivariateNormal``.
        ValueError: the prior has the wrong shapes or covariances that are not positive definite.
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


def sampled_trajectory_kl(
    problem: Problem,
    policy,
    prior: MultivariateNormal,
    x0: MultivariateNormal,
    *,
    num_states: int = 512,
    num_samples: int = 4096,
    generator: torch.Generator | None = None,
) -> Estimate:
    """E_{x₀}[KL(T^β ‖ T̄)] for a controller that targets the sequence Gibbs measure p(U)e^{−βC(x₀,U)}.

    Such controllers are importance sampling and SV-MPC; deterministic dynamics make the measure the
    trajectory law. By importance sampling: KL ≈ −β Σ_i w_i C_i − log mean_i exp(−βC_i) over
    ``num_samples`` prior sequences, averaged over ``num_states`` draws of x₀, with its standard
    error over x₀ (the estimator's own bias, O(1/ESS), is not included; where the mean ESS is below
    2 the weights have collapsed, the estimate is only a lower bound, and its s.e. is reported as
    ∞). At β = ∞ the estimate is log K, a lower bound of the infinite KL.

    Args:
        problem: the problem (any dynamics and cost).
        policy: a Gibbs sampler with a tensor ``beta`` (``ImportanceSampling``, ``SVMPC``;
            :func:`torchbr.protocols.is_gibbs_sampler`).
        prior: the per-step input prior, a ``MultivariateNormal`` of batch shape (T,) and event
            shape (m,).
        x0: the initial-state law, a ``MultivariateNormal`` of event shape (n,).
        num_states: the draws of x₀.
        num_samples: K, the prior sequences per draw.
        generator: the ``torch.Generator`` of the draws, or None.

    Returns:
        An :class:`~torchbr.bounds.Estimate` of shape β's: ``value``, ``se`` (∞ where the weights
        collapsed), ``method`` and the mean ``ess``.

    Raises:
        TypeError: ``policy`` is not a Gibbs sampler, or ``prior`` is not a ``MultivariateNormal``.
        ValueError: the prior has the wrong shapes or covariances that are not positive definite.
    """
    if not is_gibbs_sampler(policy):
        raise TypeError(
            f"policy: expected a Gibbs sampler with beta (ImportanceSampling, SVMPC), got {type(policy).__name__}"
        )
    beta = policy.beta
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
    error: AdditiveGaussian | Estimator | None,
    *,
    num_trials: int,
    generator: torch.Generator | None,
):
    """Offline closed loops and estimates of their states: the theorem's (X_t, U_t, X̂_t).

    The policy acts on the true X_t; X̂_t = X_t + e_t (:func:`estimation_samples`).

    Args:
        problem: the problem the policy controls.
        policy: the policy (any that :func:`~torchbr.simulate` runs).
        x0: the initial-state law, a ``MultivariateNormal`` of event shape (n,).
        error: a ``GaussianError`` or None (X̂_t = X_t); any other error model (a filter, say) needs
            the loops' inputs, so it is refused here (:func:`estimation_samples` takes them).
        num_trials: N, the closed loops.
        generator: the ``torch.Generator`` of every draw, or None.

    Returns:
        (states (…, N, T+1, n), inputs (…, N, T, m), estimates (…, N, T, n), ρ(X_t, X̂_t)
        (…, N, T)).

    Raises:
        ValueError: ``error`` is neither None nor additive Gaussian (a filter, say), or as
            :func:`~torchbr.simulate` raises for the loops.
        TypeError: as :func:`~torchbr.simulate` raises for the loops.
    """
    xs = sample_mvn(x0, num_trials, generator)
    sim = simulate(problem, policy, xs, None, generator=generator)
    return (sim.states, sim.inputs, *estimation_samples(sim.states, error, generator))


def estimation_samples(
    states: torch.Tensor,
    error,
    generator: torch.Generator | None,
    inputs: torch.Tensor | None = None,
    *,
    keep_estimates: bool = True,
):
    """Estimates X̂_t of offline states (…, N, T+1, n) at steps t < T and ρ(X_t, X̂_t) (…, N, T).

    The error's batch goes right-aligned over the states' leading dims.
    A ``GaussianError``: X̂_t = X_t + e_t with e_t drawn independently (one standard-normal draw
    shared across β and σ²). A filter (an estimator with ``start``/``step``, e.g.
    ``KalmanFilter``): its estimates along the loops, measuring X_t and told the applied
    ``inputs`` (…, N, T, m) (:func:`filtered_estimates`); that error depends on the past.

    Args:
        states: offline closed loops' states (…, N, T+1, n).
        error: a ``GaussianError``, an estimator with ``start``/``step`` (a filter), or None
            (X̂_t = X_t, ρ = 0).
        generator: the ``torch.Generator`` of the error's draws, or None.
        inputs: the loops' inputs (…, N, T, m); needed for a filter.
        keep_estimates: return X̂_t; False: None in its place, and with a ``GaussianError`` ρ is
            computed in slices of the leading dims, so that no (…, N, T, n) tensor of the
            broadcast shape is formed (the same numbers, a fraction of the memory).

    Returns:
        (X̂_t (…, N, T, n) or None, ρ(X_t, X̂_t) (…, N, T)), the leading dims broadcast with the
        error's batch.

    Raises:
        ValueError: ``error`` is not additive Gaussian (a filter, say) and ``inputs`` is None.
    """
    if error is not None and not is_additive_gaussian(error):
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
    if not keep_estimates:
        return None, _sliced_rho(states_b, std.expand(lead + std.shape[-3:]), xi)
    estimates = states_b + std * xi
    return estimates, rho(states_b, estimates)


def _sliced_rho(states: torch.Tensor, std: torch.Tensor, xi: torch.Tensor, budget: int = 4 << 20):
    """ρ(X, X + std·ξ) for states (…, N, T, n) and std (…, 1, 1, n), sliced over the first leading dim.

    The leading dims of states and std are the same; each slice's estimates take about ``budget``
    bytes at most (:func:`torchbr.chunking.chunk_slices`).

    Returns:
        ρ (…, N, T).
    """
    if states.dim() == 3:
        return rho(states, states + std * xi)
    parts = chunk_slices(states.shape[0], states.numel() * states.element_size(), budget)
    return torch.cat([rho(states[s], states[s] + std[s] * xi) for s in parts])


def filtered_estimates(states: torch.Tensor, inputs: torch.Tensor, estimator, generator) -> torch.Tensor:
    """A filter's estimates x̂_t (…, N, T, n) along closed loops.

    The loops are states (…, N, T+1, n) and inputs (…, N, T, m): the filter measures x_t (its noise
    drawn up front, shared across β) and is told u_t. Trials lead while it runs, as in
    :func:`torchbr.closed_loop`, so its grid broadcasts right-aligned over the states' leading dims.

    Args:
        states: the loops' states (…, N, T+1, n).
        inputs: the loops' inputs (…, N, T, m).
        estimator: a filter with ``draw``, ``start`` and ``step`` (:class:`torchbr.protocols.Estimator`).
        generator: the ``torch.Generator`` of the measurement noise, or None.

    Returns:
        x̂_t for t < T, shape (…, N, T, n) (the leading dims broadcast with the filter's batch).
    """
    xs, us = states.movedim(-3, 0), inputs.movedim(-3, 0)  # (N, …, T+1, n), (N, …, T, m)
    T, N = us.shape[-2], xs.shape[0]
    xi = estimator.draw(T, N, xs.dim() - 3, xs, generator)
    x_hat, belief = estimator.start(xs[..., 0, :], xi[0])
    out = [x_hat]
    for t in range(T - 1):
        x_hat, belief = estimator.step(belief, us[..., t, :], xs[..., t + 1, :], xi[t + 1])
        out.append(x_hat)
    return broadcast_stack(out, -2).movedim(0, -3)
