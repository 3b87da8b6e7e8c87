"""Closed-loop simulation under state-estimation error: the plant runs on x, the policy sees x̂."""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from torchbr.checks import as_covariance, broadcast_batch, check_finite, check_shape
from torchbr.chunking import chunk_slices, parse_budget
from torchbr.estimation import as_estimator, check_state_dim
from torchbr.linear_loops import linear_blocks, serves
from torchbr.policies.linear_gaussian import psd_sqrt
from torchbr.problem import Problem
from torchbr.summary import DEFAULT_QUANTILES, CostSummary, check_levels

#: What :func:`simulate` can keep, from the most to the least.
KEEP = ("states", "costs", "totals", "summary")


@dataclass
class Trajectories:
    """Simulated closed loops; (...) is the broadcast batch of the policy and the error model.

    ``states`` (..., N, T+1, n), ``estimates`` (..., N, T, n) the x̂_t the policy saw,
    ``inputs`` (..., N, T, m), ``costs`` (..., N, T+1) per step with the terminal cost last (T the
    number of steps simulated: the horizon, or ``steps`` of a receding horizon), ``totals``
    (..., N) per trial, ``summary`` a :class:`~torchbr.summary.CostSummary` of the totals per
    cell (...). Which are kept depends on ``simulate(keep=...)``; the others are None.
    """

    states: torch.Tensor | None
    estimates: torch.Tensor | None
    inputs: torch.Tensor | None
    costs: torch.Tensor | None
    totals: torch.Tensor | None = None
    summary: CostSummary | None = None

    @property
    def total_cost(self) -> torch.Tensor:
        """Σ_t c_t + c_T per trial, shape (..., N)."""
        if self.totals is not None:
            return self.totals
        if self.costs is None:
            raise ValueError(
                "total_cost: this simulation kept only a summary (keep='summary', the default when the states "
                "exceed memory_budget); simulate with keep='totals' for per-trial totals"
            )
        return self.costs.sum(-1)


def simulate(
    problem: Problem,
    policy,
    x0: torch.Tensor,
    error=None,
    generator: torch.Generator | None = None,
    keep: str | None = None,
    memory_budget=None,
    steps: int | None = None,
    process_noise=None,
    quantiles=DEFAULT_QUANTILES,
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
    ``ReplayError(errors)`` with errors (T, n).

    ``keep``: ``"states"`` (states, estimates, inputs and costs), ``"costs"`` (per-step costs),
    ``"totals"`` (per-trial totals, summed during the run) or ``"summary"`` (mean, standard error
    and ``quantiles`` of the totals per cell, :class:`~torchbr.summary.CostSummary`); None keeps
    the states when they fit in ``memory_budget`` and the summary otherwise. ``memory_budget``
    (bytes or e.g. ``"512MiB"``; default 4 GiB) bounds the working memory of a batch: a larger
    sweep runs in slices of the policy's leading batch dim (β), each from the same generator
    state, which gives exactly the unsliced result, and only what ``keep`` asks for outlives its
    slice: the peak is about the budget plus the draws, made once (T × N × n each), plus the kept
    outputs. Trials lead (N, *batch, n), so policies broadcast their batch as torch does.
    """
    check_shape(x0, "x0", (None, problem.state_dim))
    check_finite(x0, "x0")
    _check_arguments(error, generator, steps)
    check_state_dim(error, problem.state_dim)
    noise = ProcessNoise(process_noise, problem.state_dim)
    if callable(getattr(policy, "reset", None)):
        policy.reset()  # a warm-started policy starts every simulation from scratch
    budget = parse_budget(memory_budget)
    run, slices = _plan(problem, policy, x0, error, noise, keep, budget, steps, quantiles)
    if len(slices) > 1 and generator is None:  # every slice replays the policy's draws from one state
        generator = torch.Generator(x0.device).manual_seed(int(torch.randint(0, 2**62, (), device="cpu")))
    draws = _draw(error, run, steps or problem.horizon, x0, generator)
    return _dispatch(problem, policy, x0, error, generator, run, slices, draws, budget)


def _dispatch(problem, policy, x0, error, generator, run: "_Run", slices, draws, budget: int) -> Trajectories:
    """The linear-Gaussian fast path where it serves the request, else the stepped loop, sliced."""
    T = run.steps or problem.horizon
    if run.keep in ("totals", "summary") and serves(problem, policy, error, run.noise.batch_shape):
        blocks = linear_blocks(problem, policy, x0, error, T, run.steps is not None, *draws, generator, budget)
        return _join([_lean(totals, run) for totals in blocks])
    if len(slices) == 1:
        return _simulate(problem, policy, x0, error, generator, run, draws)
    return _in_slices(problem, policy, x0, error, generator, run, slices, draws)


def _draw(error, run: "_Run", T: int, x0: torch.Tensor, generator) -> tuple:
    """The error's and the plant's draws (ξ, w), each (T, N, 1…, n) or None, made once and shared
    by every slice."""
    N = x0.shape[0]
    xi = None if error is None else error.draw(T, N, run.batch_dims, x0, generator)
    return xi, run.noise.draw(T, N, run.batch_dims, x0, generator)


def _plan(problem, policy, x0, error, noise, keep, budget: int, steps, quantiles) -> tuple["_Run", list[slice]]:
    """How to run: what to keep (None resolved against the budget), and the slices of the
    policy's leading batch dim whose working memory fits the budget."""
    policy_batch = getattr(policy, "batch_shape", torch.Size())
    batch = broadcast_batch(
        policy=policy_batch, error=getattr(error, "batch_shape", torch.Size()), process_noise=noise.batch_shape
    )
    loops = x0.shape[0] * math.prod(batch)
    keep = _resolve_keep(keep, states_fit(problem, loops, x0.element_size(), budget, steps))
    total = x0.element_size() * _per_loop(problem, keep, steps) * loops
    sliceable = hasattr(policy, "batch_slice") and len(policy_batch) == len(batch) and len(batch) > 0
    slices = chunk_slices(batch[0], total, budget) if sliceable else [slice(None)]
    return _Run(keep, steps, noise, check_levels(quantiles), len(batch)), slices


def _states_numbers(problem: Problem, steps: int | None) -> int:
    """Numbers per closed loop in the states, estimates, inputs and costs of ``keep="states"``."""
    T, n, m = steps or problem.horizon, problem.state_dim, problem.input_dim
    return (T + 1) * (2 * n + m + 1)


def states_fit(problem: Problem, loops: int, element_size: int, budget: int, steps: int | None = None) -> bool:
    """Whether what ``keep="states"`` returns for ``loops`` closed loops (trials × cells) of
    ``element_size``-byte numbers fits in ``budget`` bytes: the rule of ``keep=None``."""
    return element_size * _states_numbers(problem, steps) * loops <= budget


def _per_loop(problem: Problem, keep: str, steps: int | None) -> int:
    """Working numbers per closed loop while simulating with ``keep``: the kept outputs, and about
    8n live temporaries per step (x, x̂, u, the cost and their intermediates) beside them."""
    T, n = steps or problem.horizon, problem.state_dim
    kept = {"states": _states_numbers(problem, steps), "costs": T + 1, "totals": 2, "summary": 4}[keep]
    return kept if keep == "states" else kept + 8 * n


def _resolve_keep(keep, fit: bool) -> str:
    """``keep`` checked; None is "states" when they ``fit`` in the budget, else "summary"."""
    if keep is None:
        return "states" if fit else "summary"
    if keep not in KEEP:
        raise ValueError(f"keep: expected one of {', '.join(map(repr, KEEP))} or None, got {keep!r}")
    return keep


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


def _in_slices(problem, policy, x0, error, generator, run, slices, draws) -> Trajectories:
    """:func:`_simulate` on each slice of the policy's leading batch dim with the same draws and
    generator state, concatenated."""
    state = generator.get_state()
    parts = []
    for piece in slices:
        generator.set_state(state)
        parts.append(_simulate(problem, policy.batch_slice(piece), x0, error, generator, run, draws))
    return _join(parts)


def _join(parts: list[Trajectories]) -> Trajectories:
    """Trajectories of consecutive slices of the leading batch dim, joined along it."""
    if len(parts) == 1:
        return parts[0]
    fields = ("states", "estimates", "inputs", "costs", "totals")
    joined = ([getattr(p, f) for p in parts] for f in fields)
    summary = None if parts[0].summary is None else CostSummary.cat([p.summary for p in parts])
    return Trajectories(*(None if field[0] is None else torch.cat(field) for field in joined), summary)


@dataclass(frozen=True)
class _Run:
    """How :func:`_simulate` runs: what it keeps (one of :data:`KEEP`), the receding horizon's
    steps (None: the shrinking horizon), the plant's process noise, the summary's quantile
    levels and the number of batch dims."""

    keep: str
    steps: int | None
    noise: "ProcessNoise"
    levels: tuple[float, ...]
    batch_dims: int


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


def _lean(totals: torch.Tensor, run: _Run) -> Trajectories:
    """Trajectories holding the totals (*batch, N), or only their summary."""
    if run.keep == "totals":
        return Trajectories(None, None, None, None, totals)
    return Trajectories(None, None, None, None, None, CostSummary.of(totals, run.levels))


def _simulate(problem: Problem, policy, x0, error, generator, run: _Run, draws) -> Trajectories:
    """One batch of :func:`simulate`, with the error's and the plant's ``draws`` (ξ, w)."""
    T, N, keep_states = run.steps or problem.horizon, x0.shape[0], run.keep == "states"
    batch = broadcast_batch(
        policy=getattr(policy, "batch_shape", torch.Size()),
        error=getattr(error, "batch_shape", torch.Size()),
        process_noise=run.noise.batch_shape,
    )
    x = x0.reshape((N,) + (1,) * len(batch) + x0.shape[-1:])
    xi, w = draws
    estimator = as_estimator(error)
    x_hat, belief = (x, None) if estimator is None else estimator.start(x, xi[0])
    states, estimates, inputs, costs = [x], [], [], []
    accumulate = run.keep in ("totals", "summary")  # a running total instead of the per-step costs
    for t in range(T):
        u = problem.saturate(policy(x_hat, 0 if run.steps else t, generator=generator))  # the plant's bounds
        stage = problem.cost.stage(x, u)
        costs = [costs[0] + stage] if accumulate and costs else costs + [stage]
        x = problem.dynamics(x, u) if w is None else problem.dynamics(x, u) + w[t]
        if keep_states:
            states.append(x)
            estimates.append(x_hat)
            inputs.append(u)
        if t + 1 < T:
            x_hat, belief = (x, None) if estimator is None else estimator.step(belief, u, x, xi[t + 1])
    costs = [costs[0] + problem.cost.terminal(x)] if accumulate else costs + [problem.cost.terminal(x)]
    full = (N,) + tuple(torch.broadcast_shapes(batch, *(c.shape[1:] for c in costs)))
    if accumulate:
        return _lean(costs[0].expand(full).movedim(0, -1), run)
    cost = torch.stack([c.expand(full) for c in costs], dim=-1).movedim(0, -2)
    if not keep_states:
        return Trajectories(None, None, None, cost)

    def stack(seq, last):
        return torch.stack([s.expand(full + last) for s in seq], dim=len(full)).movedim(0, len(full) - 1)

    n, m = x0.shape[-1], inputs[0].shape[-1]
    return Trajectories(stack(states, (n,)), stack(estimates, (n,)), stack(inputs, (m,)), cost)
