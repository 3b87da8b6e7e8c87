"""The planar arm: reach a goal behind a wall with a narrow and a wide opening, over β and σ².

``python scripts/planar_arm.py [--quick] [--controller importance_sampling|svmpc] [--out DIR]``.
Closed loop of a receding-horizon Gibbs controller on the 3-link arm (joint-velocity control,
dt 0.1, 20 steps) with Gaussian joint-angle estimation error; per (β, σ²) it reports the
success rate (end effector within 0.05 of the goal), the collision rate (any link point inside
the wall at any step) and the fractions of trials whose arm passes each opening at the end.
"""

from __future__ import annotations

import argparse
import math
import time
from dataclasses import dataclass
from pathlib import Path

import torch
from torch.distributions import MultivariateNormal

from torchbr.closed_loop import simulate
from torchbr.estimation import GaussianError
from torchbr.files import atomic_write_csv
from torchbr.plots import pyplot, save_figure
from torchbr.policies.importance_sampling import ImportanceSampling
from torchbr.policies.svmpc import SVMPC
from torchbr.problem import Problem
from torchbr.setup import Setup
from torchbr.systems.arm import ArmReachCost, PlanarArm

#: The reaching scene: a wall at x ∈ [0.45, 0.5] with a narrow opening y ∈ [0, 0.08] and a wide
#: one y ∈ [0.25, 0.55]; the goal behind it; a folded start that touches nothing.
WALL_X = (0.45, 0.5)
NARROW, WIDE = (0.0, 0.08), (0.25, 0.55)
WALL = ((0.45, -1.0, 0.5, 0.0), (0.45, 0.08, 0.5, 0.25), (0.45, 0.55, 0.5, 1.0))
GOAL = (0.65, 0.1)
START = (1.4, -1.8, -0.8)


@dataclass
class ArmSetup:
    problem: Problem
    prior: MultivariateNormal
    start: torch.Tensor


def planar_arm(dtype=torch.float64, horizon: int = 20, prior_std: float = 1.0) -> ArmSetup:
    """The arm, the wall, the goal, a zero-mean prior N(0, prior_std² I) on joint velocities."""
    arm = PlanarArm(dt=0.1)
    problem = Problem(arm, ArmReachCost(arm, GOAL, WALL), horizon)
    prior = MultivariateNormal(
        torch.zeros(horizon, 3, dtype=dtype), prior_std**2 * torch.eye(3, dtype=dtype).expand(horizon, 3, 3)
    )
    return ArmSetup(problem, prior, torch.tensor(START, dtype=dtype))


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


def arm_setup(horizon: int = 20, prior_std: float = 1.0, name: str | None = None, dtype=torch.float64) -> Setup:
    """The reaching scene as a :class:`~torchbr.Setup`: the arm starts folded at ``START`` (no
    spread), the joint encoders err by x̂ = q + N(0, σ² I), the prior is N(0, prior_std² I) per
    step, and the closed loops report :func:`trial_metrics`."""
    scene = planar_arm(dtype, horizon, prior_std)
    start = MultivariateNormal(scene.start, scale_tril=torch.zeros(3, 3, dtype=dtype), validate_args=False)
    return Setup(
        scene.problem,
        start,
        scene.prior,
        torch.ones(3, dtype=dtype),
        name=name,
        metrics=lambda loops: trial_metrics(scene.problem, loops.states),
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


@dataclass
class ArmTable:
    beta: torch.Tensor
    sigma2: torch.Tensor
    success: torch.Tensor
    collision: torch.Tensor
    narrow: torch.Tensor
    wide: torch.Tensor
    cost: torch.Tensor
    final_q: torch.Tensor
    trials: int
    seconds: float

    def rows(self, controller: str) -> list[dict]:
        """One row per (β, σ²): success, collision, route fractions and mean total cost."""
        keys = ("success", "collision", "narrow", "wide", "cost")
        return [
            {
                "controller": controller,
                "beta": b,
                "sigma2": s,
                **{k: float(getattr(self, k)[i, j]) for k in keys},
                "n_trials": self.trials,
            }
            for i, b in enumerate(self.beta.tolist())
            for j, s in enumerate(self.sigma2.tolist())
        ]


def study(
    setup: ArmSetup,
    beta: torch.Tensor,
    sigma2: torch.Tensor,
    trials: int,
    controller: str = "svmpc",
    particles: int = 8,
    iterations: int = 50,
    samples: int = 512,
    seed: int = 0,
) -> ArmTable:
    """The whole (β, σ², trial) grid as one closed-loop simulation."""
    problem = setup.problem
    b = beta.to(setup.start)[:, None]
    if controller == "svmpc":
        policy = SVMPC(problem, setup.prior, b, num_particles=particles, iterations=iterations, lr=0.1, clip=1.0)
    elif controller == "importance_sampling":
        policy = ImportanceSampling(problem, setup.prior, b, num_samples=samples)
    else:
        raise ValueError(f"controller: expected 'svmpc' or 'importance_sampling', got {controller!r}")
    error = GaussianError(sigma2.to(setup.start), torch.ones(3, dtype=setup.start.dtype))
    start_time = time.perf_counter()
    sim = simulate(problem, policy, setup.start.expand(trials, 3).clone(), error, torch.Generator().manual_seed(seed))
    seconds = time.perf_counter() - start_time
    rates = {k: v.mean(-1) for k, v in trial_metrics(problem, sim.states).items()}
    return ArmTable(
        beta,
        sigma2,
        rates["success"],
        rates["collision"],
        rates["narrow"],
        rates["wide"],
        sim.total_cost.mean(-1),
        sim.states[..., -1, :],
        trials,
        seconds,
    )


def format_table(table: ArmTable) -> str:
    lines = [f"{'beta':>8} {'sigma2':>7} {'success':>8} {'collision':>10} {'narrow':>7} {'wide':>6} {'cost':>9}"]
    for i, b in enumerate(table.beta.tolist()):
        for j, s in enumerate(table.sigma2.tolist()):
            lines.append(
                f"{b:8g} {s:7.3g} {table.success[i, j]:8.2f} {table.collision[i, j]:10.2f} "
                f"{table.narrow[i, j]:7.2f} {table.wide[i, j]:6.2f} {table.cost[i, j]:9.4g}"
            )
    lines.append(f"{table.trials} trials per cell, {table.seconds:.1f} s")
    return "\n".join(lines)


def arm_figure(table, arm, path: Path) -> Path:
    """Final arm configurations per β (columns) at the largest σ², with the wall and the goal."""
    plt = pyplot()
    from matplotlib.patches import Rectangle

    B = table.beta.numel()
    fig, axes = plt.subplots(1, B, figsize=(3.2 * B, 3.4), dpi=110, squeeze=False)
    for i, ax in enumerate(axes[0]):
        q = table.final_q[i, -1]
        joints = arm.joint_positions(q).detach()
        chain = torch.cat((torch.zeros_like(joints[:, :1]), joints), 1)
        for c in chain:
            ax.plot(c[:, 0], c[:, 1], "-o", ms=2, lw=1, alpha=0.6)
        for box in WALL:
            ax.add_patch(Rectangle(box[:2], box[2] - box[0], box[3] - box[1], color="0.3"))
        ax.plot(*GOAL, "*", ms=12, color="tab:green")
        ax.set_xlim(-0.2, 0.9)
        ax.set_ylim(-0.3, 0.8)
        ax.set_aspect("equal")
        ax.set_title(
            f"β = {float(table.beta[i]):g}, σ² = {float(table.sigma2[-1]):g}\n"
            f"narrow {float(table.narrow[i, -1]):.2f}, wide {float(table.wide[i, -1]):.2f}",
            fontsize=8,
        )
    return save_figure(fig, path)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--controller", default="importance_sampling", choices=["svmpc", "importance_sampling"])
    parser.add_argument("--betas", type=float, nargs="+", default=[10.0, 100.0, 1000.0, math.inf])
    parser.add_argument("--sigma2", type=float, nargs="+", default=[0.0, 1e-3, 1e-2])
    parser.add_argument("--trials", type=int, default=20)
    parser.add_argument("--particles", type=int, default=8, help="SV-MPC particles")
    parser.add_argument("--iterations", type=int, default=300, help="SV-MPC Adam steps per time step")
    parser.add_argument("--samples", type=int, default=512, help="importance samples per time step")
    parser.add_argument("--out", type=Path, default=Path("outputs/planar_arm"))
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    setup = planar_arm()
    sizes = (
        dict(particles=4, iterations=10, samples=64)
        if args.quick
        else dict(particles=args.particles, iterations=args.iterations, samples=args.samples)
    )
    table = study(
        setup,
        torch.tensor(args.betas),
        torch.tensor(args.sigma2),
        3 if args.quick else args.trials,
        args.controller,
        **sizes,
    )
    print(format_table(table))
    atomic_write_csv(args.out / "metrics.csv", table.rows(args.controller))
    print(f"wrote {args.out / 'metrics.csv'} and {arm_figure(table, setup.problem.dynamics, args.out / 'arm.png')}")


if __name__ == "__main__":
    main()
