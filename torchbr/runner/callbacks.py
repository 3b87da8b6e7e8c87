"""Hydra callback of the runner: output folders checked up front, and each multirun's own jobs
gathered into ``sweep_metrics.csv`` and a figure, with the failed ones named.

Each job of a multirun appends its folder to a manifest file whose path the callback hands the
jobs through the environment (``TORCHBR_SWEEP_MANIFEST``), so the aggregate reads exactly the
jobs this multirun launched, wherever they wrote (a sweep over two experiments writes two folders),
and nothing an earlier sweep left there.
"""

from __future__ import annotations

import os
import sys
import tempfile
import time
from pathlib import Path

from hydra.experimental.callback import Callback

from torchbr.files import atomic_write_csv, read_csv
from torchbr.runner.app import ERROR, MANIFEST_ENV
from torchbr.runner.errors import fail
from torchbr.runner.sweep import write_summary

SWEEP_METRICS = "sweep_metrics.csv"


def _writable(folder: Path, key: str) -> None:
    """Create ``folder`` (if needed) and write a file in it, or end with one line naming ``key``."""
    try:
        folder.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=folder):
            pass
    except OSError as exc:
        fail(f"{key}: cannot write the output folder {folder} ({exc.strerror or exc})")


def _folder(name: str, root: Path) -> Path:
    return Path(name) if Path(name).is_absolute() else root / name


def gather(jobs: list[Path], root: Path) -> tuple[list[dict], dict[str, str]]:
    """(rows of each finished job's ``metrics.csv``, each with its job folder; {folder: error} of the failed)."""
    rows, failed = [], {}
    for job in jobs:
        name = str(job.relative_to(root)) if job.is_relative_to(root) else str(job)
        if (job / ERROR).exists():
            failed[name] = (job / ERROR).read_text().strip()
        elif (job / "metrics.csv").exists():
            rows.extend(dict(job=name, **row) for row in read_csv(job / "metrics.csv"))
        else:
            failed[name] = "no metrics.csv (the job did not finish)"
    return rows, failed


class AggregateMetrics(Callback):
    """Checks the output folder before a run; at the end of a multirun writes ``sweep_metrics.csv``,
    ``sweep_summary.json`` (the global β* of every configuration), ``sweep_cost.png`` and the sweep's
    TensorBoard run at the sweep root from this multirun's jobs, and exits non-zero if any failed."""

    def on_run_start(self, config, **kwargs) -> None:
        _writable(Path(config.hydra.run.dir), "hydra.run.dir")

    def on_multirun_start(self, config, **kwargs) -> None:
        sweep_dir = Path(config.hydra.sweep.dir)
        _writable(sweep_dir, "hydra.sweep.dir")
        manifest = sweep_dir / f".jobs-{time.time_ns()}-{os.getpid()}.txt"
        manifest.touch()
        os.environ[MANIFEST_ENV] = str(manifest.resolve())

    def on_multirun_end(self, config, **kwargs) -> None:
        sweep_dir = Path(config.hydra.sweep.dir).resolve()
        manifest = Path(os.environ.pop(MANIFEST_ENV, sweep_dir / ".none"))
        jobs = sorted({Path(line) for line in manifest.read_text().split()}) if manifest.exists() else []
        manifest.unlink(missing_ok=True)
        rows, failed = gather(jobs, sweep_dir)
        if rows:
            atomic_write_csv(sweep_dir / SWEEP_METRICS, rows)
            finished = {r["job"]: _folder(r["job"], sweep_dir) for r in rows}
            stars = write_summary(sweep_dir, rows, finished)
            print(f"torchbr: {len(rows)} rows from {len(finished)} jobs in {sweep_dir / SWEEP_METRICS}")
            for label, info in stars.items():
                if info["chunks"] > 1:
                    joined = ", ".join(f"σ²={s}: β*={b:.6g}" for s, b in info["beta_star"].items())
                    print(f"torchbr: {label}: global β* over {info['chunks']} chunks: {joined}")
        for name, message in failed.items():
            print(f"torchbr: job {name} failed: {message}", file=sys.stderr)
        if failed:
            print(f"torchbr: {len(failed)} of {len(jobs)} jobs failed", file=sys.stderr)
            sys.exit(1)
