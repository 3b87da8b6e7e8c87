"""Closed-loop simulation under state-estimation error: the plant runs on x, the policy sees x̂."""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field, replace

import torch

from torchbr.checks import broadcast_batch, check_finite, check_shape
from torchbr.chunking import chunk_slices, parse_budget
from torchbr.estimation import as_estimator, check_state_dim
from torchbr.linear_loops import BLOCK_BYTES, linear_blocks, serves
from torchbr.loop_memory import per_loop, states_fit
from torchbr.problem import Problem
from torchbr.process_noise import ProcessNoise
from torchbr.protocols import Sliceable, TrialSliceable
from torchbr.recompute import recomputed
from torchbr.summary import DEFAULT_QUANTILES, CostSummary, check_levels

#: What :func:`simulate` can keep, from the most to the least.
KEEP = ("states", "costs", "totals", "summary")


@dataclass
class Trajectories:
    """Simulated closed loops; (...) is the broadcast batch of the policy and the error model.

    Attributes:
        states: (..., N, T+1, n), or None (k trials for N with ``simulate(sample_states=k)``).
        estimates: (..., N, T, n), the x̂_t the policy saw, or None.
        inputs: (..., N, T, m), or None.
        costs: (..., N, T+1) per step with the terminal cost last (T the number of steps
            simulated: the horizon, or ``steps`` of a receding horizon), or None.
        summary: a :class:`~torchbr.summary.CostSummary` of the totals per cell (...), or None.
        per_trial: (..., N), the totals that ``keep="totals"`` sums during the run, or None (read
            the totals as :attr:`total_cost`).

    Which are kept depends on ``simulate(keep=...)``; the per-trial totals are :attr:`total_cost`.
    """

    states: torch.Tensor | None = None
    estimates: torch.Tensor | None = None
    inputs: torch.Tensor | None = None
    costs: torch.Tensor | None = None
    summary: CostSummary | None = None
    per_trial: torch.Tensor | None = field(default=None, repr=False)  # the totals of keep="totals"

    @property
    def total_cost(self) -> torch.Tensor:
        """Σ_t c_t + c_T per trial, shape (..., N).

        Raises:
            ValueError: the simulation kept only a summary (``keep="summary"``).
        """
        if self.per_trial is not None:
            return self.per_trial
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
    *,
    keep: str | None = None,
    memory_budget=None,
    steps: int | None = None,
    process_noise=None,
    quantiles=DEFAULT_QUANTILES,
    recompute: bool = False,
    sample_states: int = 0,
) -> Trajectories:
    """Run N closed loops x_{t+1} = f(x_t, u_t) + w_t, u_t = policy(x̂_t, t), x̂_t from ``error``.

    By default the horizon shrinks, as in the paper: T steps t = 0 … T−1, each planning to the end
    of the problem's horizon. Error draws are made up front, independent per trial and step and
    shared across β, σ² and controllers (common random numbers); a policy with ``reset()`` (a
    warm start) is reset first. The paper code's shared noise is ``ReplayError(errors)`` with
    errors (T, n). More than :data:`TRIAL_CHUNK` (131,072) trials run in chunks of that many, each
    chunk's draws from a seed drawn first from ``generator``: the draws' memory stays flat in
    trials, and the draws are still common to every controller, β slice, budget and ``keep``.

    Args:
        problem: the plant and the cost.
        policy: ``policy(x_hat, t, generator)`` with a ``batch_shape`` (:class:`~torchbr.protocols.Policy`);
            trials lead, (N, *batch, n), so it broadcasts its batch as torch does. Its randomness
            comes from ``generator``.
        x0: initial states (N, n), finite.
        error: None (the policy sees x), a memoryless error model (``GaussianError``,
            ``ReplayError``: ``draw``/``perturb``), or an estimator that measures each new state
            and remembers (``KalmanFilter``, ``ExtendedKalmanFilter``: ``draw``/``start``/``step``).
        generator: the ``torch.Generator`` of every draw (the error's, the plant's, the policy's).
        keep: ``"states"`` (states, estimates, inputs and costs), ``"costs"`` (per-step costs),
            ``"totals"`` (per-trial totals, summed during the run) or ``"summary"`` (mean, standard
            error and ``quantiles`` of the totals per cell); None keeps the states when they fit
            in ``memory_budget`` and the summary otherwise.
        memory_budget: bytes or e.g. ``"512MiB"`` (default 4 GiB): a larger sweep runs in slices of
            the policy's leading batch dim (β) that have ``batch_slice`` (each from the same
            generator state: exactly the unsliced result); the peak is about the budget plus the
            draws (T × min(N, TRIAL_CHUNK) × n each) plus the kept outputs. A policy without
            ``batch_slice`` runs unsliced, with one warning when it exceeds the budget.
        steps: None (the shrinking horizon) or S, a receding horizon: S steps of
            ``policy(x̂, 0)``, replanning over the full horizon; costs: S stages and c_T(x_S).
        process_noise: W (n, n) or (*b, n, n), positive semi-definite: w_t ~ N(0, W), drawn after
            the error's draws and shared likewise; None: w = 0.
        quantiles: the quantile levels of ``keep="summary"``.
        recompute: for gradients of long loops: each step's controller call keeps nothing for
            back-propagation and runs again, its draws replayed, when the gradient reaches it
            (:mod:`torchbr.recompute`); the same gradient in the memory of the states. Not with
            a warm-started policy (its state moves on from step to step).
        sample_states: with a ``keep`` other than ``"states"``, also keep the states, estimates and
            inputs of the first ``sample_states`` trials (a sample to plot beside the costs of all
            N), on the same loop as the costs, so they are the trajectories that ``keep="states"``
            gives for those trials.

    Returns:
        :class:`Trajectories` with what ``keep`` asks for, and the sampled trials' states, estimates
        and inputs, (..., k, ·, ·) with k = min(sample_states, N); (...) the broadcast of the
        policy's, the error's and the process noise's batch shapes.

    Raises:
        ValueError: bad shapes, a non-finite ``x0``, an error model for another state size (or
            replayed errors too short or for another number of trials), a bad ``keep``, ``steps``,
            budget, ``quantiles`` or ``sample_states``, a ``process_noise`` that is not positive semi-definite, or
            batch shapes (the policy's, the error's, the process noise's) that do not broadcast.
        TypeError: an ``error`` or ``generator`` of the wrong kind.
    """
    check_shape(x0, "x0", (None, problem.state_dim))
    check_finite(x0, "x0")
    _check_arguments(error, generator, steps, sample_states)
    if recompute and getattr(policy, "warm_start", False):
        raise ValueError("recompute: a warm-started policy's state moves on from step to step; use warm_start=False")
    check_state_dim(error, problem.state_dim)
    if callable(getattr(policy, "reset", None)):
        policy.reset()  # a warm-started policy starts every simulation from scratch
    noise = ProcessNoise(process_noise, problem.state_dim)
    request = _Request(keep, parse_budget(memory_budget), steps, noise, sample_states)
    run, slices = _plan(problem, policy, x0, error, request, check_levels(quantiles))
    chunks = [slice(i, min(i + TRIAL_CHUNK, x0.shape[0])) for i in range(0, x0.shape[0], TRIAL_CHUNK)]
    if len(chunks) > 1:
        loop = _Loop(problem, policy, x0, error, generator, run, (), bool(recompute))
        return _by_trials(loop, replace(request, keep=run.keep), chunks)
    if len(slices) > 1 and generator is None:  # every slice replays the policy's draws from one state
        generator = torch.Generator(x0.device).manual_seed(int(torch.randint(0, 2**62, (), device="cpu")))
    draws = _draw(error, run, steps or problem.horizon, x0, generator)
    loop = _Loop(problem, policy, x0, error, generator, run, draws, bool(recompute))
    return _dispatch(loop, slices)


#: The most trials :func:`simulate` runs on one set of draws. More run in chunks of this many,
#: each from a seed drawn up front, so the draws' memory stays flat in trials, and a chunk meets
#: the same draws whatever the controller, β slice, budget or ``keep``. Up to this many trials,
#: every draw comes from the caller's generator directly.
TRIAL_CHUNK = 2**17


def _by_trials(loop: _Loop, request: _Request, chunks: list[slice]) -> Trajectories:
    """:func:`simulate` of more than :data:`TRIAL_CHUNK` trials, chunk by chunk.

    Each chunk of trials runs from its own generator (seeded from ``loop.generator`` up front):
    its error's and plant's draws, made once, then its policy's, replayed in every slice of β that
    the budget asks for, as :func:`simulate` runs one chunk. With ``keep="summary"``, when the
    totals of every β and trial do not fit the budget, β runs in groups whose totals do, each
    group through all the chunks again (the same draws), and a summary is taken of each group's
    totals.

    Returns:
        The :class:`Trajectories` of the whole batch.
    """
    device, run = loop.x0.device, loop.run
    seeds = torch.randint(0, 2**62, (len(chunks),), generator=loop.generator, device=device).tolist()
    fast = _takes_fast_path(loop)
    groups = _summary_groups(loop) if run.keep == "summary" else [slice(None)]
    parts = []
    for group in groups:
        policy = loop.policy if len(groups) == 1 else loop.policy.batch_slice(group)
        joined = _TrialJoin(loop.x0.shape[0], run)
        budgeted = replace(request, keep=joined.run.keep)
        slices = [slice(None)] if fast else _plan(loop.problem, policy, loop.x0[chunks[0]], loop.error, budgeted, ())[1]
        for seed, idx in zip(seeds, chunks):
            if callable(getattr(policy, "reset", None)):
                policy.reset()  # each chunk's closed loops start from scratch
            generator = torch.Generator(device).manual_seed(seed)
            error = loop.error.trial_slice(idx) if isinstance(loop.error, TrialSliceable) else loop.error
            x0, sample = loop.x0[idx], max(0, min(run.sample - idx.start, idx.stop - idx.start))
            chunk_run = replace(joined.run, sample=sample)
            draws = _draw(error, chunk_run, loop.steps, x0, generator)
            chunk = replace(loop, policy=policy, x0=x0, error=error, generator=generator, run=chunk_run, draws=draws)
            if fast and joined.totals is not None:  # each block straight into the totals, no joined copy
                joined.put_blocks(idx, linear_blocks(chunk, run.steps is not None))
            else:
                joined.put(idx, _dispatch(chunk, slices))
        parts.append(joined.trajectories())
    return _join(parts)


class _TrialJoin:
    """The Trajectories of consecutive chunks of trials, joined along the trials.

    The per-trial totals go into one (…, N) tensor as each chunk finishes (a summary is taken of
    them at the end with ``run.keep == "summary"``, whose chunks keep totals); the per-step
    outputs and the sampled states are joined at the end, from the chunks that have them.
    """

    FIELDS = (("states", -3), ("estimates", -3), ("inputs", -3), ("costs", -2))

    def __init__(self, trials: int, run: _Run):
        self.trials, self.keep, self.levels = trials, run.keep, run.levels
        self.run = replace(run, keep="totals") if run.keep == "summary" else run
        self.totals, self.pieces = None, {name: [] for name, _ in self.FIELDS}

    def put(self, idx: slice, part: Trajectories) -> None:
        for name, _ in self.FIELDS:
            if getattr(part, name) is not None:
                self.pieces[name].append(getattr(part, name))
        if part.per_trial is not None:
            if self.totals is None:
                shape = part.per_trial.shape[:-1] + (self.trials,)
                self.totals = part.per_trial.new_empty(shape)
            self.totals[..., idx] = part.per_trial

    def put_blocks(self, idx: slice, blocks) -> None:
        """The totals of a chunk's consecutive blocks of the leading dim (β), after a first :meth:`put`."""
        row = 0
        for totals in blocks:
            if totals.dim() == 1:  # no batch: one block of the trials alone
                self.totals[idx] = totals
                continue
            self.totals[row : row + totals.shape[0], ..., idx] = totals
            row += totals.shape[0]

    def trajectories(self) -> Trajectories:
        out = Trajectories(**{n: torch.cat(self.pieces[n], d) if self.pieces[n] else None for n, d in self.FIELDS})
        if self.keep == "summary":
            out.summary = CostSummary.of(self.totals, self.levels)
        else:
            out.per_trial = self.totals
        return out


def _summary_groups(loop: _Loop) -> list[slice]:
    """Groups of β for the summary of more than one chunk of trials.

    A group's summary is taken of its totals of every trial, so they share the budget with one
    chunk's draws (T × TRIAL_CHUNK × 2n numbers at most) and the loops' working set.

    Returns:
        Slices of β whose totals fit in what the budget leaves (a quarter of it at least), or all
        of β when they all fit or the policy cannot be sliced.
    """
    policy, run, size = loop.policy, loop.run, loop.x0.element_size()
    if not isinstance(policy, Sliceable) or not policy.batch_shape:
        return [slice(None)]
    error_batch = getattr(loop.error, "batch_shape", torch.Size())
    batch = broadcast_batch(policy=policy.batch_shape, error=error_batch, process_noise=run.noise.batch_shape)
    totals = size * loop.x0.shape[0] * math.prod(batch)
    draws = size * loop.steps * TRIAL_CHUNK * 2 * loop.problem.state_dim
    room = max(run.budget // 4, run.budget - 2 * BLOCK_BYTES - draws)
    return chunk_slices(policy.batch_shape[0], totals, room)


@dataclass(frozen=True)
class _Request:
    """What a caller of :func:`simulate` asked for, checked.

    ``keep`` (None: by the budget), the memory budget in bytes, the receding horizon's steps, the
    plant's process noise and the number of trials whose states are sampled.
    """

    keep: str | None
    budget: int
    steps: int | None
    noise: ProcessNoise
    sample: int = 0


@dataclass(frozen=True)
class _Run:
    """How :func:`_simulate` runs.

    What it keeps (one of :data:`KEEP`), the receding horizon's steps (None: the shrinking horizon),
    the plant's process noise, the summary's quantile levels, the number of batch dims, the
    memory budget and the number of trials whose states are kept (all N with ``keep="states"``).
    """

    keep: str
    steps: int | None
    noise: ProcessNoise
    levels: tuple[float, ...]
    batch_dims: int
    budget: int
    sample: int = 0


@dataclass(frozen=True)
class _Loop:
    """One simulation's parts.

    The problem, the policy (or a slice of it), x₀, the error model, the generator, how it runs and
    the error's and the plant's draws (ξ, w).
    """

    problem: Problem
    policy: object
    x0: torch.Tensor
    error: object
    generator: torch.Generator | None
    run: _Run
    draws: tuple
    recompute: bool = False

    @property
    def steps(self) -> int:
        return self.run.steps or self.problem.horizon


def _dispatch(loop: _Loop, slices: list[slice]) -> Trajectories:
    """The linear-Gaussian fast path where it serves the request, else the stepped loop, sliced.

    Returns:
        The :class:`Trajectories` of the whole batch.
    """
    run = loop.run
    if _takes_fast_path(loop):
        blocks = linear_blocks(loop, run.steps is not None)
        return _join([_lean(totals, run) for totals in blocks])
    if len(slices) == 1:
        return _simulate(loop)
    state = loop.generator.get_state()  # each slice replays the policy's draws from one state
    parts = []
    for piece in slices:
        loop.generator.set_state(state)
        parts.append(_simulate(replace(loop, policy=loop.policy.batch_slice(piece))))
    return _join(parts)


def _takes_fast_path(loop: _Loop) -> bool:
    """Whether the linear-Gaussian fast path serves the loop.

    Returns:
        True for totals or a summary of the package's linear pieces with no sampled states.
    """
    run = loop.run
    return (
        run.keep in ("totals", "summary")
        and not run.sample
        and serves(loop.problem, loop.policy, loop.error, run.noise.batch_shape)
    )


def _draw(error, run: _Run, T: int, x0: torch.Tensor, generator) -> tuple:
    """The error's and the plant's draws (ξ, w) of T steps, made once and shared by every slice.

    Returns:
        (ξ, w), each (T, N, 1…, n) or None.
    """
    N = x0.shape[0]
    xi = None if error is None else error.draw(T, N, run.batch_dims, x0, generator)
    return xi, run.noise.draw(T, N, run.batch_dims, x0, generator)


_UNSLICED_WARNED: set[type] = set()


def _plan(problem, policy, x0, error, request: _Request, levels) -> tuple[_Run, list[slice]]:
    """How to run: what to keep, and the slices of the policy's leading batch dim.

    What to keep is ``keep``, None resolved against the budget; the slices of the policy's leading
    batch dim are those whose working memory fits the budget (one warning per policy class that
    cannot be sliced and exceeds it).

    Returns:
        (the :class:`_Run`, the list of slices).
    """
    policy_batch = getattr(policy, "batch_shape", torch.Size())
    noise, budget, steps = request.noise, request.budget, request.steps
    batch = broadcast_batch(
        policy=policy_batch, error=getattr(error, "batch_shape", torch.Size()), process_noise=noise.batch_shape
    )
    loops = x0.shape[0] * math.prod(batch)
    keep = _resolve_keep(request.keep, states_fit(problem, loops, x0.element_size(), budget, steps))
    total = x0.element_size() * per_loop(problem, keep, steps) * loops
    sliceable = isinstance(policy, Sliceable) and len(policy_batch) == len(batch) and len(batch) > 0
    slices = chunk_slices(batch[0], total, budget) if sliceable else [slice(None)]
    if not sliceable and total > budget and type(policy) not in _UNSLICED_WARNED:
        _UNSLICED_WARNED.add(type(policy))
        warnings.warn(
            f"simulate: {type(policy).__name__} has no batch_slice, so the sweep runs unsliced and needs about "
            f"{total / 2**20:.0f} MiB, above memory_budget ({budget / 2**20:.0f} MiB); give the policy "
            f"batch_slice(index) (torchbr.protocols.Sliceable) to bound it",
            RuntimeWarning,
            stacklevel=3,
        )
    sample = x0.shape[0] if keep == "states" else min(request.sample, x0.shape[0])
    return _Run(keep, steps, noise, levels, len(batch), budget, sample), slices


def _resolve_keep(keep, fit: bool) -> str:
    """``keep`` checked; None is "states" when they ``fit`` in the budget, else "summary".

    Returns:
        One of :data:`KEEP`.

    Raises:
        ValueError: ``keep`` is neither None nor one of :data:`KEEP`.
    """
    if keep is None:
        return "states" if fit else "summary"
    if keep not in KEEP:
        raise ValueError(f"keep: expected one of {', '.join(map(repr, KEEP))} or None, got {keep!r}")
    return keep


def _check_arguments(error, generator, steps, sample_states) -> None:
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
    if isinstance(sample_states, bool) or not isinstance(sample_states, int) or sample_states < 0:
        raise ValueError(f"sample_states: expected a non-negative integer (trials), got {sample_states!r}")


def _join(parts: list[Trajectories]) -> Trajectories:
    """Trajectories of consecutive slices of the leading batch dim, joined along it.

    Returns:
        The joined :class:`Trajectories`.
    """
    if len(parts) == 1:
        return parts[0]
    joined = {}
    for name in ("states", "estimates", "inputs", "costs", "per_trial"):
        pieces = [getattr(p, name) for p in parts]
        joined[name] = None if pieces[0] is None else torch.cat(pieces)
    summary = None if parts[0].summary is None else CostSummary.cat([p.summary for p in parts])
    return Trajectories(**joined, summary=summary)


def _lean(totals: torch.Tensor, run: _Run) -> Trajectories:
    """Trajectories holding the totals (*batch, N), or only their summary.

    Returns:
        :class:`Trajectories` with ``per_trial`` (``keep="totals"``) or ``summary``.
    """
    if run.keep == "totals":
        return Trajectories(per_trial=totals)
    return Trajectories(summary=CostSummary.of(totals, run.levels))


def _simulate(loop: _Loop) -> Trajectories:
    """One batch of :func:`simulate`, with the error's and the plant's draws (ξ, w) of ``loop``.

    Returns:
        The batch's :class:`Trajectories`, with what ``loop.run.keep`` asks for.
    """
    problem, policy, error, run = loop.problem, loop.policy, loop.error, loop.run
    T, N, k = loop.steps, loop.x0.shape[0], run.sample  # k: the trials whose states are kept
    keep_states = run.keep == "states" or k > 0
    batch = broadcast_batch(
        policy=getattr(policy, "batch_shape", torch.Size()),
        error=getattr(error, "batch_shape", torch.Size()),
        process_noise=run.noise.batch_shape,
    )
    x = loop.x0.reshape((N,) + (1,) * len(batch) + loop.x0.shape[-1:])
    xi, w = loop.draws
    estimator = as_estimator(error)
    x_hat, belief = (x, None) if estimator is None else estimator.start(x, xi[0])
    costs, kept = [], None
    accumulate = run.keep in ("totals", "summary")  # a running total instead of the per-step costs
    act = lambda x_hat, t: problem.saturate(policy(x_hat, t, generator=loop.generator))  # noqa: E731  (the bounds)
    for t in range(T):
        u = (recomputed(act, loop.generator) if loop.recompute else act)(x_hat, 0 if run.steps else t)
        stage = problem.cost.stage(x, u)
        costs = [costs[0] + stage] if accumulate and costs else costs + [stage]
        x_next = problem.dynamics(x, u) if w is None else problem.dynamics(x, u) + w[t]
        if keep_states:
            if kept is None:
                full = (k,) + tuple(torch.broadcast_shapes(batch, stage.shape[1:]))
                kept = _KeptSteps(
                    full, T, x, x_next, u, differentiable=any(v.requires_grad for v in (x_hat, u, x_next))
                )
            kept.put(t, x[:k], x_hat[:k], u[:k])
        x = x_next
        if t + 1 < T:
            x_hat, belief = (x, None) if estimator is None else estimator.step(belief, u, x, xi[t + 1])
    costs = [costs[0] + problem.cost.terminal(x)] if accumulate else costs + [problem.cost.terminal(x)]
    full = (N,) + tuple(torch.broadcast_shapes(batch, *(c.shape[1:] for c in costs)))
    if accumulate:
        out = _lean(costs[0].expand(full).movedim(0, -1), run)
    else:
        out = Trajectories(costs=torch.stack([c.expand(full) for c in costs], dim=-1).movedim(0, -2))
    if kept is not None:
        out.states, out.estimates, out.inputs = kept.tensors(x[:k])
    return out


class _KeptSteps:
    """The states, estimates and inputs of a closed loop, gathered step by step.

    Each is an (N, *batch, steps, k) tensor, returned as a (*batch, N, steps, k) view: written in
    place into buffers allocated once when nothing at the first step requires grad (one copy of the
    trajectories in memory), stacked at the end otherwise (autograd keeps one node per step).
    """

    def __init__(
        self, full: tuple, T: int, x: torch.Tensor, x_next: torch.Tensor, u: torch.Tensor, differentiable: bool
    ):
        self.full, self.lists = full, ([], [], []) if differentiable and torch.is_grad_enabled() else None
        if self.lists is None:
            n, m, dtype = x.shape[-1], u.shape[-1], torch.promote_types(x.dtype, x_next.dtype)
            shapes = ((T + 1, n, dtype), (T, n, dtype), (T, m, u.dtype))
            self.buffers = tuple(torch.empty(full + (k, d), dtype=dt, device=x.device) for k, d, dt in shapes)

    def put(self, t: int, x: torch.Tensor, x_hat: torch.Tensor, u: torch.Tensor) -> None:
        """Keep step t's state x_t, estimate x̂_t and input u_t."""
        if self.lists is not None:
            for seq, v in zip(self.lists, (x, x_hat, u)):
                seq.append(v)
            return
        for buf, v in zip(self.buffers, (x, x_hat, u)):
            buf[..., t, :] = v

    def tensors(self, x_last: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(states (…, N, T+1, n), estimates (…, N, T, n), inputs (…, N, T, m)), given x_T.

        Returns:
            The three tensors.
        """
        d = len(self.full)
        if self.lists is None:
            self.buffers[0][..., -1, :] = x_last
            return tuple(b.movedim(0, d - 1) for b in self.buffers)
        self.lists[0].append(x_last)
        return tuple(
            torch.stack([v.expand(self.full + v.shape[-1:]) for v in seq], dim=d).movedim(0, d - 1)
            for seq in self.lists
        )
