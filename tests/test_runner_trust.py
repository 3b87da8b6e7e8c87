"""The runner's bookkeeping through the real CLI: results match their config, sweeps gather only
themselves, bad points fail alone, exact columns in float64, clean TensorBoard runs, paired ΔJ,
an installed wheel that runs."""

import math
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator
from tensorboard.plugins.hparams import plugin_data_pb2
from torchbr_cli import run_cli, run_here

from torchbr.files import read_csv
from torchbr.runner.app import config_dir

pytestmark = pytest.mark.integration

ROOT = Path(__file__).resolve().parents[1]
TINY = [
    "sweep.trials=30",
    "sweep.beta=[10.0,100.0]",
    "sweep.beta_logspace=null",
    "sweep.sigma2=[0.0,1.0]",
    "bound_trials=64",
    "progress=false",
]
QUIET = ["tensorboard=false", "figures=false"]


cli = run_cli


@pytest.mark.slow  # the fast tier keeps a cheaper check of the same path
def test_a_changed_yaml_reruns_the_job_and_the_same_config_skips(tmp_path):
    conf = tmp_path / "conf"
    shutil.copytree(config_dir(), conf)
    out = tmp_path / "job"
    args = [
        f"hydra.run.dir={out}",
        "sweep.beta=[10.0]",
        "sweep.beta_logspace=null",
        "sweep.sigma2=[1.0]",
        "progress=false",
        *QUIET,
        "bounds=false",
    ]
    env = {"TORCHBR_CONFIG_DIR": str(conf)}
    yaml = conf / "sweep" / "paper_linear.yaml"
    yaml.write_text(yaml.read_text().replace("trials: 1000", "trials: 50"))
    assert cli(*args, env=env).returncode == 0
    yaml.write_text(yaml.read_text().replace("trials: 50", "trials: 70"))
    again = cli(*args, env=env)
    assert again.returncode == 0 and "rerunning" in again.stdout and "changed: sweep.trials)" in again.stdout
    assert {r["n_trials"] for r in read_csv(out / "metrics.csv")} == {"70"}
    same = cli(*args, env=env)
    assert same.returncode == 0 and "skipping" in same.stdout
    forced = cli(*args, "force=true", env=env)
    assert "rerunning" in forced.stdout and "force=true" in forced.stdout


def test_keys_the_schema_lacks_are_errors_even_with_plus(tmp_path):
    proc = cli(f"hydra.run.dir={tmp_path / 'job'}", *TINY, "+sweep.tirals=20")
    assert proc.returncode == 2 and "sweep.tirals: unknown config key" in proc.stderr
    assert not (tmp_path / "job" / "metrics.csv").exists()


@pytest.mark.slow  # the fast tier keeps a cheaper check of the same path
def test_a_sweep_gathers_only_its_own_jobs_across_experiments(tmp_path):
    sweep = tmp_path / "sweep"
    first = cli("-m", "controller=lqr,lqbr", f"hydra.sweep.dir={sweep}", *TINY, *QUIET)
    assert first.returncode == 0, first.stderr[-2000:]
    assert len(read_csv(sweep / "sweep_metrics.csv")) == 2 + 6
    second = cli("-m", "controller=lqr", "error.sigma2=0,4", f"hydra.sweep.dir={sweep}", *TINY, *QUIET)
    assert second.returncode == 0, second.stderr[-2000:]
    rows = read_csv(sweep / "sweep_metrics.csv")
    jobs = {r["job"] for r in rows}
    assert len(jobs) == 2 and all("controller=lqr,error.sigma2=" in j for j in jobs)
    assert "2 rows from 2 jobs" in second.stdout
    both = cli(
        "-m",
        "experiment=paper_linear,paper_quadrotor_quick",
        f"hydra.sweep.dir={tmp_path / 'two'}",
        *TINY,
        *QUIET,
        "sweep.trials=3",
        "bounds=false",
    )
    assert both.returncode == 0, both.stderr[-2000:]
    rows = read_csv(tmp_path / "two" / "sweep_metrics.csv")
    jobs = {r["job"] for r in rows}
    found = {j.split("-", 1)[0] for j in jobs}  # each job's folder starts with its experiment, once
    assert len(jobs) == 2 and found == {"paper_linear", "paper_quadrotor_quick"}
    assert not any("experiment=" in j for j in jobs)
    assert {r["controller"] for r in rows} == {"lqbr", "svmpc"}


@pytest.mark.parametrize("launcher", [pytest.param("basic", marks=pytest.mark.slow), "joblib"])
def test_one_bad_point_fails_alone_and_the_sweep_says_which(tmp_path, launcher):
    sweep = tmp_path / "sweep"
    proc = cli("-m", "error.sigma2=-1,0,4", f"hydra/launcher={launcher}", f"hydra.sweep.dir={sweep}", *TINY, *QUIET)
    assert proc.returncode == 1
    assert "failed: error.sigma2: expected non-negative" in proc.stderr and "error.sigma2=-1," in proc.stderr
    assert "1 of 3 jobs failed" in proc.stderr
    rows = read_csv(sweep / "sweep_metrics.csv")
    assert len({r["job"] for r in rows}) == 2 and not any("error.sigma2=-1," in r["job"] for r in rows)
    assert len(list(sweep.glob("*error.sigma2=-1,*/error.txt"))) == 1


def test_exact_columns_are_float64_in_a_float32_job(tmp_path):
    rows = {}
    for dtype in ("float32", "float64"):
        out = tmp_path / dtype
        run_here(f"hydra.run.dir={out}", *TINY, *QUIET, f"dtype={dtype}", "bounds=false")
        rows[dtype] = read_csv(out / "metrics.csv")
    for a, b in zip(rows["float32"], rows["float64"]):
        assert float(a["cost_online_exact"]) == pytest.approx(float(b["cost_online_exact"]), rel=1e-12)
    summary = (tmp_path / "float32" / "summary.json").read_text()
    assert '"0": "inf"' in summary  # β* at σ² = 0 is LQR, as in float64 (strict JSON: a string)


def test_delta_j_is_paired_and_exactly_zero_without_error(tmp_path):
    for preset, extra in (("paper_linear", TINY), ("paper_quadrotor_quick", ["sweep.trials=3", "progress=false"])):
        out = tmp_path / preset
        run_here(f"hydra.run.dir={out}", f"experiment={preset}", *extra, *QUIET, "bounds=false")
        rows = read_csv(out / "metrics.csv")
        zero = [r for r in rows if float(r["sigma2"]) == 0]
        assert zero and all(float(r["delta_j"]) == 0 and float(r["delta_j_se"]) == 0 for r in zero)
        # With error, ΔJ varies except at β = 0, where the policy ignores the estimate: exactly 0 there too.
        noisy = [r for r in rows if float(r["sigma2"]) > 0]
        assert all((float(r["delta_j_se"]) > 0) == (float(r["beta"]) > 0) for r in noisy)


def _sessions(folder: Path):
    ea = EventAccumulator(str(folder))
    ea.Reload()
    content = ea.PluginTagToContent("hparams")
    data = [plugin_data_pb2.HParamsPluginData.FromString(c) for c in content.values()]
    return [d.session_start_info for d in data if d.HasField("session_start_info")], ea


def test_tensorboard_is_clean_after_a_forced_rerun_and_keeps_beta_infinity(tmp_path):
    from torchbr.runner.tensorboard_log import card_tag, hparams_root

    out = tmp_path / "job"
    for extra in ([], ["force=true"]):
        assert not run_here(f"hydra.run.dir={out}", *TINY, *extra).skipped
    runs = sorted(p.name for p in out.iterdir() if p.is_dir() and list(p.glob("events.out.tfevents.*")))
    assert runs == ["offline", "σ²=0 · β*=∞", "σ²=0 · β=∞", "σ²=1 · β*=189", "σ²=1 · β=∞"]  # exact β* 188.5
    assert all(len(list((out / r).glob("events.out.tfevents.*"))) == 1 for r in runs)  # the rerun replaced them
    ea = EventAccumulator(str(out / "σ²=1 · β*=189"))
    ea.Reload()
    assert len(ea.Scalars(card_tag("cost_online", 100))) == 2  # two finite β, once each
    points = sorted(hparams_root(out).iterdir())
    assert len(points) == 3 * 2 and all(len(list(p.glob("events.out.tfevents.*"))) == 1 for p in points)
    starts, hp = _sessions(hparams_root(out) / "β=inf · σ²=1")
    start = starts[0]
    assert start.hparams["beta_label"].string_value == "inf"
    assert "beta" not in start.hparams and "log10_beta" not in start.hparams  # no number stands for ∞
    assert start.hparams["controller"].string_value == "lqbr"
    assert not any(k.startswith(("params", "tensorboard", "figures", "hydra")) for k in start.hparams)
    assert len(start.hparams) < 40
    assert "log10_bound" not in hp.Tags()["scalars"]  # the infinite bound at β = ∞: left out, not 1e30
    assert math.isfinite(hp.Scalars("cost_online")[0].value)
    starts, _ = _sessions(hparams_root(out) / "β=10.0 · σ²=1")
    assert starts[0].hparams["log10_beta"].number_value == pytest.approx(1.0)


def test_figures_sort_beta_and_show_beta_zero(tmp_path):
    import torch

    out = tmp_path / "job"
    run_here(
        f"hydra.run.dir={out}",
        "sweep.beta=[0.0,300.0,3.0]",
        "sweep.beta_logspace={start:1.0,stop:2.0,num:3}",
        "sweep.sigma2=[0.0,1.0]",
        "sweep.trials=20",
        "progress=false",
        "tensorboard=false",
        "bounds=false",
    )
    results = torch.load(out / "results.pt")
    from torchbr.plots import runner_figures

    figs = runner_figures("t", results)
    titles = [a.get_title() for a in figs["cost_vs_beta"].axes]
    assert titles[0].startswith("β = 0") and titles[-1].startswith("β = ∞")
    xs = figs["cost_vs_beta"].axes[1].lines[0].get_xdata()
    assert list(xs) == sorted(xs) and 0.0 not in list(xs)
    panels = figs["trajectories"].axes  # one panel per σ², the legend on the last one
    assert [a.get_title() for a in panels] == ["σ² = 0", "σ² = 1"]
    labels = [t.get_text() for t in panels[-1].get_legend().get_texts()]
    assert labels[-2:] == ["start", "goal (x_ref)"] and all(label.startswith("β = ") for label in labels[:-2])


def test_an_installed_wheel_runs_from_any_folder(tmp_path):
    wheels = tmp_path / "wheels"
    leftover = not (ROOT / "build").exists()  # setuptools builds in the source tree: clean up after it
    build = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", "-w", str(wheels), str(ROOT)],
        capture_output=True,
        text=True,
        timeout=600,
    )
    if leftover:
        shutil.rmtree(ROOT / "build", ignore_errors=True)
    assert build.returncode == 0, build.stderr
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True, timeout=300)
    # The dependencies come from this environment's site-packages, the package itself only from the wheel.
    import sysconfig

    site = next((venv / "lib").glob("python*/site-packages"))
    (site / "deps.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    wheel = next(wheels.glob("torchbr-*.whl"))
    install = subprocess.run(
        [str(venv / "bin" / "python"), "-m", "pip", "install", "--no-deps", "-q", str(wheel)],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert install.returncode == 0, install.stderr
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    where = subprocess.run(
        [str(venv / "bin" / "python"), "-c", "import torchbr; print(torchbr.__file__)"],
        capture_output=True,
        text=True,
        cwd=elsewhere,
    )
    assert str(site) in where.stdout, where.stdout + where.stderr
    env = {k: v for k, v in os.environ.items() if k != "TORCHBR_CONFIG_DIR"}
    proc = subprocess.run(
        [str(venv / "bin" / "torchbr"), "experiment=paper_linear", *TINY, *QUIET, "bounds=false"],
        capture_output=True,
        text=True,
        timeout=600,
        cwd=elsewhere,
        env=env,
    )
    assert proc.returncode == 0, proc.stderr
    found = list((elsewhere / "outputs").rglob("metrics.csv"))
    assert len(found) == 1 and found[0].parent.name.startswith("paper_linear-") and len(read_csv(found[0])) == 3 * 2


def test_metrics_rows_hold_only_per_point_metrics_even_with_fewer_trials_than_sigma2(tmp_path):
    out = tmp_path / "job"
    run_here(
        f"hydra.run.dir={out}",
        "sweep.trials=2",
        "sweep.beta=[10.0]",
        "sweep.beta_logspace=null",
        "sweep.sigma2=[0.0,1.0,4.0,9.0]",
        "progress=false",
        *QUIET,
        "bounds=false",
    )
    rows = read_csv(out / "metrics.csv")
    assert len(rows) == 2 * 4 and not any(k.startswith("total_cost") for k in rows[0])
    import torch

    results = torch.load(out / "results.pt")
    assert results["total_cost_online"].shape == (2, 4, 2) and results["total_cost_offline"].shape == (2, 2)
