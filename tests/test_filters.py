"""Kalman and extended Kalman filters in the loop: against a textbook recursion, each other, Monte
Carlo, the LQG cost (separation principle) and the noise-free limit."""

import math

import numpy as np
import pytest
import torch
from torch.distributions import MultivariateNormal

import torchbr as br
from torchbr.filters import Belief

F64 = torch.float64


def _setup(T=6, seed=0):
    gen = torch.Generator().manual_seed(seed)
    n, m = 3, 1
    A = torch.eye(n, dtype=F64) + 0.1 * torch.randn(n, n, generator=gen, dtype=F64)
    B = torch.randn(n, m, generator=gen, dtype=F64)
    system = br.LinearSystem(A, B)
    cost = br.QuadraticCost(torch.eye(n, dtype=F64), 0.1 * torch.eye(m, dtype=F64), 2 * torch.eye(n, dtype=F64))
    problem = br.Problem(system, cost, T)
    x0 = MultivariateNormal(torch.tensor([1.0, -0.5, 0.3], dtype=F64), 0.2 * torch.eye(n, dtype=F64))
    C = torch.tensor([[1.0, 0.0, 0.0], [0.0, 1.0, 1.0]], dtype=F64)
    W = 1e-2 * torch.eye(n, dtype=F64)
    return problem, x0, C, W


def _textbook_kf(A, B, C, V, W, m0, P0, ys, us):
    """x̂_{t|t} by the covariance form P = (I − KC)P⁻ in numpy, one trial."""
    m, P, out = m0, P0, []
    for t, y in enumerate(ys):
        if t:
            m, P = A @ m + B @ us[t - 1], A @ P @ A.T + W
        K = P @ C.T @ np.linalg.inv(C @ P @ C.T + V)
        m, P = m + K @ (y - C @ m), (np.eye(len(m)) - K @ C) @ P
        out.append(m)
    return np.stack(out)


def test_the_kalman_filter_equals_a_textbook_recursion():
    problem, x0, C, W = _setup()
    V = torch.diag(torch.tensor([0.05, 0.2], dtype=F64))
    kf = br.KalmanFilter(problem.dynamics, C, V, W, x0=x0)
    policy = br.LQR(problem)
    xs = x0.sample((4,))
    sim = br.simulate(problem, policy, xs, kf, torch.Generator().manual_seed(1), process_noise=W)
    noise = kf.draw(problem.horizon, 4, 0, xs, torch.Generator().manual_seed(1))  # simulate's first draw
    ys = sim.states[:, :-1] @ C.T + noise.transpose(0, 1) @ torch.linalg.cholesky(V).T
    np_ = lambda t: t.numpy()  # noqa: E731
    for i in range(4):
        want = _textbook_kf(
            *map(np_, (problem.dynamics.A, problem.dynamics.B, C, V, W, x0.mean)),
            np_(x0.covariance_matrix),
            np_(ys[i]),
            np_(sim.inputs[i]),
        )
        np.testing.assert_allclose(np_(sim.estimates[i]), want, rtol=1e-10, atol=1e-12)


def test_the_extended_kalman_filter_of_a_linear_model_is_the_kalman_filter():
    problem, x0, C, W = _setup()
    V = torch.tensor([0.01, 0.1], dtype=F64)[:, None, None] * torch.eye(2, dtype=F64)  # a grid of two
    kf = br.KalmanFilter(problem.dynamics, C, V, W, x0=x0)
    ekf = br.ExtendedKalmanFilter(problem.dynamics, lambda x: x @ C.T, V, W, x0=x0)
    policy = br.LQBR(problem, br.lqr_input_prior(problem, x0, floor=1e-2), torch.tensor([[1.0], [30.0]], dtype=F64))
    xs = x0.sample((16,))
    runs = [br.simulate(problem, policy, xs, f, torch.Generator().manual_seed(2), process_noise=W) for f in (kf, ekf)]
    assert runs[0].estimates.shape == (2, 2, 16, problem.horizon, 3)
    torch.testing.assert_close(runs[1].estimates, runs[0].estimates, rtol=1e-10, atol=1e-12)
    torch.testing.assert_close(runs[1].total_cost, runs[0].total_cost, rtol=1e-10, atol=1e-12)


def test_one_extended_kalman_step_equals_a_hand_written_step_with_nonlinear_models():
    """Predict with F = ∂f/∂x at the belief's mean and update with H = ∂h/∂x at the *predicted*
    mean (not at the true state), written out by hand for a pendulum measured by a range and a
    bearing (both nonlinear)."""
    dt = 0.1

    class Pendulum(torch.nn.Module):
        state_dim, input_dim = 2, 1

        def forward(self, x, u):
            th, w = x[..., 0], x[..., 1]
            return torch.stack((th + dt * w, w + dt * (-9.81 * torch.sin(th) + u[..., 0])), -1)

    def h(x):  # the bob at (sin θ, −cos θ) seen from (2, 0): squared range and bearing
        px, py = torch.sin(x[..., 0]) - 2.0, -torch.cos(x[..., 0])
        return torch.stack((px**2 + py**2, torch.atan2(py, px)), -1)

    V = torch.diag(torch.tensor([0.02, 0.01], dtype=F64))
    W = torch.diag(torch.tensor([1e-3, 4e-3], dtype=F64))
    prior = MultivariateNormal(
        torch.tensor([0.4, -0.3], dtype=F64), torch.tensor([[0.2, 0.05], [0.05, 0.1]], dtype=F64)
    )
    ekf = br.ExtendedKalmanFilter(Pendulum(), h, V, W, x0=prior)
    m, P = prior.mean, prior.covariance_matrix
    u, x_next, xi = (
        torch.tensor([0.7], dtype=F64),
        torch.tensor([0.9, 0.2], dtype=F64),
        torch.tensor([0.3, -1.1], dtype=F64),
    )
    x_hat, belief = ekf.step(Belief(m, P), u, x_next, xi)

    th, w = m.tolist()
    m_pred = torch.tensor([th + dt * w, w + dt * (-9.81 * math.sin(th) + 0.7)], dtype=F64)
    F = torch.tensor([[1.0, dt], [-dt * 9.81 * math.cos(th), 1.0]], dtype=F64)
    P_pred = F @ P @ F.T + W
    a = float(m_pred[0])  # H at the predicted mean
    px, py = math.sin(a) - 2.0, -math.cos(a)
    r2 = px**2 + py**2
    H = torch.tensor(
        [[2 * px * math.cos(a) + 2 * py * math.sin(a)], [(px * math.sin(a) - py * math.cos(a)) / r2]], dtype=F64
    )
    H = torch.cat((H, torch.zeros(2, 1, dtype=F64)), 1)
    y = h(x_next) + torch.linalg.cholesky(V) @ xi
    S = H @ P_pred @ H.T + V
    K = P_pred @ H.T @ torch.linalg.inv(S)
    want_mean = m_pred + K @ (y - h(m_pred))
    I_KH = torch.eye(2, dtype=F64) - K @ H
    want_cov = I_KH @ P_pred @ I_KH.T + K @ V @ K.T
    torch.testing.assert_close(x_hat, want_mean, rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(belief.cov, want_cov, rtol=1e-12, atol=1e-12)
    # H at the true state instead would be a different filter:
    b = float(x_next[0])
    assert abs(math.cos(a) - math.cos(b)) > 0.1


def test_the_filters_error_covariance_matches_monte_carlo():
    """P_{t|t} against the spread of x_t − x̂_t over 40,000 closed loops, within 4 s.e. per entry."""
    problem, x0, C, W = _setup()
    V = torch.diag(torch.tensor([0.05, 0.2], dtype=F64))
    kf = br.KalmanFilter(problem.dynamics, C, V, W, x0=x0)
    N = 40_000
    xs = x0.sample((N,))
    sim = br.simulate(problem, br.LQR(problem), xs, kf, torch.Generator().manual_seed(3), process_noise=W)
    err = sim.states[:, :-1] - sim.estimates  # (N, T, n)
    P = kf.gains(problem.horizon)[1]
    emp = torch.einsum("nti,ntj->tij", err, err) / N
    var = P.diagonal(dim1=-2, dim2=-1)
    se = torch.sqrt((var[..., :, None] * var[..., None, :] + P**2) / N)  # s.e. of a Gaussian second moment
    assert bool(((emp - P).abs() <= 4 * se).all()), ((emp - P) / se).abs().max()
    assert float(err.mean((0, 1)).abs().max()) < 4 * float(var.max().sqrt()) / math.sqrt(N)


def test_exact_cost_on_a_kalman_estimate_matches_monte_carlo_over_beta_and_noise():
    problem, x0, C, W = _setup()
    V = torch.tensor([1e-3, 0.1, 1.0], dtype=F64)[:, None, None] * torch.eye(2, dtype=F64)
    kf = br.KalmanFilter(problem.dynamics, C, V, W, x0=x0)
    beta = torch.tensor([[0.5], [5.0], [math.inf]], dtype=F64)
    policy = br.LQBR(problem, br.lqr_input_prior(problem, x0, floor=1e-2), beta)
    exact = br.expected_cost(problem, policy, x0, kf, process_noise=W)
    assert exact.shape == (3, 3)
    N = 100_000
    sim = br.simulate(
        problem, policy, x0.sample((N,)), kf, torch.Generator().manual_seed(4), keep="costs", process_noise=W
    )
    cost = sim.total_cost
    z = (cost.mean(-1) - exact) / (cost.std(-1) / math.sqrt(N))
    assert bool((z.abs() < 4).all()), z


def _lqg_cost(A, B, Q, R, Qf, W, mu, S0, P_filtered):
    """½E[x₀ᵀS₀x₀] + ½Σ tr(S_{t+1}W) + ½Σ tr(K_tᵀ(R + BᵀS_{t+1}B)K_t P_{t|t}), by a numpy Riccati pass."""
    S, total = Qf, 0.0
    for t in reversed(range(len(P_filtered))):
        M = R + B.T @ S @ B
        K = -np.linalg.solve(M, B.T @ S @ A)
        total += 0.5 * np.trace(S @ W) + 0.5 * np.trace(K.T @ M @ K @ P_filtered[t])
        S = Q + A.T @ S @ A + A.T @ S @ B @ K
    return total + 0.5 * (mu @ S @ mu + np.trace(S @ S0))


def test_lqr_on_a_kalman_estimate_has_the_lqg_cost():
    problem, x0, C, W = _setup(T=8)
    V = torch.diag(torch.tensor([0.05, 0.2], dtype=F64))
    kf = br.KalmanFilter(problem.dynamics, C, V, W, x0=x0)
    got = br.expected_cost(problem, br.LQR(problem), x0, kf, process_noise=W)
    c, d = problem.cost, problem.dynamics
    want = _lqg_cost(
        *(t.numpy() for t in (d.A, d.B, c.Q, c.R, c.Qf, W, x0.mean, x0.covariance_matrix)),
        kf.gains(problem.horizon)[1].numpy(),
    )
    assert float(got) == pytest.approx(want, rel=1e-10)


def test_a_noise_free_full_state_measurement_gives_the_offline_cost():
    problem, x0, _, _ = _setup()
    policy = br.LQBR(problem, br.lqr_input_prior(problem, x0, floor=1e-2), torch.tensor([2.0], dtype=F64))
    offline = br.expected_cost(problem, policy, x0)
    eye = torch.eye(3, dtype=F64)
    gaps = []
    for v in (1e-2, 1e-4, 1e-6, 1e-8):
        kf = br.KalmanFilter(problem.dynamics, eye, v * eye, x0=x0)
        gaps.append(float(br.expected_cost(problem, policy, x0, kf) - offline))
    assert all(g > 0 for g in gaps) and gaps == sorted(gaps, reverse=True)
    assert gaps[-1] < 1e-6 * float(offline)


def test_the_exact_cost_is_differentiable_in_beta_and_the_measurement_noise():
    problem, x0, C, W = _setup()
    beta = torch.tensor([3.0], dtype=F64, requires_grad=True)
    v = torch.tensor(0.1, dtype=F64, requires_grad=True)

    def J(beta, v):
        kf = br.KalmanFilter(problem.dynamics, C, v * torch.eye(2, dtype=F64), W, x0=x0)
        policy = br.LQBR(problem, br.lqr_input_prior(problem, x0, floor=1e-2), beta)
        return br.expected_cost(problem, policy, x0, kf, process_noise=W).sum()

    assert torch.autograd.gradcheck(J, (beta, v))


def test_filters_name_their_bad_arguments():
    problem, x0, C, W = _setup()
    with pytest.raises(ValueError, match="V: expected a symmetric positive definite"):
        br.KalmanFilter(problem.dynamics, C, -torch.eye(2, dtype=F64), W, x0=x0)
    with pytest.raises(ValueError, match=r"C: expected shape \(2, 3\)"):
        br.KalmanFilter(problem.dynamics, C[:, :2], torch.eye(2, dtype=F64), W, x0=x0)
    with pytest.raises(ValueError, match="measurement: h"):
        br.ExtendedKalmanFilter(problem.dynamics, lambda x: x, torch.eye(2, dtype=F64), W, x0=x0)
    with pytest.raises(TypeError, match="x0: expected the filter's prior"):
        br.KalmanFilter(problem.dynamics, C, torch.eye(2, dtype=F64), W, x0=torch.zeros(3))
    with pytest.raises(ValueError, match="process_noise"):
        br.simulate(problem, br.LQR(problem), x0.sample((2,)), None, process_noise=-torch.eye(3, dtype=F64))


def test_no_beta_beats_lqr_on_a_kalman_estimate():
    """LQG is optimal among all policies of the measurements (separation), so LQBR on the filter's
    estimate costs at least LQR's at every β, while on memoryless additive noise of the filter's
    error variance some finite β beats LQR (what the Kalman study finds on the quadrotor)."""
    problem, x0, C, W = _setup(T=8)
    V = torch.diag(torch.tensor([0.5, 1.0], dtype=F64))
    kf = br.KalmanFilter(problem.dynamics, C, V, W, x0=x0)
    beta = torch.cat((10.0 ** torch.linspace(-1, 4, 26, dtype=F64), torch.tensor([math.inf], dtype=F64)))
    policy = br.LQBR(problem, br.lqr_input_prior(problem, x0, floor=1e-2), beta)
    filtered = br.expected_cost(problem, policy, x0, kf, process_noise=W)
    assert bool((filtered[:-1] >= filtered[-1] * (1 - 1e-12)).all()), filtered - filtered[-1]
    variance = kf.gains(problem.horizon)[1].diagonal(dim1=-2, dim2=-1).mean(0)
    additive = br.expected_cost(problem, policy, x0, br.GaussianError(1.0, variance), process_noise=W)
    assert float(additive[:-1].min()) < float(additive[-1])


def test_the_theorem_terms_along_a_filtered_loop():
    """theorem_bound with a Kalman filter: ρ along the filter's estimates of the offline loops
    (checked against running the filter by hand), ΔJ exact, and the record says the theorem's
    independence assumption fails."""
    from torchbr.bounds import filtered_estimates, rho, theorem_bound

    problem, x0, C, W = _setup()
    V = torch.tensor([0.05, 0.5], dtype=F64)[:, None, None] * torch.eye(2, dtype=F64)
    kf = br.KalmanFilter(problem.dynamics, C, V, x0=x0)
    prior = br.lqr_input_prior(problem, x0, floor=1e-2)
    policy = br.LQBR(problem, prior, torch.tensor([[2.0], [20.0]], dtype=F64))
    sim = br.simulate(problem, policy, x0.sample((64,)), None, torch.Generator().manual_seed(6))
    offline = (sim.states, sim.inputs)
    record = theorem_bound(problem, policy, prior, x0, kf, offline=offline, generator=torch.Generator().manual_seed(7))
    assert record.independent_error is False and record.log10_bound.shape == (2, 2)
    want_gap = br.expected_cost(problem, policy, x0, kf) - br.expected_cost(problem, policy, x0)
    torch.testing.assert_close(record.delta_j, want_gap)
    estimates = filtered_estimates(sim.states, sim.inputs, kf, torch.Generator().manual_seed(7))
    assert estimates.shape == (2, 2, 64, problem.horizon, 3)
    xi = kf.draw(problem.horizon, 64, 2, sim.states, torch.Generator().manual_seed(7))
    states, inputs = sim.states[1, 0], sim.inputs[1, 0]  # β = 20, by hand: (64, T+1, 3), (64, T, 1)
    x_hat, belief = kf.start(states[:, None, 0], xi[0, :, 0])
    torch.testing.assert_close(x_hat[:, 1], estimates[1, 1, :, 0])
    x_hat, _ = kf.step(belief, inputs[:, None, 0], states[:, None, 1], xi[1, :, 0])
    torch.testing.assert_close(x_hat[:, 1], estimates[1, 1, :, 1])
    gauss = theorem_bound(problem, policy, prior, x0, br.GaussianError(1.0, torch.ones(3, dtype=F64)), offline=offline)
    assert gauss.independent_error is True
    assert float(rho(sim.states[..., :-1, :], sim.states[..., :-1, :]).abs().max()) == 0.0


def test_a_filter_with_its_own_model_and_prior_matches_monte_carlo():
    """The exact cost when the filter's A, B and prior differ from the plant's and x₀'s."""
    problem, x0, C, W = _setup()
    A, B = problem.dynamics.A.clone(), problem.dynamics.B.clone()
    A[0, 1] *= 1.3
    model = br.LinearSystem(A, 0.8 * B)
    prior = MultivariateNormal(x0.mean + 0.2, 0.5 * x0.covariance_matrix)
    kf = br.KalmanFilter(model, C, torch.diag(torch.tensor([0.05, 0.2], dtype=F64)), W, x0=prior)
    policy = br.LQBR(problem, br.lqr_input_prior(problem, x0, floor=1e-2), torch.tensor([[3.0], [math.inf]], dtype=F64))
    exact = br.expected_cost(problem, policy, x0, kf, process_noise=W)
    N = 100_000
    cost = br.simulate(
        problem, policy, x0.sample((N,)), kf, torch.Generator().manual_seed(8), keep="costs", process_noise=W
    ).total_cost
    z = (cost.mean(-1) - exact) / (cost.std(-1) / math.sqrt(N))
    assert bool((z.abs() < 4).all()), z
    with pytest.raises(ValueError, match="batch shapes do not broadcast"):
        bad = br.LQBR(problem, br.lqr_input_prior(problem, x0, floor=1e-2), torch.tensor([1.0, 2.0, 3.0], dtype=F64))
        br.expected_cost(
            problem, bad, x0, br.KalmanFilter(problem.dynamics, C, torch.eye(2, dtype=F64)[None].expand(2, 2, 2), x0=x0)
        )
