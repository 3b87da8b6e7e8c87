"""TensorBoard runs and figures of a job (the only module of torchbr that imports TensorBoard)."""

from __future__ import annotations

import math
from pathlib import Path

from omegaconf import OmegaConf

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
    figures = make_figures(cfg, results, summary) if cfg.figures else {}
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


def make_figures(cfg, results: dict, summary: dict) -> dict:
    """``cost_vs_beta`` (finite β with ★ at β*, and a β = ∞ panel) and ``trajectories`` (y–z paths)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    beta, sigma2 = results["beta"], results["sigma2"]
    cost, se = results["cost_online"], results["cost_online_se"]
    finite = (beta > 0) & beta.isfinite()
    fig, (ax, ax_inf) = plt.subplots(1, 2, figsize=(9, 4), dpi=110, gridspec_kw={"width_ratios": [4, 1]})
    for j, s in enumerate(sigma2.tolist()):
        line, = ax.semilogx(beta[finite], cost[finite, j], marker=".", label=f"σ² = {s:g}")
        ax.fill_between(beta[finite], cost[finite, j] - se[finite, j], cost[finite, j] + se[finite, j],
                        color=line.get_color(), alpha=0.2)
        b_star = float(results["beta_star"][j])
        if math.isfinite(b_star) and b_star > 0 and float(beta[finite].min()) <= b_star <= float(beta[finite].max()):
            ax.plot([b_star], [float(results["beta_star_cost"][j])], "*", ms=14, color=line.get_color(), mec="k")
        inf_rows = (~beta.isfinite()).nonzero().flatten()
        if len(inf_rows):
            ax_inf.errorbar([j], cost[inf_rows[0], j], yerr=se[inf_rows[0], j], fmt="o", color=line.get_color())
    if bool(finite.any()) and bool((cost[finite] > 0).all()):
        ax.set_yscale("log")
    ax.set_xlabel("β")
    ax.set_ylabel("online cost (mean ± s.e.)")
    ax.set_title(f"{cfg.name}: {cfg.controller.name} on {cfg.system.name}", fontsize=10)
    ax.legend(fontsize=8)
    ax_inf.set_title("β = ∞", fontsize=10)
    ax_inf.set_xticks(range(len(sigma2)), [f"{s:g}" for s in sigma2.tolist()])
    ax_inf.set_xlabel("σ²")
    if bool((cost > 0).all()):
        ax_inf.set_yscale("log")
    fig.tight_layout()
    states = results["states_sample"]                       # (B, S, ≤8, T+1, n) or fewer dims
    states = states.reshape((-1,) + tuple(states.shape[-3:]))
    fig2, ax2 = plt.subplots(figsize=(5, 4), dpi=110)
    for k in range(min(states.shape[0], 4)):
        for path in states[k * max(states.shape[0] // 4, 1)]:
            ax2.plot(path[:, 0], path[:, 1], lw=0.8, alpha=0.7)
    ax2.set_xlabel("y")
    ax2.set_ylabel("z")
    ax2.set_title("sampled closed-loop trajectories", fontsize=10)
    fig2.tight_layout()
    return {"cost_vs_beta": fig, "trajectories": fig2}
