"""Closed-loop simulation under state-estimation error: the plant runs on x, the policy sees x̂."""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from torchbr.checks import as_covariance, broadcast_batch, check_shape
from torchbr.chunking import chunk_slices, parse_budget
from torchbr.estimation import as_estimator
from torchbr.policies.linear_gaussian import psd_sqrt
from torchbr.problem import Problem


@dataclass
class Trajectories:
    """Simulated closed loops; (...) is the broadcast batch of the policy and the error model.

    ``states`` (..., N, T+1, n), ``estimates`` (..., N, T, n) the x̂_t the policy saw,
    ``inputs`` (..., N, T, m), ``costs`` (..., N, T+1) per step with the terminal cost last (T the
    number of steps simulated: the horizon, or ``steps`` of a receding horizon).
    ``states``, ``estimates`` and ``inputs`` are None when simulated with ``keep_states=False``.
    """

    states: torch.Tensor | None
    estimates: torch.Tensor | None
    inputs: torch.Tensor | None
    costs: torch.Tensor

    @property
    def total_cost(self) -> torch.Tensor:
        """Σ_t c_t + c_T per trial, shape (..., N)."""
        return self.costs.sum(-1)


def simulate(
    problem: Problem,
    policy,
    x0: torch.Tensor,
    error=None,
    generator: torch.Generator | None = None,
    keep_states: bool = True,
    memory_budget=None,
    steps: int | None = None,
    process_noise=None,
) -> Trajectories:
    """Run N closed loops x_{t+1} = f(x_t, u_t) + w_t, u_t = policy(x̂_t, t), x̂_t from ``error``.

    By default the horizon shrinks, as in the paper: T steps t = 0 … T−1, each planning to the end
    of the problem's horizon. ``steps=S`` runs a receding horizon: S steps of ``policy(x̂, 0)``,
    replanning over the full horizon (time-invariant problems); costs: S stages and c_T(x_S).

    ``x0`` (N, n) initial states. ``error``: a memoryless error model (``GaussianError``,
    ``ReplayError``; ``draw``/``perturb``), or an estimator that measures each new state and
    remembers (``KalmanFilter``, ``ExtendedKalmanFilter``; ``draw``/``start``/``step``). Its draws
    are made up front (a Gaussian one: standard-normal ξ (T, N, n)), independent per trial and
    step and shared across β, σ² and controllers (common random numbers). ``process_noise`` W
    (n, n) or (*b, n, n), positive semi-definite, adds w_t ~ N(0, W), drawn next and shared
    likewise (None: w = 0). The policy draws its own randomness from ``generator``; a policy with
    ``reset()`` (a warm start) is reset first. The paper code's shared noise is
    ``ReplayError(errors)`` with errors (T, n). ``keep_states=False`` keeps only the costs.
    ``memory_budget`` (bytes or e.g. ``"512MiB"``; default 4 GiB) bounds the working memory: a
    larger sweep runs in slices of the policy's leading batch dim (β), each from the same
    generator state, which gives exactly the unsliced result. Trials lead internally
    (N, *batch, n), so policies broadcast their batch as torch does.
    """
    check_shape(x0, "x0", (None, problem.state_dim))
    _check_arguments(error, generator, steps)
    noise = ProcessNoise(process_noise, problem.state_dim)
    if callable(getattr(policy, "reset", None)):
        policy.reset()  # a warm-started policy starts every simulation from scratch
    budget = parse_budget(memory_budget)
    policy_batch = getattr(policy, "batch_shape", torch.Size())
    batch = broadcast_batch(
        policy=policy_batch, error=getattr(error, "batch_shape", torch.Size()), process_noise=noise.batch_shape
    )
    T, n, m = steps or problem.horizon, problem.state_dim, problem.input_dim
    per_loop = x0.element_size() * ((T + 1) * (2 * n + m + 1) if keep_states else T + 1 + 8 * n)
    total = per_loop * x0.shape[0] * math.prod(batch)
    sliceable = hasattr(policy, "batch_slice") and len(policy_batch) == len(batch) and len(batch) > 0
    slices = chunk_slices(batch[0], total, budget) if sliceable else [slice(None)]
    run = _Run(keep_states, steps, noise)
    if len(slices) == 1:
        return _simulate(problem, policy, x0, error, generator, run)
    return _in_slices(problem, policy, x0, error, generator, run, slices)


def _check_arguments(error, generator, steps) -> None:
    usable = callable(getattr(error, "draw", None)) and (
        callable(getattr(error, "perturb", None)) or callable(getattr(error, "step", None))
    )
    if error is not None and not usable:
        hint = " (the generator goes in generator=)" if isinstance(error, torch.Generator) else ""
        raise TypeError(
            f"error: expected None, an error model with draw and perturb, or an estimator with draw, start "
            f"and step, got {type(error).__name__}{hint}"
        )
    if generator is not None and not isinstance(generator, torch.Generator):
        raise TypeError(f"generator: expected a torch.Generator or None, got {type(generator).__name__}")
    if steps is not None and (isinstance(steps, bool) or not isinstance(steps, int) or steps < 1):
        raise ValueError(f"steps: expected None (the shrinking horizon) or a positive integer, got {steps!r}")


def _in_slices(problem, policy, x0, error, generator, run, slices) -> Trajectories:
    """:func:`_simulate` on each slice of the policy's leading batch dim from the same generator
    state, concatenated."""
    if generator is None:
        seed = int(torch.randint(0, 2**62, (), device="cpu"))
        generator = torch.Generator(x0.device).manual_seed(seed)
    state = generator.get_state()
    parts = []
    for piece in slices:
        generator.set_state(state)
        parts.append(_simulate(problem, policy.batch_slice(piece), x0, error, generator, run))
    return Trajectories(
        *(
            None if field[0] is None else torch.cat(field)
            for field in zip(*((p.states, p.estimates, p.inputs, p.costs) for p in parts))
        )
    )


@dataclass(frozen=True)
class _Run:
    """How :func:`_simulate` runs: whether states are kept, the receding horizon's steps (None:
    the shrinking horizon) and the plant's process noise."""

    keep_states: bool
    steps: int | None
    noise: "ProcessNoise"


class ProcessNoise:
    """w ~ N(0, W) on every transition: W (n, n) or (*b, n, n) positive semi-definite, or None."""

    def __init__(self, W, state_dim: int):
        self.factor = None
        if W is not None:
            self.factor = psd_sqrt(as_covariance(W, "process_noise", state_dim), "process_noise")

    @property
    def batch_shape(self) -> torch.Size:
        return torch.Size() if self.factor is None else self.factor.shape[:-2]

    def draw(self, steps: int, trials: int, batch_dims: int, like: torch.Tensor, generator) -> torch.Tensor | None:
        """w_t (steps, trials, *batch, n) from standard-normal draws shared across the batch, or None."""
        if self.factor is None:
            return None
        shape = (steps, trials) + (1,) * batch_dims + like.shape[-1:]
        xi = torch.randn(shape, dtype=like.dtype, device=like.device, generator=generator)
        return (self.factor.to(like) @ xi[..., None])[..., 0]


def _simulate(problem: Problem, policy, x0, error, generator, run: _Run) -> Trajectories:
    """One batch of :func:`simulate`."""
    T, N, keep_states = run.steps or problem.horizon, x0.shape[0], run.keep_states
    batch = broadcast_batch(
        policy=getattr(policy, "batch_shape", torch.Size()),
        error=getattr(error, "batch_shape", torch.Size()),
        process_noise=run.noise.batch_shape,
    )
    x = x0.reshape((N,) + (1,) * len(batch) + x0.shape[-1:])
    xi = None if error is None else error.draw(T, N, len(batch), x0, generator)
    w = run.noise.draw(T, N, len(batch), x0, generator)
    estimator = as_estimator(error)
    x_hat, belief = (x, None) if estimator is None else estimator.start(x, xi[0])
    states, estimates, inputs, costs = [x], [], [], []
    for t in range(T):
        u = problem.saturate(policy(x_hat, 0 if run.steps else t, generator=generator))  # the plant's bounds
        costs.append(problem.cost.stage(x, u))
        x = problem.dynamics(x, u) if w is None else problem.dynamics(x, u) + w[t]
        if keep_states:
            states.append(x)
            estimates.append(x_hat)
            inputs.append(u)
        if t + 1 < T:
            x_hat, belief = (x, None) if estimator is None else estimator.step(belief, u, x, xi[t + 1])
    costs.append(problem.cost.terminal(x))
    full = (N,) + tuple(torch.broadcast_shapes(batch, *(c.shape[1:] for c in costs)))
    cost = torch.stack([c.expand(full) for c in costs], dim=-1).movedim(0, -2)
    if not keep_states:
        return Trajectories(None, None, None, cost)

    def stack(seq, last):
        return torch.stack([s.expand(full + last) for s in seq], dim=len(full)).movedim(0, len(full) - 1)

    n, m = x0.shape[-1], inputs[0].shape[-1]
    return Trajectories(stack(states, (n,)), stack(estimates, (n,)), stack(inputs, (m,)), cost)
