"""TensorBoard as a user meets it: a job of the default preset and a replay job written to one
``outputs/`` folder, a TensorBoard server over it, read through its HTTP API (runs, tags, the
HParams experiment over the separate ``hparams/`` root) and looked at in headless Chromium (the
default view renders the cost card with every σ² and its references, not an empty state); and the
sweep-level summary of a chunked multirun (its global β* is the unchunked job's)."""

import json
import math
import urllib.parse
from pathlib import Path

import pytest
import torch
from torchbr_cli import run_cli

from torchbr.files import read_csv
from torchbr.runner import tensorboard_view as view

pytestmark = [pytest.mark.integration, pytest.mark.xdist_group("test_tensorboard")]  # one module fixture

SMALL = [
    "sweep.trials=60",
    "sweep.beta_logspace={start:1.0,stop:2.7,num:8}",
    "bound_trials=64",
    "progress=false",
]
CARD = "1 cost · step = 100·log10 β/online"


def cli(cwd: Path, *args):
    return run_cli(*args, cwd=cwd)


@pytest.fixture(scope="module")
def logdirs(tmp_path_factory):
    """A default-preset job and a replay job in one outputs/ folder (the README's layout)."""
    root = tmp_path_factory.mktemp("tb")
    errors = 0.1 * torch.randn(12, 6, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    torch.save(errors, root / "errors.pt")
    for extra in ([], ["error=replay", f"error.file={root / 'errors.pt'}"]):
        proc = cli(root, *SMALL, *extra)
        assert proc.returncode == 0, proc.stderr[-3000:]
    assert "then open http://localhost:6006/?smoothing=0" in proc.stdout
    return root


def test_the_api_shows_few_runs_sigma2_overlaid_and_every_metric_in_hparams(logdirs):
    with view.serve(logdirs / "outputs") as base:
        runs = view.get(base, "/data/runs")
        jobs = {r.split("/")[0] for r in runs}
        assert len(jobs) == 2 and len(runs) == 2 * (2 * 4 + 1)  # σ² runs, their β = ∞ references, offline
        tags = view.get(base, "/data/plugin/scalars/tags")
        default = next(j for j in jobs if "replay" not in j)
        sigma_runs = [r for r in runs if r.startswith(default) and "β*=" in r]
        assert len(sigma_runs) == 4 and all(CARD in tags[r] for r in sigma_runs)  # one card, σ² overlaid
        references = [r for r in runs if r.startswith(default) and "β=∞" in r] + [f"{default}/offline"]
        assert all(CARD in tags[r] for r in references)  # the references in the same card
        summary = json.loads((logdirs / "outputs" / default / "summary.json").read_text())
        for s, b in summary["beta_star"].items():  # β* (the runner's rule) in the σ² runs' names
            star = "∞" if math.isinf(float(b)) else f"{float(b):.3g}"
            assert f"{default}/σ²={s} · β*={star}" in runs
        query = urllib.parse.urlencode({"run": sigma_runs[1], "tag": CARD})
        points = view.get(base, f"/data/plugin/scalars/scalars?{query}")
        steps = [p[1] for p in points]
        grid = [float(r["beta"]) for r in read_csv(logdirs / "outputs" / default / "metrics.csv")]
        finite = sorted({b for b in grid if 0 < b < math.inf})
        assert steps == [round(100 * math.log10(b)) for b in finite]  # the step axis is 100·log10 β
        for card in ("2 ΔJ · step = 100·log10 β/ΔJ, 95% upper bound", "3 bound · step = 100·log10 β/log10 bound"):
            assert card in tags[sigma_runs[1]], card
    assert not (logdirs / "outputs" / "hparams").exists()
    with view.serve(logdirs / "hparams") as base:
        experiment = view.hparams_experiment(base)
        metrics = {m["name"]["tag"] for m in experiment["metricInfos"]}
        assert {"cost_online", "delta_j_ucb95", "log10_bound", "gamma", "kl", "cost_online_exact"} <= metrics
        infos = {h["name"]: h for h in experiment["hparamInfos"]}
        assert "inf" in infos["beta_label"]["domainDiscrete"]
        assert infos["beta"]["domainInterval"]["maxValue"] < 1e3  # β = ∞ is a label, not a number
        assert infos["log10_beta"]["domainInterval"]["maxValue"] < 3
        assert {"controller", "setup", "sigma2", "setup.floor", "error._target_"} <= set(infos)
        assert not any(k.startswith(("tensorboard", "figures", "progress", "force", "hydra")) for k in infos)
        sessions = view.get(base, "/data/runs")
        assert len(sessions) == 2 * 9 * 4  # one per (β, σ²) of each job, none of them a run of outputs/


@pytest.mark.skipif(view.chromium() is None, reason="no Chromium here (Debian's chromium package; .ci/run installs it)")
def test_the_default_view_renders_the_cost_card_in_a_real_browser(logdirs, tmp_path):
    with view.serve(logdirs / "outputs") as base:
        dom = view.rendered_dom(base + "/")  # the page a user opens first, no query, no click
        assert CARD in dom and "1 cost · step = 100·log10 β" in dom
        assert dom.count("mat-mdc-checkbox-checked") >= 18  # every run selected
        svg = view.rendered_dom(view.view_url(base, svg=True))
        card = svg[svg.index(f'{CARD}">') :]
        card = card[: card.index("1 cost · step = 100·log10 β/online,")]
        lines = [p for p in card.split("<path ")[1:] if p.startswith('d="M') and p.count("L") >= 6]
        assert len(lines) >= 18, len(lines)  # every σ² curve and reference of both jobs drawn
        shots = [view.screenshot(base + "/", tmp_path / "default.png")]
        shots.append(view.screenshot(view.view_url(base, svg=True), tmp_path / "readme_view.png"))
    assert all(s.stat().st_size > 20_000 for s in shots)
    with view.serve(logdirs / "hparams") as base:
        dom = view.rendered_dom(base + "/#hparams")  # its table lives in shadow DOM: the API test reads it
        assert "tf-hparams-dashboard" in dom
        assert view.screenshot(base + "/#hparams", tmp_path / "hparams.png").stat().st_size > 20_000


@pytest.mark.slow  # the fast tier keeps a cheaper check of the same path
def test_a_chunked_sweep_reports_the_global_beta_star_of_its_whole_grid(tmp_path):
    from torchbr.beta_star import monte_carlo_beta_star

    grid = ["sweep.trials=60", "sweep.beta_logspace={start:1.0,stop:3.0,num:6}", "bounds=false", "progress=false"]
    chunked = cli(tmp_path, "-m", "sweep.chunks=3", "sweep.chunk=0,1,2", "hydra.sweep.dir=sweep", *grid)
    assert chunked.returncode == 0, chunked.stderr[-3000:]
    whole = cli(tmp_path, "hydra.run.dir=whole", *grid)
    assert whole.returncode == 0, whole.stderr[-3000:]
    summary = json.loads((tmp_path / "sweep" / "sweep_summary.json").read_text())
    (info,) = summary["global_beta_star"].values()
    assert info["chunks"] == 3 and info["betas"] == 7 and "global β* over 3 chunks" in chunked.stdout
    # The chunks share their random numbers, so joined along β they are the unchunked job's trials,
    # and the global β* is what the runner's rule gives on those.
    one = torch.load(tmp_path / "whole" / "results.pt")
    want = monte_carlo_beta_star(one["beta"], one["total_cost_online"]).beta.tolist()
    assert [float(b) for b in info["beta_star"].values()] == want
    parts = [torch.load(p) for p in sorted((tmp_path / "sweep").glob("*/results.pt"))]
    joined = torch.cat([p["total_cost_online"] for p in parts])[torch.argsort(torch.cat([p["beta"] for p in parts]))]
    torch.testing.assert_close(joined, one["total_cost_online"], rtol=1e-12, atol=1e-12)
    labels = set(summary["labels"].values())
    assert labels == {"this sweep"}  # the chunks are one configuration: no key tells them apart
    assert (tmp_path / "sweep" / "sweep_cost.png").exists() and list((tmp_path / "sweep" / "sweep").rglob("events*"))
