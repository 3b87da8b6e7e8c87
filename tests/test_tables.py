"""Exact cost tables: the C++ kernel against the torch closed forms, shapes, and the choice of backend."""

import copy
import math

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from lq_random import random_lq
from torch.distributions import MultivariateNormal

import torchbr as br
from torchbr.extensions import has_compiler
from torchbr.tables import cost_table

native = pytest.mark.skipif(not has_compiler(), reason="needs a C++ compiler and ninja")
BETA = torch.tensor([0.0, 1e-3, 0.5, 1.0, 1.5, 40.0, 1e6, math.inf], dtype=torch.float64)


@native
@given(seed=st.integers(0, 10_000), n=st.integers(1, 5), m=st.integers(1, 3), horizon=st.integers(1, 8))
@settings(max_examples=30, deadline=None)
def test_the_native_table_equals_the_torch_closed_forms(seed, n, m, horizon):
    lq = random_lq(seed, n, m, horizon)
    error = br.GaussianError(
        torch.tensor([[0.0, 0.3], [2.0, 7.0]], dtype=torch.float64), torch.rand(n, dtype=torch.float64)
    )
    for err in (None, error):
        fast = cost_table(lq.problem, lq.prior, BETA, lq.x0, err, backend="native")
        ref = cost_table(lq.problem, lq.prior, BETA, lq.x0, err, backend="torch")
        assert fast.shape == (len(BETA),) + (() if err is None else (2, 2)) == ref.shape
        torch.testing.assert_close(fast, ref, rtol=1e-11, atol=1e-11 * float(ref.abs().max()))


@native
def test_the_paper_table_matches_expected_cost_of_each_policy(paper):
    error = br.GaussianError(torch.tensor([0.0, 1.0, 4.0, 9.0], dtype=torch.float64), paper.error_scale)
    table = cost_table(paper.problem, paper.prior, BETA, paper.x0, error, backend="native")
    for i, b in enumerate(BETA.tolist()):  # one policy at a time, independently of the grid
        one = br.expected_cost(paper.problem, br.LQBR(paper.problem, paper.prior, b), paper.x0, error)
        torch.testing.assert_close(table[i], one, rtol=1e-12, atol=0)


def test_auto_takes_torch_where_gradients_are_needed_and_native_refuses_them(paper):
    beta = torch.tensor([2.0, 30.0], dtype=torch.float64, requires_grad=True)
    cost = cost_table(paper.problem, paper.prior, beta, paper.x0)
    cost.sum().backward()
    assert beta.grad is not None and bool(torch.isfinite(beta.grad).all())
    with pytest.raises(ValueError, match="backend: 'native' serves .*, but it computes no gradients"):
        cost_table(paper.problem, paper.prior, beta, paper.x0, backend="native")
    with pytest.raises(ValueError, match="backend: expected one of"):
        cost_table(paper.problem, paper.prior, beta.detach(), paper.x0, backend="jax")
    with pytest.raises(ValueError, match=r"beta: expected a 1-D grid \(B,\)"):
        cost_table(paper.problem, paper.prior, torch.ones(2, 2, dtype=torch.float64), paper.x0)
    with pytest.raises(TypeError, match="error: a cost table takes a GaussianError"):
        cost_table(paper.problem, paper.prior, beta.detach(), paper.x0, br.ReplayError(torch.zeros(12, 6)))


@native
def test_both_backends_answer_in_the_problems_dtype(paper):
    lq = random_lq(5, 3, 2, 4)
    dyn, cost = (copy.deepcopy(m).to(torch.float32) for m in (lq.problem.dynamics, lq.problem.cost))
    problem = br.Problem(dyn, cost, lq.problem.horizon)
    prior = MultivariateNormal(lq.prior.mean.float(), lq.prior.covariance_matrix.float())
    x0 = MultivariateNormal(lq.x0.mean.float(), lq.x0.covariance_matrix.float())
    native_cost = cost_table(problem, prior, BETA.float(), x0, backend="native")
    torch_cost = cost_table(problem, prior, BETA.float(), x0, backend="torch")
    assert native_cost.dtype == torch_cost.dtype == torch.float32
    torch.testing.assert_close(native_cost, torch_cost, rtol=1e-4, atol=0)
