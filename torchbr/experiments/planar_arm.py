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
from dataclasses import dataclass, field
from pathlib import Path

import torch
from torch.distributions import MultivariateNormal

from torchbr.estimation import GaussianError
from torchbr.files import atomic_write_csv
from torchbr.plots import pyplot, save_figure
from torchbr.policies.importance_sampling import ImportanceSampling
from torchbr.policies.svmpc import SVMPC
from torchbr.problem import Problem
from torchbr.simulate import simulate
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
    problem, arm = setup.problem, setup.problem.dynamics
    b = beta.to(setup.start)[:, None]
    if controller == "svmpc":
        policy = SVMPC(problem, setup.prior, b, particles, iterations, lr=0.1, clip=1.0)
    elif controller == "importance_sampling":
        policy = ImportanceSampling(problem, setup.prior, b, samples)
    else:
        raise ValueError(f"controller: expected 'svmpc' or 'importance_sampling', got {controller!r}")
    error = GaussianError(sigma2.to(setup.start), torch.ones(3, dtype=setup.start.dtype))
    start_time = time.perf_counter()
    sim = simulate(problem, policy, setup.start.expand(trials, 3).clone(), error, torch.Generator().manual_seed(seed))
    seconds = time.perf_counter() - start_time
    final = sim.states[..., -1, :]
    ee = arm.joint_positions(final)[..., -1, :]
    success = (ee - torch.tensor(GOAL, dtype=ee.dtype)).norm(dim=-1) < 0.05
    collided = (problem.cost.collision(sim.states) > 0).any(-1)
    y = opening_height(arm, final)
    narrow = (y >= NARROW[0]) & (y <= NARROW[1])
    wide = (y >= WIDE[0]) & (y <= WIDE[1])
    rate = lambda m: m.to(ee.dtype).mean(-1)  # noqa: E731
    return ArmTable(
        beta,
        sigma2,
        rate(success),
        rate(collided),
        rate(narrow),
        rate(wide),
        sim.total_cost.mean(-1),
        final,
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


@dataclass
class RunnerSettings:
    """The runner's ``params.*`` for ``task=planar_arm``: the controller (importance_sampling or
    svmpc), the β and σ² lists and the sampler sizes."""

    controller: str = "importance_sampling"
    betas: list[float] = field(default_factory=lambda: [10.0, 100.0, 1000.0, float("inf")])
    sigma2: list[float] = field(default_factory=lambda: [0.0, 0.001, 0.01])
    trials: int = 20
    particles: int = 8
    iterations: int = 300
    samples: int = 512
    seed: int = 0


def runner_task(c, out_dir: Path) -> dict:
    """The runner's ``planar_arm`` task on its config settings ``c`` (:class:`RunnerSettings`): the study, its rows,
    a summary, TensorBoard series, the figure and a text to print."""
    if any(not b >= 0 for b in c.betas):
        raise ValueError(f"params.betas: expected non-negative values, got {list(c.betas)}")
    setup = planar_arm()
    table = study(
        setup,
        torch.tensor(list(c.betas)),
        torch.tensor(list(c.sigma2)),
        c.trials,
        c.controller,
        c.particles,
        c.iterations,
        c.samples,
        c.seed,
    )
    figure = arm_figure(table, setup.problem.dynamics, out_dir / "arm.png")
    finite = [i for i, b in enumerate(c.betas) if math.isfinite(b)]
    series = {}
    for j, s in enumerate(c.sigma2):
        series[f"arm/success/sigma2={s:g}"] = [float(table.success[i, j]) for i in finite]
        series[f"arm/collision/sigma2={s:g}"] = [float(table.collision[i, j]) for i in finite]
    return {
        "rows": table.rows(c.controller),
        "summary": {"controller": c.controller, "seconds": table.seconds},
        "series": series,
        "figure": figure,
        "text": format_table(table),
    }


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
