"""torchbr's warm-started importance sampling beside pytorch_mppi: a pendulum swing-up and a unicycle among obstacles.

    python scripts/compare_mppi.py [--seeds 100] [--steps 200] [--samples 500] [--json FILE] [--quick]
                                   [--tasks swing_up unicycle] [--scaling [--figure PNG]]

Both packages get the same plain functions (``dynamics(x, u)``, ``running_cost(x, u)``): torchbr
through ``Problem.from_callables``, pytorch_mppi as they are. pytorch_mppi charges its running cost
at the state after each input, c(x_{t+1}, u_t), so torchbr adds the state part as a terminal cost:
the same sequence cost up to the constant c(x_0). K samples of N(0, Σ) perturbations, λ = 1/β.

- ``swing_up``: pytorch_mppi's own pendulum example (g 10, m 1, l 1, dt 0.05, torque ±2, horizon
  15, Σ = 1, λ = 1), from hanging down (θ = π, at rest, plus a small seed-dependent offset); cost
  angle² + 0.1·rate² + 0.001·u²; success: upright (|θ| < 0.3) for the last 20 steps.
- ``unicycle``: a differential-drive robot (x, y, heading; inputs |v| ≤ 1, |ω| ≤ 2, dt 0.05) from
  the origin to (3.5, 0) between three discs, horizon 100, K 1024, Σ = diag(0.25, 1), λ = 1, 120
  steps; cost |p − goal|² + 0.01|u|² + 1000 inside an obstacle; success: within 0.5 of the goal at
  the end; the steps spent inside an obstacle are counted.

torchbr runs all seeds as one batch of trials through ``simulate(..., steps=N)`` with its default
backend (``"auto"``: the looped compiled graph under a warm start), pytorch_mppi one
``MPPI.command`` per seed and step. Printed and written: closed-loop cost (mean ± s.e. over
seeds, and paired by start state), success rate, and ms per command of one seed alone for
torchbr's default, eager and (swing-up) ``"compiled"`` backends beside pytorch_mppi, timed in
interleaved rounds (the median of three runs after a warm-up), with each backend's first command
(its build) reported apart, and the default's first command again in a new process (its graph
then in inductor's on-disk cache, as on a user's second run). The swing-up's batched case times
one torchbr call for 100 pendulums × 3 β against pytorch_mppi's ``MPPI_Batched`` once per λ and
against 300 ``MPPI`` controllers.
``--scaling`` adds ms per command against K (64 … 8192) and horizon (10 … 200) on the swing-up.
pytorch_mppi is an optional extra (``pip install pytorch-mppi``); without it only torchbr runs.
"""

from __future__ import annotations

import argparse
import functools
import math
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import torch

import torchbr as br
from torchbr.experiments.benchmarking import interleaved_runs, machine, report

F64 = torch.float64


def angle_normalize(th):
    return (th + math.pi) % (2 * math.pi) - math.pi


def pendulum(x, u):
    """The pendulum of pytorch_mppi's example (θ = 0 upright), broadcasting x (…, 2) and u (…, 1)."""
    th, w = x[..., 0], x[..., 1]
    u = u[..., 0].clamp(-2.0, 2.0)
    w = (w + (3 * 10.0 / 2 * torch.sin(th) + 3.0 * u) * 0.05).clamp(-8.0, 8.0)
    return torch.stack(torch.broadcast_tensors(th + w * 0.05, w), -1)


def pendulum_state_cost(x):
    return angle_normalize(x[..., 0]) ** 2 + 0.1 * x[..., 1] ** 2


def pendulum_cost(x, u):
    return pendulum_state_cost(x) + 0.001 * u[..., 0] ** 2


GOAL = torch.tensor([3.5, 0.0], dtype=F64)
DISCS = torch.tensor([[1.5, 0.2, 0.5], [2.5, -0.6, 0.4], [3.0, 0.8, 0.4]], dtype=F64)  # centre, radius


def unicycle(x, u):
    """x' = x + dt (v cos θ, v sin θ, ω), broadcasting x (…, 3) and u (…, 2)."""
    th, v, w = x[..., 2], u[..., 0], u[..., 1]
    moved = (x[..., 0] + 0.05 * v * torch.cos(th), x[..., 1] + 0.05 * v * torch.sin(th), th + 0.05 * w)
    return torch.stack(torch.broadcast_tensors(*moved), -1)


def inside(x):
    """Whether the position of x (…, 3) lies inside one of the discs, (…)."""
    gap = x[..., None, :2] - DISCS[:, :2]
    return (gap.square().sum(-1) < DISCS[:, 2] ** 2).any(-1)


def unicycle_state_cost(x):
    return (x[..., :2] - GOAL).square().sum(-1) + 1000.0 * inside(x)


def unicycle_cost(x, u):
    return unicycle_state_cost(x) + 0.01 * u.square().sum(-1)


@dataclass(frozen=True)
class Task:
    """A receding-horizon task run the same way by both packages."""

    name: str
    dynamics: object
    running_cost: object
    state_cost: object
    start: tuple  # the start state; each seed adds offset·N(0, I)
    offset: float
    u_max: tuple
    noise: tuple  # the diagonal of Σ
    horizon: int
    samples: int
    steps: int
    seeds: int
    lam: float = 1.0

    def start_states(self, seeds: int) -> torch.Tensor:
        noise = torch.randn(seeds, len(self.start), dtype=F64, generator=torch.Generator().manual_seed(0))
        return torch.tensor(self.start, dtype=F64) + self.offset * noise

    def success(self, states: torch.Tensor) -> torch.Tensor:
        """Per seed (seeds,): the swing-up upright for its last 20 steps, the unicycle near the goal at the end."""
        if self.name == "swing_up":
            return (angle_normalize(states[:, -20:, 0]).abs() < 0.3).all(-1)
        return (states[:, -1, :2] - GOAL).norm(dim=-1) < 0.5


TASKS = {
    "swing_up": Task(
        "swing_up", pendulum, pendulum_cost, pendulum_state_cost, (math.pi, 0.0), 0.1, (2.0,), (1.0,), 15, 500, 200, 100
    ),
    "unicycle": Task(
        "unicycle",
        unicycle,
        unicycle_cost,
        unicycle_state_cost,
        (0.0, 0.0, 0.0),
        0.05,
        (1.0, 2.0),
        (0.25, 1.0),
        100,
        1024,
        120,
        10,
    ),
}


@functools.cache
def problem_and_prior(task: Task, horizon: int):
    """torchbr's problem from the task's functions and its N(0, Σ) prior, built once."""
    u_max = torch.tensor(task.u_max, dtype=F64)
    problem = br.Problem.from_callables(
        task.dynamics,
        task.running_cost,
        task.state_cost,
        state_dim=len(task.start),
        input_dim=len(task.u_max),
        horizon=horizon,
        u_min=-u_max,
        u_max=u_max,
    )
    m = len(task.noise)
    prior = torch.distributions.MultivariateNormal(
        torch.zeros(horizon, m, dtype=F64), torch.diag(torch.tensor(task.noise, dtype=F64)).expand(horizon, m, m)
    )
    return problem, prior


@functools.cache
def policy_for(task: Task, horizon: int, samples: int, beta: tuple, backend: str):
    """One warm-started importance sampler per setting, reused (``simulate`` resets its warm start),
    so a compiled one builds its graph once."""
    problem, prior = problem_and_prior(task, horizon)
    b = torch.tensor(beta, dtype=F64)[:, None] if len(beta) > 1 else beta[0]
    return br.ImportanceSampling(problem, prior, b, num_samples=samples, mode="mean", warm_start=True, backend=backend)


def torchbr_run(task, x0, steps, samples, beta=None, backend="auto", horizon=None):
    """Closed loops of every start state in one batch (and every β of ``beta``): (states, inputs)."""
    horizon = horizon or task.horizon
    policy = policy_for(task, horizon, samples, tuple(beta or (1.0 / task.lam,)), backend)
    problem = problem_and_prior(task, horizon)[0]
    sim = br.simulate(problem, policy, x0, None, torch.Generator().manual_seed(1), steps=steps)
    return sim.states, sim.inputs


def mppi_controller(task, samples, lam, horizon, batch=None):
    """pytorch_mppi's ``MPPI`` (or ``MPPI_Batched`` over ``batch`` states) on the task's functions."""
    from pytorch_mppi import MPPI, MPPI_Batched

    u_max = torch.tensor(task.u_max, dtype=F64)
    noise = torch.diag(torch.tensor(task.noise, dtype=F64))
    kw = dict(num_samples=samples, horizon=horizon, lambda_=lam, u_min=-u_max, u_max=u_max)
    if batch is None:
        return MPPI(task.dynamics, task.running_cost, len(task.start), noise, **kw)
    return MPPI_Batched(task.dynamics, task.running_cost, len(task.start), noise, batch, **kw)


def mppi_run(task, x0, steps, samples, lam=None, horizon=None):
    """One pytorch_mppi controller per start state, one command per step: (states, inputs)."""
    states, inputs = [], []
    for i, x in enumerate(x0):
        torch.manual_seed(100 + i)
        ctrl = mppi_controller(task, samples, lam or task.lam, horizon or task.horizon)
        xs, us = [x], []
        for _ in range(steps):
            us.append(ctrl.command(xs[-1]).reshape(len(task.u_max)))
            xs.append(task.dynamics(xs[-1], us[-1]))
        states.append(torch.stack(xs))
        inputs.append(torch.stack(us))
    return torch.stack(states), torch.stack(inputs)


def mean_se(values: torch.Tensor) -> dict:
    """The mean of ``values`` (N,) and its standard error, as floats."""
    return {"mean": float(values.mean()), "se": float(values.std() / math.sqrt(len(values)))}


def summarise(task, states, inputs) -> tuple[dict, torch.Tensor]:
    """The closed loops' cost (mean ± s.e.), success rate and steps inside an obstacle; the costs (seeds,)."""
    costs = task.running_cost(states[:, :-1], inputs).sum(-1)
    cost = mean_se(costs)
    row = {
        "cost_mean": cost["mean"],
        "cost_se": cost["se"],
        "success_rate": float(task.success(states).double().mean()),
    }
    if task.name == "unicycle":
        row["steps_inside"] = int(inside(states).sum())
    return row, costs


def command_times(task, runners, samples, steps, horizon=None) -> dict:
    """ms per command of one seed for each runner (interleaved rounds, the median of three), and
    the seconds of each one's first command (a fresh build)."""
    x0 = task.start_states(1)
    first = {}
    for name, run in runners.items():
        start = time.perf_counter()
        run(task, x0, 1, samples, horizon=horizon)
        first[name] = time.perf_counter() - start
    fns = {name: functools.partial(run, task, x0, steps, samples, horizon=horizon) for name, run in runners.items()}
    timed = interleaved_runs(fns, repeats=3, warmup=1)
    return {
        name: {"ms_per_command": 1e3 * timed[name]["median_s"] / steps, "first_command_s": first[name]} for name in fns
    }


def first_command_in_a_new_process(task, samples) -> float:
    """Seconds of the default backend's first command of one seed in a new Python process, its
    graph in inductor's on-disk cache from this one (a user's second run)."""
    args = [sys.executable, __file__, "--first-command", task.name, "--horizon", str(task.horizon)]
    out = subprocess.run([*args, "--samples", str(samples)], capture_output=True, text=True, check=True)
    return float(out.stdout.split()[-1])


def runners(task, with_mppi: bool, compiled: bool) -> dict:
    """The closed-loop runners of the comparison: torchbr's default, eager (and compiled) backends, pytorch_mppi."""
    out = {"torchbr": torchbr_run, "torchbr_eager": functools.partial(torchbr_run, backend="eager")}
    if compiled:
        out["torchbr_compiled"] = functools.partial(torchbr_run, backend="compiled")
    if with_mppi:
        out["pytorch_mppi"] = mppi_run
    return out


def compare(task, seeds, steps, samples, with_mppi) -> dict:
    """One task: the default backend's and pytorch_mppi's closed loops over the seeds, then every
    runner's ms per command."""
    x0 = task.start_states(seeds)
    costs = {}
    runs = runners(task, with_mppi, compiled=task.name == "swing_up")  # the unrolled graph's build grows with T
    out = command_times(task, runs, samples, min(steps, 50))  # first: each backend's first build in this process
    out["torchbr"]["first_command_new_process_s"] = first_command_in_a_new_process(task, samples)
    for name in ("torchbr", "pytorch_mppi"):
        if name in runs:
            row, costs[name] = summarise(task, *runs[name](task, x0, steps, samples))
            out[name].update(row)
    if with_mppi:
        out["paired_difference"] = mean_se(costs["torchbr"] - costs["pytorch_mppi"])
        for name in runs:
            out[name]["against_pytorch_mppi"] = out[name]["ms_per_command"] / out["pytorch_mppi"]["ms_per_command"]
    for name, row in out.items():
        if "ms_per_command" in row:
            cost = (
                f"cost {row['cost_mean']:8.1f} ± {row['cost_se']:5.1f}  success {row['success_rate']:4.0%}  "
                if "cost_mean" in row
                else " " * 43
            )
            again = row.get("first_command_new_process_s")
            print(
                f"{task.name:9s} {name:17s} {cost}{row['ms_per_command']:8.2f} ms/command "
                f"(first {row['first_command_s']:5.1f} s"
                + ("" if again is None else f", {again:.1f} s in a new process")
                + ")"
            )
    return out


def scaling(with_mppi, quick) -> dict:
    """ms per command on the swing-up against K at horizon 15 and against the horizon at K 500."""
    task = TASKS["swing_up"]
    runs = {"torchbr": torchbr_run, **({"pytorch_mppi": mppi_run} if with_mppi else {})}
    grid = {
        "samples": (64, 512, 8192) if quick else (64, 256, 1024, 4096, 8192),
        "horizon": (10, 50) if quick else (10, 30, 100, 200),
    }
    out = {"samples": [], "horizon": []}
    for K in grid["samples"]:
        out["samples"].append({"K": K, "horizon": 15, **command_times(task, runs, K, 10, horizon=15)})
    for T in grid["horizon"]:
        out["horizon"].append({"K": 500, "horizon": T, **command_times(task, runs, 500, 10, horizon=T)})
    return out


def scaling_figure(data: dict, path: str) -> None:
    """ms per command against K and against the horizon, both packages, log-log."""
    from torchbr.plots import pyplot, save_figure

    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.6))
    for ax, axis, label in zip(axes, ("samples", "horizon"), ("K (samples), horizon 15", "horizon, K 500")):
        rows = data[axis]
        x = [row["K" if axis == "samples" else "horizon"] for row in rows]
        for name in ("torchbr", "pytorch_mppi"):
            if name in rows[0]:
                ax.loglog(x, [row[name]["ms_per_command"] for row in rows], "o-", label=name)
        ax.set(xlabel=label, ylabel="ms per command")
        ax.grid(True, which="both", alpha=0.3)
    axes[0].legend()
    fig.suptitle("One receding-horizon command on the swing-up (one thread)")
    save_figure(fig, Path(path))


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=None, help="default: 100 (swing-up), 10 (unicycle)")
    parser.add_argument("--steps", type=int, default=None, help="default: 200 (swing-up), 120 (unicycle)")
    parser.add_argument("--samples", type=int, default=None, help="default: 500 (swing-up), 1024 (unicycle)")
    parser.add_argument("--tasks", nargs="+", choices=list(TASKS), default=list(TASKS))
    parser.add_argument("--scaling", action="store_true", help="ms per command against K and horizon (swing-up)")
    parser.add_argument(
        "--quick", action="store_true", help="3 seeds, 20 steps, 100 samples, short horizons: a smoke test"
    )
    parser.add_argument("--first-command", choices=list(TASKS), help=argparse.SUPPRESS)
    parser.add_argument("--horizon", type=int, default=None, help=argparse.SUPPRESS)
    parser.add_argument("--json", default=None)
    parser.add_argument("--figure", default=None, help="with --scaling: a PNG of ms per command against K and horizon")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    if args.first_command:  # one timed command in this fresh process
        task = TASKS[args.first_command]
        start = time.perf_counter()
        torchbr_run(task, task.start_states(1), 1, args.samples or task.samples, horizon=args.horizon)
        print(time.perf_counter() - start)
        return {}
    try:
        import pytorch_mppi  # noqa: F401

        with_mppi = True
    except ImportError:
        with_mppi = False
        print("pytorch_mppi is not installed (pip install pytorch-mppi): torchbr alone")
    results = {"machine": machine("cpu"), "settings": vars(args)}
    for name in args.tasks:
        task = TASKS[name]
        if args.quick:
            task = Task(**{**task.__dict__, "horizon": min(task.horizon, 15), "samples": 100, "steps": 20, "seeds": 3})
        seeds, steps, samples = (
            a or d for a, d in zip((args.seeds, args.steps, args.samples), (task.seeds, task.steps, task.samples))
        )
        results[name] = compare(task, seeds, steps, samples, with_mppi)
    if "swing_up" in args.tasks:
        results["batched"] = batched(
            with_mppi, args.samples or (100 if args.quick else 500), 3 if args.quick else 100, 3 if args.quick else 20
        )
    if args.scaling:
        results["scaling"] = scaling(with_mppi, args.quick)
        if args.figure:
            scaling_figure(results["scaling"], args.figure)
    report(results, args.json)
    return results


def batched(with_mppi, samples, pendulums, steps) -> dict:
    """ms per control step for ``pendulums`` × 3 β: one torchbr call (eager, and compiled with its
    build apart) against pytorch_mppi's ``MPPI_Batched`` once per λ and against one ``MPPI`` per
    pendulum and λ."""
    task = TASKS["swing_up"]
    x0 = task.start_states(pendulums)
    betas = (0.5, 1.0, 2.0)
    out = {}
    for backend in ("eager", "compiled", "looped"):
        start = time.perf_counter()
        torchbr_run(task, x0, 2, samples, betas, backend)  # the compiled graph's build
        out[f"torchbr_{backend}_first_s"] = time.perf_counter() - start
        start = time.perf_counter()
        torchbr_run(task, x0, steps, samples, betas, backend)
        out[f"torchbr_{backend}_ms_per_step"] = 1e3 * (time.perf_counter() - start) / steps
    if with_mppi:
        start = time.perf_counter()
        for beta in betas:
            ctrl, x = mppi_controller(task, samples, 1.0 / beta, task.horizon, batch=len(x0)), x0
            for _ in range(steps):
                x = task.dynamics(x, ctrl.command(x).reshape(len(x0), 1))
        out["mppi_batched_ms_per_step"] = 1e3 * (time.perf_counter() - start) / steps
        start = time.perf_counter()
        for beta in betas:
            mppi_run(task, x0, steps, samples, 1.0 / beta)
        out["mppi_controllers_ms_per_step"] = 1e3 * (time.perf_counter() - start) / steps
        for backend in ("eager", "compiled", "looped"):
            out[f"speedup_{backend}_over_mppi_batched"] = (
                out["mppi_batched_ms_per_step"] / out[f"torchbr_{backend}_ms_per_step"]
            )
    return out


if __name__ == "__main__":
    main()
