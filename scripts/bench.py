"""The benchmark suite: medians of timed runs after warm-up, with device, dtype and threads, to JSON.

    python scripts/bench.py [--only a b c d e] [--quick] [--device cpu|cuda] [--threads N]
                            [--repeats 5] [--json docs/bench/cpu.json]

(a) exact LQ tables, 50 β × 4 σ² and 1e4 β × 100 σ² (float64), through ``cost_table``'s C++
    kernel (its build time apart) and through torch;
(b) Monte Carlo LQ, 1e5 trials × 50 β × 4 σ² = 2e7 closed loops of 12 steps (float32, per-trial
    totals through the linear-Gaussian fast path, sliced over β to a 16 MiB working set), the same
    in float64, and the step-by-step loop with per-step costs for comparison;
(c) the reduced paper SV-MPC sweep, 10 trials × 8 β × 4 s in one batch at full settings (16
    particles × 2000 Adam steps × 12 steps), on the fastest path for the device (the C++ kernel
    on a CPU, torch.compile on a GPU), with its build or compile time and achieved FLOP/s (a model
    count, ``svmpc_trial_flops``), and the eager path per iteration for comparison;
(d) 2.9e7 double-slit prior roll-outs of 100 steps (counter-based inputs, fused into the step),
    with the peak resident memory while they run;
(e) warm-started SV-MPC: the fewest iterations whose mean cost is within one standard error of
    cold start at 2000 iterations (same trials and noise), and the time it saves;
(f) memory: the streaming summary (``keep="summary"``, 1 GiB budget, float64) at 2e5 and 1e6
    trials × 50 β × 4 σ², its time and peak resident memory against budget + draws + outputs.
``--quick`` shrinks every size (seconds; what the tests run). Each job runs with ``--threads``
threads (default: all cores, the hardware's limit; the tests and sweeps use one).
"""

from __future__ import annotations

import argparse
import math
import resource
import time

import torch

import torchbr as br
from torchbr.chunking import parse_budget
from torchbr.closed_loop import TRIAL_CHUNK
from torchbr.distributions import sample_mvn
from torchbr.experiments.benchmarking import (
    PeakMemory,
    cpu_info,
    machine,
    report,
    svmpc_closed_loop,
    svmpc_trial_flops,
    timed_runs,
)
from torchbr.experiments.double_slit import double_slit, prior_rollouts
from torchbr.experiments.paper_setups import paper_beta_grid, paper_linear, paper_quadrotor
from torchbr.tables import kernel, native_unsupported

TARGETS_S = {
    "a_exact_50x4": 0.002,
    "a_exact_1e4x100": 0.5,
    "b_monte_carlo": 4.0,
    "c_svmpc_sweep": 30.0,
    "d_double_slit": 29_000_000 / 1.5e6,
}


def _result(name: str, timing: dict, quick: bool, **extra) -> dict:
    """The timing with its extras, the process's peak resident memory so far, and the goal where
    one applies (full sizes only)."""
    out = dict(timing, **extra, peak_rss_so_far_mib=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024)
    if name in TARGETS_S and not quick:
        out["target_s"] = TARGETS_S[name]
        out["meets_target"] = timing["median_s"] <= TARGETS_S[name]
    return out


def bench_exact(device, quick: bool, repeats: int) -> dict:
    setup = paper_linear(torch.float64, device)
    build_s, out = None, {}  # the kernel's build time; None on the torch path
    for name, (B, S) in (("a_exact_50x4", (50, 4)), ("a_exact_1e4x100", (200, 10) if quick else (10_000, 100))):
        beta = (paper_beta_grid(50) if B == 50 else torch.logspace(-2, 8, B, dtype=torch.float64)).to(device)
        error = br.GaussianError(torch.linspace(0.0, 9.0, S, dtype=torch.float64, device=device), setup.error_scale)
        backend = "torch" if native_unsupported(setup.problem, setup.prior, beta, setup.x0, error) else "native"
        if backend == "native" and build_s is None:
            start = time.perf_counter()
            kernel()  # the one-time build (or the load of a cached one), timed apart
            build_s = time.perf_counter() - start

        def table(via=backend):
            return br.cost_table(setup.problem, setup.prior, beta, setup.x0, error, backend=via)

        torch_path = timed_runs(lambda: table("torch"), max(1, repeats // 2), 1, device)
        out[name] = _result(
            name,
            timed_runs(table, repeats, 1, device),
            quick,
            size=f"{B} beta x {S} sigma2",
            backend=backend,
            build_s=build_s,
            torch_median_s=torch_path["median_s"],
        )
    return out


def bench_monte_carlo(device, quick: bool, repeats: int, memory_budget: str = "16MiB") -> dict:
    beta = paper_beta_grid(50).to(device)[:, None]
    trials = 200 if quick else 100_000
    closed_loops = trials * 50 * 4
    out = {}
    runs = (("b_monte_carlo", torch.float32, "totals", repeats), ("b_monte_carlo_stepped", torch.float32, "costs", 1))
    for name, dtype, keep, times in runs + (("b_monte_carlo_float64", torch.float64, "totals", repeats),):
        setup = paper_linear(torch.float64, device)
        policy = br.LQBR(setup.problem, setup.prior, beta).to(dtype)  # gains in float64, then cast
        problem = setup.problem.to(dtype)  # (in place)
        error = br.GaussianError(torch.tensor([0.0, 1.0, 4.0, 9.0], device=device, dtype=dtype), setup.error_scale)
        gen = torch.Generator(device).manual_seed(0)
        x0 = sample_mvn(setup.x0, trials, gen).to(dtype)

        def run():
            return br.simulate(problem, policy, x0, error, gen, keep=keep, memory_budget=memory_budget).total_cost

        with PeakMemory() as memory:
            timing = timed_runs(run, times, 1, device)
        out[name] = _result(
            name,
            timing,
            quick,
            size=f"{trials} trials x 50 beta x 4 sigma2",
            dtype=str(dtype).removeprefix("torch."),
            keep=keep,
            closed_loops=closed_loops,
            closed_loops_per_s=closed_loops / timing["median_s"],
            memory_budget=memory_budget,
            peak_rise_mib=memory.mib("rise"),
        )
    return out


def bench_memory(device, quick: bool, repeats: int) -> dict:
    """The streaming summary in float64 under a 1 GiB budget: one timed run per size."""
    setup = paper_linear(torch.float64, device)
    policy = br.LQBR(setup.problem, setup.prior, paper_beta_grid(50).to(device)[:, None])
    error = br.GaussianError(torch.tensor([0.0, 1.0, 4.0, 9.0], dtype=torch.float64, device=device), setup.error_scale)
    budget = "64MiB" if quick else "1GiB"
    out = {}
    for trials in (2_000, 10_000) if quick else (200_000, 1_000_000):
        gen = torch.Generator(device).manual_seed(0)
        x0 = sample_mvn(setup.x0, trials, gen)
        with PeakMemory() as memory:
            start = time.perf_counter()
            summary = br.simulate(setup.problem, policy, x0, error, gen, keep="summary", memory_budget=budget).summary
            seconds = time.perf_counter() - start
        draws = 12 * min(trials, TRIAL_CHUNK) * (6 + 2) * 8  # one chunk's normals
        out[f"f_summary_{trials}"] = {
            "size": f"{trials} trials x 50 beta x 4 sigma2, float64",
            "memory_budget": budget,
            "seconds": seconds,
            "closed_loops_per_s": trials * 200 / seconds,
            "peak_rise_mib": memory.mib("rise"),
            "budget_plus_draws_mib": parse_budget(budget) / 2**20 + draws / 2**20,
            "mean_cost_sigma2_9_first_beta": float(summary.mean[0, -1]),
        }
    return out


def bench_svmpc(device, quick: bool, repeats: int) -> dict:
    setup = paper_quadrotor(torch.float32, device)
    trials, particles, iterations, B, S = (2, 4, 10, 2, 2) if quick else (10, 16, 2000, 8, 4)
    beta = torch.logspace(3, 6, B, device=device)
    s = torch.arange(S, dtype=torch.float32, device=device)
    closed_loops = trials * B * S
    path = "native" if torch.device(device).type == "cpu" else "compiled"

    def run(iters=iterations, backend=path):
        return svmpc_closed_loop(
            setup, beta, s, trials=trials, particles=particles, iterations=iters, backend=backend, seed=0
        )

    timing = timed_runs(run, repeats, 1, device)
    flops = closed_loops * svmpc_trial_flops(particles, iterations, setup.problem.horizon)
    eager_iters = 10 if quick else 100
    eager = timed_runs(lambda: run(eager_iters, "eager"), max(1, repeats // 2), 1, device)
    out = _result(
        "c_svmpc_sweep",
        timing,
        quick,
        size=f"{trials} trials x {B} beta x {S} s, {particles} particles x {iterations} iterations x 12 steps",
        path=path,
        closed_loops=closed_loops,
        trials_per_s=closed_loops / timing["median_s"],
        compile_s=timing["first_call_s"] - timing["median_s"],
        model_flops=flops,
        flops_per_s=flops / timing["median_s"],
    )
    peak = cpu_info().get("peak_flops_f32") if torch.device(device).type == "cpu" else None
    if peak:
        out["fraction_of_peak"] = out["flops_per_s"] / peak
    out["eager_s_per_iteration"] = eager["median_s"] / eager_iters
    out["s_per_iteration"] = timing["median_s"] / iterations
    return {"c_svmpc_sweep": out}


def bench_double_slit(device, quick: bool, repeats: int) -> dict:
    setup = double_slit(torch.float32, device)
    chunk = 1 << 17 if quick else 1 << 18
    total = 2 * chunk if quick else 29_000_000
    gen = torch.Generator(device).manual_seed(0)

    def run():
        return prior_rollouts(setup, 10**12, gen, chunk=chunk, max_rollouts=total)

    with PeakMemory() as memory:
        timing = timed_runs(run, repeats, 1, device)
    n = math.ceil(total / chunk) * chunk
    return {
        "d_double_slit": _result(
            "d_double_slit",
            timing,
            quick,
            rollouts=n,
            rollouts_per_s=n / timing["median_s"],
            chunk=chunk,
            peak_mib=memory.mib("peak"),
            peak_rise_mib=memory.mib("rise"),
        )
    }


def bench_warm_start(device, quick: bool, repeats: int) -> dict:
    """Paired runs (same x₀, noise and seeds) at β = 1e4, s = 1."""
    setup = paper_quadrotor(torch.float32, device)
    trials, particles, cold_iters = (3, 4, 20) if quick else (32, 16, 2000)
    sizes = dict(trials=trials, particles=particles)
    grid = [2, 5, 10, 20] if quick else [5, 10, 25, 50, 100, 200, 500, 1000, 2000]
    beta, s = torch.tensor([1e4], device=device), torch.tensor([1.0], device=device)
    path = "native" if torch.device(device).type == "cpu" else "compiled"
    svmpc_closed_loop(setup, beta, s, **sizes, iterations=2, backend=path, seed=0)  # build or compile
    start = time.perf_counter()
    cold = svmpc_closed_loop(setup, beta, s, **sizes, iterations=cold_iters, backend=path, seed=0)[0, 0]
    cold_s = time.perf_counter() - start
    cold_se = float(cold.std() / math.sqrt(trials))
    rows, match = [], None
    for iters in grid:
        start = time.perf_counter()
        warm = svmpc_closed_loop(setup, beta, s, **sizes, iterations=iters, backend=path, seed=0, warm_start=True)[0, 0]
        seconds = time.perf_counter() - start
        gap = float(warm.mean() - cold.mean())
        rows.append(
            {
                "iterations": iters,
                "mean": float(warm.mean()),
                "se": float(warm.std() / math.sqrt(trials)),
                "gap_to_cold": gap,
                "seconds": seconds,
            }
        )
        if match is None and gap <= cold_se:  # no worse than cold within one s.e.
            match = rows[-1]
    return {
        "e_warm_start": {
            "cold_iterations": cold_iters,
            "cold_mean": float(cold.mean()),
            "cold_se": cold_se,
            "cold_s": cold_s,
            "trials": trials,
            "warm": rows,
            "matching_iterations": None if match is None else match["iterations"],
            "time_saved_fraction": None if match is None else 1 - match["seconds"] / cold_s,
        }
    }


BENCHES = {
    "a": bench_exact,
    "b": bench_monte_carlo,
    "c": bench_svmpc,
    "d": bench_double_slit,
    "e": bench_warm_start,
    "f": bench_memory,
}


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--only", nargs="+", choices=sorted(BENCHES), default=sorted(BENCHES))
    parser.add_argument("--quick", action="store_true", help="tiny sizes (what the tests run)")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--threads", type=int, default=None, help="torch threads (default: all cores)")
    parser.add_argument("--repeats", type=int, default=5, help="timed runs after warm-up (median reported)")
    parser.add_argument("--memory-budget", default="16MiB", help="simulate's working-set budget in (b)")
    parser.add_argument("--json", default=None, help="write the results here as well")
    args = parser.parse_args(argv)
    if args.repeats < 1:
        parser.error("--repeats: expected at least 1")
    torch.set_num_threads(args.threads or torch.multiprocessing.cpu_count())
    results = {"machine": machine(args.device), "quick": args.quick, "repeats": args.repeats}
    for key in args.only:
        extra = {"memory_budget": args.memory_budget} if key == "b" else {}
        part = BENCHES[key](args.device, args.quick, args.repeats, **extra)
        for name, value in part.items():
            print(
                f"{name}: "
                + ", ".join(
                    f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}"
                    for k, v in value.items()
                    if k not in ("times_s", "warm")
                ),
                flush=True,
            )
        results.update(part)
    report(results, args.json)
    return results


if __name__ == "__main__":
    main()
