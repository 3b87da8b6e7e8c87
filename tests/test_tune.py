"""tune_beta, the β search from closed loops alone, scored against the exact optimum: on the
paper's linear problem and on random LQ problems the exact cost at the tuned β is within 1% of
the exact optimum; where β = ∞ (LQR on a Kalman estimate) or β = 0 (an estimate too noisy to use)
is optimal it says so; the budget is never exceeded; the same seed gives the same answer."""

import math

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

import torchbr as br
from torchbr.beta_star import exact_beta_star
from torchbr.experiments import kalman
from torchbr.tune import tune_beta

F64 = torch.float64


def lqbr(problem, prior):
    return lambda beta: br.LQBR(problem, prior, beta)


def exact_at(setup, beta, error):
    """The exact online cost (S,) at β (S,), one β per σ² level of ``error``."""
    return br.expected_cost(setup.problem, br.LQBR(setup.problem, setup.prior, beta[None, :]), setup.x0, error)[0]


def test_tuned_lqbr_on_the_paper_problem_is_within_one_percent_of_the_exact_optimum(paper):
    error = br.GaussianError(torch.tensor([1.0, 4.0], dtype=F64), paper.error_scale)
    exact = exact_beta_star(paper.problem, paper.prior, paper.x0, error)  # β* ≈ 188.5 and 187.7
    gen = torch.Generator().manual_seed(0)
    tuned = tune_beta(paper.problem, lqbr(paper.problem, paper.prior), paper.x0, error, budget=200_000, generator=gen)
    assert tuned.closed_loops <= 200_000
    assert torch.isfinite(tuned.beta).all() and (tuned.beta > 0).all()
    at_tuned = exact_at(paper, tuned.beta, error)
    assert (at_tuned / exact.cost - 1).abs().max() < 0.01
    assert ((tuned.cost.low <= at_tuned) & (at_tuned <= tuned.cost.high)).all()  # its 95% interval
    assert (tuned.gain_vs_inf.low > 0).all()  # bounded rationality pays here (LQR: 93.25 at σ² = 1)
    lqr = br.expected_cost(paper.problem, br.LQBR(paper.problem, paper.prior, math.inf), paper.x0, error)
    gain = lqr - at_tuned
    assert ((tuned.gain_vs_inf.low <= gain) & (gain <= tuned.gain_vs_inf.high)).all()


def test_where_lqr_is_optimal_beta_star_is_infinite_and_its_gain_is_zero(paper):
    """On a Kalman estimate no β beats LQR (LQG is optimal for the measurements)."""
    kf = kalman.measurement_filter(paper, torch.tensor([1.0], dtype=F64))
    gen = torch.Generator().manual_seed(1)
    tuned = tune_beta(paper.problem, lqbr(paper.problem, paper.prior), paper.x0, kf, budget=40_000, generator=gen)
    assert torch.isinf(tuned.beta).all()
    assert (tuned.gain_vs_inf.mean == 0).all() and (tuned.gain_vs_inf.se == 0).all()
    assert tuned.closed_loops <= 40_000


def test_where_the_prior_is_optimal_beta_star_is_zero(paper):
    """An estimate with σ² = 1e4 is worth nothing: the prior (β = 0) beats every β (exactly: β* = 0)."""
    error = br.GaussianError(torch.tensor([1e4], dtype=F64), paper.error_scale)
    assert exact_beta_star(paper.problem, paper.prior, paper.x0, error).beta.item() == 0
    gen = torch.Generator().manual_seed(2)
    tuned = tune_beta(paper.problem, lqbr(paper.problem, paper.prior), paper.x0, error, budget=20_000, generator=gen)
    assert (tuned.beta == 0).all() and (tuned.gain_vs_zero.mean == 0).all()
    assert (tuned.gain_vs_inf.low > 0).all()


@settings(max_examples=15)
@given(
    budget=st.integers(min_value=300, max_value=20_000),
    coarse=st.integers(min_value=3, max_value=12),
    refine=st.sampled_from([3, 5, 7]),
    fraction=st.floats(min_value=0.1, max_value=0.5),
)
def test_the_budget_is_never_exceeded_and_the_same_seed_gives_the_same_answer(paper, budget, coarse, refine, fraction):
    error = br.GaussianError(torch.tensor([0.0, 1.0], dtype=F64), paper.error_scale)
    settings = dict(budget=budget, coarse=coarse, refine=refine, final_fraction=fraction)
    least = 2 * (coarse + 2) * 2 + 12
    if budget < max(least, math.ceil(12 / fraction)):
        with pytest.raises(ValueError, match="budget: expected at least"):
            tune_beta(
                paper.problem,
                lqbr(paper.problem, paper.prior),
                paper.x0,
                error,
                generator=torch.Generator(),
                **settings,
            )
        return
    runs = [
        tune_beta(
            paper.problem,
            lqbr(paper.problem, paper.prior),
            paper.x0,
            error,
            generator=torch.Generator().manual_seed(3),
            **settings,
        )
        for _ in range(2)
    ]
    assert runs[0].closed_loops <= budget
    assert sum(h["trials"] for h in runs[0].history) == runs[0].closed_loops  # one per (β, σ², trial)
    assert torch.equal(runs[0].beta, runs[1].beta) and torch.equal(runs[0].cost.mean, runs[1].cost.mean)


@settings(max_examples=6)
@given(seed=st.integers(0, 10_000))
def test_tuned_lqbr_on_random_lq_problems_is_near_the_exact_optimum(seed):
    from lq_random import random_lq

    lq = random_lq(seed, n=3, m=2, horizon=5)
    error = br.GaussianError(torch.tensor([0.5], dtype=F64), torch.ones(3, dtype=F64))
    exact = exact_beta_star(lq.problem, lq.prior, lq.x0, error)
    gen = torch.Generator().manual_seed(seed)
    tuned = tune_beta(lq.problem, lqbr(lq.problem, lq.prior), lq.x0, error, budget=100_000, generator=gen)
    at_tuned = br.expected_cost(lq.problem, br.LQBR(lq.problem, lq.prior, tuned.beta[None, :]), lq.x0, error)[0]
    assert (at_tuned / exact.cost - 1).max() < 0.01, (tuned.beta, exact.beta)


def test_importance_sampling_is_tuned_through_the_same_call(paper):
    """Any controller: a callable β (K, S) → policy; here a sampler on the linearised quadrotor."""
    error = br.GaussianError(torch.tensor([1.0], dtype=F64), paper.error_scale)
    sampler = lambda beta: br.ImportanceSampling(paper.problem, paper.prior, beta, num_samples=32, mode="mean")  # noqa: E731
    gen = torch.Generator().manual_seed(4)
    tuned = tune_beta(paper.problem, sampler, paper.x0, error, budget=2_000, generator=gen, coarse=5, refine=3)
    assert tuned.closed_loops <= 2_000 and tuned.beta.shape == (1,)
    final = sorted(h["beta"] for h in tuned.history if h["final"])  # fresh draws: 0, the candidate, ∞
    assert final == [0.0, tuned.candidate.item(), math.inf]
    assert tuned.beta.item() in final


def test_bad_arguments_are_named(paper):
    make = lqbr(paper.problem, paper.prior)
    gen = torch.Generator()
    with pytest.raises(ValueError, match="budget: expected at least"):
        tune_beta(paper.problem, make, paper.x0, None, budget=10, generator=gen)
    with pytest.raises(ValueError, match="x0"):
        tune_beta(paper.problem, make, torch.zeros(5, 4, dtype=F64), None, budget=10_000, generator=gen)
    with pytest.raises(ValueError, match="refine: expected an odd number"):
        tune_beta(paper.problem, make, paper.x0, None, budget=10_000, generator=gen, refine=4)
    with pytest.raises(ValueError, match="confidence"):
        tune_beta(paper.problem, make, paper.x0, None, budget=10_000, generator=gen, confidence=1.5)


@pytest.mark.integration
def test_the_runner_tunes_a_preset_and_writes_its_files(tmp_path):
    """``sweep.tune=true``: tuning.json, every evaluated point in metrics.csv, the figure and a
    TensorBoard run; β* near the exact one (188.5 at σ² = 1) and the budget kept."""
    import json

    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    from torchbr.runner import run

    result = run("paper_linear", "sweep.tune=true", "sweep.tune_budget=30000", "sweep.sigma2=[1.0]", out_dir=tmp_path)
    tuning = json.loads((tmp_path / "tuning.json").read_text())
    assert tuning["closed_loops"] <= 30_000 and 50 < tuning["beta_star"]["1"] < 800
    assert tuning["gain_vs_inf"]["1"]["low"] > 0
    assert sum(r["trials"] for r in result.rows) == tuning["closed_loops"]
    assert (tmp_path / "tuning.png").exists()
    events = EventAccumulator(str(tmp_path))
    events.Reload()
    assert len(events.Scalars("tune σ²=1/cost")) == len([r for r in result.rows if 0 < r["beta"] < math.inf])
    again = run("paper_linear", "sweep.tune=true", "sweep.tune_budget=30000", "sweep.sigma2=[1.0]", out_dir=tmp_path)
    assert again.skipped  # a finished search is not redone


def test_edges_leave_beta_zero_out_and_are_checked(paper):
    """edges=(inf,): the search and the final evaluation without β = 0; β* is ∞ or a searched β."""
    error = br.GaussianError(torch.tensor([1e4], dtype=F64), paper.error_scale)  # β = 0 would win
    make = lqbr(paper.problem, paper.prior)
    gen = torch.Generator().manual_seed(5)
    tuned = tune_beta(paper.problem, make, paper.x0, error, budget=5_000, generator=gen, edges=(math.inf,))
    assert tuned.gain_vs_zero is None and all(h["beta"] != 0 for h in tuned.history)
    assert tuned.beta.item() > 0
    with pytest.raises(ValueError, match="edges: expected"):
        tune_beta(paper.problem, make, paper.x0, error, budget=5_000, generator=gen, edges=(0.0,))
