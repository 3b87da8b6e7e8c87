"""Helpers of the benchmark suite (``scripts/bench.py``): timed runs, a FLOP model, JSON reports."""

from __future__ import annotations

import json
import platform
import statistics
import time
from typing import Callable

import torch

from torchbr.closed_loop import simulate
from torchbr.distributions import sample_mvn
from torchbr.estimation import GaussianError
from torchbr.files import atomic_write_text
from torchbr.policies.svmpc import SVMPC


def synchronize(device: torch.device | str) -> None:
    """Wait for queued kernels on ``device`` (a no-op on the CPU)."""
    if torch.device(device).type == "cuda":
        torch.cuda.synchronize(device)


def _seconds(fn: Callable[[], object], device) -> float:
    """Wall time of one call of ``fn``, its queued kernels included."""
    start = time.perf_counter()
    fn()
    synchronize(device)
    return time.perf_counter() - start


def timed_runs(fn: Callable[[], object], repeats: int, warmup: int = 1, device="cpu") -> dict:
    """Wall times of ``fn()``: the first (warm-up) calls, which include any compilation, then
    ``repeats`` timed calls. Returns ``median_s``, ``times_s`` and ``first_call_s``."""
    return interleaved_runs({"fn": fn}, repeats, warmup, device)["fn"]


def interleaved_runs(fns: dict[str, Callable[[], object]], repeats: int, warmup: int = 1, device="cpu") -> dict:
    """:func:`timed_runs` of several functions at once, timed in rounds (each round calls every
    function once, in turn), so that a machine whose speed drifts during the run slows them alike
    and their ratios stay fair. Returns name → ``median_s``, ``times_s``, ``first_call_s``."""
    first = {name: [_seconds(fn, device) for _ in range(warmup)] for name, fn in fns.items()}
    times = {name: [] for name in fns}
    for _ in range(repeats):
        for name, fn in fns.items():
            times[name].append(_seconds(fn, device))
    return {
        name: {
            "median_s": statistics.median(times[name]),
            "times_s": times[name],
            "first_call_s": (first[name] or [None])[0],
        }
        for name in fns
    }


class PeakMemory:
    """The peak resident memory of this process while the ``with`` block runs, in bytes above the
    resident set at its start (``rise``) and in all (``peak``): Linux's VmHWM, reset on entry
    through ``/proc/self/clear_refs``. Both are None where /proc does not offer them."""

    rise: int | None = None
    peak: int | None = None

    @staticmethod
    def _status(key: str) -> int | None:
        try:
            with open("/proc/self/status") as f:
                line = next((line for line in f if line.startswith(key + ":")), None)
        except OSError:
            return None
        return None if line is None else int(line.split()[1]) * 1024

    def __enter__(self) -> "PeakMemory":
        try:
            with open("/proc/self/clear_refs", "w") as f:
                f.write("5")
        except OSError:
            self._start = None
        else:
            self._start = self._status("VmRSS")
        return self

    def __exit__(self, *exc) -> None:
        if self._start is not None:
            self.peak = self._status("VmHWM")
            self.rise = None if self.peak is None else self.peak - self._start

    def mib(self, which: str) -> float | None:
        """``rise`` or ``peak`` in MiB (None where unknown)."""
        value = getattr(self, which)
        return None if value is None else value / 2**20


def cpu_info() -> dict:
    """The CPU's model name, clock (MHz), core count and widest float32 FMA vector (lanes), read
    from ``/proc/cpuinfo`` (empty where there is none), and the float32 peak they imply:
    cores × clock × lanes × 2 (an FMA) × 2 (FMA units)."""
    try:
        text = open("/proc/cpuinfo").read()
    except OSError:
        return {}
    fields = dict(line.split(":", 1) for line in text.splitlines() if ":" in line)
    fields = {k.strip(): v.strip() for k, v in fields.items()}
    flags = set(fields.get("flags", "").split())
    lanes = 16 if "avx512f" in flags else (8 if "avx2" in flags and "fma" in flags else 4)
    cores = text.count("processor\t:") or 1
    mhz = float(fields.get("cpu MHz", "0") or 0)
    return {
        "cpu_model": fields.get("model name", platform.processor()),
        "cpu_mhz": mhz,
        "cpu_cores": cores,
        "fma_lanes_f32": lanes,
        "peak_flops_f32": cores * mhz * 1e6 * lanes * 2 * 2,
    }


def machine(device) -> dict:
    """The device, its name, the torch version and the thread count (and the CPU's, from
    ``/proc/cpuinfo``), for a report."""
    device = torch.device(device)
    info = cpu_info() if device.type == "cpu" else {}
    name = torch.cuda.get_device_name(device) if device.type == "cuda" else info.get("cpu_model", platform.machine())
    return {
        **info,
        "device": str(device),
        "device_name": name,
        "torch": torch.__version__,
        "threads": torch.get_num_threads(),
        "cpu_count": torch.multiprocessing.cpu_count(),
    }


def svmpc_closed_loop(
    setup,
    beta: torch.Tensor,
    s: torch.Tensor,
    *,
    trials: int,
    particles: int,
    iterations: int,
    backend: str,
    seed: int,
    warm_start: bool = False,
) -> torch.Tensor:
    """Total costs (B, S, N) of one batched closed loop of SV-MPC (lr 0.1, ∞-clip 1) on a
    :class:`~torchbr.Setup`, β (B,) × noise level s (S,) × trials,
    through the SV-MPC engine ``backend``."""
    policy = SVMPC(
        setup.problem,
        setup.prior,
        beta[:, None],
        num_particles=particles,
        iterations=iterations,
        lr=0.1,
        clip=1.0,
        backend=backend,
        warm_start=warm_start,
    )
    error = GaussianError(s**2, setup.error_scale**2)
    gen = torch.Generator(setup.x0.mean.device).manual_seed(seed)
    x0 = sample_mvn(setup.x0, trials, gen)
    return simulate(setup.problem, policy, x0, error, generator=gen, keep="costs").total_cost


def svmpc_trial_flops(
    particles: int, iterations: int, horizon: int, state_dim: int = 6, input_dim: int = 2, step_flops: int = 120
) -> float:
    """A model of the floating-point operations of one closed-loop SV-MPC trial.

    At step t, H = T − t inputs remain; each of ``iterations`` SVGD steps per particle costs a
    roll-out with its adjoint (``step_flops`` per time step: dynamics, stage cost and their
    vector-Jacobian products), the prior gradient (3 per input entry), the Stein direction
    against every particle (7·P per input entry: distances, kernel-weighted gradients, repulsion)
    and Adam (15 per input entry). Sorting for the median bandwidth is not counted.
    """
    total = 0.0
    for t in range(horizon):
        H = horizon - t
        entries = H * input_dim
        total += iterations * particles * (H * step_flops + entries * (3 + 7 * particles + 15))
    return total


def report(results: dict, path: str | None) -> None:
    """Print ``results`` as JSON and also write it (atomically) to ``path`` when given."""
    text = json.dumps(results, indent=2)
    print(text)
    if path:
        atomic_write_text(path, text + "\n")
