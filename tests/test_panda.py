"""The Panda: pytorch-kinematics against an independent modified-DH computation, its cost, bounds, engines, preset."""

import csv
import math

import pytest
import torch
from torchbr_cli import run_cli

import torchbr as br
from torchbr.experiments import panda_reach as pr
from torchbr.systems.panda import Q_MAX, Q_MIN, READY, V_MAX, Panda

F64 = torch.float64
#: The manufacturer's table, written out again here: (a, d, α) of joints 1–7, flange d 0.107.
DH = (
    (0.0, 0.333, 0.0),
    (0.0, 0.0, -math.pi / 2),
    (0.0, 0.316, math.pi / 2),
    (0.0825, 0.0, math.pi / 2),
    (-0.0825, 0.384, -math.pi / 2),
    (0.0, 0.0, math.pi / 2),
    (0.088, 0.0, math.pi / 2),
)


def dh_frames(q):
    """Frame origins (..., 9, 3) of base, joints 1–7 and flange by modified DH:
    T_i = RotX(α) TransX(a) RotZ(θ_i) TransZ(d), in plain float64 arithmetic."""
    T = torch.eye(4, dtype=q.dtype).expand(q.shape[:-1] + (4, 4))
    origins = [T[..., :3, 3]]
    for i, (a, d, alpha) in enumerate(DH):
        c, s, ca, sa = torch.cos(q[..., i]), torch.sin(q[..., i]), math.cos(alpha), math.sin(alpha)
        z, o = torch.zeros_like(c), torch.ones_like(c)
        rows = (c, -s, z, z + a, s * ca, c * ca, z - sa, -sa * d * o, s * sa, c * sa, z + ca, ca * d * o, z, z, z, o)
        T = T @ torch.stack(rows, -1).reshape(q.shape[:-1] + (4, 4))
        origins.append(T[..., :3, 3])
    origins.append((T @ torch.tensor([0.0, 0.0, 0.107, 1.0], dtype=q.dtype))[..., :3])
    return torch.stack(origins, -2)


def random_angles(*shape, seed=0):
    lo, hi = torch.tensor(Q_MIN, dtype=F64), torch.tensor(Q_MAX, dtype=F64)
    return lo + (hi - lo) * torch.rand(*shape, 7, dtype=F64, generator=torch.Generator().manual_seed(seed))


def test_flange_and_frames_match_an_independent_modified_dh_computation():
    arm, q = Panda(), random_angles(6, 5)
    torch.testing.assert_close(arm.flange_position(q), dh_frames(q)[..., -1, :], rtol=0, atol=1e-9)
    torch.testing.assert_close(arm.frame_positions(q), dh_frames(q), rtol=0, atol=1e-9)
    assert arm.flange_position(q[0, 0]).shape == (3,)
    ready = arm.flange_position(torch.tensor(READY, dtype=F64))
    torch.testing.assert_close(ready, torch.tensor([0.30689, 0.0, 0.59028], dtype=F64), rtol=0, atol=1e-5)
    assert arm.flange_position(q.float()).dtype == torch.float32


def test_flange_jacobian_matches_the_independent_one():
    arm, q = Panda(), random_angles(4, seed=1)
    ours = torch.autograd.functional.jacobian(lambda x: arm.flange_position(x).sum(0), q)
    theirs = torch.autograd.functional.jacobian(lambda x: dh_frames(x)[..., -1, :].sum(0), q)
    torch.testing.assert_close(ours, theirs, rtol=0, atol=1e-9)


def test_dt_learns_and_the_problem_bounds_the_velocities():
    arm = Panda(dt=torch.nn.Parameter(torch.tensor(0.03, dtype=F64)))
    assert [name for name, _ in arm.named_parameters()] == ["dt"]
    assert {"q_min", "q_max", "v_max", "sphere_radii"} <= set(arm.state_dict())
    q, u = random_angles(3), torch.ones(3, 7, dtype=F64)
    (grad,) = torch.autograd.grad(arm(q, u).sum(), arm.dt)
    assert float(grad) == pytest.approx(21.0)
    problem = pr.panda_setup(horizon=5).problem
    torch.testing.assert_close(problem.u_max, torch.tensor(V_MAX, dtype=F64))
    torch.testing.assert_close(problem.u_min, -torch.tensor(V_MAX, dtype=F64))
    with pytest.raises(ValueError, match="q: expected shape"):
        arm(torch.zeros(6, dtype=F64), torch.zeros(7, dtype=F64))


def test_cost_terms_by_hand_and_gradient_by_central_differences():
    arm = Panda()
    q = random_angles(2, seed=2)
    centers = arm.sphere_centers(q)  # put an obstacle 1 cm inside sphere 3 of the first arm
    direction = torch.tensor([0.0, 0.0, 1.0], dtype=F64)
    r3 = float(arm.sphere_radii[3])
    obstacle = torch.cat((centers[0, 3] + (r3 + 0.04) * direction, torch.tensor([0.05], dtype=F64)))
    cost = br.costs.PandaReachCost(arm, pr.GOAL, obstacle, kappa=1.0, margin=0.0, kappa_limits=0.0, w=0.0, r=0.0)
    torch.testing.assert_close(cost.distances(q)[0, 3, 0], torch.tensor(-0.01, dtype=F64), rtol=0, atol=1e-12)
    assert float(cost.terminal(q)[0]) >= 1e-4 and float(cost.collision(q)[0]) >= 1e-4
    limits = br.costs.PandaReachCost(arm, pr.GOAL, pr.OBSTACLES, limit_margin=0.0)
    inside, outside = torch.tensor(READY, dtype=F64), torch.tensor(READY, dtype=F64)
    outside[3] = Q_MAX[3] + 0.1
    assert float(limits.limits(inside)) == 0.0
    assert float(limits.limits(outside)) == pytest.approx(limits.kappa_limits * 0.01)
    full = br.costs.PandaReachCost(arm, pr.GOAL, pr.OBSTACLES)
    x = torch.tensor(READY, dtype=F64) + 0.3
    u = torch.linspace(-1, 1, 7, dtype=F64)
    x_, u_ = x.clone().requires_grad_(True), u.clone().requires_grad_(True)
    gx, gu = torch.autograd.grad(full.stage(x_, u_), (x_, u_))
    h, e = 1e-6, torch.eye(7, dtype=F64)
    fd = torch.stack([(full.stage(x + h * e[j], u) - full.stage(x - h * e[j], u)) / (2 * h) for j in range(7)])
    torch.testing.assert_close(gx, fd, rtol=1e-6, atol=1e-6)
    torch.testing.assert_close(gu, full.r * u)


def test_commands_never_exceed_the_velocity_limits():
    setup = pr.panda_setup(horizon=6, prior_std=20.0)  # a prior far wider than the limits
    x = setup.x0.mean.expand(3, 7)
    v_max = torch.tensor(V_MAX, dtype=F64)
    for policy in (
        br.ImportanceSampling(
            setup.problem, setup.prior, 10.0, num_samples=64, mode="mean", warm_start=True, backend="eager"
        ),
        br.ImportanceSampling(setup.problem, setup.prior, math.inf, num_samples=64),
        br.SVMPC(setup.problem, setup.prior, 10.0, num_particles=4, iterations=5, lr=1.0),
    ):
        for t in range(2):
            u = policy(x, t, generator=torch.Generator().manual_seed(t))
            assert bool((u.abs() <= v_max).all()) and float(u.abs().max()) > 0.5, type(policy).__name__


def test_trial_metrics_read_success_and_collision_from_the_states():
    setup = pr.panda_setup(horizon=4)
    arm = setup.problem.dynamics
    ready = torch.tensor(READY, dtype=F64)
    states = ready.expand(2, 3, 5, 7).clone()
    metrics = pr.trial_metrics(setup.problem, states)
    assert metrics["success"].tolist() == [[0.0] * 3] * 2 and metrics["collision"].sum() == 0
    torch.testing.assert_close(
        metrics["final_distance"][0, 0], (arm.flange_position(ready) - torch.tensor(pr.GOAL, dtype=F64)).norm()
    )
    near = br.costs.PandaReachCost(
        arm, arm.flange_position(ready) + 0.01, arm.sphere_centers(ready)[2].tolist() + [0.01]
    )
    problem = br.Problem(arm, near, 4)
    flags = pr.trial_metrics(problem, states)
    assert flags["success"].sum() == 6 and flags["collision"].sum() == 6


@pytest.mark.integration
def test_the_quick_preset_through_the_cli_writes_the_task_metrics_and_the_figure(tmp_path):
    proc = run_cli("experiment=panda_reach_quick", f"hydra.run.dir={tmp_path}", "progress=false")
    assert proc.returncode == 0, proc.stderr[-2000:]
    rows = list(csv.DictReader((tmp_path / "metrics.csv").open()))
    assert len(rows) == 2 * 2  # β ∈ {10, ∞} × σ² ∈ {0, 1e-3}
    for row in rows:
        assert float(row["success"]) in (0.0, 0.5, 1.0) and float(row["collision"]) in (0.0, 0.5, 1.0)
        assert 0 < float(row["final_distance"]) < 1 and row["n_trials"] == "2"
    assert (tmp_path / "panda_reach_quick.png").stat().st_size > 10_000


def test_the_fused_kinematics_equal_pytorch_kinematics_own():
    from torchbr.systems.panda import panda_chain

    arm, q = Panda(), random_angles(50, seed=3)
    theirs = panda_chain().forward_kinematics_tensor(q)[..., :3, 3].transpose(0, 1)  # (50, 9, 3)
    torch.testing.assert_close(arm.frame_positions(q), theirs, rtol=0, atol=1e-12)


@pytest.mark.slow  # 30-40 s of compilation each
@pytest.mark.parametrize("controller", ["svmpc", "importance_sampling"])
def test_the_compiled_engine_equals_eager_on_the_arm_in_float64(controller):
    from torchbr.extensions import has_compiler

    if not has_compiler(ninja=False):
        pytest.skip("no C++ compiler: the compiled engines need one")
    setup = pr.panda_setup(horizon=2)  # compilation grows with the horizon's unrolled steps
    make = {
        "svmpc": lambda backend: br.SVMPC(
            setup.problem, setup.prior, 10.0, num_particles=3, iterations=4, lr=0.2, warm_start=True, backend=backend
        ),
        "importance_sampling": lambda backend: br.ImportanceSampling(
            setup.problem, setup.prior, 10.0, num_samples=16, mode="mean", warm_start=True, backend=backend
        ),
    }[controller]
    error = br.GaussianError(1e-3, setup.error_scale)
    x0 = setup.x0.mean.expand(2, 7)
    loops = {
        backend: br.simulate(setup.problem, make(backend), x0, error, torch.Generator().manual_seed(0), steps=2).states
        for backend in ("eager", "compiled")
    }
    assert float((loops["eager"][..., -1, :] - loops["eager"][..., 0, :]).abs().max()) > 1e-3  # the arm moved
    torch.testing.assert_close(loops["compiled"], loops["eager"], rtol=1e-9, atol=1e-10)


def test_the_stacked_masked_cost_equals_the_cost_step_by_step():
    """PandaReachCost sets stack_steps: masked_cost then calls its stage once over the stacked steps,
    the same sum as one call per step, masked steps held and skipped alike."""
    setup = pr.panda_setup(horizon=6)
    problem, gen = setup.problem, torch.Generator().manual_seed(3)
    x0 = setup.x0.mean + 0.1 * torch.randn(4, 1, 7, generator=gen, dtype=torch.float64)
    inputs = 3.0 * torch.randn(4, 5, 6, 7, generator=gen, dtype=torch.float64)  # some beyond the bounds
    on = torch.tensor([False, False, True, True, True, True])
    stacked = problem.masked_cost(x0, inputs.unbind(-2), on)
    problem.cost.stack_steps = False
    stepwise = problem.masked_cost(x0, inputs.unbind(-2), on)
    assert stacked.shape == (4, 5)
    torch.testing.assert_close(stacked, stepwise, rtol=1e-12, atol=0)
    torch.testing.assert_close(stacked, problem.sequence_cost(x0, inputs[..., 2:, :]), rtol=1e-12, atol=0)
