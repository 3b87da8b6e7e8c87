"""How time and memory grow with the work: simulate and a runner sweep against trials, β grid
size, horizon and sample count, each over at least two decades, with fitted exponents.

    python scripts/scaling.py [--quick] [--out docs/performance]

Each point runs in a fresh process (one torch thread), so its peak resident memory is its own:
the median of 3 timed runs after one warm-up, and the rise of the peak resident size over the
process's size after its imports and set-up. The exponent is the least-squares slope of
log(time) (and log(memory rise)) against log(size). Workloads, on the paper's linear quadrotor:

- ``trials``: ``simulate`` of LQBR (β grid of 10, σ² 4) with per-trial totals (``keep="totals"``,
  16 MiB working set), 1e4 … 1e6 trials: time linear, memory the totals (10 per trial) beside a
  flat working set (above 131,072 trials the draws are made chunk by chunk);
- ``trials_summary``: the same streaming a summary of the totals (``keep="summary"``): memory
  flat, at the price of one pass of the draws per slice of β whose totals fit the budget;
- ``beta``: the same with per-trial totals, 1e3 trials and a grid of 5 … 500 β;
- ``horizon``: the same with 1e3 trials, 10 β and horizons 12 … 1200 (LQBR's prior from LQR's
  input marginals with the paper's variance floor);
- ``samples``: one closed loop of 12 steps of importance sampling (mean mode, 8 trials, 3 β) with
  64 … 8192 samples per command;
- ``runner``: the ``paper_linear`` job through the runner, 100 … 10000 trials (its fixed costs:
  the exact table, β*, figures and TensorBoard).
"""

from __future__ import annotations

import argparse
import json
import math
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

SIZES = {
    "trials": [10_000, 100_000, 1_000_000],
    "trials_summary": [10_000, 100_000, 1_000_000],
    "beta": [5, 50, 500],
    "horizon": [12, 120, 1200],
    "samples": [64, 512, 8192],
    "runner": [100, 1_000, 10_000],
}
QUICK = {
    "trials": [1_000, 10_000],
    "trials_summary": [1_000, 10_000],
    "beta": [2, 20],
    "horizon": [12, 120],
    "samples": [16, 160],
    "runner": [50, 500],
}


def _rss_mib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def _workload(kind: str, size: int):
    """The set-up of one point, and the call to time."""
    import torch

    import torchbr as br
    from torchbr.distributions import sample_mvn
    from torchbr.experiments.paper_setups import paper_beta_grid, paper_linear

    setup, gen = paper_linear(), torch.Generator().manual_seed(0)
    error = br.GaussianError(torch.tensor([4.0], dtype=torch.float64), setup.error_scale)
    if kind == "runner":
        from torchbr.runner import run

        out = tempfile.mkdtemp()
        args = [f"sweep.trials={size}", "progress=false", "force=true"]
        return lambda: run("paper_linear", *args, out_dir=out)
    if kind == "samples":
        beta = torch.tensor([[1.0], [100.0], [math.inf]], dtype=torch.float64)
        policy = br.ImportanceSampling(setup.problem, setup.prior, beta, num_samples=size, mode="mean")
        x0 = sample_mvn(setup.x0, 8, gen)
        return lambda: br.simulate(setup.problem, policy, x0, error, gen, keep="totals")
    B, N, problem, prior = 10, 1_000, setup.problem, setup.prior
    if kind in ("trials", "trials_summary"):
        N = size
    elif kind == "beta":
        B = size
    elif kind == "horizon":
        problem = br.Problem(setup.problem.dynamics, setup.problem.cost, size)
        prior = br.lqr_input_prior(problem, setup.x0, floor=1e-11)
    policy = br.LQBR(problem, prior, paper_beta_grid(B)[:, None])
    x0, keep = sample_mvn(setup.x0, N, gen), "summary" if kind == "trials_summary" else "totals"
    return lambda: br.simulate(problem, policy, x0, error, gen, keep=keep, memory_budget="16MiB")


def _point(kind: str, size: int) -> dict:
    """One point in this process: the median of 3 timed runs after a warm-up, and the memory rise."""
    import torch

    torch.set_num_threads(1)
    call = _workload(kind, size)
    start = _rss_mib()
    call()
    times = []
    for _ in range(3):
        t0 = time.perf_counter()
        call()
        times.append(time.perf_counter() - t0)
    return {"kind": kind, "size": size, "seconds": sorted(times)[1], "memory_rise_mib": _rss_mib() - start}


def _slope(xs, ys) -> float:
    """The least-squares slope of log y against log x."""
    lx, ly = [math.log(x) for x in xs], [math.log(max(y, 1e-9)) for y in ys]
    mx, my = sum(lx) / len(lx), sum(ly) / len(ly)
    return sum((a - mx) * (b - my) for a, b in zip(lx, ly)) / sum((a - mx) ** 2 for a in lx)


def _figure(results: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    for kind, rows in results["points"].items():
        sizes = [r["size"] / rows[0]["size"] for r in rows]
        slope = results["exponents"][kind]
        axes[0].loglog(sizes, [r["seconds"] for r in rows], "o-", label=f"{kind} (time ∝ size^{slope['time']:.2f})")
        axes[1].semilogx(sizes, [r["memory_rise_mib"] for r in rows], "o-", label=kind)
    axes[0].set(xlabel="size / smallest size", ylabel="seconds (median of 3)", title="time")
    axes[1].set(xlabel="size / smallest size", ylabel="peak resident rise, MiB", title="memory")
    for ax in axes:
        ax.legend(fontsize=7)
        ax.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="two small sizes per workload (seconds)")
    parser.add_argument("--out", default="docs/performance", help="folder for scaling.json and scaling.png")
    parser.add_argument(
        "--only",
        nargs="+",
        choices=sorted(SIZES),
        help="measure these workloads only, keeping the others' points of an existing scaling.json",
    )
    parser.add_argument("--point", nargs=2, metavar=("KIND", "SIZE"), help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.point:
        print(json.dumps(_point(args.point[0], int(args.point[1]))))
        return {}
    from torchbr.experiments.benchmarking import machine

    out = Path(args.out)
    earlier = out / "scaling.json"
    points = json.loads(earlier.read_text())["points"] if args.only and earlier.exists() else {}
    for kind, sizes in (QUICK if args.quick else SIZES).items():
        if args.only and kind not in args.only:
            continue
        points[kind] = []
        for size in sizes:
            child = subprocess.run(
                [sys.executable, __file__, "--point", kind, str(size)], capture_output=True, text=True, check=True
            )
            points[kind].append(json.loads(child.stdout.splitlines()[-1]))
            print(json.dumps(points[kind][-1]), flush=True)
    exponents = {
        kind: {
            "time": _slope([r["size"] for r in rows], [r["seconds"] for r in rows]),
            "memory": _slope([r["size"] for r in rows], [max(r["memory_rise_mib"], 1.0) for r in rows]),
        }
        for kind, rows in points.items()
    }
    results = {"machine": machine("cpu"), "threads": 1, "quick": args.quick, "points": points, "exponents": exponents}
    out.mkdir(parents=True, exist_ok=True)
    (out / "scaling.json").write_text(json.dumps(results, indent=2) + "\n")
    _figure(results, out / "scaling.png")
    for kind, e in exponents.items():
        print(f"{kind}: time exponent {e['time']:.2f}, memory exponent {e['memory']:.2f}")
    return results


if __name__ == "__main__":
    main()
