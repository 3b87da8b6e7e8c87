"""Closed-loop simulation against the exact moments; grids, seeds, common random numbers."""

import math

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from lq_random import random_lq

import torchbr as br
from torchbr import closed_loop
from torchbr.analytic import moments_cost
from torchbr.distributions import sample_mvn

SIGMA2 = torch.tensor([0.0, 1.0, 9.0], dtype=torch.float64)


def _x0(dist, n, seed):
    return sample_mvn(dist, n, torch.Generator().manual_seed(seed))


@pytest.fixture(params=[None, 7], ids=["one-chunk", "chunks-of-7"])
def trial_chunk(request, monkeypatch):
    """None: simulate's own chunk of trials (every test's trials in one); 7: chunks of 7 trials,
    each from its own seed, so the chunked path meets the same checks."""
    if request.param is not None:
        monkeypatch.setattr(closed_loop, "TRIAL_CHUNK", request.param)
    return request.param


@pytest.mark.parametrize("controller", ["lqr", "lqbr"])
@pytest.mark.parametrize("with_error", [False, True])
def test_simulate_agrees_with_expected_cost_within_4_se(paper, controller, with_error, trial_chunk):
    problem = paper.problem
    if controller == "lqr":
        policy = br.LQR(problem)
    else:
        policy = br.LQBR(problem, paper.prior, torch.tensor([[20.0], [300.0], [1e6]], dtype=torch.float64))
    error = br.GaussianError(SIGMA2, paper.error_scale) if with_error else None
    exact = br.expected_cost(problem, policy, paper.x0, error)
    trials = 4000
    gen = torch.Generator().manual_seed(7)
    total = br.simulate(problem, policy, _x0(paper.x0, trials, 3), error, generator=gen).total_cost
    se = total.std(-1) / math.sqrt(trials)
    assert total.shape == exact.shape + (trials,)
    z = (total.mean(-1) - exact) / se
    assert bool((z.abs() < 4).all()), z


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 10_000), n=st.integers(1, 4), m=st.integers(1, 3), horizon=st.integers(1, 6))
def test_online_cost_by_adjoint_equals_cost_of_the_error_moments(seed, n, m, horizon):
    """J_off + tr(GΣ_e) (one backward pass) against the forward moment recursion with Σ_e inside."""
    lq = random_lq(seed, n, m, horizon)
    beta = torch.tensor([0.0, 0.7, 40.0, math.inf], dtype=torch.float64)[:, None]
    sigma2 = torch.tensor([0.0, 0.2, 3.0], dtype=torch.float64)
    scale = torch.rand(n, generator=torch.Generator().manual_seed(seed), dtype=torch.float64) + 0.1
    error = br.GaussianError(sigma2, scale)
    policy = br.LQBR(lq.problem, lq.prior, beta)
    direct = moments_cost(lq.problem, br.closed_loop_moments(lq.problem, policy, lq.x0, error))
    torch.testing.assert_close(br.expected_cost(lq.problem, policy, lq.x0, error), direct, rtol=1e-10, atol=1e-10)


def test_simulate_agrees_with_exact_on_random_problems_with_offsets():
    lq = random_lq(11, 3, 2, 5)
    beta = torch.tensor([0.0, 0.5, 5.0, math.inf], dtype=torch.float64)[:, None]
    error = br.GaussianError(torch.tensor([0.0, 0.3], dtype=torch.float64), torch.ones(3, dtype=torch.float64))
    policy = br.LQBR(lq.problem, lq.prior, beta)
    exact = br.expected_cost(lq.problem, policy, lq.x0, error)
    trials = 20_000
    total = br.simulate(
        lq.problem, policy, _x0(lq.x0, trials, 1), error, generator=torch.Generator().manual_seed(2)
    ).total_cost
    z = (total.mean(-1) - exact) / (total.std(-1) / math.sqrt(trials))
    assert bool((z.abs() < 4).all()), z


def test_grid_in_one_call_equals_point_by_point(paper):
    problem, prior = paper.problem, paper.prior
    beta = torch.tensor([10.0, 100.0, math.inf], dtype=torch.float64)
    error = br.GaussianError(SIGMA2, paper.error_scale)
    grid_policy = br.LQBR(problem, prior, beta[:, None])
    grid_exact = br.expected_cost(problem, grid_policy, paper.x0, error)
    assert grid_exact.shape == (3, 3)
    x0 = _x0(paper.x0, 64, 0)
    grid_sim = br.simulate(problem, grid_policy, x0, error, generator=torch.Generator().manual_seed(5))
    assert grid_sim.states.shape == (3, 3, 64, 13, 6)
    assert grid_sim.inputs.shape == (3, 3, 64, 12, 2)
    assert grid_sim.costs.shape == (3, 3, 64, 13)
    for i, b in enumerate(beta.tolist()):
        point_policy = br.LQBR(problem, prior, b)
        for j, s in enumerate(SIGMA2.tolist()):
            point_error = br.GaussianError(s, paper.error_scale)
            torch.testing.assert_close(
                br.expected_cost(problem, point_policy, paper.x0, point_error), grid_exact[i, j], rtol=1e-12, atol=0
            )
            sim = br.simulate(problem, point_policy, x0, point_error, generator=torch.Generator().manual_seed(5))
            torch.testing.assert_close(sim.states, grid_sim.states[i, j], rtol=1e-10, atol=1e-10)
            torch.testing.assert_close(sim.total_cost, grid_sim.total_cost[i, j], rtol=1e-10, atol=1e-10)


def test_same_seed_same_trajectories_and_common_noise_across_controllers(paper):
    problem = paper.problem
    error = br.GaussianError(4.0, paper.error_scale)
    x0 = _x0(paper.x0, 32, 0)
    policy = br.LQBR(problem, paper.prior, 50.0)
    a = br.simulate(problem, policy, x0, error, generator=torch.Generator().manual_seed(9))
    b = br.simulate(problem, policy, x0, error, generator=torch.Generator().manual_seed(9))
    c = br.simulate(problem, policy, x0, error, generator=torch.Generator().manual_seed(10))
    assert torch.equal(a.states, b.states) and torch.equal(a.inputs, b.inputs)
    assert not torch.equal(a.states, c.states)
    # LQR and LQBR(β = ∞) meet the same estimation errors: identical closed loops.
    lqr = br.simulate(problem, br.LQR(problem), x0, error, generator=torch.Generator().manual_seed(9))
    inf = br.simulate(
        problem, br.LQBR(problem, paper.prior, math.inf), x0, error, generator=torch.Generator().manual_seed(9)
    )
    torch.testing.assert_close(lqr.states, inf.states, rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(lqr.estimates - lqr.states[..., :-1, :], inf.estimates - inf.states[..., :-1, :])


def test_an_error_model_with_only_draw_and_perturb_runs_like_the_built_in_one(paper):
    """A user's model following the ErrorModel rules alone (no start/step) gives the closed loops
    of the GaussianError it delegates to."""

    class Perturbing:
        def __init__(self, inner):
            self.inner, self.batch_shape = inner, inner.batch_shape

        def draw(self, *args):
            return self.inner.draw(*args)

        def perturb(self, x, draws):
            return self.inner.perturb(x, draws)

    error = br.GaussianError(torch.tensor([1.0, 4.0], dtype=torch.float64), paper.error_scale)
    policy = br.LQBR(paper.problem, paper.prior, torch.tensor([[50.0], [200.0]], dtype=torch.float64))
    x0 = _x0(paper.x0, 16, 0)
    runs = [
        br.simulate(paper.problem, policy, x0, model, generator=torch.Generator().manual_seed(3))
        for model in (error, Perturbing(error))
    ]
    assert torch.equal(runs[0].estimates, runs[1].estimates) and torch.equal(runs[0].costs, runs[1].costs)


def test_estimation_noise_is_independent_across_trials_and_steps(paper):
    error = br.GaussianError(1.0, paper.error_scale)
    x0 = paper.x0.mean.expand(4000, 6).clone()
    sim = br.simulate(paper.problem, br.LQR(paper.problem), x0, error, generator=torch.Generator().manual_seed(0))
    e = (sim.estimates - sim.states[..., :-1, :]) / paper.error_scale.sqrt()
    # Different trials and different steps get different draws (the paper's code reused one).
    assert float(e[0].sub(e[1]).abs().min()) > 0
    corr_trials = torch.corrcoef(torch.stack((e[:2000, 0, 0], e[2000:, 0, 0])))[0, 1]
    corr_steps = torch.corrcoef(torch.stack((e[:, 0, 0], e[:, 1, 0])))[0, 1]
    assert abs(float(corr_trials)) < 0.1 and abs(float(corr_steps)) < 0.1
    assert float(e.std()) == pytest.approx(1.0, rel=0.05)


def test_gradients_flow_through_simulate_to_beta(paper):
    problem, x0 = paper.problem, _x0(paper.x0, 256, 0)
    error = br.GaussianError(1.0, paper.error_scale)

    def mean_cost(beta):
        policy = br.LQBR(problem, paper.prior, beta)
        return br.simulate(problem, policy, x0, error, generator=torch.Generator().manual_seed(3)).total_cost.mean()

    beta = torch.nn.Parameter(torch.tensor(80.0, dtype=torch.float64))
    policy = br.LQBR(problem, paper.prior, beta)
    assert any(p is beta for p in policy.parameters())
    mean_cost(beta).backward()
    h = 1e-3
    with torch.no_grad():
        fd = (
            mean_cost(torch.tensor(80.0 + h, dtype=torch.float64))
            - mean_cost(torch.tensor(80.0 - h, dtype=torch.float64))
        ) / (2 * h)
    assert beta.grad is not None and torch.isfinite(beta.grad)
    torch.testing.assert_close(beta.grad, fd, rtol=1e-4, atol=1e-8)


def test_simulate_runs_the_nonlinear_quadrotor_with_a_linear_policy(paper):
    quad = br.PlanarQuadrotor()
    hover = quad.hover_input()
    cost = br.QuadraticCost(
        0.1 * torch.eye(6, dtype=torch.float64),
        0.01 * torch.eye(2, dtype=torch.float64),
        10 * torch.eye(6, dtype=torch.float64),
        u_ref=hover,
    )
    nonlinear = br.Problem(quad, cost, 12)
    lqr = br.LQR(paper.problem)
    shifted = br.LinearGaussianPolicy(lqr.K, lqr.eta_mean + hover)
    sim = br.simulate(nonlinear, shifted, _x0(paper.x0, 16, 0))
    assert sim.states.shape == (16, 13, 6)
    assert float(sim.states[:, -1, :2].abs().max()) < float(sim.states[:, 0, :2].abs().max())


@pytest.mark.parametrize("controller", ["lqbr", "svmpc"])
def test_a_sweep_chunked_to_a_memory_budget_equals_the_unchunked_sweep(paper, controller, trial_chunk):
    problem = paper.problem
    beta = torch.tensor([0.0, 30.0, 1e3, 1e6, math.inf], dtype=torch.float64)[:, None]
    if controller == "lqbr":
        policy, trials = br.LQBR(problem, paper.prior, beta), 64
    else:
        policy, trials = br.SVMPC(problem, paper.prior, beta, num_particles=3, iterations=4, lr=0.05, clip=1.0), 4
    error = br.GaussianError(SIGMA2, paper.error_scale)
    x0 = _x0(paper.x0, trials, 5)
    whole = br.simulate(problem, policy, x0, error, generator=torch.Generator().manual_seed(9))
    one_loop = whole.total_cost.element_size() * (problem.horizon + 1) * (2 * 6 + 2 + 1)
    budget = 2 * one_loop * trials * SIGMA2.numel()  # two β per slice: three slices
    sliced = br.simulate(
        problem, policy, x0, error, torch.Generator().manual_seed(9), keep="states", memory_budget=budget
    )
    # Bit for bit in one chunk; chunks of 7 trials leave a cost's sum to round as its shape's tail does.
    exact = 0 if trial_chunk is None else 1e-13
    for name in ("states", "estimates", "inputs", "costs"):
        torch.testing.assert_close(getattr(sliced, name), getattr(whole, name), rtol=exact, atol=0)
    costs_only = br.simulate(
        problem, policy, x0, error, generator=torch.Generator().manual_seed(9), keep="costs", memory_budget="1KiB"
    )
    assert costs_only.states is None and costs_only.inputs is None
    torch.testing.assert_close(costs_only.total_cost, whole.total_cost, rtol=exact, atol=0)
    for keep in ("totals", "summary"):  # summed during the run: equal to rounding
        lean = br.simulate(
            problem, policy, x0, error, torch.Generator().manual_seed(9), keep=keep, memory_budget="1KiB"
        )
        assert lean.states is None and lean.costs is None
        if keep == "totals":
            torch.testing.assert_close(lean.total_cost, whole.total_cost, rtol=1e-12, atol=0)
        else:
            _assert_summary_of(lean.summary, whole.total_cost)


def _assert_summary_of(summary, totals):
    assert summary.count == totals.shape[-1] and summary.quantiles.shape == totals.shape[:-1] + (3,)
    torch.testing.assert_close(summary.mean, totals.mean(-1), rtol=1e-12, atol=0)
    torch.testing.assert_close(summary.se, totals.std(-1) / math.sqrt(totals.shape[-1]), rtol=1e-10, atol=0)
    levels = torch.tensor(summary.levels, dtype=totals.dtype)
    torch.testing.assert_close(
        summary.quantiles, torch.quantile(totals, levels, dim=-1).movedim(0, -1), rtol=1e-10, atol=0
    )


def test_the_default_keeps_the_states_when_they_fit_and_a_summary_when_not(paper):
    policy = br.LQBR(paper.problem, paper.prior, torch.tensor([1.0, 1e3], dtype=torch.float64)[:, None])
    x0, error = _x0(paper.x0, 32, 1), br.GaussianError(SIGMA2, paper.error_scale)
    small = br.simulate(paper.problem, policy, x0, error, torch.Generator().manual_seed(3))
    large = br.simulate(paper.problem, policy, x0, error, torch.Generator().manual_seed(3), memory_budget="4KiB")
    assert small.states is not None and large.states is None and large.costs is None
    _assert_summary_of(large.summary, small.total_cost)
    with pytest.raises(ValueError, match="keep='totals'"):
        large.total_cost
    with pytest.raises(ValueError, match="keep: expected one of"):
        br.simulate(paper.problem, policy, x0, error, keep="everything")
    for bad in ((0.5, 1.5), (), "median"):
        with pytest.raises(ValueError, match="quantiles"):
            br.simulate(paper.problem, policy, x0, error, keep="summary", quantiles=bad)
    one = br.simulate(paper.problem, policy, x0, error, torch.Generator().manual_seed(3), keep="summary", quantiles=0.5)
    half = torch.quantile(small.total_cost, 0.5, dim=-1)
    torch.testing.assert_close(one.summary.quantiles[..., 0], half, rtol=1e-12, atol=0)


def test_memory_budget_errors_name_the_argument(paper):
    policy = br.LQR(paper.problem)
    x0 = _x0(paper.x0, 2, 0)
    for bad in (0, -1.0, "lots", "4 parsecs", True):
        with pytest.raises(ValueError, match="memory_budget"):
            br.simulate(paper.problem, policy, x0, memory_budget=bad)


def test_budget_parsing_and_slices():
    from torchbr.chunking import DEFAULT_MEMORY_BUDGET, chunk_slices, parse_budget

    assert parse_budget(None) == DEFAULT_MEMORY_BUDGET == 4 * 2**30
    assert parse_budget("512MiB") == 2**29 and parse_budget("4 GB") == 4 * 10**9 and parse_budget(1e6) == 10**6
    assert chunk_slices(10, 100, 1000) == [slice(0, 10)]
    assert chunk_slices(10, 3500, 1000) == [slice(i, i + 2) for i in range(0, 10, 2)]  # 700 B ≤ 1000 B each
    assert chunk_slices(5, 5000, 2000) == [slice(0, 2), slice(2, 4), slice(4, 5)]
    assert chunk_slices(3, 10**9, 1) == [slice(0, 1), slice(1, 2), slice(2, 3)]
    assert chunk_slices(0, 0, 1000) == [slice(0, 0)]  # no elements: one empty slice


def test_kept_trajectories_are_the_same_whether_or_not_a_gradient_is_asked(paper):
    """Without a gradient the states, estimates and inputs are written step by step into one
    buffer each; with one they are stacked (autograd): the same tensors, bit for bit."""
    beta = torch.tensor([[1.0], [300.0]], dtype=torch.float64)
    error = br.GaussianError(torch.tensor([0.0, 4.0], dtype=torch.float64), paper.error_scale)
    x0 = sample_mvn(paper.x0, 16, torch.Generator().manual_seed(0))
    runs = []
    for b in (beta, beta.clone().requires_grad_(True)):
        gen = torch.Generator().manual_seed(5)
        runs.append(br.simulate(paper.problem, br.LQBR(paper.problem, paper.prior, b), x0, error, gen, keep="states"))
    assert runs[1].states.requires_grad and not runs[0].states.requires_grad
    for name in ("states", "estimates", "inputs", "costs"):
        a, b = getattr(runs[0], name), getattr(runs[1], name)
        assert a.shape == b.shape and torch.equal(a, b.detach()), name
    assert runs[0].states.shape == (2, 2, 16, 13, 6) and runs[0].inputs.shape == (2, 2, 16, 12, 2)


@pytest.mark.parametrize("keep", ["costs", "totals"])
def test_sampled_states_are_the_first_trials_of_the_whole_run_and_leave_the_costs_as_they_are(paper, keep, trial_chunk):
    """``sample_states=k`` keeps the states of the first k trials of the same loop, sliced by a
    memory budget or not: those of ``keep="states"``, bit for bit, beside the costs of all N."""
    beta = torch.tensor([0.0, 30.0, math.inf], dtype=torch.float64)[:, None]
    policy = br.LQBR(paper.problem, paper.prior, beta)
    error = br.GaussianError(SIGMA2, paper.error_scale)
    x0 = _x0(paper.x0, 24, 2)
    run = lambda **kw: br.simulate(paper.problem, policy, x0, error, torch.Generator().manual_seed(4), **kw)  # noqa: E731
    whole, plain = run(keep="states"), run(keep=keep)
    for budget in (None, "2KiB"):  # the budget slices β: three slices
        sampled = run(keep=keep, sample_states=9, memory_budget=budget)  # across the first chunk of 7
        for name in ("states", "estimates", "inputs"):
            torch.testing.assert_close(getattr(sampled, name), getattr(whole, name)[..., :9, :, :], rtol=0, atol=0)
        # the costs are those of the stepped loop (totals: summed during the run, equal to rounding;
        # chunks of 7 trials: a cost's sum rounds as its shape's tail does)
        rtol = 0 if keep == "costs" and trial_chunk is None else 1e-12
        torch.testing.assert_close(sampled.total_cost, whole.total_cost, rtol=rtol, atol=0)
        assert (sampled.costs is None) == (keep == "totals")
    assert run(keep=keep, sample_states=100).states.shape == whole.states.shape  # at most N
    assert plain.states is None and run(keep="states", sample_states=3).states.shape == whole.states.shape
    for bad in (-1, 1.5, True):
        with pytest.raises(ValueError, match="sample_states"):
            run(keep=keep, sample_states=bad)


def test_trials_beyond_a_chunk_meet_draws_of_their_own_shared_across_controllers(paper, monkeypatch):
    """Above ``TRIAL_CHUNK`` trials each chunk draws from its own seed: the first chunk's loops
    differ from those of an unchunked run, every chunk's errors are common to LQR and LQBR(β = ∞)
    (identical closed loops), chunks are independent draws, and a replay of logged per-trial
    errors gives each trial its own sequence in every chunk."""
    problem, error = paper.problem, br.GaussianError(4.0, paper.error_scale)
    x0 = _x0(paper.x0, 20, 0)
    run = lambda policy, err=error: br.simulate(problem, policy, x0, err, torch.Generator().manual_seed(9))  # noqa: E731
    whole = run(br.LQR(problem))
    monkeypatch.setattr(closed_loop, "TRIAL_CHUNK", 8)  # chunks of 8, 8 and 4 trials
    lqr, inf = run(br.LQR(problem)), run(br.LQBR(problem, paper.prior, math.inf))
    assert lqr.states.shape == whole.states.shape and not torch.equal(lqr.states[:8], whole.states[:8])
    torch.testing.assert_close(lqr.states, inf.states, rtol=1e-12, atol=1e-12)
    seen = lqr.estimates - lqr.states[..., :-1, :]
    assert not torch.equal(seen[:4], seen[8:12]) and not torch.equal(seen[8:12], seen[16:20])
    assert torch.equal(run(br.LQR(problem)).states, lqr.states)  # the same seed, the same chunks
    logged = torch.randn(20, problem.horizon, problem.state_dim, dtype=torch.float64)
    replayed = run(br.LQR(problem), br.ReplayError(logged, 0.5))
    torch.testing.assert_close(replayed.estimates - replayed.states[..., :-1, :], 0.5 * logged, rtol=0, atol=1e-12)
    monkeypatch.setattr(closed_loop, "TRIAL_CHUNK", 2**15)
    torch.testing.assert_close(run(br.LQR(problem), br.ReplayError(logged, 0.5)).states, replayed.states)


@pytest.mark.parametrize("keep", ["costs", "summary"])
def test_chunks_of_trials_still_run_beta_in_slices_of_the_budget(paper, monkeypatch, keep):
    """Chunked trials keep the budget's slices of β on the stepped loop (per-step costs) and on
    the summary that does not fit (the totals of a few β at a time), and every slice replays its
    chunk's draws: the numbers of the unsliced chunked run."""
    policy = br.LQBR(paper.problem, paper.prior, torch.tensor([[1.0], [10.0], [100.0], [1e3]], dtype=torch.float64))
    error, x0 = br.GaussianError(torch.tensor([1.0, 4.0]), paper.error_scale), _x0(paper.x0, 24, 1)
    run = lambda budget: br.simulate(  # noqa: E731
        paper.problem, policy, x0, error, torch.Generator().manual_seed(3), keep=keep, memory_budget=budget
    )
    whole = run("1GiB")
    monkeypatch.setattr(closed_loop, "TRIAL_CHUNK", 8)
    widths, dispatch = [], closed_loop._dispatch  # the most β that one call of the loops runs
    record = lambda loop, slices: widths.append(loop.policy.batch_shape[0] // len(slices)) or dispatch(loop, slices)  # noqa: E731
    monkeypatch.setattr(closed_loop, "_dispatch", record)
    chunked = run("1GiB")
    assert set(widths) == {4}
    widths.clear()
    tight = run(4096 if keep == "costs" else 1024)
    assert max(widths) < 4
    pick = (lambda sim: sim.costs) if keep == "costs" else (lambda sim: sim.summary.mean)  # noqa: E731
    torch.testing.assert_close(pick(tight), pick(chunked), rtol=1e-13, atol=1e-13)
    assert not torch.equal(pick(chunked), pick(whole))  # chunks draw from seeds of their own


@given(seed=st.integers(0, 10_000), n=st.integers(1, 40), special=st.booleans())
@settings(max_examples=40, deadline=None)
def test_a_summary_taken_a_block_of_rows_at_a_time_is_the_whole_tensors_bit_for_bit(seed, n, special):
    """CostSummary.of summarises a few rows at a time (its sort's copy stays small): the mean, the
    standard deviation and the quantiles of the whole tensor, with infinities and NaN, exactly."""
    from torchbr import summary

    values = torch.randn(3, 2, n, dtype=torch.float64, generator=torch.Generator().manual_seed(seed))
    if special:
        values[0, 0, 0], values[1, 1, -1], values[2, 0, n // 2] = math.inf, math.nan, -math.inf
    levels = (0.0, 0.05, 0.5, 0.95, 1.0)
    whole = summary.CostSummary.of(values, levels)
    saved, summary.ROW_BYTES = summary.ROW_BYTES, 2 * n * 8  # two rows per block: three blocks
    try:
        blocks = summary.CostSummary.of(values, levels)
    finally:
        summary.ROW_BYTES = saved
    for name in ("mean", "std", "se", "quantiles"):
        torch.testing.assert_close(getattr(blocks, name), getattr(whole, name), rtol=0, atol=0, equal_nan=True)
    torch.testing.assert_close(whole.mean, values.mean(-1), rtol=0, atol=0, equal_nan=True)
    torch.testing.assert_close(whole.quantiles, summary.order_quantiles(values, levels), rtol=0, atol=0, equal_nan=True)
    if not special:
        expected = torch.quantile(values, torch.tensor(levels, dtype=torch.float64), dim=-1).movedim(0, -1)
        torch.testing.assert_close(whole.quantiles, expected, rtol=1e-12, atol=1e-15)
