"""Every error of the command line in one line with exit status 2, through the real CLI: Hydra's
override and composition errors, an unwritable run folder, a corrupted or foreign job.json (which
force=true reruns), and Ctrl-C, which says what finished and that a rerun resumes."""

import os
import signal
import subprocess
import sys
import time

import pytest
from torchbr_cli import run_cli

from torchbr.files import read_csv

pytestmark = pytest.mark.integration

FAST = [
    "sweep.trials=20",
    "sweep.beta=[10.0]",
    "sweep.beta_logspace=null",
    "sweep.sigma2=[1.0]",
    "bounds=false",
    "tensorboard=false",
    "figures=false",
    "progress=false",
]


cli = run_cli


def one_line(proc) -> str:
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert proc.returncode == 2 and len(lines) == 1, (proc.returncode, proc.stderr)
    assert lines[0].startswith("torchbr: error: ")
    return lines[0].removeprefix("torchbr: error: ")


@pytest.mark.parametrize(
    "override, expected",
    [
        ("sweep.trails=20", "sweep.trails: unknown config key (SweepConfig has no 'trails'"),
        ("sweep.trials=abc", "sweep.trials: expected an integer, got 'abc'"),
        ("+sweep.tirals=3", "sweep.tirals: unknown config key"),
        ("sweep.trials=[1", "sweep.trials=[1: cannot parse this override"),
        ("experiment=paper_lineer", "experiment=paper_lineer: no such option of experiment; expected one of"),
    ],
)
def test_hydra_errors_end_in_one_line_naming_the_key(tmp_path, override, expected):
    message = one_line(cli(f"hydra.run.dir={tmp_path / 'job'}", override, cwd=tmp_path))
    assert message.startswith(expected), message
    assert not (tmp_path / "job" / "metrics.csv").exists()


def test_an_unknown_group_option_lists_the_real_options_only(tmp_path):
    message = one_line(cli("controller=lqbrr", cwd=tmp_path))
    assert message == (
        "controller=lqbrr: no such option of controller; expected one of importance_sampling, lqbr, lqr, mpc, svmpc"
    )


def test_an_unwritable_run_folder_is_one_line(tmp_path):
    blocker = tmp_path / "a_file"
    blocker.write_text("not a folder")
    for folder in (blocker / "job", "/proc/torchbr_job"):  # under a file; on a read-only file system
        message = one_line(cli(f"hydra.run.dir={folder}", *FAST, cwd=tmp_path))
        assert message.startswith(f"hydra.run.dir: cannot write the output folder {folder}"), message


@pytest.mark.parametrize(
    "content",
    [
        "{not json",
        pytest.param("[1, 2]", marks=pytest.mark.slow),
        pytest.param('{"config": {}}', marks=pytest.mark.slow),
    ],
)
def test_a_corrupted_or_foreign_job_record_is_named_and_force_reruns_it(tmp_path, content):
    out = tmp_path / "job"
    out.mkdir()
    (out / "job.json").write_text(content)
    (out / "metrics.csv").write_text("a,b\n1,2\n")
    message = one_line(cli(f"hydra.run.dir={out}", *FAST, cwd=tmp_path))
    assert message == (
        f"{out / 'job.json'}: not a torchbr job record (corrupted, or written by another program); force=true "
        f"reruns the job and replaces it"
    )
    if content.startswith("{not"):  # one of them rerun by force, then skipped as finished
        forced = cli(f"hydra.run.dir={out}", *FAST, "force=true", cwd=tmp_path)
        assert forced.returncode == 0, forced.stderr
        assert f"rerunning {out} (its job.json is not a readable torchbr job record)" in forced.stdout
        assert "cost_online" in read_csv(out / "metrics.csv")[0]
        again = cli(f"hydra.run.dir={out}", *FAST, cwd=tmp_path)
        assert again.returncode == 0 and "skipping" in again.stdout


def test_ctrl_c_says_what_finished_and_a_rerun_resumes(tmp_path):
    sweep = tmp_path / "sweep"
    rest = [a for a in FAST if not a.startswith("sweep.trials")]
    # A quick job, then a long one (importance sampling of 5000 closed loops) to interrupt.
    jobs = ["controller=importance_sampling", "controller.num_samples=256", "sweep.trials=20,5000"]
    args = [sys.executable, "-m", "torchbr.runner.app", "-m", *jobs, f"hydra.sweep.dir={sweep}", *rest]
    env = dict(os.environ, HYDRA_FULL_ERROR="0")
    proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=tmp_path, env=env)
    deadline = time.time() + 300
    while time.time() < deadline and not list(sweep.glob("*/job.json")):
        time.sleep(0.2)
    proc.send_signal(signal.SIGINT)
    _, stderr = proc.communicate(timeout=120)
    lines = [line for line in stderr.splitlines() if line.strip()]
    assert proc.returncode == 130 and len(lines) == 1, stderr
    assert lines[0].startswith("torchbr: interrupted: 1 job finished and kept its results"), lines[0]
    assert lines[0].endswith("a rerun skips it and resumes")


@pytest.mark.parametrize("raised", [AttributeError("'NoneType' object has no attribute 'x'"), OSError("disk")])
def test_an_error_after_ctrl_c_is_the_interrupt_not_a_usage_error(monkeypatch, raised):
    # Ctrl-C while Hydra composes the next job of a sweep can surface as an unrelated error of its
    # own (a half-built config node); the command reports the interrupt, never "error: ...".
    from torchbr.runner import errors

    def compose():
        raise raised

    monkeypatch.setattr(errors, "SIGINTS", [signal.SIGINT])
    with pytest.raises(KeyboardInterrupt):
        errors.report(compose)
    if isinstance(raised, OSError):  # without Ctrl-C, the same error is a one-line usage error
        monkeypatch.setattr(errors, "SIGINTS", [])
        with pytest.raises(SystemExit, match="2"):
            errors.report(compose)
