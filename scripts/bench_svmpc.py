"""Closed-loop SV-MPC trials per second at the paper's settings; medians after warm-up, JSON out.

    python scripts/bench_svmpc.py [--trials 1 32 320] [--iterations 2000] [--repeats 3] [--json FILE]

Each measurement runs full closed loops (12 steps, 16 particles, ``--iterations`` Adam steps per
step) of the paper's nonlinear quadrotor with independent estimation noise, all trials in one
batch, on one thread unless ``--threads`` says otherwise. ``--eager`` measures the eager path;
the default is the compiled fused path (``SVMPC(compile=True)``), compiled during the warm-up.
"""

from __future__ import annotations

import argparse

import torch

from torchbr.estimation import GaussianError
from torchbr.distributions import sample_mvn
from torchbr.experiments.benchmarking import machine, report, timed_runs
from torchbr.experiments.paper_setups import paper_quadrotor
from torchbr.policies.sampling import SVMPC
from torchbr.simulate import simulate


def closed_loop(setup, trials: int, iterations: int, compile: bool, seed: int = 0) -> None:
    """One batched closed loop of ``trials`` SV-MPC trials at β = 1e4, s = 1."""
    policy = SVMPC(setup.problem, setup.prior, 1e4, num_particles=16, iterations=iterations, lr=0.1,
                   clip=1.0, compile=compile)
    error = GaussianError(torch.tensor(1.0), setup.error_scale ** 2)
    gen = torch.Generator().manual_seed(seed)
    simulate(setup.problem, policy, sample_mvn(setup.x0, trials, gen), error, generator=gen, keep_states=False)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, nargs="+", default=[1, 32, 320])
    parser.add_argument("--iterations", type=int, default=2000)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--eager", action="store_true", help="measure the eager path instead of the compiled one")
    parser.add_argument("--dtype", default="float32")
    parser.add_argument("--json", default=None)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    setup = paper_quadrotor(getattr(torch, args.dtype))
    compile = not args.eager
    results = {"machine": machine("cpu"), "path": "eager" if args.eager else "compiled", "dtype": args.dtype,
               "settings": f"16 particles x {args.iterations} Adam steps x 12 steps", "runs": {}}
    for trials in args.trials:
        closed_loop(setup, trials, min(args.iterations, 20), compile)        # warm-up (compiles)
        seeds = iter(range(args.repeats))
        timing = timed_runs(lambda: closed_loop(setup, trials, args.iterations, compile, next(seeds)), args.repeats, 0)
        med = timing["median_s"]
        results["runs"][str(trials)] = {"median_s": med, "trials_per_s": trials / med, "times_s": timing["times_s"]}
        print(f"{trials:5d} trials: median {med:8.2f} s, {trials / med:7.3f} trials/s", flush=True)
    report(results, args.json)


if __name__ == "__main__":
    main()
