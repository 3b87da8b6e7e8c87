"""The tuning job (``sweep.tune=true``): :func:`torchbr.tune_beta` for the job's set-up, controller
and error model, within ``sweep.tune_budget`` closed loops, and its files: ``tuning.json`` (β* per
σ² with its cost, the paired gains over β = ∞ and β = 0 and their 95% intervals, the closed loops
used), ``metrics.csv`` (every evaluated point), ``tuning.png`` and a TensorBoard run."""

from __future__ import annotations

import math
from pathlib import Path

import torch
from omegaconf import OmegaConf

from torchbr.files import atomic_write_csv, atomic_write_text, json_text
from torchbr.runner import build, targets
from torchbr.runner.errors import ConfigError
from torchbr.tune import tune_beta

TUNING = "tuning.json"


def tune_job(cfg, out_dir: Path, controller_option: str, dtype: torch.dtype, device) -> list[dict]:
    """Search β* for the job of ``cfg`` and write its files into ``out_dir``.

    Args:
        cfg: the job's config (``sweep.tune_budget``, ``sweep.seed``, ``sweep.sigma2``, ``sweep.steps``).
        out_dir: the job's folder.
        controller_option: the controller's option name, for the summary.
        dtype: the job's dtype.
        device: the job's device.

    Returns:
        The ``metrics.csv`` rows: one per evaluated (round, β, σ²).

    Raises:
        ConfigError: a budget the search cannot work with, named as ``sweep.tune_budget``.
    """
    job = build.parts(cfg, dtype, device, controller_option)
    st = job.setup

    def controller(beta: torch.Tensor):
        provided = {"problem": job.plant, "prior": job.prior, "beta": beta, "x0": st.x0, "setup": st}
        return targets.build(cfg.controller, "controller", provided)

    generator = torch.Generator(device=device).manual_seed(cfg.sweep.seed)
    try:
        found = tune_beta(
            job.plant,
            controller,
            st.x0,
            job.error,
            budget=int(cfg.sweep.tune_budget),
            generator=generator,
            steps=build.steps(cfg),
            process_noise=job.process_noise,
        )
    except ValueError as exc:
        if str(exc).startswith("budget:"):
            raise ConfigError(f"sweep.tune_budget: {str(exc).removeprefix('budget: ')}") from exc
        raise
    sigma2 = job.sigma2.tolist()
    rows = [
        {"controller": controller_option, "setup": job.name, "sigma2": sigma2[h["sigma2_index"]], **_point(h)}
        for h in found.history
    ]
    summary = _summary(found, sigma2, controller_option, job.name)
    out_dir.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out_dir / "config.yaml", OmegaConf.to_yaml(cfg, resolve=True))
    atomic_write_text(out_dir / TUNING, json_text(summary))
    if cfg.figures or cfg.tensorboard:
        _figure_and_run(cfg, out_dir, found, sigma2, f"{cfg.name}: tuning {controller_option} on {job.name}")
    atomic_write_csv(out_dir / "metrics.csv", rows)
    for s, b in zip(sigma2, found.beta.tolist()):
        print(f"torchbr: sigma2={s:g}: tuned beta*={b:.4g}")
    print(f"torchbr: {found.closed_loops} closed loops; results in {out_dir} (tuning.json, tuning.png)")
    return rows


def _point(h: dict) -> dict:
    keys = ("round", "final", "beta", "cost", "se", "trials")
    return {k: (int(h[k]) if k == "final" else h[k]) for k in keys}


def _summary(found, sigma2: list[float], controller: str, setup: str) -> dict:
    def per_level(interval) -> dict:
        return {
            f"{s:g}": {"mean": m, "se": e, "low": lo, "high": hi}
            for s, m, e, lo, hi in zip(
                sigma2,
                interval.mean.tolist(),
                interval.se.tolist(),
                interval.low.tolist(),
                interval.high.tolist(),
            )
        }

    return {
        "controller": controller,
        "setup": setup,
        "beta_star": {f"{s:g}": b for s, b in zip(sigma2, found.beta.tolist())},
        "candidate": {f"{s:g}": b for s, b in zip(sigma2, found.candidate.tolist())},
        "cost": per_level(found.cost),
        "gain_vs_inf": per_level(found.gain_vs_inf),
        "gain_vs_zero": None if found.gain_vs_zero is None else per_level(found.gain_vs_zero),
        "closed_loops": found.closed_loops,
        "method": "tune_beta: adaptive batched search in log10 β with common random numbers, then fresh draws "
        "of the best β beside β = ∞ and β = 0; β* by the one-sided 95% paired tie rule",
    }


def _figure_and_run(cfg, out_dir: Path, found, sigma2: list[float], title: str) -> None:
    from torchbr.plots import save_figure, tuning_figure

    figure = save_figure(tuning_figure(title, found, sigma2), out_dir / "tuning.png")
    if cfg.tensorboard:
        from torchbr.runner.tensorboard_log import log_series

        series = {}
        for j, s in enumerate(sigma2):
            points = [h for h in found.history if h["sigma2_index"] == j and 0 < h["beta"] < math.inf]
            series[f"tune σ²={s:g}/log10 β evaluated"] = [math.log10(h["beta"]) for h in points]
            series[f"tune σ²={s:g}/cost"] = [h["cost"] for h in points]
        log_series(out_dir, series, figure)
