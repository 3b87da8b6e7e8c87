"""TensorBoard runs and figures of a job (the only module of torchbr that imports TensorBoard)."""

from __future__ import annotations

import math
from pathlib import Path

from omegaconf import OmegaConf

from torchbr.plots import runner_figures

HPARAM_METRICS = ("cost_online", "delta_j", "log10_bound")


def flatten(cfg) -> dict:
    """The config as {"a.b": value} with primitive values (lists and None become strings)."""
    out = {}

    def walk(node, prefix):
        for key, value in node.items():
            name = f"{prefix}{key}"
            if isinstance(value, dict):
                walk(value, name + ".")
            elif isinstance(value, (bool, int, float, str)):
                out[name] = value
            else:
                out[name] = str(value)

    walk(OmegaConf.to_container(cfg, resolve=True), "")
    return out


def _point_name(i: int, j: int) -> str:
    return f"hparams/beta{i:03d}_sigma2{j:02d}"


def log_job(cfg, out_dir: Path, rows: list[dict], results: dict, summary: dict) -> None:
    """Scalars against β per σ², one HParams session per (β, σ²) point, and the figures."""
    beta, sigma2 = results["beta"].tolist(), results["sigma2"].tolist()
    title = f"{cfg.name}: {cfg.controller.name} on {cfg.system.name}"
    figures = runner_figures(title, results) if cfg.figures else {}
    for name, fig in figures.items():
        fig.savefig(out_dir / f"{name}.png")
    if not cfg.tensorboard:
        return
    from torch.utils.tensorboard import SummaryWriter

    flat = flatten(cfg)
    with SummaryWriter(log_dir=str(out_dir)) as writer:
        finite = [i for i, b in enumerate(beta) if math.isfinite(b)]
        for step, i in enumerate(finite):
            writer.add_scalar("sweep/beta", beta[i], step)
            writer.add_scalar("sweep/log10_beta", math.log10(beta[i]) if beta[i] > 0 else -math.inf, step)
            for j, s in enumerate(sigma2):
                row = rows[i * len(sigma2) + j]
                for key in ("cost_online", "cost_offline", "delta_j", "cost_online_exact", "log10_bound", "gamma"):
                    if key in row:
                        writer.add_scalar(f"{key}/sigma2={s:g}", row[key], step)
        for i, b in enumerate(beta):
            if math.isinf(b):
                for j, s in enumerate(sigma2):
                    writer.add_scalar(f"beta_inf/cost_online/sigma2={s:g}", rows[i * len(sigma2) + j]["cost_online"], 0)
        for j, s in enumerate(sigma2):
            writer.add_scalar(f"beta_star/sigma2={s:g}", summary["beta_star"][f"{s:g}"], 0)
        for name, fig in figures.items():
            writer.add_figure(f"figures/{name}", fig, 0, close=False)
        for i, b in enumerate(beta):
            for j, s in enumerate(sigma2):
                row = rows[i * len(sigma2) + j]
                hparams = dict(flat, controller=cfg.controller.name, beta=b, sigma2=s)
                metrics = {k: row[k] for k in HPARAM_METRICS if k in row}
                writer.add_hparams(hparams, metrics, run_name=_point_name(i, j))
    _close(figures)


def _close(figures):
    import matplotlib.pyplot as plt
    for fig in figures.values():
        plt.close(fig)
