"""LQBR is the exact minimiser of the BR-MS objective; limits β = 0, ∞; independent reference."""

import math

import numpy as np
import pytest
import scipy.linalg
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from lq_random import random_lq, reference_lqbr

import torchbr as br

problems = st.tuples(st.integers(0, 10_000), st.integers(1, 4), st.integers(1, 3), st.integers(1, 5))
betas = st.floats(0.05, 200.0)


def objective(lq, policy, beta):
    """BR-MS objective E[Σc] + KL(trajectory ‖ prior)/β, offline, in closed form."""
    cost = br.expected_cost(lq.problem, policy, lq.x0)
    return cost + br.expected_kl(lq.problem, policy, lq.prior, lq.x0) / beta


@settings(max_examples=40, deadline=None)
@given(problems, betas)
def test_matches_independent_numpy_recursion(spec, beta):
    lq = random_lq(*spec)
    policy = br.LQBR(lq.problem, lq.prior, beta)
    K, eta, sigma = reference_lqbr(lq, beta)
    np.testing.assert_allclose(policy.K.numpy(), K, rtol=1e-7, atol=1e-9)
    np.testing.assert_allclose(policy.eta_mean.numpy(), eta, rtol=1e-7, atol=1e-9)
    np.testing.assert_allclose(policy.eta_cov.numpy(), sigma, rtol=1e-7, atol=1e-10)


@settings(max_examples=40, deadline=None)
@given(problems, betas, st.integers(0, 2**31 - 1), st.sampled_from(["K", "eta", "sigma", "all"]))
def test_perturbations_never_lower_the_objective(spec, beta, seed, which):
    lq = random_lq(*spec)
    policy = br.LQBR(lq.problem, lq.prior, beta)
    best = objective(lq, policy, beta)
    gen = torch.Generator().manual_seed(seed)
    T, m, n = policy.K.shape
    for scale in (1e-3, 1e-1):
        K, eta, L = policy.K.clone(), policy.eta_mean.clone(), policy.eta_scale_tril.clone()
        if which in ("K", "all"):
            K = K + scale * torch.randn(K.shape, generator=gen, dtype=K.dtype)
        if which in ("eta", "all"):
            eta = eta + scale * torch.randn(eta.shape, generator=gen, dtype=eta.dtype)
        if which in ("sigma", "all"):
            L = L @ (torch.eye(m, dtype=L.dtype) + scale * torch.randn((T, m, m), generator=gen, dtype=L.dtype))
        other = br.LinearGaussianPolicy(K, eta, L @ L.mT)
        assert objective(lq, other, beta) >= best - 1e-9 * (1 + best.abs())


@settings(max_examples=30, deadline=None)
@given(problems, betas)
def test_objective_equals_expected_free_energy(spec, beta):
    """E[V_0(x_0)] = min E[Σc] + KL/β: the free energy is the optimal value."""
    lq = random_lq(*spec)
    policy = br.LQBR(lq.problem, lq.prior, beta)
    P0, b0, d0 = policy.P[0], policy.b[0], policy.d[0]
    m0, C0 = lq.x0.mean, lq.x0.covariance_matrix
    value = 0.5 * (m0 @ P0 @ m0 + (P0 * C0).sum()) + b0 @ m0 + d0
    torch.testing.assert_close(value, objective(lq, policy, beta), rtol=1e-9, atol=1e-9)


def test_expected_cost_recursion_is_not_the_minimiser():
    """Propagating E[H] instead of the free energy (the paper's kind of recursion) loses."""
    worse = 0
    for seed in range(5):
        lq = random_lq(seed, 3, 2, 4)
        beta = 1.0
        K, eta, sigma = (torch.from_numpy(a) for a in reference_lqbr(lq, beta, propagate="expected_cost"))
        naive = objective(lq, br.LinearGaussianPolicy(K, eta, sigma), beta)
        exact = objective(lq, br.LQBR(lq.problem, lq.prior, beta), beta)
        assert exact <= naive + 1e-12
        worse += bool(naive > exact + 1e-6)
    assert worse >= 4


@settings(max_examples=20, deadline=None)
@given(problems)
def test_beta_infinity_is_exactly_lqr_and_large_beta_approaches_it(spec):
    lq = random_lq(*spec)
    lqr = br.LQR(lq.problem)
    inf = br.LQBR(lq.problem, lq.prior, math.inf)
    assert torch.equal(inf.K, lqr.K)
    assert torch.equal(inf.eta_mean, lqr.eta_mean)
    assert torch.equal(inf.eta_cov, torch.zeros_like(inf.eta_cov))
    K, eta, _ = reference_lqbr(lq, math.inf)
    np.testing.assert_allclose(lqr.K.numpy(), K, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(lqr.k.numpy(), eta, rtol=1e-9, atol=1e-12)
    errs = [float((br.LQBR(lq.problem, lq.prior, b).K - lqr.K).abs().max()) for b in (1e2, 1e4, 1e6)]
    assert errs[2] < 1e-3 * (1 + float(lqr.K.abs().max()))
    assert errs[0] > errs[1] > errs[2] or errs[2] < 1e-12


@settings(max_examples=20, deadline=None)
@given(problems)
def test_beta_zero_is_exactly_the_prior(spec):
    lq = random_lq(*spec)
    zero = br.LQBR(lq.problem, lq.prior, 0.0)
    assert torch.equal(zero.K, torch.zeros_like(zero.K))
    torch.testing.assert_close(zero.eta_mean, lq.prior.mean, rtol=0, atol=1e-14)
    torch.testing.assert_close(zero.eta_cov, lq.prior.covariance_matrix, rtol=1e-12, atol=1e-14)
    tiny = br.LQBR(lq.problem, lq.prior, 1e-9)
    torch.testing.assert_close(tiny.eta_mean, lq.prior.mean, rtol=1e-6, atol=1e-6)


def test_long_horizon_lqr_approaches_the_algebraic_riccati_solution():
    lq = random_lq(3, 4, 2, 200, offsets=False)
    p, c = lq.problem.dynamics, lq.problem.cost
    P = scipy.linalg.solve_discrete_are(p.A.numpy(), p.B.numpy(), c.Q.numpy(), c.R.numpy())
    B, A, R = p.B.numpy(), p.A.numpy(), c.R.numpy()
    K_inf = -np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
    lqr = br.LQR(lq.problem)
    np.testing.assert_allclose(lqr.K[0].numpy(), K_inf, rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(lqr.P[0].numpy(), P, rtol=1e-8, atol=1e-10)


def test_paper_lqr_cost(paper):
    lqr = br.LQR(paper.problem)
    from lq_random import numpy_lqr_expected_cost

    reference = numpy_lqr_expected_cost(paper.problem, paper.x0)
    assert br.expected_cost(paper.problem, lqr, paper.x0).item() == pytest.approx(reference, rel=1e-10)


def test_paper_prior_is_lqr_input_marginals(paper):
    prior = paper.prior
    assert prior.batch_shape == (12,) and prior.event_shape == (2,)
    assert bool((torch.linalg.eigvalsh(prior.covariance_matrix) > 0).all())
    lqr = br.LQR(paper.problem)
    gen = torch.Generator().manual_seed(1)
    x = paper.x0.mean + (paper.x0.scale_tril @ torch.randn(200_000, 6, 1, generator=gen, dtype=torch.float64))[..., 0]
    us = br.simulate(paper.problem, lqr, x).inputs
    torch.testing.assert_close(us.mean(0), prior.mean, rtol=0, atol=5 * float(us.std(0).max()) / math.sqrt(2e5))
    emp = torch.einsum("nti,ntj->tij", us - us.mean(0), us - us.mean(0)) / (us.shape[0] - 1)
    torch.testing.assert_close(emp, prior.covariance_matrix, rtol=2e-2, atol=1e-10)
