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
    setup = pa.planar_arm()
    q = setup.start.clone().requires_grad_(True)
    u = torch.full((3,), 0.3, dtype=F64, requires_grad=True)
    cost = setup.problem.cost
    total = cost.stage(q, u) + cost.terminal(q)
    gq, gu = torch.autograd.grad(total, (q, u))
    assert bool(torch.isfinite(gq).all()) and float(gq.abs().max()) > 0
    torch.testing.assert_close(gu, cost.r * u.detach())
    h = 1e-5
    e = torch.tensor([h, 0.0, 0.0], dtype=F64)
    fd = (cost.terminal(setup.start + e) - cost.terminal(setup.start - e)) / (2 * h)
    q2 = setup.start.clone().requires_grad_(True)
    (g2,) = torch.autograd.grad(cost.terminal(q2), q2)
    assert float(g2[0]) == pytest.approx(float(fd), rel=1e-4, abs=1e-6)
    U = torch.zeros(2, 20, 3, dtype=F64)
    total, grad = setup.problem.cost_and_grad(setup.start.expand(2, 3), U)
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


def test_quick_study_runs_with_both_controllers(tmp_path):
    setup = pa.planar_arm()
    for controller in ("svmpc", "importance_sampling"):
        table = pa.study(
            setup,
            torch.tensor([1.0, math.inf]),
            torch.tensor([0.0, 1e-2]),
            trials=2,
            controller=controller,
            particles=2,
            iterations=3,
            samples=16,
        )
        for name in ("success", "collision", "narrow", "wide"):
            value = getattr(table, name)
            assert value.shape == (2, 2) and bool(torch.isclose(value * 2, (value * 2).round()).all())
    from torchbr.experiments.planar_arm import arm_figure

    assert arm_figure(table, setup.problem.dynamics, tmp_path / "arm.png").exists()
    with pytest.raises(ValueError, match="controller"):
        pa.study(setup, torch.tensor([1.0]), torch.tensor([0.0]), trials=1, controller="lqr")
