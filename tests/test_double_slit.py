"""Double slit: segment-box geometry, the absorbing workspace, the offline route statistics."""

import functools
import math
from dataclasses import replace

import pytest
import torch
from conftest import needs_compiler

from torchbr import Problem
from torchbr.costs import PathLengthCost
from torchbr.experiments import double_slit as ds
from torchbr.experiments.double_slit import DOUBLE_SLIT_OBSTACLES, rollouts
from torchbr.extensions import KernelBuildError, extension
from torchbr.systems.workspace import CRASHED, GOAL, MOVING, BoxWorkspace, segment_box_entry
from torchbr.threefry import key_from

F64 = torch.float64
WALL = torch.tensor(DOUBLE_SLIT_OBSTACLES, dtype=F64)


def _hits(p, d):
    return bool(torch.isfinite(segment_box_entry(torch.tensor(p, dtype=F64), torch.tensor(d, dtype=F64), WALL)).any())


@pytest.mark.parametrize(
    "p, d, hit",
    [
        ((0.4, 0.115), (0.2, 0.0), False),  # straight through the narrow slit
        ((0.4, 0.7), (0.2, 0.0), False),  # straight through the wide slit
        ((0.4, 0.3), (0.2, 0.0), True),  # into the middle piece
        ((0.4, 0.35), (0.2, 0.3), True),  # diagonally into the middle piece
        ((0.4, 0.45), (0.2, 0.3), False),  # diagonally through the wide slit
        ((0.525, 0.6), (0.0, -0.1), True),  # slides down the face past the corner (0.525, 0.53)
        ((0.4, 0.1), (0.2, 0.0), True),  # along the top face of the lowest piece: tangent counts
        ((0.45, 0.2), (0.02, 0.0), False),  # stops short of the wall
        ((0.4, 0.0), (0.0, 0.3), False),  # parallel to the wall, beside it
        ((0.475, 0.95), (0.0, 0.02), True),  # starts on a face
    ],
)
def test_segment_box_cases(p, d, hit):
    assert _hits(p, d) == hit


def test_grazing_a_corner_counts_as_a_hit():
    box = torch.tensor([[0.25, 0.25, 0.5, 0.5]], dtype=F64)  # exact binary corners
    graze = segment_box_entry(torch.tensor([0.25, 0.75], dtype=F64), torch.tensor([0.5, -0.5], dtype=F64), box)
    assert float(graze[0]) == 0.5  # touches only the corner (0.5, 0.5)
    miss = segment_box_entry(torch.tensor([0.3125, 0.75], dtype=F64), torch.tensor([0.5, -0.5], dtype=F64), box)
    assert math.isinf(float(miss[0]))


def test_entry_parameter_and_batching():
    p = torch.tensor([[0.4, 0.3], [0.4, 0.7]], dtype=F64)[:, None, :].expand(2, 5, 2)
    d = torch.tensor([0.2, 0.0], dtype=F64)
    t = segment_box_entry(p, d, WALL)
    assert t.shape == (2, 5, 3)
    torch.testing.assert_close(t[0, :, 1], torch.full((5,), 0.375, dtype=F64))
    assert bool(torch.isinf(t[1]).all())


def test_workspace_absorbs_at_goal_and_on_crash():
    ws = BoxWorkspace(WALL, torch.tensor([0.7625, 0.0, 1.0, 0.2], dtype=F64))
    cost = PathLengthCost(ws)
    x = torch.tensor(
        [[0.7, 0.1, MOVING], [0.4, 0.3, MOVING], [0.95, 0.5, MOVING], [0.2, 0.2, MOVING], [0.8, 0.1, GOAL]], dtype=F64
    )
    u = torch.tensor([[0.125, 0.0], [0.2, 0.0], [0.1, 0.0], [0.01, 0.0], [0.1, 0.1]], dtype=F64)
    nxt, length = ws.step(x, u)
    torch.testing.assert_close(nxt[0], torch.tensor([0.7625, 0.1, GOAL], dtype=F64))  # stops at entry
    assert float(length[0]) == pytest.approx(0.0625)
    assert nxt[1, 2] == CRASHED and torch.equal(nxt[1, :2], x[1, :2])  # stays put
    assert nxt[2, 2] == CRASHED  # left [0, 1]²
    torch.testing.assert_close(nxt[3], torch.tensor([0.21, 0.2, MOVING], dtype=F64))
    assert torch.equal(nxt[4], x[4]) and float(length[4]) == 0.0  # absorbed
    c = cost.stage(x, u)
    assert math.isinf(c[1]) and math.isinf(c[2]) and float(c[3]) == pytest.approx(0.01) and float(c[4]) == 0
    term = cost.terminal(nxt)
    assert float(term[0]) == 0.0 and bool(torch.isinf(term[1:4]).all())


@pytest.mark.slow
def test_the_compiled_and_the_eager_step_agree():
    """The compiled and the eager step on the same counter-based inputs: every roll-out's outcome
    agrees, but for the rare path that grazes a box within float32 rounding (which compiled and
    eager code may round either way, differently on each CPU). Slow tier: compiling the step
    (its counter-based generator unrolled) takes about a minute on a machine without the compile
    cache; the fast tier runs the same roll-outs eagerly."""
    setup = ds.double_slit()
    key, std, T, chunk = key_from(torch.Generator().manual_seed(0), None), setup.prior.stddev, 100, 1 << 14
    finals = []
    for advance in (torch.compile(rollouts._advance, dynamic=True), rollouts._advance):
        state = torch.cat((setup.start[:, None].expand(3, chunk), torch.arange(chunk, dtype=std.dtype)[None]))
        for t in range(T):
            state = advance(setup.problem.dynamics, state, key, torch.tensor(t), std[t])
        finals.append(state)
    same = finals[0][2] == finals[1][2]
    assert float(same.float().mean()) >= 0.999 and {0.0, 2.0} <= set(finals[1][2].tolist())
    torch.testing.assert_close(finals[0][:2, same], finals[1][:2, same], rtol=1e-4, atol=1e-4)
    compiled = ds.prior_rollouts(setup, 30, torch.Generator().manual_seed(0), backend="compiled")
    eager = ds.prior_rollouts(setup, 30, torch.Generator().manual_seed(0), backend="eager")
    torch.testing.assert_close(compiled.cost, eager.cost, rtol=1e-4, atol=1e-4)


def _eager_reached(setup, key, first, chunk):
    """Which of a batch's roll-outs reach the goal, by the eager step: (chunk,) bool."""
    batch = rollouts._Batch(
        rollouts._advance, setup.problem.dynamics, setup.start, chunk, key, first, setup.prior.stddev
    )
    reached = torch.zeros(chunk, dtype=torch.bool)
    reached[rollouts._successes(batch).long()] = True
    return reached


@needs_compiler
@pytest.mark.integration
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("goal_rule", ["endpoint", "segment"])
def test_the_native_kernel_finds_the_eager_steps_successes(dtype, goal_rule):
    """The C++ kernel against the eager step, batch by batch on the same counter-based inputs, in
    the double slit with the goal widened to the whole right side (so that many roll-outs arrive
    and many crash): the same roll-outs reach the goal but for a path grazing a box within float
    rounding; the collected successes are the eager ones; an absorbed start stays so."""
    kernel = extension("box_rollouts", "test", "")
    slit = ds.double_slit(dtype, goal_rule=goal_rule)
    ws = BoxWorkspace(slit.problem.dynamics.obstacles, torch.tensor([0.6, 0.0, 1.0, 1.0]), goal_rule=goal_rule)
    setup = replace(slit, problem=Problem(ws, PathLengthCost(ws), 100))
    std, chunk = setup.prior.stddev, 3 << 12  # + 5 below: not a multiple of the lanes
    key = key_from(torch.Generator().manual_seed(1), None)
    scene = (ws.obstacles, ws.goal, *ws.bounds, goal_rule == "endpoint")
    disagree, arrived = 0, 0
    for first in (0, 700):
        native = kernel.box_prior_rollouts(std, setup.start, *scene, int(key[0]), int(key[1]), first, chunk + 5, 1)
        two = kernel.box_prior_rollouts(std, setup.start, *scene, int(key[0]), int(key[1]), first, chunk + 5, 2)
        assert torch.equal(native, two)  # the threads share the work, not the answer
        eager = _eager_reached(setup, key, torch.tensor(first), chunk + 5)
        disagree, arrived = disagree + int((native != eager).sum()), arrived + int(eager.sum())
    assert disagree <= 2 and arrived > 200
    for status, expect in ((1.0, True), (2.0, False)):
        start = setup.start.clone()
        start[2] = status
        assert kernel.box_prior_rollouts(std, start, *scene, 1, 2, 0, 7, 1).tolist() == [expect] * 7
    open_field = BoxWorkspace(torch.zeros(0, 4, dtype=dtype), ws.goal, goal_rule=goal_rule)  # no obstacles
    bare = replace(setup, problem=Problem(open_field, PathLengthCost(open_field), 100))
    for few in (5, 37):  # fewer roll-outs than lanes, and lanes refilled a few times
        words = (int(key[0]), int(key[1]), 3)
        native = kernel.box_prior_rollouts(
            std, setup.start, open_field.obstacles, ws.goal, 0.0, 1.0, *scene[-1:], *words, few, 1
        )
        assert torch.equal(native, _eager_reached(bare, key, torch.tensor(3), few))
    assert rollouts._batch_rule("auto", ws, setup.start, chunk, std)[1] == "native"
    native = ds.prior_rollouts(setup, 50, torch.Generator().manual_seed(0), chunk=chunk, backend="native")
    eager = ds.prior_rollouts(setup, 50, torch.Generator().manual_seed(0), chunk=chunk, backend="eager")
    assert native.n_rollouts == eager.n_rollouts and torch.equal(native.inputs, eager.inputs)


def test_prior_rollouts_names_an_unknown_backend():
    with pytest.raises(ValueError, match="backend: expected one of 'auto', 'native', 'compiled', 'eager'"):
        ds.prior_rollouts(ds.double_slit(), 1, backend="jax")


@pytest.mark.integration
def test_prior_rollouts_keep_their_paths_and_the_wide_slit_is_preferred_at_low_beta():
    setup = ds.double_slit()
    roll = ds.prior_rollouts(setup, 30, torch.Generator().manual_seed(0), backend="eager")
    # The kept input sequences, run through the problem's own roll-out and cost, give the paths.
    states = setup.problem.rollout(setup.start, roll.inputs)
    torch.testing.assert_close(states[..., :2], roll.paths)
    assert bool((states[:, -1, 2] == GOAL).all())
    torch.testing.assert_close(setup.problem.sequence_cost(setup.start, roll.inputs), roll.cost)
    assert len(roll.cost) == 30 and roll.n_rollouts > 30
    assert bool((roll.wide | roll.narrow).all())  # every success went through a slit
    assert bool(torch.isfinite(roll.cost).all()) and bool((roll.cost > 0.6).all())
    table = ds.route_statistics(roll, torch.tensor([0.0, 8.0]))
    torch.testing.assert_close(table.ess[0], torch.tensor(30.0))
    gap = table.p_wide[0] - table.p_wide[1]
    assert float(gap) > 3 * float((table.p_wide_se**2).sum().sqrt()), (table.p_wide, table.p_wide_se)
    assert float(table.cost_mean[1]) < float(table.cost_mean[0])


def test_sequence_cost_equals_stage_and_terminal_sums():
    setup = ds.double_slit(torch.float64)
    gen = torch.Generator().manual_seed(3)
    U = 0.05 * torch.randn(64, 100, 2, generator=gen, dtype=F64) + torch.tensor([0.008, -0.003], dtype=F64)
    problem = setup.problem
    states = problem.rollout(setup.start, U)
    by_steps = problem.cost.stage(states[..., :-1, :], U).sum(-1) + problem.cost.terminal(states[..., -1, :])
    torch.testing.assert_close(problem.sequence_cost(setup.start, U), by_steps)
    assert bool(torch.isfinite(by_steps).any()) and bool(torch.isinf(by_steps).any())


@pytest.mark.integration
def test_closed_loop_with_zero_and_nonzero_noise():
    setup = ds.double_slit()
    table = ds.closed_loop_study(setup, torch.tensor([0.0, 8.0]), torch.tensor([0.0, 1e-3]), trials=3, num_samples=64)
    for name in ("success", "crash", "timeout", "wide", "narrow"):
        value = getattr(table, name)
        assert value.shape == (2, 2) and bool(((value >= 0) & (value <= 1)).all())
        assert bool(torch.isclose(value * 3, (value * 3).round()).all())  # fractions of the 3 trials
    # A success travels at least the straight line from the start to the goal box.
    shortest = math.hypot(
        ds.DOUBLE_SLIT_GOAL[0] - ds.DOUBLE_SLIT_START[0], ds.DOUBLE_SLIT_START[1] - ds.DOUBLE_SLIT_GOAL[3]
    )
    assert bool((table.length[torch.isfinite(table.length)] >= shortest).all())


def test_goal_rules_differ_exactly_on_crafted_segments():
    goal = torch.tensor([0.7625, 0.0, 1.0, 0.2], dtype=F64)
    x = torch.tensor([[0.7, 0.1, MOVING], [0.75, 0.15, MOVING], [0.2, 0.2, MOVING]], dtype=F64)
    u = torch.tensor([[0.125, 0.0], [0.1, 0.1], [0.01, 0.0]], dtype=F64)
    seg, seg_len = BoxWorkspace(WALL, goal).step(x, u)
    end, end_len = BoxWorkspace(WALL, goal, goal_rule="endpoint").step(x, u)
    # Ends inside the goal: the segment rule stops at the boundary and charges the way there, the
    # endpoint rule arrives at the end point and charges nothing.
    torch.testing.assert_close(seg[0], torch.tensor([0.7625, 0.1, GOAL], dtype=F64))
    torch.testing.assert_close(end[0], torch.tensor([0.825, 0.1, GOAL], dtype=F64))
    assert float(seg_len[0]) == pytest.approx(0.0625) and float(end_len[0]) == 0.0
    # Crosses a corner of the goal and ends outside it: arrived for one rule, still moving for the other.
    step = math.hypot(0.1, 0.1)
    assert seg[1, 2] == GOAL and float(seg_len[1]) == pytest.approx(0.125 * step)
    torch.testing.assert_close(end[1], torch.tensor([0.85, 0.25, MOVING], dtype=F64))
    assert float(end_len[1]) == pytest.approx(step)
    # Away from the goal the rules agree.
    assert torch.equal(seg[2], end[2]) and torch.equal(seg_len[2], end_len[2])
    with pytest.raises(ValueError, match="goal_rule"):
        BoxWorkspace(WALL, goal, goal_rule="centre")


def test_auto_falls_back_to_the_compiled_step_when_the_kernel_does_not_build(monkeypatch):
    """``backend="auto"`` warns once and runs the compiled step (here torch.compile stubbed out to
    keep the test fast); ``backend="native"`` raises the build error."""

    def fail(*args):
        raise KernelBuildError("prior_rollouts(backend='native'): building the C++ kernel box_rollouts.cpp failed")

    monkeypatch.setattr(rollouts, "extension", fail)
    monkeypatch.setattr(rollouts, "has_compiler", lambda: True)
    rollouts._kernel.cache_clear()
    monkeypatch.setattr(rollouts, "_kernel", functools.cache(rollouts._kernel.__wrapped__))
    compiled = []
    monkeypatch.setattr(rollouts.torch, "compile", lambda f, **kw: compiled.append(f) or f)
    setup = ds.double_slit()
    with pytest.warns(RuntimeWarning, match="box_rollouts.cpp failed; the compiled step runs instead"):
        roll = ds.prior_rollouts(setup, 1, torch.Generator().manual_seed(0), chunk=1 << 14, max_rollouts=1 << 14)
    assert rollouts._advance in compiled and roll.n_rollouts == 1 << 14
    with pytest.raises(KernelBuildError, match="box_rollouts.cpp failed"):
        ds.prior_rollouts(setup, 1, backend="native")


def test_auto_picks_the_native_kernel_only_where_it_serves(monkeypatch):
    """float32 and float64 on a CPU with a compiler: native; float16, or no compiler: compiled."""
    monkeypatch.setattr(rollouts.torch, "compile", lambda f, **kw: f)
    slit = ds.double_slit()
    ws, start = slit.problem.dynamics, slit.start
    pick = lambda std: rollouts._batch_rule("auto", ws, start, 16, std)[1]  # noqa: E731
    assert pick(slit.prior.stddev.half()) == "compiled"
    monkeypatch.setattr(rollouts, "has_compiler", lambda: False)
    assert pick(slit.prior.stddev) == "compiled"
