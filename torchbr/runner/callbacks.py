"""Hydra callback: gather every job's metrics into ``sweep_metrics.csv`` and a figure."""

from __future__ import annotations

from pathlib import Path

from hydra.experimental.callback import Callback

from torchbr.plots import sweep_costs
from torchbr.files import atomic_write_csv, read_csv

SWEEP_METRICS = "sweep_metrics.csv"


def gather(sweep_dir: Path) -> list[dict]:
    """Rows of every ``metrics.csv`` below ``sweep_dir``, each with its job folder."""
    rows = []
    for path in sorted(Path(sweep_dir).rglob("metrics.csv")):
        job = str(path.parent.relative_to(sweep_dir))
        rows.extend(dict(job=job, **row) for row in read_csv(path))
    return rows


class AggregateMetrics(Callback):
    """At the end of a multirun, write ``sweep_metrics.csv`` and ``sweep_cost.png`` at the sweep root."""

    def on_multirun_end(self, config, **kwargs) -> None:
        sweep_dir = Path(config.hydra.sweep.dir)
        rows = gather(sweep_dir)
        if not rows:
            print(f"torchbr: no finished jobs under {sweep_dir}")
            return
        atomic_write_csv(sweep_dir / SWEEP_METRICS, rows)
        sweep_costs(rows, sweep_dir / "sweep_cost.png")
        print(f"torchbr: {len(rows)} rows from {len({r['job'] for r in rows})} jobs in {sweep_dir / SWEEP_METRICS}")
