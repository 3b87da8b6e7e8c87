"""The paper's presets, through the set-up mechanism of the runner, give the numbers that the
runner gave before it (``tests/data/presets/*.csv``, written by the quadrotor-only runner with the
same overrides): every number of ``metrics.csv`` to 1e-12 relative, in float64.

The subprocess runs with torch's AVX2 kernels and MKL's AVX2 code path (``ATEN_CPU_CAPABILITY``,
``MKL_CBWR``), as the references were written, so that the comparison does not depend on which
x86 CPU runs it (AVX-512 kernels sum in another order)."""

import csv
import math
import os
import platform
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.integration

DATA = Path(__file__).resolve().parent / "data" / "presets"
TINY = "sweep.trials=40 sweep.beta=[10.0,100.0] sweep.beta_logspace=null sweep.sigma2=[0.0,1.0] bound_trials=64"
QUIET = "progress=false tensorboard=false figures=false"
PRESETS = {
    "paper_linear": TINY,
    "paper_linear_minimal_prior": f"{TINY} setup.floor=null",
    "kalman_linear": "experiment=kalman_linear sweep.trials=200 sweep.beta_logspace.num=3 sweep.sigma2=[0.01,4.0] "
    "bound_trials=64",
    "paper_quadrotor_quick": "experiment=paper_quadrotor_quick dtype=float64 sweep.trials=6",
    "importance_sampling_quadrotor": "controller=importance_sampling setup=quadrotor controller.num_samples=64 "
    "sweep.beta=[1e3,1e5] sweep.beta_logspace=null sweep.trials=8 sweep.sigma2=[0.0,1.0] bound_trials=64",
    "replay": f"error=replay error.file=ERRORS {TINY}",
    "receding_warm_start": "controller=importance_sampling controller.mode=mean controller.warm_start=true "
    "controller.num_samples=64 sweep.steps=15 sweep.trials=10 sweep.beta=[10.0,1000.0] sweep.beta_logspace=null "
    "sweep.sigma2=[0.0,1.0]",
}

#: One process composes and runs every preset (each CLI start costs seconds); the CLI's own
#: handling of these overrides is tested elsewhere.
SCRIPT = """
import sys, torch
from pathlib import Path
from hydra import compose, initialize_config_dir
from torchbr.runner.app import cli_overrides, config_dir
from torchbr.runner.config import register
from torchbr.runner.job import run_job
out, presets = Path(sys.argv[1]), dict(a.split(" ", 1) for a in sys.argv[2:])
errors = 0.1 * torch.randn(40, 12, 6, generator=torch.Generator().manual_seed(5), dtype=torch.float64)
torch.save(errors, out / "errors.pt")
register()
with initialize_config_dir(config_dir=str(config_dir()), version_base="1.3"):
    for name, overrides in presets.items():
        args = overrides.replace("ERRORS", str(out / "errors.pt")).split()
        cfg = compose(config_name="config", overrides=cli_overrides(args))
        run_job(cfg, out / name)
"""


def test_the_paper_presets_give_the_numbers_of_before(tmp_path):
    env = dict(os.environ, MKL_CBWR="AVX2")
    if platform.machine().lower() in ("x86_64", "amd64"):
        env["ATEN_CPU_CAPABILITY"] = "avx2"
    args = [f"{name} {overrides} {QUIET}" for name, overrides in PRESETS.items()]
    proc = subprocess.run(
        [sys.executable, "-c", SCRIPT, str(tmp_path), *args], capture_output=True, text=True, timeout=900, env=env
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    for name in PRESETS:
        before = list(csv.DictReader(open(DATA / f"{name}.csv")))
        after = list(csv.DictReader(open(tmp_path / name / "metrics.csv")))
        assert len(after) == len(before), name
        for old, new in zip(before, after):
            assert set(new) == set(old) - {"system"} | {"setup"}, name  # the set-up's name replaces the system's
            for key, value in old.items():
                if key in ("system", "controller", "bound_method"):
                    continue
                a, b = float(value), float(new[key])
                assert (math.isnan(a) and math.isnan(b)) or a == b or abs(a - b) <= 1e-12 * abs(a), (name, key, a, b)
