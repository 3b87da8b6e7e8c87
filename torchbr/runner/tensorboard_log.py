"""TensorBoard runs and figures of a job: the only module of torchbr that imports TensorBoard's
writer (``tensorboard_view`` runs the ``tensorboard`` server as a process; the task runner imports
this module only when a job logs).

What ``tensorboard --logdir outputs`` shows without a click (its Time Series view), for a job in
folder D:

- one run per σ², ``σ²=s · β*=b`` (β* by the runner's rule, the one of ``summary.json``), with the
  per-point metrics against β on the step axis: **step = scale·log10 β** for every finite β > 0
  (scale 100, or 1000 or 10000 when the grid is finer than a hundredth of a decade), the scale
  written in every card's title. Cards: the online cost (and its exact value and 95% certificate
  where the job has them), ΔJ and its certificate, the bound's log10, γ and the KL, and the
  set-up's own metrics; σ² levels overlay in each card (they are runs sharing a tag);
- the references as runs of their own, flat across the grid in the online-cost and ΔJ cards:
  ``σ²=s · β=∞`` (LQR or plain MPC), ``σ²=s · β=0`` (the prior) where the grid has them, and
  ``offline`` (the offline cost against β);
- the figures as images and a table of β* as text, in the first σ² run.

So a job adds 2S + 1 runs (3S + 1 with β = 0) to the run selector. The per-point HParams sessions
(one per (β, σ²), with β = ∞ and β = 0 as the label ``beta_label`` beside a numeric β and log10 β
that only finite β > 0 have, and every metric the job has) go to a log root of their own,
:func:`hparams_root` (``hparams/`` beside ``outputs/`` and ``multirun/``), so they are not runs
of that view: ``tensorboard --logdir hparams`` opens them. They carry no experiment summary, so
TensorBoard lists the union of the metrics of every job in the folder.
"""

from __future__ import annotations

import math
import shutil
from pathlib import Path

from omegaconf import OmegaConf

from torchbr.plots import runner_figures

#: The cards of the per-point columns, (group, title): the groups numbered in the order the view
#: shows them (it sorts them by name); each group's name carries the step scale.
CARDS = {
    "cost_online": ("1 cost", "online"),
    "cost_online_exact": ("1 cost", "online, exact"),
    "cost_online_ucb95": ("1 cost", "online, 95% upper bound"),
    "delta_j": ("2 ΔJ", "ΔJ = online − offline"),
    "delta_j_exact": ("2 ΔJ", "ΔJ, exact"),
    "delta_j_ucb95": ("2 ΔJ", "ΔJ, 95% upper bound"),
    "log10_bound": ("3 bound", "log10 bound"),
    "gamma": ("3 bound", "γ"),
    "kl": ("3 bound", "KL"),
}
#: The group of the set-up's own metrics, and of the figures.
SETUP_GROUP, FIGURES = "4 set-up metrics", "5 figures"


def card_tag(key: str, scale: int) -> str:
    """The tag of a per-point column: ``GROUP · step = scale·log10 β/TITLE``."""
    group, title = CARDS.get(key, (SETUP_GROUP, key))
    return f"{group} · step = {scale}·log10 β/{title}"


#: The cards where the references (β = ∞, β = 0, offline) are drawn as flat lines.
WITH_REFERENCES = ("cost_online", "delta_j")
#: What an HParams session records besides the config: these metrics where the job has them.
HPARAM_METRICS = tuple(
    "cost_online cost_online_se cost_offline delta_j delta_j_se cost_online_ucb95 delta_j_ucb95 cost_online_exact "
    "delta_j_exact log10_bound gamma vacuous kl kl_se kl_ess".split()
)
#: The config keys an HParams session carries (prefixes): those that set what a job computes.
HPARAM_KEYS = ("name", "dtype", "setup.", "controller.", "error.", "sweep.trials", "sweep.seed", "sweep.steps")


def hparams_root(out_dir: Path) -> Path:
    """Where a job's HParams sessions go: ``hparams/<top>/<rest>`` in the current folder for a job
    folder ``<top>/<rest>`` under it (``outputs/paper_linear`` → ``hparams/outputs/paper_linear``),
    else the sibling ``<job>.hparams``: never under the folder the README opens for the runs."""
    out_dir, cwd = Path(out_dir).resolve(), Path.cwd().resolve()
    if out_dir.is_relative_to(cwd) and out_dir != cwd:
        return cwd / "hparams" / out_dir.relative_to(cwd)
    return out_dir.with_name(out_dir.name + ".hparams")


def fresh_log_dir(out_dir: Path) -> None:
    """Remove the event files and runs an earlier run of this job left (its own folder's runs and
    its HParams sessions), so that a rerun or forced job shows each scalar and figure once."""
    out_dir = Path(out_dir)
    for old in out_dir.glob("events.out.tfevents.*"):
        old.unlink()
    for run in out_dir.iterdir() if out_dir.is_dir() else ():
        if run.is_dir() and any(run.glob("events.out.tfevents.*")) and not any(run.glob("**/metrics.csv")):
            shutil.rmtree(run)
    shutil.rmtree(hparams_root(out_dir), ignore_errors=True)


def step_scale(beta: list[float]) -> int:
    """The scale s of the step axis, step = round(s·log10 β): 100, unless finite β > 0 closer than
    a hundredth of a decade need 1000 or 10000 to get steps of their own."""
    logs = sorted(math.log10(b) for b in beta if 0 < b < math.inf)
    for scale in (100, 1000, 10000):
        if len({round(scale * v) for v in logs}) == len(logs):
            return scale
    return 10000


def _label(value: float) -> str:
    return "∞" if math.isinf(value) else f"{value:.3g}"


def run_names(sigma2: list[float], beta_star: dict) -> list[str]:
    """The σ² runs' names: ``σ²=s · β*=b``."""
    return [f"σ²={s:g} · β*={_label(float(beta_star[f'{s:g}']))}" for s in sigma2]


def log_job(cfg, out_dir: Path, rows: list[dict], results: dict, summary: dict, setup_figure=None) -> None:
    """The figures (files and images; ``setup_figure(results)``, the set-up's own, as
    ``<set-up>.png``), the runs of the Time Series view and the HParams sessions."""
    title = f"{cfg.name}: {summary['controller']} on {summary['setup']}"
    figures = runner_figures(title, results) if cfg.figures else {}
    if cfg.figures and setup_figure is not None:
        if "states_sample" in results:
            figures[summary["setup"]] = setup_figure(results)
        else:
            print("torchbr: the set-up's figure skipped: the states exceed sweep.memory_budget")
    images = {name: _render(fig, out_dir / f"{name}.png") for name, fig in figures.items()}
    _close(figures)
    if cfg.tensorboard:
        _views(out_dir, rows, results, summary, images)
        _sessions(cfg, out_dir, rows, summary)


def _render(fig, path: Path):
    """Draw ``fig`` once: write it to ``path`` as a PNG and return its pixels (H, W, 3), uint8."""
    import io

    import numpy as np

    from torchbr.plots import pyplot

    png = io.BytesIO()
    fig.savefig(png, format="png")
    path.write_bytes(png.getvalue())
    png.seek(0)
    return (pyplot().imread(png, format="png")[..., :3] * 255).round().astype(np.uint8)


def _views(out_dir: Path, rows: list[dict], results: dict, summary: dict, images: dict) -> None:
    from torch.utils.tensorboard import SummaryWriter

    beta, sigma2 = results["beta"].tolist(), results["sigma2"].tolist()
    scale = step_scale(beta)
    at = {(float(r["beta"]), float(r["sigma2"])): r for r in rows}
    finite = [b for b in beta if 0 < b < math.inf]
    steps = [(round(scale * math.log10(b)), b) for b in finite] or [(0, math.inf)]
    tag = lambda key: card_tag(key, scale)  # noqa: E731
    cards = [k for k in CARDS if k in rows[0]] + list(_setup_metrics(rows))
    names = run_names(sigma2, summary["beta_star"])
    for j, (s, name) in enumerate(zip(sigma2, names)):
        with SummaryWriter(log_dir=str(out_dir / name)) as writer:
            for step, b in steps:
                for key in cards:
                    if (b, s) in at and _finite(at[(b, s)][key]):
                        writer.add_scalar(tag(key), float(at[(b, s)][key]), step)
            if j == 0:
                for name, image in images.items():
                    writer.add_image(f"{FIGURES}/{name}", image, 0, dataformats="HWC")
                writer.add_text("β*", _beta_star_table(summary), 0)
        for edge in (math.inf, 0.0):  # flat references across the grid
            if (edge, s) in at:
                with SummaryWriter(log_dir=str(out_dir / f"σ²={s:g} · β={_label(edge)}")) as writer:
                    for step, _ in steps:
                        for key in WITH_REFERENCES:
                            if key in at[(edge, s)] and _finite(at[(edge, s)][key]):
                                writer.add_scalar(tag(key), float(at[(edge, s)][key]), step)
    with SummaryWriter(log_dir=str(out_dir / "offline")) as writer:  # the offline cost is one per β
        for step, b in steps:
            if (b, sigma2[0]) in at:
                writer.add_scalar(tag("cost_online"), float(at[(b, sigma2[0])]["cost_offline"]), step)


def _setup_metrics(rows: list[dict]) -> list[str]:
    """The set-up's own per-trial metric columns (those with an ``_se`` beside them, not the runner's)."""
    known = {"cost_online", "delta_j", "kl"}
    return [k for k in rows[0] if f"{k}_se" in rows[0] and k not in known]


def _finite(value) -> bool:
    try:
        return math.isfinite(float(value))
    except (TypeError, ValueError):
        return False


def _beta_star_table(summary: dict) -> str:
    lines = ["| σ² | β* |", "|---|---|"] + [f"| {s} | {_label(float(b))} |" for s, b in summary["beta_star"].items()]
    return "\n".join(lines) + f"\n\n{summary['beta_star_method']}"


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


def point_hparams(flat: dict, summary: dict, beta: float, sigma2: float) -> dict:
    """The HParams of one (β, σ²) point: the config keys that set what the job computes (unset
    ones left out), the controller and set-up, σ², ``beta_label`` ("inf", "0" or the number) and,
    for finite β > 0 only, β and log10 β as numbers."""
    keys = {k: v for k, v in flat.items() if k.startswith(HPARAM_KEYS) and v != "None"}
    point = dict(keys, controller=summary["controller"], setup=summary["setup"], sigma2=sigma2)
    point["beta_label"] = "inf" if math.isinf(beta) else f"{beta:g}"
    if 0 < beta < math.inf:
        point.update(beta=beta, log10_beta=math.log10(beta))
    return point


def _sessions(cfg, out_dir: Path, rows: list[dict], summary: dict) -> None:
    """One HParams session per (β, σ²) under :func:`hparams_root`, without an experiment summary
    (TensorBoard then lists the union of every session's hyperparameters and metrics)."""
    from torch.utils.tensorboard import SummaryWriter
    from torch.utils.tensorboard.summary import hparams

    flat, root = flatten(cfg), hparams_root(out_dir)
    metrics = [k for k in HPARAM_METRICS if k in rows[0]] + _setup_metrics(rows)
    for row in rows:
        beta, sigma2 = float(row["beta"]), float(row["sigma2"])
        values = {k: float(row[k]) for k in metrics if _finite(row[k])}
        _, start, end = hparams(point_hparams(flat, summary, beta, sigma2), values)
        folder = root / f"β={row['beta'] if math.isfinite(beta) else 'inf'} · σ²={sigma2:g}"
        with SummaryWriter(log_dir=str(folder)) as writer:
            writer.file_writer.add_summary(start)
            for key, value in values.items():
                writer.add_scalar(key, value, 0)
            writer.file_writer.add_summary(end)


def log_series(out_dir: Path, series: dict[str, list[float]], figure: Path) -> None:
    """A task's TensorBoard run (``out_dir`` itself): each series against its index, and its figure."""
    import torch
    from torch.utils.tensorboard import SummaryWriter

    from torchbr.plots import pyplot

    with SummaryWriter(log_dir=str(out_dir)) as writer:
        for name, values in series.items():
            for step, value in enumerate(values):
                writer.add_scalar(name, value, step)
        image = pyplot().imread(figure)
        writer.add_image(f"figures/{figure.stem}", torch.as_tensor(image[..., :3]).permute(2, 0, 1), 0)


def log_sweep(folder: Path, figure: Path, stars: dict, curves: dict) -> None:
    """The sweep's run (``folder``): its figure, a table of each configuration's global β*, and for a
    chunked configuration its joined online-cost curve per σ² as a run of its own."""
    import torch
    from torch.utils.tensorboard import SummaryWriter

    from torchbr.plots import pyplot

    table = ["| configuration | σ² | global β* | chunks |", "|---|---|---|---|"]
    for label, info in stars.items():
        table += [f"| {label} | {s} | {_label(b)} | {info['chunks']} |" for s, b in info["beta_star"].items()]
    with SummaryWriter(log_dir=str(folder)) as writer:
        image = pyplot().imread(figure)
        writer.add_image(f"{FIGURES}/sweep_cost", torch.as_tensor(image[..., :3]).permute(2, 0, 1), 0)
        writer.add_text("global β*", "\n".join(table), 0)
    for (label, sigma2), points in curves.items():
        scale = step_scale([b for b, _ in points])
        star = stars[label]["beta_star"].get(f"{float(sigma2):g}", math.nan)
        with SummaryWriter(log_dir=str(folder / f"{label} · σ²={float(sigma2):g} · β*={_label(star)}")) as writer:
            tag = card_tag("cost_online", scale) + ", all chunks"
            for b, cost in sorted(points):
                writer.add_scalar(tag, cost, round(scale * math.log10(b)))


def _close(figures):
    import matplotlib.pyplot as plt

    for fig in figures.values():
        plt.close(fig)
