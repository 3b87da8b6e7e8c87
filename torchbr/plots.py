"""Figures that several parts of torchbr draw: cost against β (the runner, its TensorBoard runs,
the sweeps), the exact curve of LQBR, sampled closed loops, and the plotting set-up. Each experiment draws its own
figure in its module. Headless safe: every function selects matplotlib's Agg backend first.
"""

from __future__ import annotations

import math
from pathlib import Path

import torch


def pyplot():
    """matplotlib.pyplot on the headless Agg backend."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig, path: Path) -> Path:
    """Lay out, write and close ``fig``; returns the path."""
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    pyplot().close(fig)
    return path


def runner_figures(title: str, results: dict) -> dict:
    """``cost_vs_beta``, ``exact_cost_vs_beta`` where the job has LQBR's exact curve, and
    ``trajectories`` where it kept a sample of its states: a runner job's figures (unsaved)."""
    figures = {"cost_vs_beta": cost_vs_beta_figure(title, results)}
    if "wide_beta" in results:
        figures["exact_cost_vs_beta"] = exact_cost_figure(title, results)
    if "states_sample" in results:
        figures["trajectories"] = trajectories_figure(results)
    return figures


def cost_vs_beta_figure(title: str, results: dict):
    """Online cost ± s.e. per σ² (hatched up to its 95% upper confidence bound): a β = 0 panel,
    finite β > 0 sorted with ★ at β*, a β = ∞ panel."""
    plt = pyplot()

    beta, sigma2 = results["beta"], results["sigma2"]
    order = torch.argsort(beta)
    beta, cost, se = beta[order], results["cost_online"][order], results["cost_online_se"][order]
    ucb = results.get("cost_online_ucb95", results["cost_online"])[order]
    finite = (beta > 0) & beta.isfinite()
    zero, inf = (beta == 0).nonzero().flatten(), torch.isinf(beta).nonzero().flatten()
    names = ["β = 0"] * bool(len(zero)) + ["β"] + ["β = ∞"] * bool(len(inf))
    ratios = {"width_ratios": [4 if n == "β" else 1 for n in names]}
    size = (4 + 1.6 * len(names), 4)
    fig, axes = plt.subplots(1, len(names), figsize=size, dpi=110, sharey=True, gridspec_kw=ratios, squeeze=False)
    panel = dict(zip(names, axes[0]))
    ax = panel["β"]
    side = [(panel[n], rows) for n, rows in (("β = 0", zero), ("β = ∞", inf)) if n in panel]
    outside = []
    for j, s in enumerate(sigma2.tolist()):
        (line,) = ax.semilogx(beta[finite], cost[finite, j], marker=".", label=f"σ² = {s:g}")
        band = (cost[finite, j] - se[finite, j], cost[finite, j] + se[finite, j])
        ax.fill_between(beta[finite], *band, color=line.get_color(), alpha=0.2)
        ax.fill_between(  # the certificate: up to the one-sided 95% upper confidence bound
            beta[finite], cost[finite, j], ucb[finite, j], color=line.get_color(), alpha=0.08, hatch="//"
        )
        b_star = float(results["beta_star"][j])
        if not _mark_star(ax, beta[finite], b_star, float(results["beta_star_cost"][j]), line.get_color()):
            outside.append(f"σ² = {s:g}: β* = {b_star:.3g}")
        for a, rows in side:
            star = b_star == float(beta[rows[0]])
            style = dict(fmt="*", ms=12, mec="k") if star else dict(fmt="o", ms=6)
            a.errorbar([j], cost[rows[0], j], yerr=se[rows[0], j], color=line.get_color(), **style)
    if bool((cost > 0).all()):
        ax.set_yscale("log")
    ax.set(xlabel="β")
    if outside:  # β* off the swept grid (an exact optimum): say where
        ax.text(0.02, 0.02, "outside the grid: " + "; ".join(outside), transform=ax.transAxes, fontsize=7)
    axes[0][0].set_ylabel("online cost (mean ± s.e.)")
    ax.set_title(title, fontsize=10)
    ax.legend(fontsize=8)
    for a, _ in side:
        a.set_title(next(n for n, b in panel.items() if b is a) + " (★: β*)", fontsize=9)
        a.set_xticks(range(len(sigma2)), [f"{s:g}" for s in sigma2.tolist()])
        a.set_xlabel("σ²")
    fig.tight_layout()
    return fig


def exact_cost_figure(title: str, results: dict):
    """LQBR's exact online cost over a wide β range per σ² (``wide_beta`` (W,), ``wide_cost``
    (W, S)), LQR's (``wide_lqr_cost`` (S,)) dashed, ★ at the exact β* and the swept grid shaded:
    the paper's Fig. 2 (left) over decades on either side of its grid."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(7.5, 4.5), dpi=120)
    beta, cost, lqr = results["wide_beta"], results["wide_cost"], results["wide_lqr_cost"]
    for j, s in enumerate(results["sigma2"].tolist()):
        (line,) = ax.loglog(beta, cost[:, j], label=f"σ² = {s:g}")
        ax.axhline(float(lqr[j]), color=line.get_color(), ls="--", lw=0.8)
        b = float(results["beta_star"][j])
        if math.isfinite(b) and b > 0:
            ax.plot([b], [float(results["beta_star_cost"][j])], marker="*", ms=14, color=line.get_color(), mec="k")
    swept = results["beta"][(results["beta"] > 0) & results["beta"].isfinite()]
    if swept.numel():
        ax.axvspan(float(swept.min()), float(swept.max()), color="0.9", zorder=0, label="the swept β grid")
    ax.set_xlabel("β (inverse temperature)")
    ax.set_ylabel("exact online cost")
    ax.set_title(f"{title}\nexact online cost of LQBR (dashed: LQR, β = ∞; ★: β*)", fontsize=10)
    ax.legend(fontsize=8)
    fig.tight_layout()
    return fig


def tuning_figure(title: str, found, sigma2: list[float]):
    """A β search (:class:`torchbr.Tuning`), a panel per σ²: each round's evaluated points (cost
    ± s.e. against β, darker for later rounds), the fresh evaluation of the answer with its 95%
    interval (★ at β*), and the fresh β = ∞ (dashed) and β = 0 (dotted) costs as lines."""
    plt = pyplot()
    fig, axes = plt.subplots(1, len(sigma2), figsize=(4.5 * len(sigma2), 4), dpi=110, squeeze=False)
    rounds = max(h["round"] for h in found.history) + 1
    for j, (ax, s) in enumerate(zip(axes[0], sigma2)):
        level = [h for h in found.history if h["sigma2_index"] == j]
        final = [h for h in level if h["final"]]
        for r in range(rounds):
            pts = [h for h in level if h["round"] == r and not h["final"] and 0 < h["beta"] < math.inf]
            if pts:
                shade = plt.cm.Blues(0.35 + 0.65 * r / max(rounds - 1, 1))
                x, y, e = zip(*((h["beta"], h["cost"], h["se"]) for h in pts))
                ax.errorbar(
                    x, y, yerr=e, fmt="o", ms=3, color=shade, label=f"round {r}" if r in (0, rounds - 2) else None
                )
        for h in final:
            if h["beta"] in (0.0, math.inf):
                name, ls = ("β = ∞", "--") if h["beta"] == math.inf else ("β = 0", ":")
                ax.axhline(h["cost"], color="0.3", ls=ls, lw=1, label=f"{name} (fresh draws)")
        b_star, cost = float(found.beta[j]), found.cost
        candidate = float(found.candidate[j])
        low, high = float(cost.low[j]), float(cost.high[j])
        where = candidate if not (0 < b_star < math.inf) else b_star
        ax.errorbar(
            [where],
            [float(cost.mean[j])],
            yerr=[[float(cost.mean[j]) - low], [high - float(cost.mean[j])]],
            fmt="*",
            ms=14,
            color="C3",
            mec="k",
            capsize=4,
            label=f"β* = {b_star:.3g} (95% interval)",
        )
        ax.set_xscale("log")
        if all(h["cost"] > 0 for h in level):
            ax.set_yscale("log")
        ax.set(xlabel="β", title=f"σ² = {s:g}")
        ax.legend(fontsize=7)
    axes[0][0].set_ylabel("online cost (mean ± s.e.)")
    fig.suptitle(f"{title} ({found.closed_loops} closed loops)", fontsize=10)
    fig.tight_layout()
    return fig


def _mark_star(ax, finite_beta: torch.Tensor, b_star: float, cost: float, color) -> bool:
    """★ at (β*, its cost) when β* is a finite β > 0 inside the swept grid; False when β* is
    finite but outside it (an exact optimum off the grid, for the figure to note)."""
    if not (b_star > 0 and math.isfinite(b_star)):
        return True  # β* = 0 or ∞: marked on its side panel
    if finite_beta.numel() and float(finite_beta.min()) <= b_star <= float(finite_beta.max()):
        ax.plot([b_star], [cost], "*", ms=14, color=color, mec="k")
        return True
    return False


def trajectories_figure(results: dict):
    """Sampled closed loops in the plane of the first two state coordinates, one panel per σ² (up
    to four), up to four β each (colour, legend), ○ at the starts and ★ at the cost's reference
    state (``results["x_ref"]``, where the job has one)."""
    plt = pyplot()
    beta, sigma2 = results["beta"], results["sigma2"]
    states = results["states_sample"]  # (B, S, ≤8, T+1, n)
    B, S = len(beta), len(sigma2)
    states = states.expand((B, S) + tuple(states.shape[-3:]))
    cols = sorted({round(k * (S - 1) / 3) for k in range(4)}) if S > 1 else [0]
    rows = sorted({round(k * (B - 1) / 3) for k in range(4)}) if B > 1 else [0]
    fig, axes = plt.subplots(1, len(cols), figsize=(3.6 * len(cols), 3.6), dpi=110, squeeze=False, sharey=True)
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for ax, j in zip(axes[0], cols):
        for c, i in enumerate(rows):
            for n, path in enumerate(states[i, j]):
                label = f"β = {_beta_label(float(beta[i]))}" if n == 0 else None
                ax.plot(path[:, 0], path[:, 1], lw=0.8, alpha=0.7, color=colors[c % len(colors)], label=label)
        starts = states[:, j, :, 0, :].reshape(-1, states.shape[-1])
        ax.plot(starts[:, 0], starts[:, 1], "o", ms=4, mfc="none", color="k", label="start")
        if "x_ref" in results:
            ref = results["x_ref"]
            ax.plot([float(ref[0])], [float(ref[1])], "*", ms=14, color="tab:green", mec="k", label="goal (x_ref)")
        ax.set_title(f"σ² = {float(sigma2[j]):g}", fontsize=10)
        ax.set_xlabel("state[0]")
    axes[0][0].set_ylabel("state[1]")
    axes[0][-1].legend(fontsize=7, loc="best")
    fig.suptitle(f"{states.shape[2]} sampled closed loops per (β, σ²)", fontsize=10)
    fig.tight_layout()
    return fig


def _beta_label(beta: float) -> str:
    return "∞" if math.isinf(beta) else f"{beta:.3g}"


def sweep_costs(rows: list[dict], path: Path, labels: dict[str, str] | None = None) -> Path:
    """Online cost against β for every configuration and σ² of a sweep (a configuration's chunks
    joined into one curve; dashed: β = ∞), each named by its short ``labels[job]``."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(7, 4), dpi=110)
    name = (lambda job: labels.get(job, job)) if labels else (lambda job: job or ".")
    curves: dict[tuple[str, str], list[tuple[float, float]]] = {}
    for r in rows:
        curves.setdefault((name(r["job"]), r["sigma2"]), []).append((float(r["beta"]), float(r["cost_online"])))
    for (label, s), points in sorted(curves.items()):
        finite = sorted((b, c) for b, c in points if 0 < b < math.inf)
        text = f"{label}, σ² = {s}" if label != "this sweep" else f"σ² = {s}"
        line = ax.semilogx(*zip(*finite), marker=".", label=text)[0] if finite else None
        for b, c in points:
            if math.isinf(b):
                color = line.get_color() if line is not None else None
                ax.axhline(c, ls="--", lw=0.8, color=color, label=None if finite else f"{text}, β = ∞")
    ax.set_xlabel("β")
    ax.set_ylabel("online cost")
    ax.set_title("sweep: online cost per configuration (dashed: β = ∞)", fontsize=10)
    if len(curves) <= 16 and ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=6, loc="center left", bbox_to_anchor=(1.0, 0.5))
    return save_figure(fig, path)
