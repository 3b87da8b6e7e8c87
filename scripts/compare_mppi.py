"""torchbr's warm-started importance sampling beside pytorch_mppi on the pendulum swing-up.

    python scripts/compare_mppi.py [--seeds 100] [--steps 200] [--samples 500] [--json FILE] [--quick]

The swing-up of pytorch_mppi's own example: g 10, m 1, l 1, dt 0.05, torque ±2, horizon 15,
K samples of N(0, σ² = 1) perturbations, λ = 1/β = 1, from hanging down (θ = π, at rest, plus a
small seed-dependent offset). The same plant and running cost (angle² + 0.1·rate² + 0.001·u²) serve
both (pytorch_mppi charges it at the state after each input, so torchbr adds the state part as
a terminal cost: the same sequence cost up to a constant); torchbr runs all seeds as one batch
of trials through ``simulate(..., steps=N)``, pytorch_mppi
one ``MPPI.command`` per seed and step. Printed and written: the closed-loop cost (mean ± s.e. over
seeds, and paired by start state), the share of seeds upright at the end (|θ| < 0.3 for the last
20 steps), and ms per command (one seed alone on both, the median of three 50-step runs after a
warm-up). The batched case times one torchbr call for 100 pendulums × 3 β (eager, and
``backend="compiled"`` with its build reported apart) against pytorch_mppi's ``MPPI_Batched`` once
per λ (which shares its noise across the pendulums) and against 300 ``MPPI`` controllers.
pytorch_mppi is an optional extra (``pip install pytorch-mppi``); without it only torchbr runs.
"""

from __future__ import annotations

import argparse
import functools
import math
import time

import torch

import torchbr as br
from torchbr.experiments.benchmarking import machine, report, timed_runs

G, M, L, DT, U_MAX, T = 10.0, 1.0, 1.0, 0.05, 2.0, 15


def angle_normalize(th):
    return (th + math.pi) % (2 * math.pi) - math.pi


def dynamics(x, u):
    """The pendulum of pytorch_mppi's example (θ = 0 upright), broadcasting x (…, 2) and u (…, 1)."""
    th, w = x[..., 0], x[..., 1]
    u = u[..., 0].clamp(-U_MAX, U_MAX)
    w = (w + (3 * G / (2 * L) * torch.sin(th) + 3.0 / (M * L**2) * u) * DT).clamp(-8.0, 8.0)
    return torch.stack(torch.broadcast_tensors(th + w * DT, w), -1)


def state_cost(x):
    return angle_normalize(x[..., 0]) ** 2 + 0.1 * x[..., 1] ** 2


def running_cost(x, u):
    return state_cost(x) + 0.001 * u[..., 0] ** 2


def start_states(seeds: int) -> torch.Tensor:
    offset = 0.1 * torch.randn(seeds, 2, dtype=torch.float64, generator=torch.Generator().manual_seed(0))
    return torch.tensor([math.pi, 0.0], dtype=torch.float64) + offset


@functools.cache
def swing_up():
    """The problem and the N(0, I) prior of torchbr's side, built once."""
    # pytorch_mppi costs each state after its input, c(x_{t+1}, u_t): the same sequence cost as
    # c(x_t, u_t) summed with the state part as a terminal cost, up to the constant c(x_0).
    problem = br.Problem.from_functions(
        dynamics, running_cost, state_cost, state_dim=2, input_dim=1, horizon=T, u_min=-U_MAX, u_max=U_MAX
    )
    prior = torch.distributions.MultivariateNormal(
        torch.zeros(T, 1, dtype=torch.float64), torch.eye(1, dtype=torch.float64).expand(T, 1, 1)
    )
    return problem, prior


@functools.cache
def policy_for(samples: int, beta: tuple, backend: str):
    """One warm-started importance sampler per setting, reused (``simulate`` resets its warm start),
    so a compiled one builds its graph once."""
    problem, prior = swing_up()
    b = torch.tensor(beta, dtype=torch.float64)[:, None] if len(beta) > 1 else beta[0]
    return br.ImportanceSampling(problem, prior, b, num_samples=samples, mode="mean", warm_start=True, backend=backend)


def torchbr_run(x0, steps, samples, beta=(1.0,), backend="eager"):
    """Closed loops of every start state in one batch (and every β of ``beta``): (states, inputs)."""
    problem = swing_up()[0]
    sim = br.simulate(
        problem, policy_for(samples, tuple(beta), backend), x0, None, torch.Generator().manual_seed(1), steps=steps
    )
    return sim.states, sim.inputs


def mppi_run(x0, steps, samples, lam=1.0):
    """One pytorch_mppi controller per start state, one command per step."""
    from pytorch_mppi import MPPI

    states, inputs = [], []
    for i, x in enumerate(x0):
        torch.manual_seed(100 + i)
        ctrl = MPPI(
            dynamics,
            lambda s, a: running_cost(s, a),
            2,
            torch.eye(1, dtype=torch.float64),
            num_samples=samples,
            horizon=T,
            lambda_=lam,
            u_min=torch.tensor([-U_MAX], dtype=torch.float64),
            u_max=torch.tensor([U_MAX], dtype=torch.float64),
        )
        xs, us = [x], []
        for _ in range(steps):
            u = ctrl.command(xs[-1]).reshape(1)
            us.append(u)
            xs.append(dynamics(xs[-1], u))
        states.append(torch.stack(xs))
        inputs.append(torch.stack(us))
    return torch.stack(states), torch.stack(inputs)


def closed_loop_cost(states, inputs) -> torch.Tensor:
    """Each seed's running cost over the closed loop, (seeds,)."""
    return running_cost(states[:, :-1], inputs).sum(-1)


def mean_se(values: torch.Tensor) -> dict:
    """The mean of ``values`` (N,) and its standard error, as floats."""
    return {"mean": float(values.mean()), "se": float(values.std() / math.sqrt(len(values)))}


def summarise(states, inputs) -> dict:
    cost = mean_se(closed_loop_cost(states, inputs))
    upright = (angle_normalize(states[:, -20:, 0]).abs() < 0.3).all(-1)
    return {"cost_mean": cost["mean"], "cost_se": cost["se"], "success_rate": float(upright.double().mean())}


def ms_per_command(run, x0, steps, samples, repeats: int = 3) -> float:
    """Median over ``repeats`` timed runs of one seed, after one short untimed warm-up run."""
    run(x0[:1], 5, samples)
    return 1e3 * timed_runs(lambda: run(x0[:1], steps, samples), repeats, warmup=0)["median_s"] / steps


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=100)
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--samples", type=int, default=500)
    parser.add_argument(
        "--quick", action="store_true", help="3 seeds, 20 steps, 100 samples: a smoke test, too short to swing up"
    )
    parser.add_argument("--json", default=None)
    args = parser.parse_args(argv)
    if args.quick:
        args.seeds, args.steps, args.samples = 3, 20, 100
    torch.set_num_threads(1)
    x0 = start_states(args.seeds)
    runs = {"torchbr": torchbr_run}
    try:
        import pytorch_mppi  # noqa: F401

        runs["pytorch_mppi"] = mppi_run
    except ImportError:
        print("pytorch_mppi is not installed (pip install pytorch-mppi): torchbr alone")
    results = {"machine": machine("cpu"), "settings": vars(args), "swing_up": {}}
    costs = {}
    for name, run in runs.items():
        states, inputs = run(x0, args.steps, args.samples)
        row, costs[name] = summarise(states, inputs), closed_loop_cost(states, inputs)
        row["ms_per_command"] = ms_per_command(run, x0, min(args.steps, 50), args.samples)
        results["swing_up"][name] = row
        print(
            f"{name:13s} cost {row['cost_mean']:9.1f} ± {row['cost_se']:6.1f}  upright {row['success_rate']:5.0%}  "
            f"{row['ms_per_command']:7.2f} ms/command"
        )
    if len(costs) == 2:  # paired by start state
        diff = costs["torchbr"] - costs["pytorch_mppi"]
        paired = results["paired_difference"] = mean_se(diff)
        print(f"paired difference (torchbr − pytorch_mppi) {paired['mean']:.1f} ± {paired['se']:.1f}")
    results["batched"] = batched(runs, args.samples, 3 if args.quick else 100, 3 if args.quick else 20)
    report(results, args.json)
    return results


def batched(runs, samples, pendulums, steps) -> dict:
    """ms per control step for ``pendulums`` × 3 β: one torchbr call (eager, and compiled with its
    build apart) against pytorch_mppi's ``MPPI_Batched`` once per λ and against one ``MPPI`` per
    pendulum and λ."""
    x0 = start_states(pendulums)
    betas = (0.5, 1.0, 2.0)
    out = {}
    for backend in ("eager", "compiled"):
        start = time.perf_counter()
        torchbr_run(x0, 2, samples, betas, backend)  # the compiled graph's build
        out[f"torchbr_{backend}_first_s"] = time.perf_counter() - start
        start = time.perf_counter()
        torchbr_run(x0, steps, samples, betas, backend)
        out[f"torchbr_{backend}_ms_per_step"] = 1e3 * (time.perf_counter() - start) / steps
    if "pytorch_mppi" in runs:
        start = time.perf_counter()
        for beta in betas:
            mppi_batched_run(x0, steps, samples, 1.0 / beta)
        out["mppi_batched_ms_per_step"] = 1e3 * (time.perf_counter() - start) / steps
        start = time.perf_counter()
        for beta in betas:
            mppi_run(x0, steps, samples, 1.0 / beta)
        out["mppi_controllers_ms_per_step"] = 1e3 * (time.perf_counter() - start) / steps
        for backend in ("eager", "compiled"):
            out[f"speedup_{backend}_over_mppi_batched"] = (
                out["mppi_batched_ms_per_step"] / out[f"torchbr_{backend}_ms_per_step"]
            )
    return out


def mppi_batched_run(x0, steps, samples, lam=1.0):
    """pytorch_mppi's ``MPPI_Batched``: every start state in one controller (its noise is shared
    across them), one command per step."""
    from pytorch_mppi import MPPI_Batched

    torch.manual_seed(100)
    bound = torch.tensor([U_MAX], dtype=torch.float64)
    ctrl = MPPI_Batched(
        dynamics,
        running_cost,
        2,
        torch.eye(1, dtype=torch.float64),
        len(x0),
        num_samples=samples,
        horizon=T,
        lambda_=lam,
        u_min=-bound,
        u_max=bound,
    )
    x = x0
    for _ in range(steps):
        x = dynamics(x, ctrl.command(x).reshape(len(x0), 1))
    return x


if __name__ == "__main__":
    main()
