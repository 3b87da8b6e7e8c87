"""Runner tasks other than quadrotor control, each provided by its experiment module.

A module of :mod:`torchbr.experiments` provides the task named after it when it defines
``RunnerSettings`` (a dataclass: the task's ``params.*`` schema) and ``runner_task(params, out_dir)``,
which computes and returns rows, a summary, TensorBoard series, a figure and a text. This module
finds those tasks and writes their results the way the control task does: ``config.yaml``,
``summary.json``, a TensorBoard run, and ``metrics.csv`` last. Adding an experiment is one module
and one preset in ``conf/experiment/`` (``task: NAME`` and ``defaults: [/params: NAME]``).
"""

from __future__ import annotations

import functools
import importlib
import pkgutil
from pathlib import Path
from types import ModuleType

import torch
from omegaconf import OmegaConf

import torchbr.experiments
from torchbr.files import atomic_write_csv, atomic_write_text, json_text


@functools.cache
def tasks() -> dict[str, ModuleType]:
    """The experiment modules that provide a runner task, by name."""
    found = {}
    for info in pkgutil.iter_modules(torchbr.experiments.__path__):
        module = importlib.import_module(f"torchbr.experiments.{info.name}")
        if hasattr(module, "runner_task") and hasattr(module, "RunnerSettings"):
            found[info.name] = module
    return found


def run_task(cfg, out_dir: Path) -> list[dict]:
    """Run the experiment task ``cfg.task`` on ``cfg.params`` into ``out_dir``; returns its ``metrics.csv`` rows."""
    module = tasks()[cfg.task]
    out_dir.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out_dir / "config.yaml", OmegaConf.to_yaml(cfg, resolve=True))
    result = module.runner_task(cfg.params, out_dir)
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
