"""The Slurm launcher on a real one-node cluster (``scripts/slurm_cluster.sh``): a 4-job multirun
gives exactly the basic launcher's sweep, and a job that dies surfaces its error instead of hanging.

Needs root and the Debian packages slurm-wlm, munge, mariadb-server and slurmdbd (``.ci/run``
installs them); skipped where they are missing.
"""

import os
import shutil
import subprocess
from pathlib import Path

import pytest
from torchbr_cli import run_cli

from torchbr.files import read_csv

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "scripts" / "slurm_cluster.sh"
TINY = [
    "sweep.trials=30",
    "sweep.beta=[10.0,100.0]",
    "sweep.beta_logspace=null",
    "bound_trials=64",
    "progress=false",
    "tensorboard=false",
    "figures=false",
]
SWEEP = ["-m", "controller=lqr,lqbr", "error.sigma2=0,4"]

pytestmark = [
    pytest.mark.integration,
    pytest.mark.xdist_group("test_slurm"),  # one cluster
    pytest.mark.skipif(
        os.geteuid() != 0
        or not all(shutil.which(d) for d in ("slurmctld", "slurmd", "slurmdbd", "munged", "mariadbd")),
        reason="a Slurm cluster needs root and slurm-wlm, slurmdbd, munge, mariadb-server "
        "(scripts/slurm_cluster.sh install)",
    ),
]


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    folder = Path("/tmp") / f"torchbr-slurm-{os.getpid()}"  # daemons of other users must read it
    start = subprocess.run(["bash", str(SCRIPT), "start", str(folder)], capture_output=True, text=True, timeout=300)
    try:
        assert start.returncode == 0, start.stdout + start.stderr
        yield dict(os.environ, SLURM_CONF=str(folder / "slurm.conf"), HYDRA_FULL_ERROR="0")
    finally:
        subprocess.run(["bash", str(SCRIPT), "stop", str(folder)], capture_output=True, timeout=120)
        shutil.rmtree(folder, ignore_errors=True)


def run(*args, env):
    return run_cli(*args, env=env)


@pytest.mark.slow  # launchers launch in the fast tier through joblib (tests/test_runner.py)
def test_slurm_multirun_equals_the_basic_launcher(cluster, tmp_path):
    basic = run(*SWEEP, f"hydra.sweep.dir={tmp_path / 'basic'}", *TINY, env=cluster)
    assert basic.returncode == 0, basic.stderr[-2000:]
    slurm = run(
        *SWEEP,
        "hydra/launcher=slurm",
        "hydra.launcher.partition=debug",
        "hydra.launcher.mem_gb=1",
        f"hydra.sweep.dir={tmp_path / 'slurm'}",
        *TINY,
        env=cluster,
    )
    assert slurm.returncode == 0, slurm.stderr[-3000:]
    assert "8 rows from 4 jobs" in slurm.stdout
    assert read_csv(tmp_path / "slurm" / "sweep_metrics.csv") == read_csv(tmp_path / "basic" / "sweep_metrics.csv")
    assert len(list((tmp_path / "slurm" / ".submitit").glob("*"))) > 0  # the jobs went through sbatch


@pytest.mark.slow
def test_a_job_that_dies_on_slurm_surfaces_its_error(cluster, tmp_path):
    # The second array task's batch script exits before Python starts: no result, state FAILED.
    die = 'hydra.launcher.setup=["export OMP_NUM_THREADS=1","[ \\"$SLURM_ARRAY_TASK_ID\\" != 1 ] || exit 3"]'
    proc = run(
        *SWEEP,
        "hydra/launcher=slurm",
        "hydra.launcher.partition=debug",
        "hydra.launcher.mem_gb=1",
        die,
        f"hydra.sweep.dir={tmp_path / 'dies'}",
        *TINY,
        env=cluster,
    )
    assert proc.returncode != 0
    assert "FAILED" in proc.stderr or "failed" in proc.stderr, proc.stderr[-3000:]


@pytest.mark.slow
def test_a_bad_point_on_slurm_fails_alone(cluster, tmp_path):
    proc = run(
        "-m",
        "error.sigma2=-1,4",
        "hydra/launcher=slurm",
        "hydra.launcher.partition=debug",
        "hydra.launcher.mem_gb=1",
        f"hydra.sweep.dir={tmp_path / 'bad'}",
        *TINY,
        env=cluster,
    )
    assert proc.returncode == 1
    assert "1 of 2 jobs failed" in proc.stderr and "error.sigma2: expected non-negative" in proc.stderr
    assert len(read_csv(tmp_path / "bad" / "sweep_metrics.csv")) == 3


@pytest.mark.slow  # the fast tier keeps a cheaper check of the same path
def test_a_users_own_set_up_runs_on_slurm(cluster, tmp_path):
    """The CLI guide's cart-pole (a module in the user's folder, not in the package) as a Slurm array:
    the workers import it too, and the sweep equals the basic launcher's."""
    from test_user_problem import guide_files

    for name, text in guide_files().items():
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / name).write_text(text)
    sweep = ["--config-dir", "conf", "-m", "experiment=cartpole", "setup.pole_mass=0.1,0.2", "sweep.trials=20"]
    quiet = ["progress=false", "tensorboard=false", "figures=false", "bounds=false"]
    env = dict(cluster, PYTHONPATH=os.pathsep.join(filter(None, (str(tmp_path), cluster.get("PYTHONPATH")))))
    outs = {}
    for launcher in ("basic", "slurm"):
        extra = ["hydra/launcher=slurm", "hydra.launcher.partition=debug", "hydra.launcher.mem_gb=1"]
        args = [*sweep, f"hydra.sweep.dir={tmp_path / launcher}", *quiet, *(extra if launcher == "slurm" else [])]
        proc = run_cli(*args, env=env, cwd=tmp_path)
        assert proc.returncode == 0, proc.stderr[-3000:]
        outs[launcher] = read_csv(tmp_path / launcher / "sweep_metrics.csv")
    assert len(outs["slurm"]) == 2 * 4 * 2 and outs["slurm"] == outs["basic"]
