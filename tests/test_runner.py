"""The Hydra runner: compose, CLI runs, result files, TensorBoard read-back, launchers, reruns, errors."""

import json
import math

import pytest
import torch
from hydra import compose, initialize_config_dir
from hydra.errors import ConfigCompositionException
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator
from tensorboard.plugins.hparams import plugin_data_pb2
from torchbr_cli import run_cli, run_here

import torchbr as br
from torchbr.files import atomic_write_text, read_csv
from torchbr.runner.app import cli_overrides, config_dir
from torchbr.runner.config import register

pytestmark = [pytest.mark.integration, pytest.mark.xdist_group("test_runner")]  # one module fixture

TINY = [
    "sweep.trials=40",
    "sweep.beta=[10.0,100.0]",
    "sweep.beta_logspace=null",
    "sweep.sigma2=[0.0,1.0]",
    "bound_trials=64",
    "progress=false",
]


def test_compose_presets_and_schema_errors():
    register()
    with initialize_config_dir(config_dir=str(config_dir()), version_base="1.3"):
        cfg = compose(config_name="config")
        assert cfg.name == "paper_linear" and cfg.controller._target_ == "torchbr.LQBR"
        assert cfg.setup._target_.endswith("quadrotor_setup") and cfg.setup.floor == 1e-11
        assert cfg.sweep.beta_logspace.num == 50
        quad = compose(config_name="config", overrides=["experiment=paper_quadrotor"])
        assert quad.setup._target_.endswith("paper_setups.paper_quadrotor")
        assert quad.controller.iterations == 2000 and quad.sweep.include_zero
        assert list(quad.error.scale) == pytest.approx([0.0625, 0.0625, 0.01, 0.0625, 0.0625, 0.01])
        with pytest.raises(ConfigCompositionException):
            compose(config_name="config", overrides=["sweep.bogus=1"])
        with pytest.raises(ConfigCompositionException):
            compose(config_name="config", overrides=["sweep.trials=many"])
        with pytest.raises(ConfigCompositionException):
            compose(config_name="config", overrides=["setup=mars_rover"])
        arm = compose(config_name="config", overrides=["experiment=planar_arm", "sweep.trials=3"])
        assert arm.setup._target_.endswith("arm_setup") and arm.controller._target_ == "torchbr.ImportanceSampling"
        slit = compose(config_name="config", overrides=cli_overrides(["experiment=double_slit", "task.successes=7"]))
        assert slit.task.successes == 7 and slit.controller is None


def test_every_preset_names_targets_whose_signatures_take_its_keys():
    """Each experiment's set-up, controller, error model and task are checked against their
    targets' signatures as a job does before any work; a misspelled or mistyped key is named."""
    from torchbr.runner import targets
    from torchbr.runner.errors import ConfigError

    register()
    presets = sorted(p.stem for p in (config_dir() / "experiment").glob("*.yaml"))
    assert {"paper_linear", "paper_quadrotor", "kalman_linear", "planar_arm", "double_slit"} <= set(presets)
    with initialize_config_dir(config_dir=str(config_dir()), version_base="1.3"):
        for name in presets:
            cfg = compose(config_name="config", overrides=[f"experiment={name}"])
            groups = ("task",) if cfg.task is not None else ("setup", "controller", "error")
            for group in groups:
                fn, kwargs = targets.arguments(cfg[group], group, dict.fromkeys(targets.RUNNER_ARGUMENTS[group]))
                assert callable(fn) and isinstance(kwargs, dict), (name, group)
        for override, message in (
            ("setup.horizn=3", "setup.horizn: unknown argument of torchbr.experiments.paper_setups.quadrotor_setup"),
            ("setup.horizon=abc", "setup.horizon: expected an integer, got 'abc'"),
            ("controller.lr=0.1", "controller.lr: unknown argument of torchbr.LQBR"),
        ):
            cfg = compose(config_name="config", overrides=cli_overrides([override]))
            group = override.split(".")[0]
            with pytest.raises(ConfigError, match=message):
                targets.arguments(cfg[group], group, {})


@pytest.fixture(scope="module")
def linear_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("run") / "job"
    proc = run_cli(f"hydra.run.dir={out}", *TINY)
    assert proc.returncode == 0, proc.stderr
    return out, proc


def test_cli_writes_every_result_file(linear_run):
    out, proc = linear_run
    for name in ("metrics.csv", "results.pt", "config.yaml", "summary.json", "cost_vs_beta.png", "trajectories.png"):
        assert (out / name).exists(), name
    assert "beta*" in proc.stdout and "tensorboard --logdir" in proc.stdout
    rows = read_csv(out / "metrics.csv")
    assert len(rows) == 3 * 2  # β ∈ {10, 100, inf} × σ² ∈ {0, 1}
    needed = {
        "controller",
        "beta",
        "sigma2",
        "cost_offline",
        "cost_online",
        "cost_online_se",
        "delta_j",
        "n_trials",
        "cost_online_exact",
        "log10_bound",
        "gamma",
        "kl",
        "kl_se",
        "cost_online_ucb95",
        "delta_j_ucb95",
        "bound_method",
    }
    assert needed <= set(rows[0]) and {r["bound_method"] for r in rows} == {"closed form"}
    results = torch.load(out / "results.pt")
    assert results["cost_online"].shape == (3, 2)


def test_metrics_equal_expected_cost_called_directly(linear_run, paper):
    out, _ = linear_run
    rows = read_csv(out / "metrics.csv")
    beta = torch.tensor([10.0, 100.0, math.inf], dtype=torch.float64)[:, None]
    error = br.GaussianError(torch.tensor([0.0, 1.0], dtype=torch.float64), paper.error_scale)
    exact = br.expected_cost(paper.problem, br.LQBR(paper.problem, paper.prior, beta), paper.x0, error)
    for row in rows:
        i = [10.0, 100.0, math.inf].index(float(row["beta"]))
        j = [0.0, 1.0].index(float(row["sigma2"]))
        assert float(row["cost_online_exact"]) == pytest.approx(float(exact[i, j]), rel=1e-12)
        assert abs(float(row["cost_online"]) - float(exact[i, j])) < 5 * float(row["cost_online_se"]) + 1e-9


def test_tensorboard_scalars_and_hparams_read_back(linear_run):
    from torchbr.runner.tensorboard_log import card_tag, hparams_root

    out, _ = linear_run
    rows = read_csv(out / "metrics.csv")
    summary = json.loads((out / "summary.json").read_text())
    run = out / f"σ²=1 · β*={float(summary['beta_star']['1']):.3g}"
    ea = EventAccumulator(str(run))
    ea.Reload()
    online = [float(r["cost_online"]) for r in rows if r["sigma2"] == "1.0" and math.isfinite(float(r["beta"]))]
    points = ea.Scalars(card_tag("cost_online", 100))
    assert [e.step for e in points] == [100, 200] and [e.value for e in points] == pytest.approx(online, rel=1e-6)
    reference = EventAccumulator(str(out / "σ²=1 · β=∞"))
    reference.Reload()
    lqr = [float(r["cost_online"]) for r in rows if r["sigma2"] == "1.0" and r["beta"] == "inf"][0]
    assert [e.value for e in reference.Scalars(card_tag("cost_online", 100))] == pytest.approx([lqr, lqr], rel=1e-6)
    point = hparams_root(out) / "β=100.0 · σ²=1"
    hp = EventAccumulator(str(point))
    hp.Reload()
    content = hp.PluginTagToContent("hparams")
    parsed = [plugin_data_pb2.HParamsPluginData.FromString(c) for c in content.values()]
    start = [p.session_start_info for p in parsed if p.HasField("session_start_info")][0]
    assert not any(p.HasField("experiment") for p in parsed)  # TensorBoard then lists the union of metrics
    assert start.hparams["beta"].number_value == 100.0 and start.hparams["sigma2"].number_value == 1.0
    assert start.hparams["controller"].string_value == "lqbr" and start.hparams["beta_label"].string_value == "100"
    assert start.hparams["setup.dynamics"].string_value == "linearized"
    row = [r for r in rows if float(r["beta"]) == 100.0 and float(r["sigma2"]) == 1.0][0]
    for metric in ("cost_online", "delta_j", "log10_bound", "kl", "delta_j_ucb95"):
        assert hp.Scalars(metric)[0].value == pytest.approx(float(row[metric]), rel=1e-6)
    images = EventAccumulator(str(out / "σ²=0 · β*=∞"))
    images.Reload()
    assert "5 figures/cost_vs_beta" in images.Tags()["images"]


def test_a_job_sliced_to_a_small_memory_budget_gives_the_same_metrics(linear_run, tmp_path):
    out, _ = linear_run
    sliced = tmp_path / "sliced"
    run_here(f"hydra.run.dir={sliced}", *TINY, "sweep.memory_budget=16KiB")
    for whole, part in zip(read_csv(out / "metrics.csv"), read_csv(sliced / "metrics.csv")):
        for key in ("cost_online", "cost_offline", "cost_online_exact"):
            assert float(part[key]) == pytest.approx(float(whole[key]), rel=1e-12), key


def test_rerun_skips_finished_and_force_reruns(linear_run):
    out, _ = linear_run
    stamp = (out / "metrics.csv").stat().st_mtime_ns
    assert run_here(f"hydra.run.dir={out}", *TINY).skipped
    assert (out / "metrics.csv").stat().st_mtime_ns == stamp
    assert not run_here(f"hydra.run.dir={out}", *TINY, "force=true").skipped
    assert (out / "metrics.csv").stat().st_mtime_ns != stamp


@pytest.mark.parametrize("launcher", ["joblib", pytest.param("submitit_local", marks=pytest.mark.slow)])
def test_multirun_with_launchers_aggregates_and_resumes(tmp_path, launcher):
    sweep = tmp_path / "sweep"
    args = [
        "-m",
        "controller=lqr,lqbr",
        "error.sigma2=0,4",
        f"hydra/launcher={launcher}",
        f"hydra.sweep.dir={sweep}",
        "tensorboard=false",
        "figures=false",
        *TINY,
    ]
    proc = run_cli(*args)
    assert proc.returncode == 0, proc.stderr[-2000:]
    jobs = sorted(p.parent for p in sweep.rglob("metrics.csv"))
    assert len(jobs) == 4
    rows = read_csv(sweep / "sweep_metrics.csv")
    assert len(rows) == 2 * 1 + 2 * 3 and {r["controller"] for r in rows} == {"lqr", "lqbr"}
    assert (sweep / "sweep_cost.png").exists()
    if launcher == "joblib":
        # An interrupted sweep: one job never finished. The rerun redoes only that one.
        (jobs[0] / "metrics.csv").unlink()
        again = run_cli(*args)
        assert again.returncode == 0
        assert again.stdout.count("skipping") == 3
        assert (jobs[0] / "metrics.csv").exists()


def test_sampling_controller_preset_runs(tmp_path):
    out = tmp_path / "quad"
    run_here(
        "experiment=paper_quadrotor_quick",
        f"hydra.run.dir={out}",
        "sweep.trials=20",
        "controller.iterations=3",
        "controller.backend=native",
        "progress=false",
    )
    rows = read_csv(out / "metrics.csv")
    assert {float(r["beta"]) for r in rows} == {0.0, 1e3, 1e6, math.inf} and "cost_online_exact" not in rows[0]
    # Every row carries the certificate; every finite β > 0 row the estimated theorem terms.
    for r in rows:
        assert float(r["cost_online_ucb95"]) >= float(r["cost_online"]) and r["bound_method"] == "estimated"
        assert float(r["delta_j_ucb95"]) >= float(r["delta_j"])
        if 0 < float(r["beta"]) < math.inf:
            assert all(math.isfinite(float(r[k])) for k in ("log10_bound", "gamma", "kl", "kl_ess")), r
            assert r["vacuous"] in ("0.0", "1.0") and float(r["kl_se"]) >= 0  # ∞ where the KL estimate saturates
    from torchbr.runner.tensorboard_log import card_tag

    summary = json.loads((out / "summary.json").read_text())
    for s, key in ((4, "kl"), (4, "log10_bound"), (4, "delta_j_ucb95"), (0, "cost_online_ucb95")):
        star = float(summary["beta_star"][str(s)])
        ea = EventAccumulator(str(out / f"σ²={s} · β*={'∞' if math.isinf(star) else f'{star:.3g}'}"))
        ea.Reload()
        assert len(ea.Scalars(card_tag(key, 100))) == 2, key  # the finite β > 0: 1e3 and 1e6


def test_kalman_and_ekf_estimators_run_through_the_runner(tmp_path):
    """error=kalman on the linear system: Monte Carlo agrees with the exact cost on the filter's
    estimate within 4 s.e., β* = ∞ (LQG); error=ekf filters the nonlinear quadrotor for a sampler."""
    out = tmp_path / "kalman"
    run_here(
        "experiment=kalman_linear",
        f"hydra.run.dir={out}",
        "sweep.trials=400",
        "sweep.beta_logspace.num=3",
        "sweep.sigma2=[0.01,4.0]",
        "progress=false",
        "tensorboard=false",
        "figures=false",
    )
    rows = read_csv(out / "metrics.csv")
    assert len(rows) == 8 and all(r["bound_method"] == "closed form" for r in rows)
    for r in rows:
        z = (float(r["cost_online"]) - float(r["cost_online_exact"])) / float(r["cost_online_se"])
        assert abs(z) < 4, r
    assert json.loads((out / "summary.json").read_text())["beta_star"] == {"0.01": "inf", "4": "inf"}
    out = tmp_path / "ekf"
    run_here(
        "experiment=paper_quadrotor_quick",
        "error=ekf",
        "controller=importance_sampling",
        "controller.num_samples=64",
        "sweep.trials=8",
        "sweep.sigma2=[1.0]",
        f"hydra.run.dir={out}",
        "progress=false",
        "tensorboard=false",
        "figures=false",
    )
    rows = read_csv(out / "metrics.csv")
    assert rows and all(math.isfinite(float(r["cost_online"])) for r in rows)


@pytest.mark.parametrize(
    "override, message",
    [
        ("sweep.beta=[-1.0]", "sweep.beta: expected non-negative"),
        ("setup.x0_mean=[1.0,2.0]", "setup.x0_mean: expected 6 values"),
        ("setup.x0_std=[0.1,0.1,-1.0,0.0,0.0,0.0]", "setup.x0_std: expected non-negative"),
        ("sweep.memory_budget=lots", "sweep.memory_budget: expected"),
        ("controller=importance_sampling controller.backend=fast", "controller.backend: expected one of"),
        ("sweep.trials=0", "sweep.trials: expected a positive"),
        ("error.sigma2=-1", "error.sigma2: expected non-negative"),
        ("setup.floor=-1", "setup.floor: expected non-negative"),
        ("+sweep.tirals=20", "sweep.tirals: unknown config key"),
        ("error=kalman", "error.sigma2: a filter needs positive measurement noise"),
        ("error=kalman setup=quadrotor controller=importance_sampling", "error.extended: the Kalman filter needs"),
        ("error=ekf error.measured=[0,9]", "error.measured: expected distinct state coordinates"),
        ("setup.dynamics=wobbly", "setup.dynamics: expected one of linearized, nonlinear"),
    ],
)
def test_bad_configs_are_config_errors_naming_the_key(tmp_path, override, message):
    """In-process: compose the config as the CLI does, then the checks and the job raise."""
    from torchbr.runner.app import check
    from torchbr.runner.job import run_job

    register()
    with initialize_config_dir(config_dir=str(config_dir()), version_base="1.3"):
        overrides = cli_overrides([*TINY, "tensorboard=false", "figures=false", *override.split()])
        cfg = compose(config_name="config", overrides=overrides)
    with pytest.raises(ValueError, match=message):  # ConfigError is a ValueError; the CLI prints either
        check(cfg)
        run_job(cfg, tmp_path / "bad")
    assert not (tmp_path / "bad" / "metrics.csv").exists()


def test_a_bad_config_ends_the_cli_with_one_error_line(tmp_path):
    proc = run_cli(f"hydra.run.dir={tmp_path / 'bad'}", *TINY, "setup=planar_arm")
    assert proc.returncode == 2
    assert [line for line in proc.stderr.splitlines() if line.strip()] == [
        "torchbr: error: controller=lqbr: torchbr.LQBR needs a linear-quadratic problem; set-up paper_linear is "
        "PlanarArm with ArmReachCost and gives no linear_problem (use a sampling controller: "
        "controller=importance_sampling or controller=svmpc)"
    ]


def test_atomic_write_replaces_without_leftovers(tmp_path):
    target = tmp_path / "a.txt"
    atomic_write_text(target, "one")
    atomic_write_text(target, "two")
    assert target.read_text() == "two" and [p.name for p in tmp_path.iterdir()] == ["a.txt"]


def test_slurm_launcher_config_composes():
    register()
    with initialize_config_dir(config_dir=str(config_dir()), version_base="1.3"):
        cfg = compose(
            config_name="config",
            overrides=["hydra/launcher=slurm", "hydra.launcher.partition=gpu"],
            return_hydra_config=True,
        )
    assert cfg.hydra.launcher._target_.endswith("SlurmLauncher")
    assert cfg.hydra.launcher.partition == "gpu" and cfg.hydra.launcher.cpus_per_task == 1


def test_the_double_slit_preset(tmp_path):
    out = tmp_path / "slit"
    proc = run_cli(
        "experiment=double_slit_closed_loop",
        f"hydra.run.dir={out}",
        "task.successes=3",
        "task.betas=[0.0,8.0]",
        "task.sigma2=[0.0,0.001]",
        "task.trials=2",
        "task.samples=32",
        "task.compile=false",
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    rows = read_csv(out / "metrics.csv")
    assert list(rows[0])[:7] == ["beta", "p_wide_slit", "p_wide_slit_se", "cost_mean", "ess", "n_success", "n_rollouts"]
    assert [float(r["beta"]) for r in rows] == [0.0, 8.0] and rows[0]["n_success"] == "3"
    assert len(read_csv(out / "closed_loop.csv")) == 4
    assert json.loads((out / "summary.json").read_text())["goal_rule"] == "endpoint"
    assert "goal_rule: endpoint" not in (out / "config.yaml").read_text() and "goal rule endpoint" in proc.stdout
    ea = EventAccumulator(str(out))
    ea.Reload()
    assert [e.value for e in ea.Scalars("double_slit/p_wide_slit")] == pytest.approx(
        [float(r["p_wide_slit"]) for r in rows], rel=1e-6
    )
