"""The summary of a multirun: its jobs' rows with short labels, the global β* of each configuration
over all of its β chunks, and a figure and a TensorBoard run at the sweep's root.

A configuration is a job's config without ``sweep.chunk``: the chunks of a chunked sweep share
their trials' random numbers (the same seed), so their per-trial totals join along β into one
grid, whose β* follows the runner's rule (:func:`torchbr.beta_star.monte_carlo_beta_star`); each
chunk's own β* is only local.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

from torchbr.files import atomic_write_text, json_text

#: Config keys that never tell jobs apart in a label (the chunk is joined; the rest is bookkeeping).
UNLABELLED = ("sweep.chunk", "progress", "force", "tensorboard", "figures")


def _flat(node: dict, prefix: str = "") -> dict:
    out = {}
    for key, value in node.items():
        if isinstance(value, dict):
            out.update(_flat(value, f"{prefix}{key}."))
        else:
            out[f"{prefix}{key}"] = value
    return out


def job_configs(jobs: dict[str, Path]) -> dict[str, dict]:
    """{job name: its flattened config} from each finished job's ``job.json``."""
    out = {}
    for name, folder in jobs.items():
        try:
            out[name] = _flat(json.loads((folder / "job.json").read_text()).get("config", {}))
        except (OSError, ValueError):
            out[name] = {}
    return out


def labels(configs: dict[str, dict], rows: list[dict]) -> dict[str, str]:
    """A short label per job: the controller and set-up where they differ, then the config keys
    whose values differ between the sweep's jobs (not the chunk), as ``key=value``."""
    named = {job: {"controller": r.get("controller"), "setup": r.get("setup")} for r in rows for job in [r["job"]]}
    keys = sorted({k for c in configs.values() for k in c if not k.startswith(UNLABELLED) and "_target_" not in k})
    differ = [k for k in keys if len({str(c.get(k)) for c in configs.values()}) > 1]
    shown = [k for k in ("controller", "setup") if len({n.get(k) for n in named.values()}) > 1]
    out = {}
    for job, config in configs.items():
        parts = [f"{k}={named.get(job, {}).get(k)}" for k in shown] + [f"{k}={config.get(k)}" for k in differ]
        text = ", ".join(parts) or "this sweep"
        out[job] = text if len(text) <= 60 else text[:57] + "…"
    return out


def global_beta_star(jobs: dict[str, Path], labels_: dict[str, str]) -> dict[str, dict]:
    """{label: {"beta_star": {σ²: β*}, "chunks": k, "method": …}}: the configuration's β grid joined
    over its chunks' ``results.pt`` (the same σ² and trials), β* by the runner's rule."""
    import torch

    from torchbr.beta_star import monte_carlo_beta_star

    groups: dict[str, list[dict]] = {}
    for job, folder in jobs.items():
        try:
            results = torch.load(folder / "results.pt")
        except (OSError, RuntimeError):
            continue
        if "total_cost_online" in results:
            groups.setdefault(labels_[job], []).append(results)
    out = {}
    for label, parts in groups.items():
        beta = torch.cat([p["beta"] for p in parts])
        totals = torch.cat([p["total_cost_online"] for p in parts])
        order = torch.argsort(beta)
        star = monte_carlo_beta_star(beta[order], totals[order])
        sigma2 = parts[0]["sigma2"].tolist()
        out[label] = {
            "beta_star": {f"{s:g}": float(b) for s, b in zip(sigma2, star.beta.tolist())},
            "cost": {f"{s:g}": float(c) for s, c in zip(sigma2, star.cost.tolist())},
            "chunks": len(parts),
            "betas": beta.numel(),
            "method": star.method,
        }
    return out


def write_summary(sweep_dir: Path, rows: list[dict], jobs: dict[str, Path]) -> dict:
    """``sweep_summary.json``, ``sweep_cost.png`` (short legends) and the sweep's TensorBoard run
    (``sweep/``: the figure, the global β* table, and the joined curves of chunked configurations)."""
    from torchbr.plots import sweep_costs

    names = labels(job_configs(jobs), rows)
    stars = global_beta_star(jobs, names)
    atomic_write_text(sweep_dir / "sweep_summary.json", json_text({"labels": names, "global_beta_star": stars}))
    figure = sweep_costs(rows, sweep_dir / "sweep_cost.png", names)
    _tensorboard(sweep_dir / "sweep", rows, names, stars, figure)
    return stars


def _tensorboard(folder: Path, rows: list[dict], names: dict[str, str], stars: dict, figure: Path) -> None:
    from torchbr.runner.tensorboard_log import log_sweep

    joined = {label: info for label, info in stars.items() if info["chunks"] > 1}
    curves = {}
    for label in joined:
        for r in rows:
            b = float(r["beta"])
            if names[r["job"]] == label and 0 < b < math.inf:
                curves.setdefault((label, r["sigma2"]), []).append((b, float(r["cost_online"])))
    log_sweep(folder, figure, stars, curves)
