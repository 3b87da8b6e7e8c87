"""SV-MPC on the Panda reach, eager against compiled: the first command and the median of 5 after it.

    python scripts/panda_svmpc_backends.py [--horizon 30] [--backends eager compiled]

One thread; 8 particles × 50 Adam steps with warm start, two closed loops from the ready pose
(``panda_setup``'s task). The compiled engine's first command compiles (minutes with an empty
cache, seconds from torch's graph cache).
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch

import torchbr as br
from torchbr.experiments import panda_reach as pr


def command_times(horizon: int, backend: str, repeats: int = 5) -> tuple[float, float]:
    """(the first command's seconds, the median of ``repeats`` commands after it in seconds)."""
    setup = pr.panda_setup(horizon=horizon)
    policy = br.SVMPC(
        setup.problem, setup.prior, 100.0, num_particles=8, iterations=50, lr=0.2, warm_start=True, backend=backend
    )
    x, gen = setup.x0.mean.expand(2, 7), torch.Generator().manual_seed(0)
    times = []
    for _ in range(repeats + 1):
        start = time.perf_counter()
        policy(x, 0, generator=gen)
        times.append(time.perf_counter() - start)
    return times[0], statistics.median(times[1:])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--horizon", type=int, default=30)
    parser.add_argument("--backends", nargs="+", default=["eager", "compiled"])
    args = parser.parse_args()
    torch.set_num_threads(1)
    for backend in args.backends:
        first, steady = command_times(args.horizon, backend)
        print(f"horizon {args.horizon}, {backend}: first command {first:.1f} s, then {1e3 * steady:.0f} ms per command")


if __name__ == "__main__":
    main()
