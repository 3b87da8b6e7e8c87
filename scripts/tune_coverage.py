"""tune_beta scored against the exact optimum over many seeds: LQBR on the paper's linear problem
(prior floor 1e-11, σ² = 1) tuned from Monte Carlo alone; with ``--sampler``, importance sampling
(256 samples, mode "mean") on the same problem against its own dense-grid optimum (41 values of
log10 β over [0, 6] plus β = ∞, ``--reference`` closed loops a point, common random numbers).

    python scripts/tune_coverage.py [--seeds 400] [--budget 200000] [--json docs/tune/coverage.json]
    python scripts/tune_coverage.py --sampler [--seeds 10] [--reference 20000] [--json docs/tune/sampler.json]

For each seed: the exact cost at the tuned β relative to the exact optimum, whether the reported
95% interval covers the exact cost at the tuned β, the closed loops used and the wall time.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import torch

import torchbr as br
from torchbr.beta_star import exact_beta_star
from torchbr.distributions import sample_mvn
from torchbr.experiments.benchmarking import machine
from torchbr.experiments.paper_setups import paper_linear
from torchbr.tune import tune_beta


def lqbr_runs(seeds: int, budget: int) -> dict:
    setup = paper_linear()
    problem, prior, x0 = setup.problem, setup.prior, setup.x0
    error = br.GaussianError(torch.tensor([1.0], dtype=torch.float64), setup.error_scale)
    exact = exact_beta_star(problem, prior, x0, error)
    runs = []
    for seed in range(seeds):
        start = time.perf_counter()
        tuned = tune_beta(
            problem,
            lambda b: br.LQBR(problem, prior, b),
            x0,
            error,
            budget=budget,
            generator=torch.Generator().manual_seed(seed),
        )
        seconds = time.perf_counter() - start
        at = br.expected_cost(problem, br.LQBR(problem, prior, tuned.beta[None, :]), x0, error)[0, 0].item()
        low, high = tuned.cost.low.item(), tuned.cost.high.item()
        gap = at / exact.cost.item() - 1
        run = {"seed": seed, "beta": tuned.beta.item(), "exact_cost": at, "relative_gap": gap}
        runs.append(run | {"covered": low <= at <= high, "closed_loops": tuned.closed_loops, "seconds": seconds})
    gaps = torch.tensor([r["relative_gap"] for r in runs])
    return {
        "problem": "paper linear (floor 1e-11), sigma2 = 1, LQBR",
        "exact_beta_star": exact.beta.item(),
        "exact_cost": exact.cost.item(),
        "budget": budget,
        "coverage": sum(r["covered"] for r in runs) / len(runs),
        "max_relative_gap": gaps.max().item(),
        "median_relative_gap": gaps.median().item(),
        "within_1_percent": (gaps < 0.01).double().mean().item(),
        "median_seconds": float(torch.tensor([r["seconds"] for r in runs]).median()),
        "runs": runs,
    }


def mean_costs(setup, error, policy, trials: int, seed: int, chunk: int = 250) -> torch.Tensor:
    """Mean closed-loop cost (B,) of ``policy`` (batch (B, 1)) over ``trials`` closed loops, the same
    x₀ and error draws for every β (common random numbers), in chunks of ``chunk`` trials."""
    gen, total = torch.Generator().manual_seed(seed), 0.0
    for start in range(0, trials, chunk):
        n = min(chunk, trials - start)
        x0 = sample_mvn(setup.x0, n, gen)
        total = total + br.simulate(setup.problem, policy, x0, error, gen, keep="totals").total_cost.sum(-1)[:, 0]
    return total / trials


def sampler_costs(setup, error, beta: torch.Tensor, trials: int, seed: int) -> torch.Tensor:
    """Mean closed-loop cost (B,) of importance sampling (256 samples, mode "mean") at β (B,)."""
    policy = br.ImportanceSampling(setup.problem, setup.prior, beta[:, None], num_samples=256, mode="mean")
    return mean_costs(setup, error, policy, trials, seed)


def sampler_runs(seeds: int, budget: int, reference: int) -> dict:
    setup = paper_linear()
    problem, prior = setup.problem, setup.prior
    error = br.GaussianError(torch.tensor([1.0], dtype=torch.float64), setup.error_scale)
    grid = torch.cat([10.0 ** torch.linspace(0, 6, 41, dtype=torch.float64), torch.tensor([math.inf])])
    start = time.perf_counter()
    dense = sampler_costs(setup, error, grid, reference, seed=10_000)
    best = int(dense.argmin())
    reference_seconds = time.perf_counter() - start
    runs = []
    for seed in range(seeds):
        start = time.perf_counter()
        sampler = lambda b: br.ImportanceSampling(problem, prior, b, num_samples=256, mode="mean")  # noqa: E731
        gen = torch.Generator().manual_seed(seed)
        tuned = tune_beta(
            problem, sampler, setup.x0, error, budget=budget, generator=gen, log10_range=(0.0, 6.0), edges=(math.inf,)
        )
        seconds = time.perf_counter() - start
        at = sampler_costs(setup, error, tuned.beta, reference, seed=10_000).item()  # the reference's draws
        gap = at / dense[best].item() - 1
        run = {"seed": seed, "beta": tuned.beta.item(), "cost_at_tuned": at, "relative_gap": gap}
        runs.append(run | {"closed_loops": tuned.closed_loops, "seconds": seconds})
        print(json.dumps(run))
    return {
        "problem": "paper linear (floor 1e-11), sigma2 = 1, importance sampling (256 samples, mode mean)",
        "reference": {
            "beta": grid.tolist()[:-1] + ["inf"],
            "cost": dense.tolist(),
            "closed_loops_per_point": reference,
            "best_beta": float(grid[best]),
            "best_cost": float(dense[best]),
            "seconds": reference_seconds,
        },
        "budget": budget,
        "max_relative_gap": max(r["relative_gap"] for r in runs),
        "runs": runs,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seeds", type=int, default=400)
    parser.add_argument("--budget", type=int, default=200_000)
    parser.add_argument("--json", type=Path, default=None)
    parser.add_argument("--sampler", action="store_true", help="importance sampling against its dense grid")
    parser.add_argument("--reference", type=int, default=20_000, help="closed loops per point of the dense grid")
    args = parser.parse_args()
    torch.set_num_threads(1)
    runs = sampler_runs(args.seeds, args.budget, args.reference) if args.sampler else lqbr_runs(args.seeds, args.budget)
    result = {"machine": machine("cpu"), **runs}
    summary = {k: v for k, v in result.items() if k != "runs"}
    print(json.dumps(summary, indent=2))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(result, indent=1, default=lambda v: None if math.isnan(v) else v))


if __name__ == "__main__":
    main()
