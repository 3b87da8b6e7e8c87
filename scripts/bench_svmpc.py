"""Closed-loop SV-MPC trials per second at the paper's settings; medians after warm-up, JSON out.

    python scripts/bench_svmpc.py [--trials 1 32 320] [--iterations 2000] [--repeats 3] [--json FILE]

Each measurement runs full closed loops (12 steps, 16 particles, ``--iterations`` Adam steps per
step) of the paper's nonlinear quadrotor with independent estimation noise, all trials in one
batch, on one thread unless ``--threads`` says otherwise. ``--backend`` picks SV-MPC's
engine: ``native`` (the C++ kernel, the default), ``compiled`` (torch.compile) or ``eager``; any
build or compilation happens during the warm-up.
"""

from __future__ import annotations

import argparse

import torch

from torchbr.experiments.benchmarking import machine, report, svmpc_closed_loop, timed_runs
from torchbr.experiments.paper_setups import paper_quadrotor


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, nargs="+", default=[1, 32, 320])
    parser.add_argument("--iterations", type=int, default=2000)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--backend", choices=["native", "compiled", "eager"], default="native")
    parser.add_argument("--dtype", default="float32")
    parser.add_argument("--json", default=None)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    setup = paper_quadrotor(getattr(torch, args.dtype))
    backend = args.backend
    results = {
        "machine": machine("cpu"),
        "backend": args.backend,
        "dtype": args.dtype,
        "settings": f"16 particles x {args.iterations} Adam steps x 12 steps",
        "runs": {},
    }
    for trials in args.trials:
        one = (torch.tensor([1e4]), torch.tensor([1.0]))  # β = 1e4, s = 1
        sizes = dict(trials=trials, particles=16)
        svmpc_closed_loop(
            setup, *one, **sizes, iterations=min(args.iterations, 20), backend=backend, seed=0
        )  # warm-up (compiles)
        seeds = iter(range(args.repeats))
        timing = timed_runs(
            lambda: svmpc_closed_loop(
                setup, *one, **sizes, iterations=args.iterations, backend=backend, seed=next(seeds)
            ),
            args.repeats,
            0,
        )
        med = timing["median_s"]
        results["runs"][str(trials)] = {"median_s": med, "trials_per_s": trials / med, "times_s": timing["times_s"]}
        print(f"{trials:5d} trials: median {med:8.2f} s, {trials / med:7.3f} trials/s", flush=True)
    report(results, args.json)


if __name__ == "__main__":
    main()
