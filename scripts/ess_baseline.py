"""An adaptive temperature beside a tuned fixed β: ``ImportanceSampling(..., ess_target=f)`` (each
call's β keeps an effective sample size of f·K) for f ∈ {0.1, 0.3, 0.5}, against importance sampling
at the β that ``tune_beta`` finds, on the paper's linear problem (σ² = 1, 256 samples, mode "mean")
and on the pendulum swing-up of ``scripts/compare_mppi.py`` (warm-started MPPI, 500 samples).

    python scripts/ess_baseline.py [--trials 2000] [--budget 20000] [--json docs/tune/ess_target.json] [--quick]

Every controller of a problem is evaluated on the same fresh start states and error draws; printed
and written: each mean cost with its standard error and its ratio to the tuned fixed β's.
"""

from __future__ import annotations

import argparse
import math

import torch
from compare_autotune import starts
from compare_mppi import closed_loop_cost, mean_se, swing_up, torchbr_run
from tune_coverage import mean_costs

import torchbr as br
from torchbr.experiments.benchmarking import machine, report
from torchbr.experiments.paper_setups import paper_linear

FRACTIONS = (0.1, 0.3, 0.5)


def linear(trials: int, budget: int) -> dict:
    setup = paper_linear()
    problem, prior = setup.problem, setup.prior
    error = br.GaussianError(torch.tensor([1.0], dtype=torch.float64), setup.error_scale)

    def sampler(beta, f=None):
        return br.ImportanceSampling(problem, prior, beta, num_samples=256, mode="mean", ess_target=f)

    tuned = br.tune_beta(problem, sampler, setup.x0, error, budget=budget, generator=torch.Generator().manual_seed(0))
    inf = torch.tensor([[math.inf]], dtype=torch.float64)
    rows = {f"tuned fixed β = {tuned.beta.item():.4g}": sampler(tuned.beta[:, None])}
    rows |= {f"ess_target = {f}": sampler(inf, f) for f in FRACTIONS}
    costs = {name: mean_costs(setup, error, policy, trials, seed=7).item() for name, policy in rows.items()}
    exact = br.beta_star.exact_beta_star(problem, prior, setup.x0, error)
    return {"problem": "paper linear, sigma2 = 1, 256 samples", "lqbr_exact_optimum": exact.cost.item(), "cost": costs}


def pendulum(trials: int, budget: int, steps: int = 100, samples: int = 500) -> dict:
    problem, prior = swing_up()
    train, fresh = starts(64, 0), starts(trials, 1)

    def controller(beta, f=None):
        return br.ImportanceSampling(
            problem, prior, beta, num_samples=samples, mode="mean", warm_start=True, ess_target=f
        )

    tuned = br.tune_beta(
        problem, controller, train, None, budget=budget, generator=torch.Generator().manual_seed(0), steps=steps
    )
    beta = tuned.beta.item()
    costs = {f"tuned fixed β = {beta:.4g}": closed_loop_cost(*torchbr_run(fresh, steps, samples, (beta,)))}
    for f in FRACTIONS:
        sim = br.simulate(problem, controller(math.inf, f), fresh, None, torch.Generator().manual_seed(1), steps=steps)
        costs[f"ess_target = {f}"] = closed_loop_cost(sim.states, sim.inputs)
    summary = {k: mean_se(v) for k, v in costs.items()}
    return {"problem": f"pendulum swing-up, {steps} steps, {samples} samples", "cost": summary}


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=2000)
    parser.add_argument("--budget", type=int, default=20_000)
    parser.add_argument("--json", default=None)
    parser.add_argument("--quick", action="store_true", help="small sizes: a smoke test")
    args = parser.parse_args(argv)
    if args.quick:
        args.trials, args.budget = 50, 600
    torch.set_num_threads(1)
    results = {"machine": machine("cpu"), "settings": vars(args)}
    results["linear"] = linear(args.trials, args.budget)
    results["pendulum"] = pendulum(min(args.trials, 100), min(args.budget, 440))
    for name in ("linear", "pendulum"):
        base = next(iter(results[name]["cost"].values()))
        base = base["mean"] if isinstance(base, dict) else base
        for key, value in results[name]["cost"].items():
            mean = value["mean"] if isinstance(value, dict) else value
            print(f"{name:9s} {key:28s} cost {mean:10.3f}  ({mean / base:.3f} × the tuned fixed β's)")
    report(results, args.json)
    return results


if __name__ == "__main__":
    main()
