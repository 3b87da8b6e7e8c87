"""Tuning the temperature of MPPI on the pendulum swing-up: pytorch_mppi's CMA-ES autotune of λ
against torchbr's tune_beta of β = 1/λ, at the same number of closed-loop episodes.

    python scripts/compare_autotune.py [--iterations 10] [--population 10] [--episodes 4]
        [--steps 100] [--samples 500] [--fresh 100] [--json docs/tune/autotune.json] [--quick]

The swing-up of ``scripts/compare_mppi.py`` (pytorch_mppi's example: horizon 15, N(0, 1) input
noise, torque ±2, from hanging down). Both tune the closed-loop cost of an episode (``--steps``
warm-started MPPI steps, the running cost summed) from the same training start states:

- pytorch_mppi: ``autotune.Autotune([LambdaParameter], evaluate_fn, CMAESOpt(population, sigma=1.0))``
  (the settings of its own autotune example), ``--iterations`` optimize_step calls, each evaluating
  ``population`` candidates and the best so far on ``--episodes`` episodes; λ starts at 1;
- torchbr: ``tune_beta`` with the budget of closed loops that pytorch_mppi used, over β with β = 0 and
  ∞ included, on the same training starts (drawn with replacement).

Each tuned value is then run on ``--fresh`` new start states by both implementations; printed and
written: the tuned λ and β, the fresh closed-loop cost (mean ± s.e.), the episodes and the wall
time of each tuner. pytorch_mppi and cma are the ``mppi`` extra (``pip install -e '.[mppi]'``).
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np
import torch
from compare_mppi import U_MAX, T, closed_loop_cost, dynamics, mean_se, mppi_run, running_cost, swing_up, torchbr_run

import torchbr as br
from torchbr.experiments.benchmarking import machine, report


def starts(count: int, seed: int) -> torch.Tensor:
    """Hanging-down start states with a small offset, (count, 2)."""
    offset = 0.1 * torch.randn(count, 2, dtype=torch.float64, generator=torch.Generator().manual_seed(seed))
    return torch.tensor([math.pi, 0.0], dtype=torch.float64) + offset


def autotune_lambda(train: torch.Tensor, args) -> tuple[float, int, float]:
    """pytorch_mppi's CMA-ES autotune of λ: (λ, episodes run, seconds)."""
    from pytorch_mppi import MPPI, autotune

    np.random.seed(0)  # CMAESOpt seeds cma from numpy's global generator
    torch.manual_seed(0)
    ctrl = MPPI(
        dynamics,
        running_cost,
        2,
        torch.eye(1, dtype=torch.float64),
        num_samples=args.samples,
        horizon=T,
        lambda_=1.0,
        u_min=torch.tensor([-U_MAX], dtype=torch.float64),
        u_max=torch.tensor([U_MAX], dtype=torch.float64),
    )
    episodes = 0
    rng = torch.Generator().manual_seed(1)

    def evaluate():
        nonlocal episodes
        costs, rollouts = [], []
        for i in torch.randint(len(train), (args.episodes,), generator=rng).tolist():
            ctrl.reset()
            xs, us = [train[i]], []
            for _ in range(args.steps):
                us.append(ctrl.command(xs[-1]).reshape(1))
                xs.append(dynamics(xs[-1], us[-1]))
            states, inputs = torch.stack(xs)[None], torch.stack(us)[None]
            costs.append(closed_loop_cost(states, inputs))
            rollouts.append(states)
            episodes += 1
        return autotune.EvaluationResult(torch.cat(costs), torch.cat(rollouts))

    start = time.perf_counter()
    tuner = autotune.Autotune(
        [autotune.LambdaParameter(ctrl)], evaluate_fn=evaluate, optimizer=autotune.CMAESOpt(args.population, 1.0)
    )
    for _ in range(args.iterations):
        tuner.optimize_step()
    best = tuner.get_best_result().params["lambda"]
    return float(best), episodes, time.perf_counter() - start


def tune_torchbr(train: torch.Tensor, budget: int, args) -> tuple[br.Tuning, float]:
    """torchbr's tune_beta at the same number of closed-loop episodes: (the record, seconds)."""
    problem, prior = swing_up()

    def controller(beta):
        return br.ImportanceSampling(problem, prior, beta, num_samples=args.samples, mode="mean", warm_start=True)

    start = time.perf_counter()
    found = br.tune_beta(
        problem, controller, train, None, budget=budget, generator=torch.Generator().manual_seed(0), steps=args.steps
    )
    return found, time.perf_counter() - start


def fresh_costs(temperature: dict, fresh: torch.Tensor, args) -> dict:
    """Each tuned value's closed-loop cost on fresh starts, through both implementations."""
    out = {}
    for name, beta in temperature.items():
        lam = 1.0 / beta if beta > 0 else math.inf
        runs = {"torchbr": lambda: torchbr_run(fresh, args.steps, args.samples, (beta,))}
        if math.isfinite(lam) and lam > 0:
            runs["pytorch_mppi"] = lambda: mppi_run(fresh, args.steps, args.samples, lam)
        for impl, run in runs.items():
            cost = closed_loop_cost(*run())
            out[f"{name} via {impl}"] = mean_se(cost)
    return out


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--iterations", type=int, default=10)
    parser.add_argument("--population", type=int, default=10)
    parser.add_argument("--episodes", type=int, default=4)
    parser.add_argument("--steps", type=int, default=100)
    parser.add_argument("--samples", type=int, default=500)
    parser.add_argument("--fresh", type=int, default=100)
    parser.add_argument("--json", default=None)
    parser.add_argument("--quick", action="store_true", help="2 iterations, population 4, 20 steps: a smoke test")
    args = parser.parse_args(argv)
    if args.quick:
        args.iterations, args.population, args.steps, args.samples, args.fresh = 2, 4, 20, 100, 8
    torch.set_num_threads(1)
    train, fresh = starts(64, 0), starts(args.fresh, 1)
    lam, episodes, mppi_seconds = autotune_lambda(train, args)
    found, torchbr_seconds = tune_torchbr(train, episodes, args)
    beta = float(found.beta)
    results = {
        "machine": machine("cpu"),
        "settings": vars(args),
        "pytorch_mppi": {"lambda": lam, "beta": 1.0 / lam, "episodes": episodes, "seconds": mppi_seconds},
        "torchbr": {"beta": beta, "episodes": found.closed_loops, "seconds": torchbr_seconds},
        "fresh": fresh_costs({"pytorch_mppi's λ": 1.0 / lam, "torchbr's β": beta}, fresh, args),
    }
    results["time_ratio"] = mppi_seconds / torchbr_seconds
    for name, row in results["fresh"].items():
        print(f"{name:32s} fresh cost {row['mean']:9.1f} ± {row['se']:6.1f}")
    print(
        f"pytorch_mppi autotune: λ = {lam:.4g} in {episodes} episodes, {mppi_seconds:.1f} s; "
        f"torchbr tune_beta: β = {beta:.4g} (λ = {1 / beta if beta else math.inf:.4g}) in {found.closed_loops} "
        f"episodes, {torchbr_seconds:.1f} s ({results['time_ratio']:.1f}× faster)"
    )
    report(results, args.json)
    return results


if __name__ == "__main__":
    main()
