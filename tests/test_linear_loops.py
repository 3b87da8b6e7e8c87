"""The linear-Gaussian fast path of simulate (x = a + σb, totals for every σ at once) against the
general step-by-step loop on the same draws, and where it must step aside."""

import copy
import math

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from lq_random import random_lq
from torch import nn

import torchbr as br
from torchbr import closed_loop, linear_loops
from torchbr.distributions import sample_mvn

SIGMA2 = torch.tensor([0.0, 0.5, 4.0], dtype=torch.float64)


class Opaque(nn.Module):
    """The policy behind a plain module: simulate cannot see it is linear, so it steps."""

    def __init__(self, policy):
        super().__init__()
        self.policy = policy

    @property
    def batch_shape(self):
        return self.policy.batch_shape

    def batch_slice(self, index):
        return Opaque(self.policy.batch_slice(index))

    def forward(self, x_hat, t, generator=None):
        return self.policy(x_hat, t, generator=generator)


def _both(problem, policy, x0, error, keep="totals", **kw):
    fast = br.simulate(problem, policy, x0, error, torch.Generator().manual_seed(5), keep=keep, **kw)
    slow = br.simulate(problem, Opaque(policy), x0, error, torch.Generator().manual_seed(5), keep=keep, **kw)
    return fast, slow


@pytest.mark.parametrize(
    "case",
    ["lqbr", "lqr", "no_error", "process_noise", "receding", "sliced", "trial_chunks", "float32", "scalar_sigma"],
)
def test_the_fast_totals_equal_the_stepped_totals_on_the_same_draws(paper, case, monkeypatch):
    problem, kw = paper.problem, {}
    beta = torch.tensor([0.0, 3.0, 1e3, math.inf], dtype=torch.float64)[:, None]
    policy = br.LQR(problem) if case == "lqr" else br.LQBR(problem, paper.prior, beta)
    error = None if case == "no_error" else br.GaussianError(SIGMA2, paper.error_scale)
    x0 = sample_mvn(paper.x0, 300, torch.Generator().manual_seed(1))
    if case == "lqr":
        error = br.GaussianError(4.0, paper.error_scale)
    if case == "process_noise":
        kw["process_noise"] = 0.01 * torch.eye(6, dtype=torch.float64)
    if case == "receding":
        kw["steps"] = 20
    if case == "sliced":
        kw["memory_budget"] = "40KiB"
    if case == "trial_chunks":  # chunks of 128, 128 and 44 trials, each from its own seed, and β sliced
        monkeypatch.setattr(closed_loop, "TRIAL_CHUNK", 128)
        kw["memory_budget"] = "40KiB"
    if case == "scalar_sigma":
        error = br.GaussianError(torch.tensor(2.0, dtype=torch.float64), paper.error_scale)
    rtol = 1e-10
    if case == "float32":
        # Module.to works in place: copies, so the session's paper problem stays float64.
        dyn, cost = (copy.deepcopy(m).to(torch.float32) for m in (problem.dynamics, problem.cost))
        problem = br.Problem(dyn, cost, problem.horizon)
        policy, error, x0, rtol = policy.to(torch.float32), error.to(torch.float32), x0.float(), 2e-4
    assert linear_loops.serves(problem, policy, error, torch.Size())
    fast, slow = _both(problem, policy, x0, error, **kw)
    assert fast.total_cost.shape == slow.total_cost.shape
    torch.testing.assert_close(
        fast.total_cost, slow.total_cost, rtol=rtol, atol=rtol * float(slow.total_cost.abs().mean())
    )
    summary, _ = _both(problem, policy, x0, error, "summary", **kw)
    torch.testing.assert_close(summary.summary.mean, slow.total_cost.mean(-1), rtol=rtol, atol=0)


def test_the_fast_path_agrees_with_the_exact_expected_cost(paper):
    """An independent check: the closed form, within 4 standard errors."""
    beta = torch.tensor([1.0, 100.0, 1e5], dtype=torch.float64)[:, None]
    policy = br.LQBR(paper.problem, paper.prior, beta)
    error = br.GaussianError(SIGMA2, paper.error_scale)
    x0 = sample_mvn(paper.x0, 20_000, torch.Generator().manual_seed(2))
    summary = br.simulate(paper.problem, policy, x0, error, torch.Generator().manual_seed(3), keep="summary").summary
    z = (summary.mean - br.expected_cost(paper.problem, policy, paper.x0, error)) / summary.se
    assert bool((z.abs() < 4).all()), z


def test_the_fast_path_steps_aside_where_the_split_does_not_hold(paper):
    problem = paper.problem
    policy = br.LQBR(problem, paper.prior, torch.tensor([[1.0], [100.0]], dtype=torch.float64))
    error = br.GaussianError(SIGMA2, paper.error_scale)
    bounded = br.Problem(problem.dynamics, problem.cost, problem.horizon, u_max=torch.ones(2, dtype=torch.float64))
    replay = br.ReplayError(torch.zeros(12, 6, dtype=torch.float64))
    scalar_beta = br.LQBR(problem, paper.prior, 10.0)  # its noise differs per σ²: no shared split
    assert not linear_loops.serves(bounded, policy, error, torch.Size())
    assert not linear_loops.serves(problem, policy, replay, torch.Size())
    assert not linear_loops.serves(problem, Opaque(policy), error, torch.Size())
    assert not linear_loops.serves(problem, scalar_beta, error, torch.Size())
    x0 = sample_mvn(paper.x0, 50, torch.Generator().manual_seed(4))
    for pol in (policy, scalar_beta):  # both still right, through whichever path simulate takes
        costs = br.simulate(problem, pol, x0, error, torch.Generator().manual_seed(6), keep="costs").total_cost
        totals = br.simulate(problem, pol, x0, error, torch.Generator().manual_seed(6), keep="totals").total_cost
        torch.testing.assert_close(totals, costs, rtol=1e-10, atol=0)


@given(seed=st.integers(0, 10_000), n=st.integers(1, 4), m=st.integers(1, 3), horizon=st.integers(1, 6))
@settings(max_examples=25, deadline=None)
def test_the_split_holds_on_random_problems_with_offsets(seed, n, m, horizon):
    lq = random_lq(seed, n, m, horizon)
    beta = torch.tensor([0.0, 0.7, 50.0, math.inf], dtype=torch.float64)[:, None]
    policy = br.LQBR(lq.problem, lq.prior, beta)
    gen = torch.Generator().manual_seed(seed)
    error = br.GaussianError(
        torch.tensor([0.3, 2.0], dtype=torch.float64), torch.rand(n, generator=gen, dtype=torch.float64)
    )
    x0 = sample_mvn(lq.x0, 40, gen)
    fast, slow = _both(lq.problem, policy, x0, error, process_noise=0.1 * torch.eye(n, dtype=torch.float64))
    torch.testing.assert_close(
        fast.total_cost, slow.total_cost, rtol=1e-9, atol=1e-9 * float(slow.total_cost.abs().mean())
    )


def test_no_trials_give_empty_totals_on_both_paths(paper):
    policy = br.LQBR(paper.problem, paper.prior, torch.tensor([[1.0], [10.0]], dtype=torch.float64))
    error = br.GaussianError(SIGMA2, paper.error_scale)
    none = torch.zeros(0, 6, dtype=torch.float64)
    fast, slow = _both(paper.problem, policy, none, error)
    assert fast.total_cost.shape == slow.total_cost.shape == (2, 3, 0)
    summary = br.simulate(paper.problem, policy, none, error, torch.Generator().manual_seed(0), keep="summary").summary
    assert summary.count == 0 and summary.mean.shape == (2, 3) and summary.quantiles.shape == (2, 3, 3)
    assert all(v.isnan().all() for v in (summary.mean, summary.std, summary.se, summary.quantiles))
