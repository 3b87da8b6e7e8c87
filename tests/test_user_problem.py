"""A user's own problem through the command line, in a folder outside the package: the CLI guide's
cart-pole (module, factory, experiment, commands, run as written), a controller and an error model
of the user's own from a user config directory, misspelled keys named in one line before any work,
the result files of a control job, and an edited user module rerun rather than skipped."""

import json
import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from hydra.core.hydra_config import HydraConfig

from torchbr.files import read_csv
from torchbr.runner import run as br_run

pytestmark = [pytest.mark.integration, pytest.mark.xdist_group("test_user_problem")]  # one module fixture

GUIDE = Path(__file__).resolve().parents[1] / "docs" / "cli.md"
TORCHBR = Path(sys.executable).with_name("torchbr")


def guide_files() -> dict[str, str]:
    """The CLI guide's files: a block right under a bold `path` line."""
    found = re.findall(r"\*\*`([^`]+)`\*\*\s*\n```(?:python|yaml)\n(.*?)```", GUIDE.read_text(), re.S)
    return dict(found)


def guide_commands() -> list[list[str]]:
    section = GUIDE.read_text().split("## Your own problem from the command line", 1)[1].split("\n## ", 1)[0]
    block = re.search(r"```bash\n(.*?)```", section, re.S).group(1)
    return [shlex.split(line.split("#", 1)[0]) for line in block.splitlines() if line.strip()]


def run(cwd: Path, *args, env=None):
    full = dict(os.environ, HYDRA_FULL_ERROR="0", **(env or {}))
    return subprocess.run([str(TORCHBR), *args], capture_output=True, text=True, timeout=600, cwd=cwd, env=full)


@pytest.fixture(scope="module")
def user_folder(tmp_path_factory):
    folder = tmp_path_factory.mktemp("user")
    files = guide_files()
    assert set(files) >= {"cartpole.py", "conf/experiment/cartpole.yaml"}
    for name, text in files.items():
        (folder / name).parent.mkdir(parents=True, exist_ok=True)
        (folder / name).write_text(text)
    return folder


def one_line(proc) -> str:
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert proc.returncode == 2 and len(lines) == 1, (proc.returncode, proc.stderr[-2000:])
    return lines[0]


def test_the_guides_cart_pole_runs_as_written(user_folder):
    commands = guide_commands()
    assert len(commands) == 2 and all(c[0] == "torchbr" for c in commands)
    for command in commands:
        proc = run(user_folder, *command[1:], "progress=false")
        assert proc.returncode == 0, proc.stderr[-3000:]
    jobs = sorted(p for p in (user_folder / "outputs").iterdir())
    assert [j.name for j in jobs] == ["cartpole", "cartpole-controller=lqbr,setup.pole_mass=0.2"]  # siblings
    sampled, exact = (read_csv(j / "metrics.csv") for j in jobs)
    for name in ("metrics.csv", "summary.json", "results.pt", "job.json", "config.yaml", "cost_vs_beta.png"):
        assert (jobs[0] / name).exists(), name
    assert list(jobs[0].glob("σ²=0.5 · β*=*/events.out.tfevents.*"))  # a TensorBoard run per σ²
    needed = {"cost_online", "cost_offline", "delta_j", "delta_j_se", "cost_online_ucb95", "delta_j_ucb95", "kl"}
    assert needed <= set(sampled[0]) and {r["bound_method"] for r in sampled} == {"estimated"}
    assert {r["setup"] for r in sampled} == {"cartpole"} and {r["controller"] for r in sampled} == {
        "importance_sampling"
    }
    assert len(sampled) == 4 * 2 and "cost_online_exact" not in sampled[0]
    assert "cost_online_exact" in exact[0] and {r["bound_method"] for r in exact} == {"closed form"}
    star = json.loads((jobs[1] / "summary.json").read_text())
    assert set(star["beta_star"]) == {"0", "0.5"} and star["plant"] == "linear_problem"
    assert "setup=pole_mass: 0.2" not in (jobs[1] / "config.yaml").read_text()
    assert "pole_mass: 0.2" in (jobs[1] / "config.yaml").read_text()
    again = run(user_folder, *commands[0][1:], "progress=false")
    assert again.returncode == 0 and "skipping" in again.stdout


def test_a_jobs_hash_covers_the_source_of_the_users_module(user_folder, monkeypatch):
    """What the job record hashes besides the config: the user's module, by path (not the package's)."""
    from omegaconf import OmegaConf

    from torchbr.runner import targets

    monkeypatch.syspath_prepend(str(user_folder))
    cfg = OmegaConf.create({"setup": {"_target_": "cartpole.make_setup"}, "controller": {"_target_": "torchbr.LQBR"}})
    before = targets.sources(cfg)
    assert list(before) == [str((user_folder / "cartpole.py").resolve())]
    module = user_folder / "cartpole.py"
    text = module.read_text()
    module.write_text(text + "\n# an edit\n")
    try:
        assert targets.sources(cfg) != before
    finally:
        module.write_text(text)


@pytest.mark.slow  # the fast tier checks the hash itself (above)
def test_an_edited_user_module_reruns_its_job(user_folder):
    """An edited module is not a finished job: the rerun says which file changed."""
    command = guide_commands()[0]
    assert run(user_folder, *command[1:], "progress=false").returncode == 0
    module = user_folder / "cartpole.py"
    text = module.read_text()
    module.write_text(text + "\n# an edit\n")
    try:
        edited = run(user_folder, *command[1:], "progress=false")
    finally:
        module.write_text(text)
    assert edited.returncode == 0 and "rerunning" in edited.stdout and "edited: cartpole.py" in edited.stdout


MINE = '''
import torch


class Damped(torch.nn.Module):
    """A user's controller: u = −gain·β/(1+β)·θ-feedback plus the prior's mean (follows Policy)."""

    def __init__(self, problem, prior, beta, gain: float = 5.0):
        super().__init__()
        self.register_buffer("beta", beta)
        self.register_buffer("mean", prior.mean)
        self.gain = gain

    @property
    def batch_shape(self):
        return self.beta.shape

    def forward(self, x_hat, t, generator=None):
        weight = torch.where(torch.isinf(self.beta), 1.0, self.beta / (1 + self.beta))
        return self.mean[t] + self.gain * weight[..., None] * x_hat[..., 1:2]


def biased(sigma2, scale, bias: float = 0.0):
    """A user's error model: Gaussian error with a constant bias on every coordinate."""
    import torchbr as br

    class Biased(br.GaussianError):
        def perturb(self, x, noise):
            return super().perturb(x, noise) + bias

    return Biased(sigma2, scale)
'''


def test_a_controller_and_an_error_model_of_the_users_own(user_folder, monkeypatch):
    (user_folder / "mine.py").write_text(MINE)
    (user_folder / "conf" / "controller").mkdir(exist_ok=True)
    (user_folder / "conf" / "controller" / "damped.yaml").write_text("_target_: mine.Damped\ngain: 3.0\n")
    (user_folder / "conf" / "error").mkdir(exist_ok=True)
    (user_folder / "conf" / "error" / "biased.yaml").write_text("_target_: mine.biased\nbias: 0.05\n")
    quiet = ["progress=false", "sweep.trials=20", "figures=false", "tensorboard=false"]
    base = ["--config-dir", "conf", "experiment=cartpole", *quiet]
    proc = run(user_folder, *base, "controller=damped", "error=biased", "hydra.run.dir=outputs/damped")
    assert proc.returncode == 0, proc.stderr[-3000:]
    rows = read_csv(user_folder / "outputs" / "damped" / "metrics.csv")
    assert {r["controller"] for r in rows} == {"damped"} and len(rows) == 4 * 2
    assert all(float(r["delta_j"]) == 0 for r in rows if float(r["sigma2"]) == 0)  # offline: the model at σ² = 0
    results = torch.load(user_folder / "outputs" / "damped" / "results.pt")
    assert results["total_cost_online"].shape == (4, 2, 20)
    message = one_line(run(user_folder, *base, "controller=damped", "controller.gian=2"))
    assert message == "torchbr: error: controller.gian: unknown argument of mine.Damped (it takes gain)"
    # The rest in this process (torchbr.runner.run, the same job and checks; each CLI start costs seconds).
    monkeypatch.chdir(user_folder)
    here = lambda *args, out_dir=None: br_run("cartpole", *quiet, *args, out_dir=out_dir, config_dir="conf")  # noqa: E731
    here("controller=damped", out_dir="outputs/plain")
    assert not HydraConfig.initialized()  # the job's Hydra config went with it: code after it sees none
    unbiased = read_csv(user_folder / "outputs" / "plain" / "metrics.csv")
    assert all(float(a["cost_offline"]) != float(b["cost_offline"]) for a, b in zip(rows, unbiased))  # the bias
    (user_folder / "conf" / "controller" / "typo.yaml").write_text("_target_: mine.Damped\ngian: 3.0\n")
    with pytest.raises(ValueError, match=r"^controller.gian: unknown argument of mine.Damped \(it takes gain\)$"):
        here("controller=typo")
    with pytest.raises(
        ValueError, match=r"^setup.pole_mas: unknown argument of cartpole.make_setup \(it takes horizon, pole_mass\)$"
    ):
        here("setup.pole_mas=0.2")
    with pytest.raises(ValueError, match=r"^setup._target_: cartpole has no 'make_setupp'$"):
        here("setup._target_=cartpole.make_setupp")
    assert not (user_folder / "outputs" / "cartpole-sweep.trials=20,setup.pole_mas=0.2" / "metrics.csv").exists()
