"""Hydra callback: gather every job's metrics into ``sweep_metrics.csv`` and a figure."""

from __future__ import annotations

import math
from pathlib import Path

from hydra.experimental.callback import Callback

from torchbr.runner.files import atomic_write_csv, read_csv

SWEEP_METRICS = "sweep_metrics.csv"


def gather(sweep_dir: Path) -> list[dict]:
    """Rows of every ``metrics.csv`` below ``sweep_dir``, each with its job folder."""
    rows = []
    for path in sorted(Path(sweep_dir).rglob("metrics.csv")):
        job = str(path.parent.relative_to(sweep_dir))
        rows.extend(dict(job=job, **row) for row in read_csv(path))
    return rows


def plot_sweep(rows: list[dict], path: Path) -> Path:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4), dpi=110)
    keys = sorted({(r["job"], r["sigma2"]) for r in rows})
    for job, s in keys:
        pts = [r for r in rows if r["job"] == job and r["sigma2"] == s and math.isfinite(float(r["beta"]))
               and float(r["beta"]) > 0]
        pts.sort(key=lambda r: float(r["beta"]))
        if pts:
            ax.semilogx([float(r["beta"]) for r in pts], [float(r["cost_online"]) for r in pts], marker=".",
                        label=f"{job or '.'}, σ²={s}")
        inf = [r for r in rows if r["job"] == job and r["sigma2"] == s and math.isinf(float(r["beta"]))]
        for r in inf:
            ax.axhline(float(r["cost_online"]), ls="--", lw=0.8)
    ax.set_xlabel("β")
    ax.set_ylabel("online cost")
    ax.set_title("sweep: online cost per job (dashed: β = ∞)", fontsize=10)
    if len(keys) <= 12:
        ax.legend(fontsize=6)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


class AggregateMetrics(Callback):
    """At the end of a multirun, write ``sweep_metrics.csv`` and ``sweep_cost.png`` at the sweep root."""

    def on_multirun_end(self, config, **kwargs) -> None:
        sweep_dir = Path(config.hydra.sweep.dir)
        rows = gather(sweep_dir)
        if not rows:
            print(f"torchbr: no finished jobs under {sweep_dir}")
            return
        atomic_write_csv(sweep_dir / SWEEP_METRICS, rows)
        plot_sweep(rows, sweep_dir / "sweep_cost.png")
        print(f"torchbr: {len(rows)} rows from {len({r['job'] for r in rows})} jobs in {sweep_dir / SWEEP_METRICS}")
