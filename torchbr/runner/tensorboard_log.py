"""TensorBoard runs and figures of a job (the only module of torchbr that imports TensorBoard)."""

from __future__ import annotations

import math
import shutil
from pathlib import Path

from omegaconf import OmegaConf

from torchbr.plots import runner_figures

HPARAM_METRICS = (
    "cost_online", "delta_j", "cost_online_ucb95", "delta_j_ucb95", "log10_bound", "gamma", "kl", "kl_se", "kl_ess",
)  # fmt: skip
#: The per-point columns logged as scalars against β, per σ², where a job has them.
SCALARS = (
    "cost_online", "cost_offline", "delta_j", "cost_online_ucb95", "delta_j_ucb95", "cost_online_exact",
    "log10_bound", "gamma", "kl", "kl_se", "kl_ess",
)  # fmt: skip
#: The config keys an HParams session carries (prefixes): those that set what a control job computes.
HPARAM_KEYS = ("name", "dtype", "setup.", "controller.", "error.", "sweep.trials", "sweep.seed")
#: HParams keep finite numbers only: log10 β of β = ∞ (and −this for β = 0), and ±∞ metrics and β = ∞.
LOG10_BETA_INF, INF_SENTINEL = 999.0, 1e30


def fresh_log_dir(out_dir: Path) -> None:
    """Remove the event files (and HParams sessions) an earlier run of this job left in ``out_dir``,
    so that a rerun or forced job shows each scalar and figure once."""
    for old in Path(out_dir).glob("events.out.tfevents.*"):
        old.unlink()
    shutil.rmtree(Path(out_dir) / "hparams", ignore_errors=True)


def point_hparams(flat: dict, controller: str, beta: float, sigma2: float) -> dict:
    """The HParams of one (β, σ²) point: the relevant config keys (unset ones left out), the
    controller, σ², β as a label, as a number (∞ → 1e30) and as log10 β (0 → −999, ∞ → 999)."""
    log10 = LOG10_BETA_INF if math.isinf(beta) else (-LOG10_BETA_INF if beta == 0 else math.log10(beta))
    keys = {k: v for k, v in flat.items() if k.startswith(HPARAM_KEYS) and v != "None"}
    return dict(
        keys,
        controller=controller,
        sigma2=sigma2,
        beta=beta if math.isfinite(beta) else INF_SENTINEL,
        beta_label="inf" if math.isinf(beta) else f"{beta:g}",
        log10_beta=log10,
    )


def finite_metric(value: float) -> float:
    """A metric the HParams dashboard keeps (TensorBoard stores float32): ±∞ → ±1e30 (NaN stays NaN)."""
    return math.copysign(INF_SENTINEL, value) if math.isinf(value) else value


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
    title = f"{cfg.name}: {summary['controller']} on {summary['setup']}"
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
                for key in SCALARS:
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
                hparams = point_hparams(flat, summary["controller"], b, s)
                metrics = {k: finite_metric(row[k]) for k in HPARAM_METRICS if k in row}
                writer.add_hparams(hparams, metrics, run_name=_point_name(i, j))
    _close(figures)


def _close(figures):
    import matplotlib.pyplot as plt

    for fig in figures.values():
        plt.close(fig)
