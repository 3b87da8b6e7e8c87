"""The memory budget bounds the peak of a large Monte Carlo sweep: measured in a fresh process."""

from __future__ import annotations

import json
import platform
import subprocess
import sys
from pathlib import Path

import pytest

MiB = 2**20
# Paper's linear problem in float32: 20,000 trials × 50 β × 4 σ² = 4e6 closed loops of 12 steps.
PROBE = """
import json, sys, torch
import torchbr as br
from torchbr.distributions import sample_mvn
from torchbr.experiments.paper_setups import paper_beta_grid
from torchbr.experiments.paper_setups import paper_linear
torch.set_num_threads(1)
setup = paper_linear(torch.float32, "cpu")
trials, betas, sigma2 = int(sys.argv[3]), int(sys.argv[4]), [0.0, 1.0, 4.0, 9.0][: int(sys.argv[5])]
policy = br.LQBR(setup.problem, setup.prior, paper_beta_grid(betas)[:, None].float())
error = br.GaussianError(torch.tensor(sigma2), setup.error_scale.float())
x0 = sample_mvn(setup.x0, trials, torch.Generator().manual_seed(0)).float()
br.simulate(setup.problem, policy, x0[:10], error, keep=sys.argv[1])  # one-time buffers, outside the peak
def status(key):  # bytes, from /proc/self/status (VmHWM is this process's own peak, unlike ru_maxrss after a fork)
    line = next(l for l in open("/proc/self/status") if l.startswith(key + ":"))
    return int(line.split()[1]) * 1024
with open("/proc/self/clear_refs", "w") as f:
    f.write("5")  # reset the peak to the current resident set
before = status("VmRSS")
gen = torch.Generator().manual_seed(1)
br.simulate(setup.problem, policy, x0, error, gen, keep=sys.argv[1], memory_budget=sys.argv[2])
print(json.dumps({"rise": status("VmHWM") - before}))
"""


def _peak_rise(keep: str, budget: int, trials: int = 20_000, betas: int = 50, sigma2: int = 4) -> int:
    args = [sys.executable, "-c", PROBE, keep, str(budget), str(trials), str(betas), str(sigma2)]
    out = subprocess.run(args, capture_output=True, text=True, check=True)
    return json.loads(out.stdout.splitlines()[-1])["rise"]


@pytest.mark.integration
@pytest.mark.skipif(not Path("/proc/self/clear_refs").exists(), reason="measures the peak through Linux's /proc")
@pytest.mark.parametrize(
    "keep, within",
    [("summary", True), pytest.param("totals", True, marks=pytest.mark.slow), ("costs", False)],
)
def test_the_peak_of_a_summarised_sweep_stays_within_budget_plus_draws_and_outputs(keep, within):
    """Summary and totals stay within the budget plus the draws and outputs; per-step costs (13
    numbers per loop: 208 MB at this size) go over it, so the bound is one the test can fail."""
    budget = 96 * MiB
    draws = 12 * 20_000 * (6 + 2) * 4  # the estimation error's and the policy's normals
    outputs = 50 * 4 * 20_000 * 4  # per-trial totals (the summary is far smaller)
    allowance = 32 * MiB  # the allocator's slack
    assert (_peak_rise(keep, budget) <= budget + draws + outputs + allowance) == within


@pytest.mark.integration
@pytest.mark.skipif(not Path("/proc/self/clear_refs").exists(), reason="measures the peak through Linux's /proc")
def test_the_draws_of_many_trials_are_made_chunk_by_chunk():
    """262,144 against 786,432 trials (2 and 6 chunks of TRIAL_CHUNK) × 4 β × 2 σ², summarised:
    the peak grows by the per-trial totals (16 MiB more) and the allocator's slack (one size's peak
    varies by up to 30 MiB from run to run), not by the draws of the added trials (200 MB more:
    what drawing them all at once would add)."""
    from torchbr.closed_loop import TRIAL_CHUNK

    budget, allowance = 16 * MiB, 48 * MiB
    few, many = 2 * TRIAL_CHUNK, 6 * TRIAL_CHUNK
    added_draws, added_totals = 12 * (many - few) * (6 + 2) * 4, 4 * 2 * (many - few) * 4
    assert added_totals + allowance < added_draws / 2
    rise = _peak_rise("summary", budget, many, 4, 2) - _peak_rise("summary", budget, few, 4, 2)
    assert rise <= added_totals + allowance


@pytest.mark.skipif(platform.libc_ver()[0] != "glibc", reason="malloc_trim is glibc's")
def test_the_runner_hands_freed_heap_pages_back_between_phases():
    """Freeing 64 MiB in 4 KiB pieces leaves them in the heap; release_free_memory returns them."""
    from torchbr.runner import heap

    assert heap._malloc_trim() is not None
    probe = (
        "import ctypes, json\n"
        "from torchbr.runner.heap import release_free_memory\n"
        "def rss(): return int(next(l for l in open('/proc/self/status') if l.startswith('VmRSS:')).split()[1])\n"
        "ctypes.CDLL(None).mallopt(-1, 1 << 30)\n"  # M_TRIM_THRESHOLD: no trim on free, so the test can fail
        "blocks = [bytearray(4096) for _ in range(16384)]\n"
        "keep = blocks[-1]; del blocks\n"
        "before = rss(); release_free_memory()\n"
        "print(json.dumps({'freed_kib': before - rss()}))\n"
    )
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True)
    assert json.loads(out.stdout.splitlines()[-1])["freed_kib"] > 32 * 1024
