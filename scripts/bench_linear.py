"""Benchmark the exact linear tables and the batched Monte Carlo: medians after warm-up, JSON out.

    python scripts/bench_linear.py [--repeats 20] [--json bench_linear.json]
"""

from __future__ import annotations

import argparse
import platform

import torch

import torchbr as br
from torchbr.distributions import sample_mvn
from torchbr.experiments.benchmarking import median_seconds, report
from torchbr.experiments.paper_linear import paper_beta_grid
from torchbr.experiments.paper_setups import paper_linear


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=20)
    parser.add_argument("--trials", type=int, default=1000)
    parser.add_argument("--json", default=None, help="write the results to this file")
    args = parser.parse_args()
    torch.set_num_threads(1)
    setup = paper_linear()
    beta = paper_beta_grid()[:, None]
    error = br.GaussianError(torch.tensor([0.0, 1.0, 4.0, 9.0], dtype=torch.float64), setup.error_scale)

    def exact_table():
        return br.expected_cost(setup.problem, br.LQBR(setup.problem, setup.prior, beta), setup.x0, error)

    def monte_carlo():
        gen = torch.Generator().manual_seed(0)
        policy = br.LQBR(setup.problem, setup.prior, beta)
        return br.simulate(setup.problem, policy, sample_mvn(setup.x0, args.trials, gen), error, generator=gen).total_cost

    results = {
        "machine": f"{platform.processor() or platform.machine()}, torch {torch.__version__}, 1 thread",
        "exact_table_50x4_s": median_seconds(exact_table, args.repeats),
        f"monte_carlo_50x4x{args.trials}_s": median_seconds(monte_carlo, max(3, args.repeats // 5), warmup=1),
        "lqbr_gains_50_betas_s": median_seconds(lambda: br.LQBR(setup.problem, setup.prior, beta), args.repeats),
    }
    report(results, args.json)


if __name__ == "__main__":
    main()
