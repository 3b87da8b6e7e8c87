"""Theorem terms: ρ, Lipschitz constants, KL (closed form and IS), γ, the bound, β*."""

import math

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from lq_random import random_lq
from torch.distributions import MultivariateNormal

import torchbr as br
from torchbr import bounds
from torchbr.distributions import sample_mvn

F64 = torch.float64
vectors = st.lists(st.floats(-50, 50), min_size=3, max_size=3).map(lambda v: torch.tensor(v, dtype=F64))


@settings(max_examples=60, deadline=None)
@given(vectors, vectors, vectors)
def test_rho_is_a_metric(x, y, z):
    assert float(bounds.rho(x, x)) == pytest.approx(0.0, abs=1e-9)
    torch.testing.assert_close(bounds.rho(x, y), bounds.rho(y, x))
    assert float(bounds.rho(x, z)) <= float(bounds.rho(x, y) + bounds.rho(y, z)) * (1 + 1e-9) + 1e-9
    explicit = 0.5 * torch.linalg.matrix_norm(torch.outer(x, x) - torch.outer(y, y)) + (x - y).norm()
    torch.testing.assert_close(bounds.rho(x, y), explicit, rtol=1e-7, atol=1e-7)


def _hamiltonian(lq, policy, x, u, t):
    """H_t(x, u) = c_t(x, u) + V_{t+1}(Ax + Bu), V from the policy's P, b, d (independent of lipschitz)."""
    p, c = lq.problem.dynamics, lq.problem.cost
    nxt = x @ p.A.T + u @ p.B.T
    P, b, d = policy.P[t + 1], policy.b[t + 1], policy.d[t + 1]
    value = 0.5 * ((nxt @ P) * nxt).sum(-1) + nxt @ b + d
    return c.stage(x, u) + value


@pytest.mark.parametrize("kind", ["lqr", "lqbr"])
def test_lipschitz_bounds_the_hamiltonian_change(kind):
    lq = random_lq(3, 3, 2, 4)
    policy = br.LQR(lq.problem) if kind == "lqr" else br.LQBR(lq.problem, lq.prior, 2.0)
    gen = torch.Generator().manual_seed(0)
    x = 2 * torch.randn(500, 3, generator=gen, dtype=F64)
    x_hat = x + torch.randn(500, 3, generator=gen, dtype=F64) * torch.rand(500, 1, generator=gen, dtype=F64)
    u = 3 * torch.randn(500, 2, generator=gen, dtype=F64)
    for t in range(4):
        gap = (_hamiltonian(lq, policy, x, u, t) - _hamiltonian(lq, policy, x_hat, u, t)).abs()
        l = bounds.lipschitz(lq.problem, policy, u, t)
        assert bool((gap <= l * bounds.rho(x, x_hat) * (1 + 1e-9)).all())
    # The closed form against an independent computation at one point.
    A, B, Q = lq.problem.dynamics.A, lq.problem.dynamics.B, lq.problem.cost.Q
    P, b = policy.P[2], policy.b[2]
    g = A.T @ P @ B @ u[0] + A.T @ b - Q @ lq.problem.cost.x_ref
    ref = max(float(torch.linalg.matrix_norm(Q + A.T @ P @ A)), float(g.norm()))
    assert float(bounds.lipschitz(lq.problem, policy, u[0], 1)) == pytest.approx(ref, rel=1e-12)
    every = bounds.lipschitz(lq.problem, policy, u[:, None, :].expand(500, 4, 2))
    torch.testing.assert_close(every[:, 1], bounds.lipschitz(lq.problem, policy, u, 1))


def test_local_lipschitz_estimate_for_a_nonlinear_problem():
    from torchbr.experiments.paper_setups import paper_quadrotor

    setup = paper_quadrotor()
    x = setup.x0.mean.expand(4, 6)
    U = setup.prior.mean[3:].expand(4, 9, 2)
    l = bounds.local_lipschitz(setup.problem, U, x)
    h = 1e-6
    e = torch.zeros(6, dtype=F64)
    e[0] = h
    fd = (setup.problem.sequence_cost(x + e, U) - setup.problem.sequence_cost(x - e, U)) / (2 * h)
    assert bool((l >= fd.abs() - 1e-6).all()) and l.shape == (4,)
    with pytest.raises(TypeError, match="use local_lipschitz"):
        bounds.lipschitz(setup.problem, None, U)


def test_trajectory_kl_closed_form_equals_mc_average_of_per_step_kls():
    lq = random_lq(6, 3, 2, 4)
    beta = torch.tensor([0.3, 3.0], dtype=F64)[:, None]
    policy = br.LQBR(lq.problem, lq.prior, beta)
    exact = bounds.trajectory_kl(lq.problem, policy, lq.prior, lq.x0)
    assert exact.value.shape == (2, 1) and float(exact.se.abs().max()) == 0.0
    N = 4000
    gen = torch.Generator().manual_seed(1)
    sim = br.simulate(lq.problem, policy, sample_mvn(lq.x0, N, gen), generator=gen)
    per_step = []
    for t in range(4):
        mean = (policy.K[:, :, None, t] @ sim.states[..., t, :, None])[..., 0] + policy.eta_mean[:, :, None, t]
        cov = policy.eta_cov[:, :, None, t].expand(mean.shape + (2,))
        kl = torch.distributions.kl_divergence(
            MultivariateNormal(mean, cov), MultivariateNormal(lq.prior.mean[t], lq.prior.covariance_matrix[t])
        )
        per_step.append(kl)
    total = torch.stack(per_step, -1).sum(-1)  # (2, 1, N)
    se = total.std(-1) / math.sqrt(N)
    assert bool(((total.mean(-1) - exact.value).abs() < 4 * se).all())


def test_importance_sampling_kl_converges_to_the_closed_form():
    lq = random_lq(4, 2, 2, 2)
    beta = torch.tensor([0.05, 0.2], dtype=F64)
    closed = bounds.trajectory_kl(lq.problem, br.LQBR(lq.problem, lq.prior, beta), lq.prior, lq.x0).value
    sampler = br.ImportanceSampling(lq.problem, lq.prior, beta, num_samples=4096)
    est = bounds.sampled_trajectory_kl(
        lq.problem,
        sampler,
        lq.prior,
        lq.x0,
        num_states=400,
        num_samples=4096,
        generator=torch.Generator().manual_seed(0),
    )
    assert "importance sampling" in est.method
    with pytest.raises(TypeError, match="sampled_trajectory_kl"):
        bounds.trajectory_kl(lq.problem, sampler, lq.prior, lq.x0)
    assert bool(((est.value - closed).abs() < 4 * est.se + 0.02 * closed).all()), (est.value, closed, est.se)
    assert bool((est.se < 0.05 * closed).all())
    # A sampler at β = ∞ targets a point mass: the estimate saturates at log K (the true KL is ∞).
    greedy = bounds.sampled_trajectory_kl(
        lq.problem,
        br.ImportanceSampling(lq.problem, lq.prior, math.inf, num_samples=8),
        lq.prior,
        lq.x0,
        num_states=10,
        num_samples=256,
    )
    torch.testing.assert_close(greedy.value, torch.tensor(math.log(256), dtype=F64))


@pytest.mark.parametrize("statement", ["single", "multi"])
def test_bound_holds_on_single_step_problems_where_gamma_is_below_one(statement):
    checked = 0
    for seed in range(6):
        lq = random_lq(seed, 2, 1, 1)
        beta = torch.tensor([0.01, 0.05, 0.2], dtype=F64)[:, None]
        error = br.GaussianError(torch.tensor([1e-3, 1e-2, 0.1], dtype=F64), torch.ones(2, dtype=F64))
        policy = br.LQBR(lq.problem, lq.prior, beta)
        rec = bounds.theorem_bound(
            lq.problem,
            policy,
            lq.prior,
            lq.x0,
            error,
            statement=statement,
            num_trials=4000,
            generator=torch.Generator().manual_seed(seed),
        )
        ok = rec.gamma < 1
        checked += int(ok.sum())
        assert bool((rec.delta_j[ok] <= 10 ** rec.log10_bound[ok]).all()), (rec.delta_j, rec.log10_bound)
    assert checked >= 10


def test_extreme_beta_and_rho_give_finite_log_bounds(paper):
    beta = torch.tensor([1e-12, 1.0, 1e6, 1e12], dtype=F64)[:, None]
    policy = br.LQBR(paper.problem, paper.prior, beta)
    error = br.GaussianError(torch.tensor([1e-8, 9.0, 1e6], dtype=F64), paper.error_scale)
    rec = bounds.theorem_bound(
        paper.problem, policy, paper.prior, paper.x0, error, num_trials=256, generator=torch.Generator().manual_seed(0)
    )
    assert bool(torch.isfinite(rec.log10_bound).all()), rec.log10_bound
    assert bool(rec.vacuous[1:, -1].all())  # huge ρ: γ ≥ 1, flagged
    assert not bool(rec.vacuous[0, 0])  # tiny β·ρ: γ < 1
    # Larger estimation error: larger ρ, so a looser bound, at every β.
    assert bool((rec.log10_bound[:, 1:] >= rec.log10_bound[:, :-1]).all())
    edge = bounds.theorem_bound(
        paper.problem,
        br.LQBR(paper.problem, paper.prior, torch.tensor([0.0, math.inf])),
        paper.prior,
        paper.x0,
        br.GaussianError(1.0, paper.error_scale),
        num_trials=64,
    )
    assert bool(torch.isinf(edge.log10_bound).all())


def test_beta_star_methods(paper):
    from torchbr.beta_star import bound_beta_star, exact_beta_star, grid_beta_star

    error = br.GaussianError(torch.tensor([0.0, 1.0], dtype=F64), paper.error_scale)
    exact = exact_beta_star(paper.problem, paper.prior, paper.x0, error)
    assert "exact online cost" in exact.method
    grid = torch.tensor([1.0, 10.0, 100.0], dtype=F64)
    costs = torch.tensor([[3.0, 1.0], [2.0, 5.0], [4.0, 0.5]], dtype=F64)
    pick = grid_beta_star(grid, costs)
    assert pick.beta.tolist() == [10.0, 100.0] and "grid" in pick.method and pick.log10_range == (0.0, 2.0)
    via_bound = bound_beta_star(paper.problem, paper.prior, paper.x0, error, log10_range=(0.0, 4.0), num_trials=64)
    assert "bound" in via_bound.method and bool(torch.isfinite(via_bound.cost).all())
    with pytest.raises(ValueError, match=r"costs: expected grid results .* got costs \(2, 2\) and betas \(3,\)"):
        grid_beta_star(grid, costs[:2])


def test_bad_inputs_raise_clear_errors(paper):
    policy = br.LQBR(paper.problem, paper.prior, 10.0)
    error = br.GaussianError(1.0, paper.error_scale)
    with pytest.raises(ValueError, match="statement"):
        bounds.theorem_bound(paper.problem, policy, paper.prior, paper.x0, error, statement="both")
    with pytest.raises(ValueError, match="horizon 1"):
        bounds.theorem_bound(paper.problem, policy, paper.prior, paper.x0, error, statement="single")
    with pytest.raises(ValueError, match="l_quantile"):
        bounds.theorem_bound(paper.problem, policy, paper.prior, paper.x0, error, l_quantile=1.5)
    with pytest.raises(TypeError, match="error"):
        bounds.theorem_bound(paper.problem, policy, paper.prior, paper.x0, None)
    with pytest.raises(ValueError, match="x_hat"):
        bounds.rho(torch.zeros(3), torch.zeros(4))


def test_tightness_study_runs_and_every_non_vacuous_bound_holds(tmp_path):
    from torchbr.experiments import tightness

    rows = tightness.study(num_trials=512)
    assert {r["case"] for r in rows} == {"single-step LQ (Theorem 1)", "paper linear quadrotor (Theorem 2)"}
    for r in rows:
        assert math.isfinite(r["log10_bound"])
        if not r["vacuous"]:
            assert r["log10_bound"] >= math.log10(r["delta_j"])
    assert all(r["vacuous"] for r in rows if r["case"].startswith("paper"))
    text = tightness.format_rows(rows)
    assert "vacuous" in text and "holds" in text
    from torchbr.experiments.tightness import tightness_figure

    assert tightness_figure(rows, tmp_path / "t.png").stat().st_size > 10_000
