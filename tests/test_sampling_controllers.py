"""Importance sampling, SV-MPC and gradient MPC against the exact Gibbs Gaussian of an LQ problem."""

import math

import pytest
import torch
from lq_random import random_lq
from torch.distributions import MultivariateNormal

import torchbr as br
from torchbr.distributions import standard_normal

F64 = torch.float64


def _setup(horizon=2, m=2, seed=4):
    lq = random_lq(seed, 2, m, horizon)
    x = torch.tensor([0.3, -0.2], dtype=F64)
    return lq, x


def _first_input_law(lq, beta, x):
    g = br.gibbs_sequence(lq.problem, lq.prior, beta, x)
    m = lq.problem.input_dim
    return g.mean[..., :m], g.covariance_matrix[..., :m, :m]


def test_gibbs_sequence_at_horizon_one_is_the_lqbr_policy_and_limits_are_exact():
    lq, x = _setup(horizon=1)
    beta = torch.tensor([0.0, 0.8, 5.0, math.inf], dtype=F64)
    g = br.gibbs_sequence(lq.problem, lq.prior, beta, x)
    lqbr = br.LQBR(lq.problem, lq.prior, beta)
    torch.testing.assert_close(g.mean, (lqbr.K[:, 0] @ x) + lqbr.eta_mean[:, 0])
    torch.testing.assert_close(g.covariance_matrix, lqbr.eta_cov[:, 0])
    lq3, _ = _setup(horizon=3)
    g3 = br.gibbs_sequence(lq3.problem, lq3.prior, beta, x, t=1)
    assert g3.mean.shape == (4, 4)
    torch.testing.assert_close(g3.mean[0], lq3.prior.mean[1:].reshape(-1))
    torch.testing.assert_close(g3.covariance_matrix[0], torch.block_diag(*lq3.prior.covariance_matrix[1:]))
    assert float(g3.scale_tril[3].abs().max()) == 0.0
    # The exact Gibbs density: log N(U) − (log p(U) − βC(U)) is constant in U.
    U = torch.randn(5, 4, generator=torch.Generator().manual_seed(0), dtype=F64)
    prior_lp = MultivariateNormal(lq3.prior.mean[1:], lq3.prior.covariance_matrix[1:]).log_prob(U.view(5, 2, 2)).sum(-1)
    gap = g3.log_prob(U[:, None, :])[:, 2] - (prior_lp - 5.0 * lq3.problem.sequence_cost(x, U.view(5, 2, 2)))
    torch.testing.assert_close(gap, gap[0].expand(5), rtol=0, atol=1e-9)


def test_gibbs_sequence_is_the_lqbr_closed_loop_input_law_from_a_known_state():
    """Deterministic dynamics: the free-energy recursion is the chain rule of the sequence measure."""
    lq, x = _setup(horizon=3)
    A, B = lq.problem.dynamics.A, lq.problem.dynamics.B
    for beta in (0.3, 5.0):
        policy = br.LQBR(lq.problem, lq.prior, beta)
        g = br.gibbs_sequence(lq.problem, lq.prior, beta, x)
        # Inputs of the closed loop from x as an affine map of the stacked policy noises η_0:T.
        mean_x, noise_x = x, torch.zeros(2, 6, dtype=F64)
        means, maps = [], []
        for t in range(3):
            pick = torch.zeros(2, 6, dtype=F64)
            pick[:, 2 * t : 2 * t + 2] = torch.eye(2, dtype=F64)
            u_mean, u_map = policy.K[t] @ mean_x + policy.eta_mean[t], policy.K[t] @ noise_x + pick
            means.append(u_mean)
            maps.append(u_map)
            mean_x, noise_x = A @ mean_x + B @ u_mean, A @ noise_x + B @ u_map
        U_map = torch.cat(maps)
        torch.testing.assert_close(g.mean, torch.cat(means), rtol=1e-10, atol=1e-12)
        torch.testing.assert_close(
            g.covariance_matrix, U_map @ torch.block_diag(*policy.eta_cov) @ U_map.T, rtol=1e-10, atol=1e-12
        )


@pytest.mark.integration
def test_importance_sampling_matches_the_exact_first_input_law():
    lq, x = _setup()
    beta = torch.tensor([0.0, 0.1, 0.3], dtype=F64)
    mean, cov = _first_input_law(lq, beta, x)
    assert float((mean[2] - mean[0]).abs().max()) > 0.3  # the tilt moves the law visibly
    policy = br.ImportanceSampling(lq.problem, lq.prior, beta, num_samples=2000)
    N = 3000
    u = policy(x.expand(N, 1, 2), 0, generator=torch.Generator().manual_seed(0))  # (N, 3, m)
    assert u.shape == (N, 3, 2)
    # With an effective sample size in the hundreds the self-normalised bias is far below 4 s.e.
    assert float(policy.ess.mean(0).min()) > 500, policy.ess.mean(0)
    se = (cov.diagonal(dim1=-2, dim2=-1) / N).sqrt()
    assert bool(((u.mean(0) - mean).abs() < 4 * se).all()), (u.mean(0), mean)
    emp = torch.stack([torch.cov(u[:, i].T) for i in range(3)])
    torch.testing.assert_close(emp, cov, rtol=0.12, atol=0.12 * float(cov.abs().max()))
    # Mode "mean" returns the weighted mean, close to the exact mean for a large K.
    mean_mode = br.ImportanceSampling(lq.problem, lq.prior, beta, num_samples=20000, mode="mean")
    torch.testing.assert_close(mean_mode(x, 0, generator=torch.Generator().manual_seed(1)), mean, rtol=0, atol=0.05)


def test_svgd_particles_match_the_exact_gibbs_gaussian():
    lq, x = _setup(horizon=1)
    beta = torch.tensor([0.5, 3.0], dtype=F64)
    mean, cov = _first_input_law(lq, beta, x)
    policy = br.SVMPC(lq.problem, lq.prior, beta, num_particles=200, iterations=400, lr=0.05)
    policy(x, 0, generator=torch.Generator().manual_seed(0))
    particles = policy.particles[..., 0, :]  # (2, P, m)
    torch.testing.assert_close(
        particles.mean(-2), mean, rtol=0, atol=0.1 * float(cov.diagonal(dim1=-2, dim2=-1).sqrt().min())
    )
    emp = torch.stack([torch.cov(p.T) for p in particles])
    torch.testing.assert_close(emp, cov, rtol=0.2, atol=0.2 * float(cov.abs().max()))


def test_beta_zero_returns_prior_samples_exactly():
    lq, x = _setup(horizon=3)
    N = 4000
    for policy in (
        br.ImportanceSampling(lq.problem, lq.prior, 0.0, num_samples=8),
        br.SVMPC(lq.problem, lq.prior, 0.0, num_particles=4, iterations=5, lr=0.1),
    ):
        u = policy(x.expand(N, 2), 1, generator=torch.Generator().manual_seed(2))
        mean, cov = lq.prior.mean[1], lq.prior.covariance_matrix[1]
        se = (cov.diagonal() / N).sqrt()
        assert bool(((u.mean(0) - mean).abs() < 4 * se).all())
        torch.testing.assert_close(torch.cov(u.T), cov, rtol=0.1, atol=0.1 * float(cov.abs().max()))
    sv = br.SVMPC(lq.problem, lq.prior, 0.0, num_particles=4, iterations=5, lr=0.1)
    gen = torch.Generator().manual_seed(3)
    sv(x.expand(6, 2), 1, generator=gen)
    start = (
        lq.prior.mean[1:]
        + (lq.prior.scale_tril[1:] @ standard_normal((6, 4, 2, 2, 1), torch.Generator().manual_seed(3), x))[..., 0]
    )
    torch.testing.assert_close(sv.particles, start, rtol=0, atol=0)


def test_beta_infinity_importance_sampling_returns_the_best_sample():
    lq, x = _setup(horizon=3)
    policy = br.ImportanceSampling(lq.problem, lq.prior, math.inf, num_samples=50)
    u = policy(x.expand(7, 2), 0, generator=torch.Generator().manual_seed(4))
    prior = br.policies.sequence_prior.SequencePrior(lq.prior, 3, 2)
    U = prior.sample((7, 50), 0, torch.Generator().manual_seed(4), x)
    best = lq.problem.sequence_cost(x, U).argmin(-1)
    torch.testing.assert_close(u, U[torch.arange(7), best, 0])
    for mode in ("sample", "mean"):
        same = br.ImportanceSampling(lq.problem, lq.prior, math.inf, num_samples=50, mode=mode)
        torch.testing.assert_close(same(x.expand(7, 2), 0, generator=torch.Generator().manual_seed(4)), u)


@pytest.mark.integration
def test_gradient_mpc_and_svmpc_at_infinity_reach_the_open_loop_optimum():
    lq, x = _setup(horizon=3)
    optimum = br.gibbs_sequence(lq.problem, lq.prior, math.inf, x).mean[:2]
    gm = br.GradientMPC(lq.problem, iterations=3000, lr=0.05)
    torch.testing.assert_close(gm(x, 0), optimum, rtol=0, atol=1e-6)
    sgd = br.GradientMPC(lq.problem, iterations=4000, lr=0.01, optimizer=torch.optim.SGD)
    torch.testing.assert_close(sgd(x, 0), optimum, rtol=0, atol=1e-6)
    sv = br.SVMPC(lq.problem, lq.prior, math.inf, num_particles=4, iterations=3000, lr=0.05, clip=1.0)
    torch.testing.assert_close(sv(x, 0, generator=torch.Generator().manual_seed(0)), optimum, rtol=0, atol=1e-5)


@pytest.mark.parametrize("kind", ["is", "svmpc"])
def test_beta_trial_grid_equals_point_by_point(kind):
    lq, _ = _setup(horizon=3)
    beta = torch.tensor([0.0, 0.7, 4.0, math.inf], dtype=F64)
    x = torch.randn(5, 2, generator=torch.Generator().manual_seed(8), dtype=F64)

    def make(b):
        if kind == "is":
            return br.ImportanceSampling(lq.problem, lq.prior, b, num_samples=30)
        return br.SVMPC(lq.problem, lq.prior, b, num_particles=6, iterations=20, lr=0.05, clip=1.0)

    grid = make(beta)(x[:, None, :], 1, generator=torch.Generator().manual_seed(6))
    assert grid.shape == (5, 4, 2)
    for i, b in enumerate(beta.tolist()):
        point = make(b)(x, 1, generator=torch.Generator().manual_seed(6))
        torch.testing.assert_close(point, grid[:, i], rtol=1e-10, atol=1e-12)


class _WallCost(torch.nn.Module):
    """Quadratic cost that is +inf whenever a state's first coordinate exceeds a wall."""

    def __init__(self, base, wall):
        super().__init__()
        self.base, self.wall = base, wall
        self.state_dim, self.input_dim = base.state_dim, base.input_dim

    def stage(self, x, u):
        c = self.base.stage(x, u)
        return torch.where(x[..., 0] > self.wall, torch.full_like(c, math.inf), c)

    def terminal(self, x):
        c = self.base.terminal(x)
        return torch.where(x[..., 0] > self.wall, torch.full_like(c, math.inf), c)


def test_infinite_costs_get_zero_weight_and_all_infinite_falls_back_to_the_prior():
    lq, x = _setup(horizon=3)
    walled = br.Problem(lq.problem.dynamics, _WallCost(lq.problem.cost, 0.5), 3)
    for beta in (0.0, 1.0, math.inf):
        policy = br.ImportanceSampling(walled, lq.prior, beta, num_samples=200)
        u = policy(x.expand(50, 2), 0, generator=torch.Generator().manual_seed(0))
        assert bool(torch.isfinite(u).all())
        nxt = walled.dynamics(x, u)
        # The chosen sequences never cross the wall: their first step stays behind it.
        assert bool((nxt[..., 0] <= 0.5).all())
    blocked = br.Problem(lq.problem.dynamics, _WallCost(lq.problem.cost, -100.0), 3)
    policy = br.ImportanceSampling(blocked, lq.prior, 2.0, num_samples=20)
    u = policy(x.expand(4000, 2), 0, generator=torch.Generator().manual_seed(1))
    assert bool(torch.isfinite(u).all())
    assert float((u.mean(0) - lq.prior.mean[0]).abs().max()) < 4 * float(lq.prior.stddev[0].max()) / math.sqrt(4000)


def test_simulate_runs_the_samplers_with_common_noise(paper):
    lq, _ = _setup(horizon=3)
    beta = torch.tensor([0.0, 1.0, math.inf], dtype=F64)[:, None]
    error = br.GaussianError(torch.tensor([0.0, 0.5], dtype=F64), torch.ones(2, dtype=F64))
    policy = br.ImportanceSampling(lq.problem, lq.prior, beta, num_samples=16)
    x0 = torch.randn(10, 2, generator=torch.Generator().manual_seed(0), dtype=F64)
    sim = br.simulate(lq.problem, policy, x0, error, generator=torch.Generator().manual_seed(1))
    assert sim.states.shape == (3, 2, 10, 4, 2)
    e = sim.estimates - sim.states[..., :-1, :]
    torch.testing.assert_close(e[0, 1, :, 0], e[2, 1, :, 0])  # same errors across β
    assert float((e[0, 1, 0, 0] - e[0, 1, 1, 0]).abs().min()) > 0  # different across trials


def test_bad_arguments_raise_clear_errors():
    lq, x = _setup()
    with pytest.raises(ValueError, match="num_samples"):
        br.ImportanceSampling(lq.problem, lq.prior, 1.0, num_samples=0)
    with pytest.raises(ValueError, match="mode"):
        br.ImportanceSampling(lq.problem, lq.prior, 1.0, num_samples=4, mode="median")
    with pytest.raises(ValueError, match="beta"):
        br.SVMPC(lq.problem, lq.prior, -1.0, num_particles=4, iterations=2, lr=0.1)
    with pytest.raises(ValueError, match="optimizer"):
        br.SVMPC(lq.problem, lq.prior, 1.0, num_particles=4, iterations=2, lr=0.1, optimizer="newton")
    with pytest.raises(ValueError, match="bandwidth"):
        br.SVMPC(lq.problem, lq.prior, 1.0, num_particles=4, iterations=2, lr=0.1, bandwidth="scott")
    with pytest.raises(ValueError, match="clip"):
        br.SVMPC(lq.problem, lq.prior, 1.0, num_particles=4, iterations=2, lr=0.1, clip=-1.0)
    with pytest.raises(ValueError, match="lr"):
        br.GradientMPC(lq.problem, iterations=2, lr=0.0)
    with pytest.raises(ValueError, match=r"prior: expected batch shape \(2,\)"):
        br.ImportanceSampling(
            lq.problem,
            MultivariateNormal(torch.zeros(3, 2, dtype=F64), torch.eye(2, dtype=F64).expand(3, 2, 2)),
            1.0,
            num_samples=4,
        )
    with pytest.raises(ValueError, match="x_hat"):
        br.ImportanceSampling(lq.problem, lq.prior, 1.0, num_samples=4)(torch.zeros(3), 0)


@pytest.mark.integration
def test_receding_horizon_importance_sampling_reproduces_the_lqbr_online_cost():
    """The sequence Gibbs measure's first input is LQBR's law, so in closed loop (with estimation
    error) exact sampling reproduces LQBR's exact online cost."""
    lq, _ = _setup(horizon=3)
    error = br.GaussianError(0.3, torch.ones(2, dtype=F64))
    beta = 0.1
    exact = br.expected_cost(lq.problem, br.LQBR(lq.problem, lq.prior, beta), lq.x0, error)
    N = 2000
    gen = torch.Generator().manual_seed(0)
    x0 = lq.x0.mean + (lq.x0.scale_tril @ torch.randn(N, 2, 1, generator=gen, dtype=F64))[..., 0]
    policy = br.ImportanceSampling(lq.problem, lq.prior, beta, num_samples=2000)
    total = br.simulate(lq.problem, policy, x0, error, generator=gen).total_cost
    assert float(policy.ess.min()) > 300
    se = float(total.std() / math.sqrt(N))
    assert abs(float(total.mean()) - float(exact)) < 4 * se, (float(total.mean()), float(exact), se)


def test_sequence_prior_log_prob_and_gradient_match_torch_distributions():
    from torchbr.policies.sequence_prior import SequencePrior

    lq = random_lq(21, 2, 3, 6)
    prior = SequencePrior(lq.prior, 6, 3)
    U = torch.randn(7, 4, 3, generator=torch.Generator().manual_seed(0), dtype=torch.float64, requires_grad=True)
    exact = MultivariateNormal(lq.prior.mean[2:], lq.prior.covariance_matrix[2:]).log_prob(U).sum(-1)
    torch.testing.assert_close(prior.log_prob(U, 2), exact)
    (grad,) = torch.autograd.grad(exact.sum(), U)
    torch.testing.assert_close(prior.grad_log_prob(U.detach(), 2), grad)


def test_an_ess_target_keeps_that_fraction_of_the_samples_at_most_beta(paper):
    """ess_target=f: each call's temperature keeps ESS = f·K (bisection to rounding), unless β caps it."""
    problem, prior = paper.problem, paper.prior
    beta = torch.tensor([math.inf, 1e-3], dtype=torch.float64)[:, None]
    x_hat = paper.x0.mean.expand(4, 6)
    for f in (0.1, 0.5):
        policy = br.ImportanceSampling(problem, prior, beta, num_samples=200, mode="mean", ess_target=f)
        assert not policy.targets_gibbs
        policy(x_hat, 0, generator=torch.Generator().manual_seed(0))
        free, capped = policy.ess[0], policy.ess[1]  # (4,) each
        assert torch.allclose(free, torch.full_like(free, f * 200), rtol=1e-6)
        fixed = br.ImportanceSampling(problem, prior, beta[1:], num_samples=200, mode="mean")
        fixed(x_hat, 0, generator=torch.Generator().manual_seed(0))
        assert (capped > f * 200).all() and torch.allclose(capped, fixed.ess[0])  # β = 1e-3 keeps more
    with pytest.raises(ValueError, match="ess_target: expected None or a fraction"):
        br.ImportanceSampling(problem, prior, beta, num_samples=8, ess_target=1.5)
    with pytest.raises(ValueError, match="adaptive temperature"):
        br.ImportanceSampling(problem, prior, beta, num_samples=8, ess_target=0.3, backend="compiled")
