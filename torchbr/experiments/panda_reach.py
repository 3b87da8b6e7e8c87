"""The Panda reaching around spheres under joint-encoder error, over β and σ².

``torchbr experiment=panda_reach`` (or ``python scripts/panda_reach.py``): closed loops of a
receding-horizon Gibbs controller (importance sampling with warm start by default; SV-MPC with
``controller=svmpc``) on the 7-joint Panda (joint-velocity control, dt 0.03, horizon 30, 120
steps) whose encoders err by x̂ = q + N(0, σ² I); per (β, σ²) the success rate (the flange within
2 cm of the goal at the end), the collision rate (an arm sphere inside an obstacle at any step)
and the figure of the flange paths.
"""

from __future__ import annotations

import torch

from torchbr.costs import PandaReachCost
from torchbr.experiments.joint_velocity import joint_velocity_setup
from torchbr.plots import pyplot
from torchbr.problem import Problem
from torchbr.setup import Setup
from torchbr.systems.panda import READY, Panda

#: The scene: from Franka's ready pose (flange at (0.31, 0, 0.59)) to a goal 0.4 m away, low and
#: to the left, with one sphere on the straight way and one beside it (x, y, z, radius in metres).
GOAL = (0.45, 0.3, 0.35)
OBSTACLES = ((0.42, 0.15, 0.47, 0.08), (0.55, 0.05, 0.3, 0.1))
DT, HORIZON, SUCCESS_RADIUS = 0.03, 30, 0.02


def trial_metrics(problem: Problem, states: torch.Tensor) -> dict[str, torch.Tensor]:
    """Per closed loop of the arm, from its states (..., N, T+1, 7): ``success`` (the flange within
    :data:`SUCCESS_RADIUS` of the goal at the end) and ``collision`` (an arm sphere inside an
    obstacle at any step), each 0 or 1, and ``final_distance`` (m), shape (..., N)."""
    cost = problem.cost
    distance = (problem.dynamics.flange_position(states[..., -1, :]) - cost.goal.to(states)).norm(dim=-1)
    flags = {
        "success": distance < SUCCESS_RADIUS,
        "collision": (cost.distances(states) < 0).flatten(-2).any(-1).any(-1),
    }
    return {**{k: v.to(states.dtype) for k, v in flags.items()}, "final_distance": distance}


def panda_setup(
    horizon: int = HORIZON,
    prior_std: float = 0.15,
    velocity_noise: float = 0.02,
    weight: float = 5000.0,
    name: str | None = None,
    dtype=torch.float64,
    device=None,
) -> Setup:
    """The reaching scene as a :class:`~torchbr.Setup`: the Panda (dt 0.03) starts at :data:`READY`
    (no spread), the encoders err by x̂ = q + N(0, σ² I), the prior is N(0, prior_std² I) on the
    joint velocities per step, the plant's joint velocities track the command with noise of std
    ``velocity_noise`` (rad/s: W = (dt·velocity_noise)² I, what a Kalman filter of the encoders
    has to track), the reach's weight w is ``weight`` (:class:`~torchbr.costs.PandaReachCost`),
    and the closed loops report :func:`trial_metrics` and draw :func:`panda_figure`."""
    arm = Panda(dt=DT)
    cost = PandaReachCost(arm, GOAL, OBSTACLES, w=weight)
    problem = Problem(arm, cost, horizon, u_min=-arm.v_max, u_max=arm.v_max).to(device)
    noise = (DT * velocity_noise) ** 2 * torch.eye(7, dtype=dtype, device=device) if velocity_noise else None
    return joint_velocity_setup(
        problem,
        READY,
        prior_std,
        dtype,
        device,
        name=name,
        metrics=lambda loops: trial_metrics(problem, loops.states),
        process_noise=noise,
        figure=lambda results: panda_figure(results, arm),
    )


def panda_figure(results: dict, arm: Panda | None = None):
    """Flange paths in 3-D of the sampled closed loops at the largest σ² for β = ∞ and for the finite
    β of lowest online cost there (β* when a finite β is β*), with the obstacles and the goal: the
    set-up's figure for a runner job's ``results`` (β (B,), σ² (S,), ``cost_online`` (B, S),
    ``beta_star`` (S,), ``states_sample`` (B, S, ≤8, T+1, 7), ``success`` (B, S))."""
    plt = pyplot()
    arm = arm or Panda(dt=DT)
    beta, sigma2 = results["beta"], results["sigma2"]
    paths = results["states_sample"].expand(beta.shape + sigma2.shape + results["states_sample"].shape[-3:])
    finite = beta.isfinite() & (beta > 0)
    columns = [int(beta.argmax())]
    if bool(finite.any()) and "cost_online" in results:
        cost = torch.where(finite, results["cost_online"][:, -1], torch.full_like(beta, float("inf")))
        columns.insert(0, int(cost.argmin()))
    star = results.get("beta_star", torch.full_like(sigma2, float("inf")))[-1]
    fig = plt.figure(figsize=(4.2 * len(columns), 4.0), dpi=110)
    for k, i in enumerate(columns):
        ax = fig.add_subplot(1, len(columns), k + 1, projection="3d")
        flange = arm.flange_position(paths[i, -1].to(torch.float64)).detach()  # (k, T+1, 3)
        for path in flange:
            ax.plot(path[:, 0], path[:, 1], path[:, 2], lw=1, alpha=0.7)
        _spheres(ax, OBSTACLES)
        ax.scatter(*GOAL, marker="*", s=120, color="tab:green")
        ax.scatter(*flange[0, 0].tolist(), marker="o", s=20, color="k")
        ax.set(xlabel="x (m)", ylabel="y (m)", zlabel="z (m)", xlim=(0.15, 0.7), ylim=(-0.15, 0.45), zlim=(0.2, 0.7))
        label = "∞" if beta[i].isinf() else f"{float(beta[i]):g}, the best finite β"
        label += " = β*" if bool(beta[i] == star) else ""
        success = f", success {float(results['success'][i, -1]):.2f}" if "success" in results else ""
        ax.set_title(f"β = {label}\nσ² = {float(sigma2[-1]):g}{success}", fontsize=8)
    fig.tight_layout()
    return fig


def _spheres(ax, spheres) -> None:
    import numpy as np

    u, v = np.meshgrid(np.linspace(0, 2 * np.pi, 24), np.linspace(0, np.pi, 12))
    for x, y, z, r in spheres:
        ax.plot_surface(
            x + r * np.cos(u) * np.sin(v), y + r * np.sin(u) * np.sin(v), z + r * np.cos(v), color="0.5", alpha=0.35
        )
