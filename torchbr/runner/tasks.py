"""Experiments with outputs of their own (the double slit), run as a job's ``task``.

A preset's ``task`` node names a function (``_target_``) whose keyword arguments are the task's
settings and which takes the job's folder as ``out_dir``; it returns rows, a summary, TensorBoard
series, a figure and a text. This module writes them the way the control task writes its own:
``config.yaml``, ``summary.json``, a TensorBoard run, and ``metrics.csv`` last. Adding such an
experiment is its function and one preset with ``task: {_target_: module.function, …}``.
"""

from __future__ import annotations

from pathlib import Path

from omegaconf import OmegaConf

from torchbr.files import atomic_write_csv, atomic_write_text, json_text
from torchbr.runner import targets


def run_task(cfg, out_dir: Path) -> list[dict]:
    """Run the job's ``task`` into ``out_dir``; returns its ``metrics.csv`` rows."""
    out_dir.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out_dir / "config.yaml", OmegaConf.to_yaml(cfg, resolve=True))
    result = targets.build(cfg.task, "task", {"out_dir": out_dir})
    atomic_write_text(out_dir / "summary.json", json_text(result["summary"]))
    if cfg.tensorboard:
        from torchbr.runner.tensorboard_log import log_series

        log_series(out_dir, result["series"], result["figure"])
    atomic_write_csv(out_dir / "metrics.csv", result["rows"])
    print(result["text"])
    print(f"torchbr: results in {out_dir}")
    return result["rows"]
