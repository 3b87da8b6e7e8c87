"""Runner tasks other than quadrotor control: the double slit and the planar arm.

Each writes ``metrics.csv`` (last, atomically), ``summary.json``, a figure and a TensorBoard run
into the job's folder, like the control task.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import torch

from torchbr.files import atomic_write_csv, atomic_write_text
from torchbr.runner.build import ConfigError


def _scalars(out_dir: Path, enabled: bool, series: dict[str, list[float]], figure: Path | None = None) -> None:
    if not enabled:
        return
    from torch.utils.tensorboard import SummaryWriter

    with SummaryWriter(log_dir=str(out_dir)) as writer:
        for tag, values in series.items():
            for step, value in enumerate(values):
                writer.add_scalar(tag, value, step)
        if figure is not None:
            import matplotlib

            matplotlib.use("Agg")
            import matplotlib.pyplot as plt

            image = plt.imread(figure)
            writer.add_image(f"figures/{figure.stem}", torch.as_tensor(image[..., :3]).permute(2, 0, 1), 0)


def double_slit_job(cfg, out_dir: Path) -> list[dict]:
    from torchbr.experiments import double_slit as ds

    c = cfg.double_slit
    if c.successes < 1:
        raise ConfigError(f"double_slit.successes: expected a positive integer, got {c.successes}")
    if any(b < 0 or b != b for b in c.betas):
        raise ConfigError(f"double_slit.betas: expected non-negative values, got {list(c.betas)}")
    if c.goal_rule not in ds.GOAL_RULES:
        raise ConfigError(f"double_slit.goal_rule: expected one of {', '.join(ds.GOAL_RULES)}, got {c.goal_rule!r}")
    setup = ds.double_slit(goal_rule=c.goal_rule)
    gen = torch.Generator().manual_seed(c.seed)
    roll = ds.prior_rollouts(setup, c.successes, gen, compile=c.compile)
    table = ds.route_statistics(roll, torch.tensor(list(c.betas)))
    rows = ds.route_rows(roll, table)
    out_dir.mkdir(parents=True, exist_ok=True)
    figure = ds.double_slit_figure(roll, (float(c.betas[0]), float(c.betas[-1])), out_dir / "figure1.png", gen)
    summary = {"rollouts_per_s": roll.n_rollouts / roll.seconds, "seconds": roll.seconds}
    series = {
        "double_slit/p_wide_slit": [r["p_wide_slit"] for r in rows],
        "double_slit/ess": [r["ess"] for r in rows],
        "double_slit/beta": list(c.betas),
    }
    if c.closed_loop:
        loop = ds.closed_loop(
            ds.double_slit(compile=c.compile, goal_rule=c.goal_rule),
            torch.tensor(list(c.betas)),
            torch.tensor(list(c.sigma2)),
            c.trials,
            c.samples,
            c.seed,
        )
        atomic_write_csv(out_dir / "closed_loop.csv", loop.rows())
        for j, s in enumerate(c.sigma2):
            series[f"closed_loop/success/sigma2={s:g}"] = loop.success[:, j].tolist()
            series[f"closed_loop/wide/sigma2={s:g}"] = loop.wide[:, j].tolist()
        print(ds.format_closed_loop(loop))
    atomic_write_text(out_dir / "summary.json", json.dumps(summary, indent=2) + "\n")
    _scalars(out_dir, cfg.tensorboard, series, figure)
    atomic_write_csv(out_dir / "metrics.csv", rows)
    print(
        f"torchbr: {len(roll.cost)} successes of {roll.n_rollouts:,} roll-outs "
        f"({summary['rollouts_per_s']:,.0f}/s); results in {out_dir}"
    )
    return rows


def planar_arm_job(cfg, out_dir: Path) -> list[dict]:
    from torchbr.experiments import planar_arm as pa

    c = cfg.arm
    if any(b < 0 or b != b for b in c.betas):
        raise ConfigError(f"arm.betas: expected non-negative values, got {list(c.betas)}")
    setup = pa.planar_arm()
    table = pa.study(
        setup,
        torch.tensor(list(c.betas)),
        torch.tensor(list(c.sigma2)),
        c.trials,
        c.controller,
        c.particles,
        c.iterations,
        c.samples,
        c.seed,
    )
    rows = table.rows(c.controller)
    out_dir.mkdir(parents=True, exist_ok=True)
    figure = pa.arm_figure(table, setup.problem.dynamics, out_dir / "arm.png")
    series = {}
    for j, s in enumerate(c.sigma2):
        finite = [i for i, b in enumerate(c.betas) if math.isfinite(b)]
        series[f"arm/success/sigma2={s:g}"] = [float(table.success[i, j]) for i in finite]
        series[f"arm/collision/sigma2={s:g}"] = [float(table.collision[i, j]) for i in finite]
    atomic_write_text(out_dir / "summary.json", json.dumps({"seconds": table.seconds}, indent=2) + "\n")
    _scalars(out_dir, cfg.tensorboard, series, figure)
    atomic_write_csv(out_dir / "metrics.csv", rows)
    print(pa.format_table(table))
    print(f"torchbr: results in {out_dir}")
    return rows


TASKS = {"double_slit": double_slit_job, "planar_arm": planar_arm_job}
