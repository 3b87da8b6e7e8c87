"""Runner tasks other than quadrotor control, each provided by its experiment module.

``TASKS`` maps a task name to its config section and the experiment's ``runner_task(section,
out_dir)``, which computes and returns rows, a summary, TensorBoard series, a figure and a text.
This module writes them the way the control task does: ``config.yaml``, ``summary.json``, a
TensorBoard run, and ``metrics.csv`` last. Adding an experiment is one module with a
``runner_task`` and one entry here (with its config section and preset).
"""

from __future__ import annotations

from pathlib import Path

import torch
from omegaconf import OmegaConf

from torchbr.experiments import double_slit, planar_arm
from torchbr.files import atomic_write_csv, atomic_write_text, json_text

TASKS = {"double_slit": ("double_slit", double_slit.runner_task), "planar_arm": ("arm", planar_arm.runner_task)}


def run_task(cfg, out_dir: Path) -> list[dict]:
    """Run the experiment task ``cfg.task`` into ``out_dir``; returns its ``metrics.csv`` rows."""
    section, task = TASKS[cfg.task]
    out_dir.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out_dir / "config.yaml", OmegaConf.to_yaml(cfg, resolve=True))
    result = task(cfg[section], out_dir)
    atomic_write_text(out_dir / "summary.json", json_text(result["summary"]))
    if cfg.tensorboard:
        _scalars(out_dir, result["series"], result["figure"])
    atomic_write_csv(out_dir / "metrics.csv", result["rows"])
    print(result["text"])
    print(f"torchbr: results in {out_dir}")
    return result["rows"]


def _scalars(out_dir: Path, series: dict[str, list[float]], figure: Path) -> None:
    from torch.utils.tensorboard import SummaryWriter

    from torchbr.plots import pyplot

    with SummaryWriter(log_dir=str(out_dir)) as writer:
        for tag, values in series.items():
            for step, value in enumerate(values):
                writer.add_scalar(tag, value, step)
        image = pyplot().imread(figure)
        writer.add_image(f"figures/{figure.stem}", torch.as_tensor(image[..., :3]).permute(2, 0, 1), 0)
