"""Bad input raises ValueError naming the argument; float32, float64 and CUDA all work."""

import math

import pytest
import torch
from lq_random import random_lq
from torch.distributions import MultivariateNormal

import torchbr as br
from torchbr.distributions import sample_mvn

F64 = torch.float64


def _eye(k):
    return torch.eye(k, dtype=F64)


@pytest.mark.parametrize("beta", [-1.0, float("nan"), torch.tensor([1.0, -0.5]), torch.tensor([math.nan])])
def test_negative_or_nan_beta_is_rejected(paper, beta):
    with pytest.raises(ValueError, match="beta"):
        br.LQBR(paper.problem, paper.prior, beta)


@pytest.mark.parametrize("name", ["Q", "R", "Qf"])
def test_non_positive_definite_cost_matrices_are_rejected(name):
    mats = {"Q": _eye(2), "R": _eye(1), "Qf": _eye(2)}
    k = mats[name].shape[0]
    bad = -_eye(k) if k == 1 else torch.tensor([[1.0, 2.0], [2.0, 1.0]], dtype=F64)
    mats[name] = bad
    kind = "definite" if name == "R" else "semi-definite"  # a state weight may be singular, R not
    with pytest.raises(ValueError, match=rf"^{name}: expected a symmetric positive {kind}"):
        br.QuadraticCost(**mats)


def test_lqr_with_zero_terminal_and_singular_state_weights_is_the_open_loop_optimum():
    """Q = diag(1, 0) and Qf = 0 are accepted; LQR's inputs from x₀ (deterministic) equal the
    minimiser of the open-loop cost, solved independently as one linear least-squares system."""
    A = torch.tensor([[1.0, 0.1], [0.0, 1.0]], dtype=F64)
    B = torch.tensor([[0.0], [0.1]], dtype=F64)
    Q, R, T = torch.diag(torch.tensor([1.0, 0.0], dtype=F64)), 0.5 * _eye(1), 8
    problem = br.Problem(br.LinearSystem(A, B), br.QuadraticCost(Q, R, torch.zeros(2, 2, dtype=F64)), T)
    x0 = torch.tensor([1.0, -0.5], dtype=F64)
    # x_t = A^t x0 + Σ_{s<t} A^{t−1−s} B u_s: the stacked states are G U + h; the cost is ½|Q½(GU+h)|² + ½|R½U|².
    G = torch.zeros(T * 2, T, dtype=F64)
    h = torch.stack([torch.linalg.matrix_power(A, t + 1) @ x0 for t in range(T)]).reshape(-1)
    for t in range(T):
        for s in range(t + 1):
            G[2 * t : 2 * t + 2, s] = (torch.linalg.matrix_power(A, t - s) @ B)[:, 0]
    W = torch.block_diag(*[Q] * (T - 1), torch.zeros(2, 2, dtype=F64))  # x_1 … x_{T−1} by Q, x_T by Qf = 0
    U = torch.linalg.solve(G.T @ W @ G + 0.5 * torch.eye(T, dtype=F64), -G.T @ W @ h)
    sim = br.simulate(problem, br.LQR(problem), x0[None], keep="states")
    torch.testing.assert_close(sim.inputs[0, :, 0], U, rtol=1e-10, atol=1e-12)


def test_asymmetric_and_misshaped_matrices_are_rejected():
    with pytest.raises(ValueError, match="Q: expected a symmetric"):
        br.QuadraticCost(torch.tensor([[1.0, 0.5], [0.0, 1.0]], dtype=F64), _eye(1), _eye(2))
    with pytest.raises(ValueError, match=r"Qf: expected shape \(2, 2\), got \(3, 3\)"):
        br.QuadraticCost(_eye(2), _eye(1), _eye(3))
    with pytest.raises(ValueError, match=r"x_ref: expected shape \(2\)"):
        br.QuadraticCost(_eye(2), _eye(1), _eye(2), x_ref=torch.zeros(3))
    with pytest.raises(ValueError, match="A: expected a square"):
        br.LinearSystem(torch.zeros(2, 3), torch.zeros(2, 1))
    with pytest.raises(ValueError, match=r"B: expected shape \(2, \*\)"):
        br.LinearSystem(_eye(2), torch.zeros(3, 1))
    with pytest.raises(ValueError, match="cost: expected state_dim 2"):
        br.Problem(br.LinearSystem(_eye(2), torch.zeros(2, 1)), br.QuadraticCost(_eye(3), _eye(1), _eye(3)), 3)
    with pytest.raises(ValueError, match="horizon"):
        br.Problem(br.LinearSystem(_eye(2), torch.zeros(2, 1)), br.QuadraticCost(_eye(2), _eye(1), _eye(2)), 0)


def test_bad_prior_and_covariances_are_rejected(paper):
    prior = paper.prior
    with pytest.raises(ValueError, match=r"prior: expected batch shape \(\.\.\., 12\)"):
        br.LQBR(paper.problem, MultivariateNormal(prior.mean[:5], prior.covariance_matrix[:5]), 1.0)
    with pytest.raises(TypeError, match="prior"):
        br.LQBR(paper.problem, prior.mean, 1.0)
    with pytest.raises(ValueError, match="eta_cov"):
        br.LinearGaussianPolicy(torch.zeros(3, 1, 2), torch.zeros(3, 1), -torch.ones(3, 1, 1))
    with pytest.raises(ValueError, match="sigma2"):
        br.GaussianError(-1.0, paper.error_scale)
    with pytest.raises(ValueError, match="scale"):
        br.GaussianError(1.0, -paper.error_scale)
    with pytest.raises(TypeError, match="x0"):
        br.expected_cost(paper.problem, br.LQR(paper.problem), paper.x0.mean)


def test_bad_shapes_and_times_in_calls_are_rejected(paper):
    policy = br.LQBR(paper.problem, paper.prior, 10.0)
    with pytest.raises(ValueError, match=r"x_hat: expected shape \(\.\.\., 6\), got \(4, 5\)"):
        policy(torch.zeros(4, 5, dtype=F64), 0)
    with pytest.raises(ValueError, match=r"t: expected an integer time step in \[0, 12\)"):
        policy(torch.zeros(4, 6, dtype=F64), 12)
    with pytest.raises(ValueError, match=r"x0: expected shape \(\*, 6\)"):
        br.simulate(paper.problem, policy, torch.zeros(6, dtype=F64))
    with pytest.raises(ValueError, match=r"u: expected shape \(\.\.\., 2\)"):
        br.PlanarQuadrotor()(torch.zeros(6), torch.zeros(3))
    with pytest.raises(TypeError, match="problem: LQR needs linear dynamics"):
        br.LQR(br.Problem(br.PlanarQuadrotor(), paper.problem.cost, 12))


def test_a_non_finite_initial_state_is_refused_and_error_sizes_are_checked(paper):
    policy = br.LQBR(paper.problem, paper.prior, 10.0)
    x0 = torch.zeros(3, 6, dtype=F64)
    for bad in (math.nan, math.inf):
        x0[1, 2] = bad
        with pytest.raises(ValueError, match="x0: expected finite values"):
            br.simulate(paper.problem, policy, x0)
    five = br.GaussianError(1.0, [0.25] * 5)
    match = "scale: GaussianError is set up for states of 5 coordinates, but the problem's state has 6"
    with pytest.raises(ValueError, match=match):
        br.simulate(paper.problem, policy, torch.zeros(3, 6, dtype=F64), five)
    with pytest.raises(ValueError, match=match):
        br.expected_cost(paper.problem, policy, paper.x0, five)
    with pytest.raises(ValueError, match="errors: ReplayError is set up for states of 4"):
        br.simulate(paper.problem, policy, torch.zeros(3, 6, dtype=F64), br.ReplayError(torch.zeros(12, 4)))


def test_every_controller_turns_a_nan_estimate_into_nan_inputs_never_a_prior_draw(paper):
    """NaN in, NaN out, per trial, wherever the input depends on the estimate (β > 0; at β = 0 the
    prior ignores it); the other trials' inputs stay finite (documented; no check per call)."""
    beta = torch.tensor([0.0, 10.0, math.inf], dtype=F64)
    x = paper.x0.mean.expand(4, 1, 6).clone()
    x[2, 0, 1] = math.nan
    controllers = {
        "lqr": br.LQR(paper.problem),
        "lqbr": br.LQBR(paper.problem, paper.prior, beta),
        "is_sample": br.ImportanceSampling(paper.problem, paper.prior, beta, num_samples=32),
        "is_mean": br.ImportanceSampling(paper.problem, paper.prior, beta, num_samples=32, mode="mean"),
        "svmpc": br.SVMPC(paper.problem, paper.prior, beta, num_particles=4, iterations=3, lr=0.1),
        "mpc": br.GradientMPC(paper.problem, iterations=3, lr=0.1),
    }
    for name, policy in controllers.items():
        u = policy(x, 0, torch.Generator().manual_seed(0))  # (trials, β or 1, m)
        depends = slice(1, None) if u.shape[1] == 3 else slice(None)  # the columns with β > 0
        assert bool(torch.isnan(u[2, depends]).all()), name
        assert bool(torch.isfinite(u[[0, 1, 3]]).all()), name


def test_policy_call_shapes_and_crn_over_beta(paper):
    beta = torch.tensor([1.0, 10.0, math.inf], dtype=F64)
    policy = br.LQBR(paper.problem, paper.prior, beta)
    assert policy.K.shape == (3, 12, 2, 6)
    assert policy.eta_mean.shape == (3, 12, 2) and policy.eta_cov.shape == (3, 12, 2, 2)
    x = torch.zeros(5, 1, 6, dtype=F64)
    u = policy(x, 3, generator=torch.Generator().manual_seed(0))
    assert u.shape == (5, 3, 2)
    # One standard-normal draw per trial, shared across β: whitened noise is equal across β.
    noise = u[:, :2] - policy.eta_mean[:2, 3]
    white = torch.linalg.solve_triangular(policy.eta_scale_tril[:2, 3], noise[..., None], upper=False)[..., 0]
    torch.testing.assert_close(white[:, 0], white[:, 1])
    torch.testing.assert_close(u[:, 2], policy.eta_mean[2, 3].expand(5, 2))


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_float32_and_float64_agree_on_a_well_conditioned_problem(dtype):
    lq = random_lq(2, 3, 2, 5)
    ref = br.expected_cost(
        lq.problem, br.LQBR(lq.problem, lq.prior, 2.0), lq.x0, br.GaussianError(0.5, torch.ones(3, dtype=F64))
    )
    problem = lq.problem.to(dtype)
    prior = MultivariateNormal(lq.prior.mean.to(dtype), lq.prior.covariance_matrix.to(dtype))
    x0 = MultivariateNormal(lq.x0.mean.to(dtype), lq.x0.covariance_matrix.to(dtype))
    policy = br.LQBR(problem, prior, torch.tensor(2.0, dtype=dtype))
    assert policy.K.dtype == dtype
    J = br.expected_cost(
        problem, policy, x0, br.GaussianError(torch.tensor(0.5, dtype=dtype), torch.ones(3, dtype=dtype))
    )
    assert J.dtype == dtype
    torch.testing.assert_close(J.double(), ref, rtol=1e-4 if dtype == torch.float32 else 1e-12, atol=0)
    gen = torch.Generator().manual_seed(0)
    sim = br.simulate(problem, policy, sample_mvn(x0, 8, gen), generator=gen)
    assert sim.states.dtype == dtype and bool(torch.isfinite(sim.total_cost).all())


def test_paper_problem_runs_in_float32():
    from torchbr.experiments.paper_setups import paper_linear

    def online(dtype):
        setup = paper_linear(dtype)
        return br.expected_cost(
            setup.problem,
            br.LQBR(setup.problem, setup.prior, 100.0),
            setup.x0,
            br.GaussianError(torch.tensor([0.0, 1.0], dtype=dtype), setup.error_scale),
        )

    J = online(torch.float32)
    assert J.dtype == torch.float32 and bool(torch.isfinite(J).all())
    # The paper's variance floor (1e-11) keeps the prior well conditioned enough for float32.
    torch.testing.assert_close(J.double(), online(torch.float64), rtol=1e-3, atol=0)


@pytest.mark.cuda
def test_cuda_matches_cpu(paper):
    from torchbr.experiments.paper_setups import paper_linear

    setup = paper_linear(device="cuda")
    beta = torch.tensor([[10.0], [100.0], [math.inf]], dtype=F64, device="cuda")
    error = br.GaussianError(torch.tensor([0.0, 4.0], dtype=F64, device="cuda"), setup.error_scale)
    J = br.expected_cost(setup.problem, br.LQBR(setup.problem, setup.prior, beta), setup.x0, error)
    assert J.device.type == "cuda"
    ref = br.expected_cost(
        paper.problem,
        br.LQBR(paper.problem, paper.prior, beta.cpu()),
        paper.x0,
        br.GaussianError(torch.tensor([0.0, 4.0], dtype=F64), paper.error_scale),
    )
    torch.testing.assert_close(J.cpu(), ref, rtol=1e-9, atol=0)
    gen = torch.Generator(device="cuda").manual_seed(0)
    x0 = setup.x0.mean + torch.randn(256, 6, dtype=F64, device="cuda", generator=gen) * setup.x0.stddev
    sim = br.simulate(setup.problem, br.LQBR(setup.problem, setup.prior, beta), x0, error, generator=gen)
    assert sim.states.device.type == "cuda" and sim.total_cost.shape == (3, 2, 256)


def test_float32_closed_loops_agree_with_float64_and_the_exact_cost_within_monte_carlo_error(tmp_path):
    """The paper's linear problem, LQBR over its β grid and σ² ∈ {0, 1, 4, 9}: the float32 Monte
    Carlo mean (gains, noise and roll-out all float32) lies within 4 standard errors of the float64
    closed form, as does the float64 Monte Carlo mean; and the runner's ``dtype=float32`` job lies
    within 4 standard errors of its exact column on every row. Rounding in float32 is far below the
    Monte Carlo error at these sizes, so this holds whatever the CPU's rounding."""
    from torchbr.experiments.paper_setups import paper_beta_grid, paper_linear

    sigma2, trials = torch.tensor([0.0, 1.0, 4.0, 9.0]), 4000
    beta = paper_beta_grid(8)[:, None]
    exact = None
    for dtype in (torch.float64, torch.float32):
        setup = paper_linear(dtype)
        policy = br.LQBR(setup.problem, setup.prior, beta.to(dtype))
        error = br.GaussianError(sigma2.to(dtype), setup.error_scale)
        if exact is None:
            exact = br.expected_cost(setup.problem, policy, setup.x0, error)
        gen = torch.Generator().manual_seed(1)
        totals = br.simulate(setup.problem, policy, sample_mvn(setup.x0, trials, gen), error, gen).total_cost
        assert totals.dtype == dtype and totals.shape == (8, 4, trials)
        mean, se = totals.double().mean(-1), totals.double().std(-1) / math.sqrt(trials)
        assert bool(((mean - exact).abs() <= 4 * se).all()), (dtype, ((mean - exact) / se).abs().max())
    from torchbr_cli import run_here

    from torchbr.files import read_csv

    run_here(
        "dtype=float32", "sweep.trials=2000", "sweep.beta_logspace.num=6", f"hydra.run.dir={tmp_path}", "progress=false"
    )
    rows = read_csv(tmp_path / "metrics.csv")
    assert len(rows) == 7 * 4
    for r in rows:
        gap = abs(float(r["cost_online"]) - float(r["cost_online_exact"]))
        assert gap <= 4 * float(r["cost_online_se"]) + 1e-9 * float(r["cost_online_exact"]), r
