"""Receding-horizon simulation and warm-started importance sampling, which is MPPI: against a
hand-written loop and an MPPI update written here from its formula."""

import math

import pytest
import torch
from torch import nn
from torch.distributions import MultivariateNormal

import torchbr as br
from torchbr.distributions import standard_normal

F64 = torch.float64


class Pendulum(nn.Module):
    """pytorch_mppi's pendulum: θ'' = 3g/(2l) sin θ + 3/(ml²) u, dt 0.05 (θ = 0 upright)."""

    state_dim, input_dim = 2, 1

    def forward(self, x, u):
        shape = torch.broadcast_shapes(x.shape[:-1], u.shape[:-1])
        th, w = x.expand(shape + (2,)).unbind(-1)
        u = u.expand(shape + (1,))[..., 0]
        w = w + (3 * 10.0 / 2 * torch.sin(th) + 3.0 * u) * 0.05
        return torch.stack((th + w * 0.05, w), -1)


def _swing_up(T=15, sigma2=1.0):
    cost = br.QuadraticCost(
        torch.diag(torch.tensor([1.0, 0.1], dtype=F64)), 0.001 * torch.eye(1, dtype=F64), 1e-9 * torch.eye(2, dtype=F64)
    )
    problem = br.Problem(Pendulum(), cost, T)
    prior = MultivariateNormal(torch.zeros(T, 1, dtype=F64), sigma2 * torch.eye(1, dtype=F64).expand(T, 1, 1))
    return problem, prior


def _mppi_commands(problem, x, steps, K, lam, sigma2, generator):
    """MPPI from its update: cost_k = C(x, U + ε_k) + λ Σ_t U_tᵀΣ⁻¹ε_{k,t}, w = softmax(−cost/λ),
    U ← U + Σ_k w_k ε_k, apply U_0, then shift U left with a zero last step."""
    T = problem.horizon
    U = torch.zeros(T, 1, dtype=F64)
    applied = []
    for _ in range(steps):
        eps = math.sqrt(sigma2) * standard_normal((1, K, T, 1), generator, U)[0]  # the normals torchbr draws
        cost = problem.sequence_cost(x, U + eps) + lam * (U * eps / sigma2).sum((-1, -2))
        w = torch.softmax(-cost / lam, 0)
        U = U + (w[:, None, None] * eps).sum(0)
        applied.append(U[0].clone())
        x = problem.dynamics(x, U[0])
        U = torch.cat((U[1:], torch.zeros(1, 1, dtype=F64)))
    return torch.stack(applied)


def test_warm_started_importance_sampling_is_mppi():
    problem, prior = _swing_up()
    lam, K, steps = 1.0, 200, 8
    x0 = torch.tensor([[math.pi, 0.0]], dtype=F64)
    want = _mppi_commands(problem, x0[0], steps, K, lam, 1.0, torch.Generator().manual_seed(0))
    policy = br.ImportanceSampling(
        problem, prior, 1.0 / lam, num_samples=K, mode="mean", warm_start=True, backend="eager"
    )
    sim = br.simulate(problem, policy, x0, None, torch.Generator().manual_seed(0), steps=steps)
    torch.testing.assert_close(sim.inputs[0], want, rtol=1e-10, atol=1e-12)
    assert policy.plan.shape == (1, 15, 1) and policy.log_weights.shape == (1, K) and policy.ess.shape == (1,)
    cold = br.ImportanceSampling(problem, prior, 1.0 / lam, num_samples=K, mode="mean")
    cold_sim = br.simulate(problem, cold, x0, None, torch.Generator().manual_seed(0), steps=steps)
    assert not torch.allclose(cold_sim.inputs, sim.inputs)  # the warm start changes the commands
    policy.reset()
    assert policy.plan is None


def test_receding_horizon_simulate_equals_a_hand_written_loop():
    problem, prior = _swing_up(T=6)
    policy = br.LQR(
        br.Problem(
            br.linearize(problem.dynamics, torch.zeros(2, dtype=F64), torch.zeros(1, dtype=F64)), problem.cost, 6
        )
    )
    x0 = torch.tensor([[0.3, 0.0], [-0.2, 0.1]], dtype=F64)
    error = br.GaussianError(torch.tensor(0.01, dtype=F64), torch.ones(2, dtype=F64))
    sim = br.simulate(problem, policy, x0, error, torch.Generator().manual_seed(1), steps=20)
    assert sim.states.shape == (2, 21, 2) and sim.costs.shape == (2, 21)
    xi = torch.randn((20, 2, 2), dtype=F64, generator=torch.Generator().manual_seed(1))  # the error's draws
    x, total = x0, torch.zeros(2, dtype=F64)
    for t in range(20):
        u = policy(x + 0.1 * xi[t], 0)
        total = total + problem.cost.stage(x, u)
        x = problem.dynamics(x, u)
    torch.testing.assert_close(sim.states[:, -1], x)
    torch.testing.assert_close(sim.total_cost, total + problem.cost.terminal(x))
    with pytest.raises(ValueError, match="steps: expected"):
        br.simulate(problem, policy, x0, steps=0)


def test_a_batched_warm_start_equals_one_warm_start_per_trial_and_beta():
    """Trials and β in one batch keep one plan each: the first trial of a batch of three, over
    three receding calls, equals that trial run alone (its draws are the first block of the batch's)."""
    problem, prior = _swing_up(T=10)
    beta = torch.tensor([0.5, 2.0], dtype=F64)[:, None]
    x0 = torch.tensor([[math.pi, 0.0], [2.0, 0.5], [-1.0, 0.0]], dtype=F64)
    kw = dict(num_samples=64, mode="mean", warm_start=True, backend="eager")
    for first in (x0, x0.flip(0)):
        batched, alone = (br.ImportanceSampling(problem, prior, beta, **kw) for _ in range(2))
        for k in range(3):
            u_b = batched(first[:, None, None, :], 0, torch.Generator().manual_seed(10 + k))
            u_a = alone(first[:1, None, None, :], 0, torch.Generator().manual_seed(10 + k))
            torch.testing.assert_close(u_b[:1], u_a, rtol=1e-12, atol=1e-12)
            torch.testing.assert_close(batched.plan[:1], alone.plan, rtol=1e-12, atol=1e-12)
        assert batched.plan.shape == (3, 2, 1, 10, 1) and batched.ess.shape == (3, 2, 1)
        assert not torch.allclose(batched.plan[:, 0], batched.plan[:, 1])  # one plan per β


def test_warm_start_and_a_proposal_are_exclusive():
    problem, prior = _swing_up(T=4)
    with pytest.raises(ValueError, match="proposal"):
        br.ImportanceSampling(problem, prior, 1.0, num_samples=8, proposal=prior, warm_start=True)


def test_the_runner_runs_a_receding_horizon_with_a_warm_start(tmp_path):
    from hydra import compose, initialize_config_dir

    from torchbr.runner.app import check, config_dir
    from torchbr.runner.config import register
    from torchbr.runner.job import run_job

    register()
    overrides = [
        "controller=importance_sampling",
        "setup=quadrotor",
        "controller.num_samples=32",
        "controller.warm_start=true",
        "sweep.beta=[1000.0]",
        "sweep.beta_logspace=null",
        "sweep.sigma2=[0.0,1.0]",
        "sweep.trials=4",
        "sweep.steps=20",
        "tensorboard=false",
        "figures=false",
        "progress=false",
    ]
    with initialize_config_dir(config_dir=str(config_dir()), version_base="1.3"):
        cfg = compose(config_name="config", overrides=overrides)
        bad = compose(config_name="config", overrides=[*overrides, "sweep.steps=0"])
    check(cfg)
    out = run_job(cfg, tmp_path / "job")
    results = torch.load(tmp_path / "job" / "results.pt")
    assert results["total_cost_online"].shape == (2, 2, 4) and results["states_sample"].shape[-2] == 21
    assert "log10_bound" not in out["rows"][0]
    assert "cost_online_exact" not in out["rows"][0] and "delta_j_ucb95" in out["rows"][0]
    with pytest.raises(ValueError, match="sweep.steps: expected null or a positive"):
        run_job(bad, tmp_path / "bad")


def _pendulum_functions():
    def dynamics(x, u):
        th, w = x[..., 0], x[..., 1]
        w = w + (3 * 10.0 / 2 * torch.sin(th) + 3.0 * u[..., 0]) * 0.05
        return torch.stack(torch.broadcast_tensors(th + w * 0.05, w), -1)

    def running_cost(x, u):
        return 0.5 * (x[..., 0] ** 2 + 0.1 * x[..., 1] ** 2 + 0.001 * u[..., 0] ** 2)  # ½xᵀQx + ½uᵀRu

    return dynamics, running_cost


@pytest.mark.parametrize("limit", [0, 10**9])
def test_sequence_cost_stacked_and_accumulated_equal_a_hand_loop(monkeypatch, limit):
    """Both roll-outs of Problem.sequence_cost (all steps costed in one call up to
    STACKED_COST_MAX sequences, accumulated above) equal Σ c(x_s, u_s) + c_T(x_T) at the bounds."""
    import torchbr.problem as problem_module

    monkeypatch.setattr(problem_module, "STACKED_COST_MAX", limit)
    dynamics, running_cost = _pendulum_functions()
    problem = br.Problem.from_functions(
        dynamics, running_cost, lambda x: (x * x).sum(-1), state_dim=2, input_dim=1, horizon=6, u_min=-1.0, u_max=1.0
    )
    x0 = torch.tensor([[math.pi, 0.0], [1.0, -0.5]], dtype=F64)[:, None, :]
    U = 2 * torch.randn(2, 7, 6, 1, dtype=F64, generator=torch.Generator().manual_seed(4))
    x, want = x0, 0.0
    for s in range(6):
        u = U[..., s, :].clamp(-1.0, 1.0)
        want, x = want + running_cost(x, u), dynamics(x, u)
    torch.testing.assert_close(problem.sequence_cost(x0, U), want + (x * x).sum(-1), rtol=1e-14, atol=0)


def test_a_problem_from_plain_functions_equals_the_module_form():
    module, prior = _swing_up(T=8)
    dynamics, running_cost = _pendulum_functions()
    plain = br.Problem.from_functions(
        dynamics, running_cost, lambda x: 1e-9 * 0.5 * (x * x).sum(-1), state_dim=2, input_dim=1, horizon=8
    )
    x0 = torch.tensor([[math.pi, 0.0], [1.0, -0.5]], dtype=F64)
    U = torch.randn(2, 5, 8, 1, dtype=F64, generator=torch.Generator().manual_seed(0))
    torch.testing.assert_close(plain.sequence_cost(x0[:, None, :], U), module.sequence_cost(x0[:, None, :], U))
    runs = []
    for problem in (module, plain):
        policy = br.ImportanceSampling(
            problem, prior, 1.0, num_samples=64, mode="mean", warm_start=True, backend="eager"
        )
        runs.append(br.simulate(problem, policy, x0, None, torch.Generator().manual_seed(1), steps=5).total_cost)
    torch.testing.assert_close(runs[1], runs[0])
    no_terminal = br.Problem.from_functions(dynamics, running_cost, state_dim=2, input_dim=1, horizon=8)
    assert float(no_terminal.cost.terminal(x0).abs().sum()) == 0.0


def test_input_bounds_hold_for_every_controller_and_the_closed_forms_refuse_them():
    dynamics, running_cost = _pendulum_functions()
    problem = br.Problem.from_functions(dynamics, running_cost, state_dim=2, input_dim=1, horizon=15)
    bounded = br.Problem(problem.dynamics, problem.cost, 15, u_min=-2.0, u_max=2.0)
    prior = MultivariateNormal(torch.zeros(15, 1, dtype=F64), 4.0 * torch.eye(1, dtype=F64).expand(15, 1, 1))
    x0 = torch.tensor([[math.pi, 0.0], [2.5, 1.0]], dtype=F64)
    free = br.ImportanceSampling(problem, prior, 1.0, num_samples=200, mode="mean", warm_start=True, backend="eager")
    free_sim = br.simulate(problem, free, x0, None, torch.Generator().manual_seed(0), steps=30)
    assert float(free_sim.inputs.abs().max()) > 2.0  # unbounded, the weighted mean leaves [−2, 2]
    for policy in (
        br.ImportanceSampling(bounded, prior, 1.0, num_samples=200, mode="mean", warm_start=True, backend="eager"),
        br.ImportanceSampling(bounded, prior, 1.0, num_samples=200),
        br.SVMPC(bounded, prior, 1.0, num_particles=4, iterations=10, lr=0.5),
        br.GradientMPC(bounded, iterations=10, lr=0.5),
    ):
        sim = br.simulate(bounded, policy, x0, None, torch.Generator().manual_seed(0), steps=30)
        assert float(sim.inputs.abs().max()) <= 2.0, type(policy).__name__
        u = policy(x0, 0, torch.Generator().manual_seed(1))
        assert float(u.abs().max()) <= 2.0  # the controller's own output, not only the plant's
    assert float(policy_plan_max(bounded, prior, x0)) <= 2.0
    lq = br.Problem(
        br.LinearSystem(torch.eye(2, dtype=F64), torch.ones(2, 1, dtype=F64)),
        br.QuadraticCost(torch.eye(2, dtype=F64), torch.eye(1, dtype=F64), torch.eye(2, dtype=F64)),
        3,
        u_min=-1.0,
        u_max=1.0,
    )
    with pytest.raises(ValueError, match="u_min/u_max make its closed form inexact"):
        br.LQR(lq)
    with pytest.raises(ValueError, match="u_min, u_max: expected u_min < u_max"):
        br.Problem(problem.dynamics, problem.cost, 15, u_min=1.0, u_max=-1.0)


def policy_plan_max(problem, prior, x0):
    policy = br.ImportanceSampling(problem, prior, 1.0, num_samples=200, mode="mean")
    policy(x0, 0, torch.Generator().manual_seed(2))
    return policy.plan.abs().max()


@pytest.mark.slow
@pytest.mark.integration
def test_the_mppi_comparison_runs_and_reports_both_where_pytorch_mppi_is_installed(tmp_path):
    import importlib.util
    import json
    import sys
    from pathlib import Path

    script = Path(__file__).resolve().parents[1] / "scripts" / "compare_mppi.py"
    spec = importlib.util.spec_from_file_location("compare_mppi", script)
    module = importlib.util.module_from_spec(spec)
    sys.modules["compare_mppi"] = module
    spec.loader.exec_module(module)
    data = module.main(["--quick", "--json", str(tmp_path / "mppi.json")])
    assert json.loads((tmp_path / "mppi.json").read_text())["swing_up"]["torchbr"]["ms_per_command"] > 0
    if importlib.util.find_spec("pytorch_mppi") is not None:
        both = data["swing_up"]
        assert (
            abs(both["torchbr"]["cost_mean"] - both["pytorch_mppi"]["cost_mean"])
            < 0.2 * both["pytorch_mppi"]["cost_mean"]
        )
        assert data["batched"]["speedup_compiled_over_mppi_batched"] > 0
    assert data["batched"]["torchbr_compiled_ms_per_step"] > 0


@pytest.mark.integration
def test_compiled_importance_sampling_gives_the_eager_numbers():
    """backend="compiled" (one torch.compile graph after the draws) against eager, to rounding: a
    warm-started receding horizon (samples around a plan, weighted by p/q) with bounds, and prior
    samples in mode="sample"."""
    dynamics, running_cost = _pendulum_functions()
    problem = br.Problem.from_functions(
        dynamics, running_cost, state_dim=2, input_dim=1, horizon=8, u_min=-1.5, u_max=1.5
    )
    prior = MultivariateNormal(torch.zeros(8, 1, dtype=F64), torch.eye(1, dtype=F64).expand(8, 1, 1))
    x0 = torch.tensor([[math.pi, 0.0], [1.0, -0.5], [0.2, 0.1]], dtype=F64)
    beta = torch.tensor([[0.5], [4.0]], dtype=F64)
    for kw, steps in ((dict(mode="mean", warm_start=True), 4), (dict(mode="sample"), None)):
        runs = [
            br.simulate(
                problem,
                br.ImportanceSampling(problem, prior, beta, num_samples=64, backend=b, **kw),
                x0,
                None,
                torch.Generator().manual_seed(5),
                steps=steps,
            )
            for b in ("eager", "compiled", "looped")
        ]
        for run in runs[1:]:
            torch.testing.assert_close(run.states, runs[0].states, rtol=1e-10, atol=1e-12)
            assert float(run.inputs.abs().max()) <= 1.5
    with pytest.raises(ValueError, match="backend: expected one of"):
        br.ImportanceSampling(problem, prior, beta, num_samples=64, backend="fast")


def test_a_batch_of_proposal_means_is_the_warm_start_with_those_plans():
    problem, prior = _swing_up(T=6)
    x = torch.tensor([[math.pi, 0.0], [1.0, 0.5]], dtype=F64)
    warm = br.ImportanceSampling(problem, prior, 1.0, num_samples=32, mode="mean", warm_start=True, backend="eager")
    warm(x, 0, torch.Generator().manual_seed(0))
    means = torch.cat((warm.plan[..., 1:, :], torch.zeros(2, 1, 1, dtype=F64)), -2)  # the shifted plans
    batch = br.ImportanceSampling(problem, prior, 1.0, num_samples=32, mode="mean", proposal=means)
    torch.testing.assert_close(
        batch(x, 0, torch.Generator().manual_seed(1)), warm(x, 0, torch.Generator().manual_seed(1)), rtol=1e-12, atol=0
    )
    with pytest.raises(ValueError, match="proposal: expected shape"):
        br.ImportanceSampling(problem, prior, 1.0, num_samples=8, proposal=torch.zeros(5, 1, dtype=F64))


def test_simulate_resets_a_warm_start_so_runs_do_not_depend_on_each_other():
    problem, prior = _swing_up(T=8)
    policy = br.ImportanceSampling(problem, prior, 1.0, num_samples=64, mode="mean", warm_start=True, backend="eager")
    x0 = torch.tensor([[math.pi, 0.0], [1.0, 0.0]], dtype=F64)
    first, again = (
        br.simulate(problem, policy, x0, None, torch.Generator().manual_seed(7), steps=10).total_cost for _ in range(2)
    )
    assert torch.equal(first, again)
    with pytest.raises(TypeError, match="error: expected None, an error model .* generator="):
        br.simulate(problem, policy, x0, torch.Generator(), steps=3)


def test_one_sided_bounds_and_bad_bound_shapes():
    dynamics, running_cost = _pendulum_functions()
    upper = br.Problem.from_functions(dynamics, running_cost, state_dim=2, input_dim=1, horizon=4, u_max=2.0)
    u = torch.tensor([[-5.0], [5.0]], dtype=F64)
    assert upper.saturate(u).tolist() == [[-5.0], [2.0]]
    with pytest.raises(ValueError, match=r"u_min: expected a number or shape \(1,\), got \(3,\)"):
        br.Problem.from_functions(dynamics, running_cost, state_dim=2, input_dim=1, horizon=4, u_min=torch.zeros(3))


def _flat_pendulum_functions():
    """The pendulum of :func:`_pendulum_functions` in pytorch_mppi's style: one flat batch (K, 2),
    columns taken with ``view(-1, 1)`` and joined with ``torch.cat(..., dim=1)``."""

    def dynamics(state, action):
        th, thdot = state[:, 0].view(-1, 1), state[:, 1].view(-1, 1)
        thdot = thdot + (3 * 10.0 / 2 * torch.sin(th) + 3.0 * action) * 0.05
        return torch.cat((th + thdot * 0.05, thdot), dim=1)

    def running_cost(state, action):
        return 0.5 * (state[:, 0] ** 2 + 0.1 * state[:, 1] ** 2 + 0.001 * action[:, 0] ** 2)

    return dynamics, running_cost


@pytest.mark.parametrize("backend", ["eager", pytest.param("compiled", marks=pytest.mark.integration)])
def test_pytorch_mppi_style_functions_run_through_from_callables_flat(backend):
    """Functions of one flat batch fail the broadcast probe as they are, and with flat=True give the
    broadcasting problem's closed loops exactly, over a β × trial batch (a receding horizon)."""
    flat_dynamics, flat_cost = _flat_pendulum_functions()
    with pytest.raises((ValueError, IndexError, RuntimeError)):
        br.Problem.from_callables(flat_dynamics, flat_cost, state_dim=2, input_dim=1, horizon=10)
    flat = br.Problem.from_callables(flat_dynamics, flat_cost, state_dim=2, input_dim=1, horizon=10, flat=True)
    plain = br.Problem.from_functions(*_pendulum_functions(), state_dim=2, input_dim=1, horizon=10)
    prior = MultivariateNormal(torch.zeros(10, 1, dtype=F64), torch.eye(1, dtype=F64).expand(10, 1, 1))
    beta = torch.tensor([0.3, 3.0], dtype=F64)
    x0 = torch.tensor([[math.pi, 0.0], [2.5, 1.0], [1.0, -0.5]], dtype=F64)
    runs = []
    for problem in (plain, flat):
        policy = br.ImportanceSampling(
            problem, prior, beta, num_samples=64, mode="mean", warm_start=True, backend=backend
        )
        runs.append(br.simulate(problem, policy, x0, None, torch.Generator().manual_seed(2), steps=6, keep="states"))
    assert runs[1].inputs.shape == (2, 3, 6, 1)  # β × trials × steps × input
    torch.testing.assert_close(runs[1].total_cost, runs[0].total_cost, rtol=1e-12, atol=0.0)
    torch.testing.assert_close(runs[1].inputs, runs[0].inputs, rtol=1e-12, atol=0.0)
