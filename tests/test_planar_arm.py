"""The planar arm: pytorch-kinematics FK against the closed form, gradients through the cost, the study."""

import math

import pytest
import torch

from torchbr.experiments import planar_arm as pa
from torchbr.systems.arm import LINKS, PlanarArm, box_depth

F64 = torch.float64


def closed_form(q):
    angles = torch.cumsum(q, -1)
    steps = torch.stack((torch.cos(angles), torch.sin(angles)), -1) * torch.tensor(LINKS, dtype=q.dtype)[:, None]
    return torch.cumsum(steps, -2)


def test_fk_matches_the_closed_form_planar_kinematics():
    arm = PlanarArm()
    q = torch.randn(7, 4, 3, generator=torch.Generator().manual_seed(0), dtype=F64)
    torch.testing.assert_close(arm.joint_positions(q), closed_form(q), rtol=0, atol=1e-7)  # float32 geometry
    pts = arm.link_points(q, per_link=5)
    assert pts.shape == (7, 4, 15, 2)
    torch.testing.assert_close(pts[..., 4, :], closed_form(q)[..., 0, :], rtol=0, atol=1e-7)
    torch.testing.assert_close(pts[..., 0, :], torch.zeros(7, 4, 2, dtype=F64))
    f32 = arm.joint_positions(q.float())
    assert f32.dtype == torch.float32


def test_gradients_flow_through_the_arm_cost():
    setup = pa.arm_setup()
    start = setup.x0.mean
    q = start.clone().requires_grad_(True)
    u = torch.full((3,), 0.3, dtype=F64, requires_grad=True)
    cost = setup.problem.cost
    total = cost.stage(q, u) + cost.terminal(q)
    gq, gu = torch.autograd.grad(total, (q, u))
    assert bool(torch.isfinite(gq).all()) and float(gq.abs().max()) > 0
    torch.testing.assert_close(gu, cost.r * u.detach())
    h = 1e-5
    e = torch.tensor([h, 0.0, 0.0], dtype=F64)
    fd = (cost.terminal(start + e) - cost.terminal(start - e)) / (2 * h)
    q2 = start.clone().requires_grad_(True)
    (g2,) = torch.autograd.grad(cost.terminal(q2), q2)
    assert float(g2[0]) == pytest.approx(float(fd), rel=1e-4, abs=1e-6)
    U = torch.zeros(2, 20, 3, dtype=F64)
    total, grad = setup.problem.cost_and_grad(start.expand(2, 3), U)
    assert grad.shape == (2, 20, 3) and bool(torch.isfinite(grad).all())


def test_collision_penalty_and_opening_height():
    boxes = torch.tensor(pa.WALL, dtype=F64)
    inside = torch.tensor([[0.47, 0.15], [0.40, 0.15], [0.475, 0.4]], dtype=F64)
    depth = box_depth(inside, boxes).amax(-1)
    assert float(depth[0]) == pytest.approx(0.02) and float(depth[1]) == 0 and float(depth[2]) == 0
    arm = PlanarArm()
    straight = torch.tensor([math.atan2(0.3, 0.47), 0.0, 0.0], dtype=F64)  # a straight arm at a small angle
    y = pa.opening_height(arm, straight)
    assert float(y) == pytest.approx(0.475 * 0.3 / 0.47, rel=1e-6)
    assert math.isnan(float(pa.opening_height(arm, torch.tensor([math.pi / 2, 0.0, 0.0], dtype=F64))))


@pytest.mark.integration
def test_the_runner_preset_with_both_controllers_reports_routes_and_draws_the_arm(tmp_path, capsys):
    from torchbr.runner import run

    tiny = ("sweep.beta=[1.0]", "sweep.sigma2=[0.0,0.01]", "sweep.trials=2", "progress=false", "tensorboard=false")
    sizes = {
        "svmpc": ("controller.num_particles=2", "controller.iterations=3"),
        "importance_sampling": ("controller.num_samples=16",),
    }
    for controller, size in sizes.items():
        job = run("planar_arm", f"controller={controller}", *tiny, *size, out_dir=tmp_path / controller)
        assert len(job.rows) == 2 * 2  # β ∈ {1, ∞} × σ²
        for name in ("success", "collision", "narrow", "wide"):
            value = job.column(name)
            assert bool(torch.isclose(value * 2, (value * 2).round()).all())  # fractions of the 2 trials
        assert (tmp_path / controller / "planar_arm.png").stat().st_size > 10_000
        for key in ("success", "collision", "narrow", "wide", "success_se"):  # the set-up's own per-trial metrics
            assert 0 <= float(job.rows[0][key]) <= 1, key
        assert "cost_online_ucb95" in job.rows[0]  # NaN below 20 trials
    # The preset sets controller.num_samples for importance sampling; SV-MPC is told, not refused.
    assert "controller.num_samples (set by the preset for another option) is not an argument" in capsys.readouterr().out
