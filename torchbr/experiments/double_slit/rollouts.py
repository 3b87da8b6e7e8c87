"""The double slit's prior roll-outs at scale: batches advanced by one elementwise step, absorbed
roll-outs dropped, inputs made from counters (never stored), successes replayed through the problem."""

from __future__ import annotations

import functools
import time
import warnings
from dataclasses import dataclass

import torch

from torchbr.experiments.double_slit.scene import NARROW_SLIT, WIDE_SLIT, DoubleSlit, crossing_height, through
from torchbr.extensions import KernelBuildError, extension, has_compiler
from torchbr.systems.workspace import GOAL, MOVING, BoxWorkspace
from torchbr.threefry import key_from, normal_pair

#: Prior roll-outs drop their absorbed (crashed or arrived) members every this many steps: the
#: compaction costs more than stepping a few absorbed roll-outs, whose inputs come from their
#: counters, so the interval changes no result.
COMPACT_EVERY = 4


@dataclass
class Rollouts:
    """Successful prior roll-outs: ``inputs`` (S, T, 2) their input sequences, ``paths`` (S, T+1, 2),
    ``cost`` (S,) path lengths, ``crossing_y`` (S,) the height at which each first crossed x = 0.5;
    ``n_rollouts`` drawn in ``seconds``."""

    inputs: torch.Tensor
    paths: torch.Tensor
    cost: torch.Tensor
    crossing_y: torch.Tensor
    n_rollouts: int
    seconds: float

    @property
    def wide(self) -> torch.Tensor:
        """Which successes went through the wide slit, (S,)."""
        return through(self.crossing_y, WIDE_SLIT)

    @property
    def narrow(self) -> torch.Tensor:
        """Which successes went through the narrow slit, (S,)."""
        return through(self.crossing_y, NARROW_SLIT)

    @property
    def rollouts_per_second(self) -> float:
        return self.n_rollouts / self.seconds


def _prior_input(key: tuple, ids: torch.Tensor, counters: torch.Tensor, std: torch.Tensor):
    """The prior input (u_x, u_y) = std · (z_x, z_y) that roll-out ``ids`` draws at ``counters``
    under ``key``; ids, counters and std (..., 2) broadcast."""
    zx, zy = normal_pair(key, ids, counters, std.dtype)
    return zx * std[..., 0], zy * std[..., 1]


def _advance(workspace: BoxWorkspace, state: torch.Tensor, key: tuple, counter: torch.Tensor, std: torch.Tensor):
    """One step of roll-outs stored as rows (p_x, p_y, status, id) of ``state`` (4, n), each with
    its input from the counter (id, ``counter``); std (2,) this step's."""
    ux, uy = _prior_input(key, state[3].long(), counter, std)
    px, py, status, _ = workspace.step_components(state[0], state[1], state[2], ux, uy)
    return torch.stack((px, py, status, state[3]))


def _inputs_of(key: tuple, ids: torch.Tensor, first: torch.Tensor, std: torch.Tensor) -> torch.Tensor:
    """The (len(ids), T, 2) inputs that roll-outs ``ids`` of a batch drew, made again from their
    counters (id, first + t) by the rule :func:`_advance` uses; std (T, 2)."""
    counters = first + torch.arange(std.shape[0], dtype=torch.int64, device=ids.device)
    return torch.stack(_prior_input(key, ids[:, None], counters[None, :], std), -1)


@dataclass
class _Batch:
    """What one batch of roll-outs needs: the compiled or eager step, the workspace, the start (3,),
    the batch size, the key, the first counter and the prior's std (T, 2)."""

    advance: object
    workspace: BoxWorkspace
    start: torch.Tensor
    chunk: int
    key: tuple
    first: torch.Tensor
    std: torch.Tensor


def _successes(batch: _Batch) -> torch.Tensor:
    """The sorted ids of one batch's roll-outs that reach the goal."""
    std, chunk = batch.std, batch.chunk
    ids = torch.arange(chunk, dtype=std.dtype, device=std.device)
    state = torch.cat((batch.start[:, None].expand(3, chunk), ids[None]))
    arrived, T = [], std.shape[0]
    for t in range(T):
        state = batch.advance(batch.workspace, state, batch.key, batch.first + t, std[t])
        if (t + 1) % COMPACT_EVERY == 0 or t + 1 == T:  # absorbed roll-outs stay put until then
            arrived.append(state[3][state[2] == GOAL])
            state = state.index_select(1, torch.nonzero(state[2] == MOVING)[:, 0])
            if state.shape[1] == 0:
                break
    return torch.cat(arrived).sort().values


#: Values of ``prior_rollouts(backend=...)``.
BACKENDS = ("auto", "native", "compiled", "eager")


@functools.cache
def _kernel():
    """The double-slit kernel's module and None, or None and the build's error (kept: one try per process)."""
    try:
        return extension("box_rollouts", "prior_rollouts(backend='native')", "pass backend='compiled' or 'eager'"), None
    except KernelBuildError as exc:
        return None, exc


def _batch_rule(backend: str, workspace: BoxWorkspace, start: torch.Tensor, chunk: int, std: torch.Tensor):
    """(the function (key, first counter) → the sorted ids of one batch's roll-outs that reach the
    goal, the backend it runs): ``"auto"`` is native for float32 or float64 on a CPU that can
    build it (else, with one warning if the build fails, compiled)."""
    if backend not in BACKENDS:
        raise ValueError(f"backend: expected one of {', '.join(map(repr, BACKENDS))}, got {backend!r}")
    native_fits = std.device.type == "cpu" and std.dtype in (torch.float32, torch.float64)
    if backend == "auto" and not (native_fits and has_compiler()):
        backend = "compiled"
    if backend in ("auto", "native"):
        kernel, error = _kernel()
        if error is not None:
            if backend == "native":
                raise error
            warnings.warn(f"{error}; the compiled step runs instead", RuntimeWarning, stacklevel=3)
            return _batch_rule("compiled", workspace, start, chunk, std)
        scene = (workspace.obstacles.detach(), workspace.goal.detach(), *workspace.bounds)
        endpoint = workspace.goal_rule == "endpoint"

        def native(key, first):
            words = (int(key[0]), int(key[1]), int(first))
            reached = kernel.box_prior_rollouts(std, start, *scene, endpoint, *words, chunk, torch.get_num_threads())
            return torch.nonzero(reached)[:, 0]

        return native, "native"
    advance = torch.compile(_advance, dynamic=True) if backend == "compiled" else _advance
    return (lambda key, first: _successes(_Batch(advance, workspace, start, chunk, key, first, std))), backend


def prior_rollouts(
    setup: DoubleSlit,
    num_success: int,
    generator: torch.Generator | None = None,
    *,
    chunk: int = 1 << 18,
    max_rollouts: int = 10**9,
    backend: str = "auto",
) -> Rollouts:
    """Batches of ``chunk`` prior roll-outs until ``num_success`` reach the goal (the first ones found).

    The inputs are counter-based (:mod:`torchbr.threefry`, under a key drawn from ``generator``):
    roll-out i of batch j draws its step-t input from the counter (i, jT + t) inside the step,
    so no input is stored; the successes' sequences are made again from their counters and
    replayed eagerly through the problem (``rollout`` for the paths, ``sequence_cost`` for the
    lengths, finite only at the goal: a success that does not arrive there, a path within float
    rounding of a box, is left out with a warning). The compiled and eager steps advance a batch
    as one (4, chunk) tensor of rows p_x, p_y, status and roll-out id, and every
    ``COMPACT_EVERY`` steps keep only the roll-outs still moving (a crashed or arrived roll-out is
    absorbed; about half are gone by step 50). Memory is a few rows of ``chunk`` numbers, whatever
    the count.

    Args:
        setup: the double slit (:func:`~torchbr.experiments.double_slit.double_slit`).
        num_success: how many successes to collect.
        generator: seeds the counter-based key.
        chunk: roll-outs per batch (1 … 2**24).
        max_rollouts: stop after this many roll-outs even with fewer successes.
        backend: how a batch runs: ``"native"`` (a C++ kernel whose vector lanes each run one
            roll-out to its end and then take the next, on torch's thread count, nothing kept but
            which arrive; built on first use and cached; float32 or float64 on a CPU with a C++
            compiler and ninja), ``"compiled"`` (the elementwise step through ``torch.compile``,
            any device; ``seconds`` includes the compilation), ``"eager"`` (plain torch), or
            ``"auto"``: native where it serves and builds (one warning if the build fails), else
            compiled. All give the same roll-outs up to float rounding.

    Raises:
        ValueError: ``chunk`` out of range, more counters than 2**32, or an unknown ``backend``.
        KernelBuildError: ``backend="native"`` and the kernel does not build.
    """
    workspace, T = setup.problem.dynamics, setup.problem.horizon
    if not 0 < chunk <= 2**24 or (max_rollouts // chunk + 1) * T >= 2**32:
        raise ValueError(f"chunk: expected 1 … 2**24 roll-outs per batch and fewer than 2**32 counters, got {chunk}")
    std, start = setup.prior.stddev, setup.start
    successes, backend = _batch_rule(backend, workspace, start, chunk, std)
    inputs_of = torch.compile(_inputs_of, dynamic=True) if backend == "compiled" else _inputs_of
    key = key_from(generator, std.device)
    kept, n, found, start_time = [], 0, 0, time.perf_counter()
    while found < num_success and n < max_rollouts:
        first = torch.tensor((n // chunk) * T, dtype=torch.int64, device=std.device)
        succeeded = successes(key, first)
        if succeeded.numel():
            kept.append(inputs_of(key, succeeded.long(), first, std))
            found += succeeded.numel()
        n += chunk
    inputs = torch.cat(kept)[:num_success] if kept else torch.zeros(0, T, 2, dtype=std.dtype, device=std.device)
    paths = setup.problem.rollout(start, inputs)[..., :2]
    cost = setup.problem.sequence_cost(start, inputs)
    arrived = torch.isfinite(cost)
    if not bool(arrived.all()):  # a path within float rounding of a box, rounded the other way
        warnings.warn(
            f"prior_rollouts: {int((~arrived).sum())} of {len(cost)} successes of the {backend} step did not reach "
            "the goal when replayed eagerly (a path within float rounding of a box); they are left out",
            RuntimeWarning,
            stacklevel=2,
        )
        inputs, paths, cost = inputs[arrived], paths[arrived], cost[arrived]
    return Rollouts(inputs, paths, cost, crossing_height(paths), n, time.perf_counter() - start_time)
