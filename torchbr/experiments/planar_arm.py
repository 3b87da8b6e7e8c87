"""The planar arm: reach a goal behind a wall with a narrow and a wide opening, over β and σ².

``torchbr experiment=planar_arm`` (or ``python scripts/planar_arm.py``): closed loops of a Gibbs
controller on the 3-link arm (joint-velocity control, dt 0.1, 20 steps) with Gaussian joint-angle
estimation error; per (β, σ²) the success rate (end effector within 0.05 of the goal), the
collision rate (any link point inside the wall at any step), the fractions of trials whose arm
passes each opening at the end, and the figure of the final poses.
"""

from __future__ import annotations

import math

import torch

from torchbr.costs import ArmReachCost
from torchbr.experiments.joint_velocity import joint_velocity_setup
from torchbr.plots import pyplot
from torchbr.problem import Problem
from torchbr.setup import Setup
from torchbr.systems.arm import PlanarArm

#: The reaching scene: a wall at x ∈ [0.45, 0.5] with a narrow opening y ∈ [0, 0.08] and a wide
#: one y ∈ [0.25, 0.55]; the goal behind it; a folded start that touches nothing.
WALL_X = (0.45, 0.5)
NARROW, WIDE = (0.0, 0.08), (0.25, 0.55)
WALL = ((0.45, -1.0, 0.5, 0.0), (0.45, 0.08, 0.5, 0.25), (0.45, 0.55, 0.5, 1.0))
GOAL = (0.65, 0.1)
START = (1.4, -1.8, -0.8)


def trial_metrics(problem: Problem, states: torch.Tensor) -> dict[str, torch.Tensor]:
    """Per closed loop of the arm, from its states (..., N, T+1, 3): ``success`` (the end effector
    within 0.05 of the goal at the end), ``collision`` (a link point inside the wall at any step),
    and ``narrow``/``wide`` (the opening the final arm passes), each 0 or 1, shape (..., N)."""
    arm, final = problem.dynamics, states[..., -1, :]
    ee = arm.joint_positions(final)[..., -1, :]
    y = opening_height(arm, final)
    flags = {
        "success": (ee - torch.tensor(GOAL, dtype=ee.dtype, device=ee.device)).norm(dim=-1) < 0.05,
        "collision": (problem.cost.collision(states) > 0).any(-1),
        "narrow": (y >= NARROW[0]) & (y <= NARROW[1]),
        "wide": (y >= WIDE[0]) & (y <= WIDE[1]),
    }
    return {k: v.to(states.dtype) for k, v in flags.items()}


def arm_setup(
    horizon: int = 20, prior_std: float = 1.0, name: str | None = None, dtype=torch.float64, device=None
) -> Setup:
    """The reaching scene as a :class:`~torchbr.Setup`: the arm (dt 0.1) starts folded at ``START``
    (no spread), the joint encoders err by x̂ = q + N(0, σ² I), the prior is N(0, prior_std² I) on
    the joint velocities per step, and the closed loops report :func:`trial_metrics` and draw
    :func:`arm_figure`."""
    arm = PlanarArm(dt=0.1)
    problem = Problem(arm, ArmReachCost(arm, GOAL, WALL), horizon).to(device)
    return joint_velocity_setup(
        problem,
        START,
        prior_std,
        dtype,
        device,
        name=name,
        metrics=lambda loops: trial_metrics(problem, loops.states),
        figure=lambda results: arm_figure(results, arm),
    )


def opening_height(arm: PlanarArm, q: torch.Tensor) -> torch.Tensor:
    """Height y at which the arm in configuration q (..., 3) crosses x = middle of the wall; NaN if not."""
    joints = arm.joint_positions(q)
    start = torch.cat((torch.zeros_like(joints[..., :1, :]), joints[..., :-1, :]), -2)
    x = sum(WALL_X) / 2
    x0, x1 = start[..., 0], joints[..., 0]
    crosses = ((x0 - x) * (x1 - x) <= 0) & (x0 != x1)
    s = ((x - x0) / torch.where(x0 != x1, x1 - x0, torch.ones_like(x0))).clamp(0, 1)
    y = start[..., 1] + s * (joints[..., 1] - start[..., 1])
    y = torch.where(crosses, y, torch.full_like(y, math.nan))
    first = crosses.float().argmax(-1, keepdim=True)
    return torch.where(crosses.any(-1), y.gather(-1, first)[..., 0], torch.full_like(y[..., 0], math.nan))


def arm_figure(results: dict, arm: PlanarArm | None = None):
    """Final arm configurations of the sampled closed loops per β (columns) at the largest σ², with
    the wall and the goal: the set-up's figure for a runner job's ``results`` (β (B,), σ² (S,),
    ``states_sample`` (B, S, ≤8, T+1, 3), ``narrow`` and ``wide`` (B, S))."""
    plt = pyplot()
    from matplotlib.patches import Rectangle

    arm = arm or PlanarArm(dt=0.1)
    beta, sigma2 = results["beta"], results["sigma2"]
    final = results["states_sample"][..., -1, :]  # (B, S, k, 3)
    final = final.expand(beta.shape + sigma2.shape + final.shape[-2:])
    B = beta.numel()
    fig, axes = plt.subplots(1, B, figsize=(3.2 * B, 3.4), dpi=110, squeeze=False)
    for i, ax in enumerate(axes[0]):
        joints = arm.joint_positions(final[i, -1].to(torch.float64)).detach()
        chain = torch.cat((torch.zeros_like(joints[:, :1]), joints), 1)
        for c in chain:
            ax.plot(c[:, 0], c[:, 1], "-o", ms=2, lw=1, alpha=0.6)
        for box in WALL:
            ax.add_patch(Rectangle(box[:2], box[2] - box[0], box[3] - box[1], color="0.3"))
        ax.plot(*GOAL, "*", ms=12, color="tab:green")
        ax.set(xlim=(-0.2, 0.9), ylim=(-0.3, 0.8), aspect="equal")
        routes = "".join(f", {k} {float(results[k][i, -1]):.2f}" for k in ("narrow", "wide") if k in results)
        ax.set_title(f"β = {float(beta[i]):g}, σ² = {float(sigma2[-1]):g}\n{routes[2:]}", fontsize=8)
    fig.tight_layout()
    return fig
