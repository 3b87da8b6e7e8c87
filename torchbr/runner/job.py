"""One job of the runner: a whole β × σ² grid as one batched computation, and its result files.

A job writes into its output folder ``metrics.csv`` (one row per controller, β, σ²),
``results.pt`` (tensors), ``config.yaml`` (resolved), ``summary.json`` (β* per σ²), a TensorBoard
run and figures. ``metrics.csv`` is written last, atomically: a folder that has it is finished,
and a rerun skips it unless ``force=true``.
"""

from __future__ import annotations

import json
import math
import sys
import time
from pathlib import Path

import torch
from omegaconf import OmegaConf
from torch import nn

from torchbr.analytic import expected_cost
from torchbr.chunking import parse_budget
from torchbr.bounds import beta_star, theorem_bound
from torchbr.distributions import sample_mvn
from torchbr.estimation import GaussianError
from torchbr.policies.linear_gaussian import LinearGaussianPolicy
from torchbr.runner import build
from torchbr.files import atomic_torch_save, atomic_write_csv, atomic_write_text, read_csv
from torchbr.simulate import simulate

METRICS = "metrics.csv"


class _Progress(nn.Module):
    """Wraps a policy to advance a progress bar at every time step."""

    def __init__(self, policy, bar):
        super().__init__()
        self.policy, self.bar, self.share = policy, bar, 1.0
        self.batch_shape = getattr(policy, "batch_shape", torch.Size())

    def forward(self, x_hat, t, generator=None):
        out = self.policy(x_hat, t, generator=generator)
        self.bar.update(self.share)
        return out

    @property
    def batch_slice(self):
        """The wrapped policy's ``batch_slice`` (absent when it has none), each slice advancing the
        bar by its share of a step, for memory-bounded sweeps."""
        inner = self.policy.batch_slice

        def batch_slice(index: slice) -> "_Progress":
            part = _Progress(inner(index), self.bar)
            part.share = (index.stop - index.start) / self.batch_shape[0]
            return part
        return batch_slice


def _bar(total: int, enabled: bool, desc: str):
    from tqdm import tqdm
    return tqdm(total=total, desc=desc, disable=not (enabled and sys.stderr.isatty()), leave=False)


def is_finished(out_dir: Path) -> bool:
    return (Path(out_dir) / METRICS).exists()


def run_job(cfg, out_dir: Path) -> dict:
    """Run (or skip, if finished and not ``cfg.force``) the job of ``cfg`` into ``out_dir``."""
    out_dir = Path(out_dir)
    if is_finished(out_dir) and not cfg.force:
        print(f"torchbr: {out_dir} already has {METRICS}; skipping (force=true reruns)")
        return {"skipped": True, "rows": read_csv(out_dir / METRICS), "out_dir": str(out_dir)}
    torch.set_num_threads(1)
    if cfg.task != "control":
        from torchbr.runner.tasks import TASKS
        if cfg.task not in TASKS:
            raise build.ConfigError(f"task: expected control, {', '.join(TASKS)}, got {cfg.task!r}")
        return {"skipped": False, "rows": TASKS[cfg.task](cfg, out_dir), "out_dir": str(out_dir)}
    if cfg.dtype not in ("float32", "float64"):
        raise build.ConfigError(f"dtype: expected float32 or float64, got {cfg.dtype!r}")
    if cfg.device.startswith("cuda") and not torch.cuda.is_available():
        raise build.ConfigError(f"device: {cfg.device} requested but CUDA is not available")
    dtype, device = getattr(torch, cfg.dtype), torch.device(cfg.device)
    start = time.perf_counter()
    st = build.setup(cfg, dtype, device)
    beta = build.beta_grid(cfg, dtype).to(device)
    sigma2 = build.sigma2_grid(cfg, dtype).to(device)
    error = build.error_model(cfg, st, sigma2)
    policy = build.controller(cfg, st, beta)
    budget = parse_budget(cfg.sweep.memory_budget, "sweep.memory_budget")
    B, S, N, T = beta.numel(), sigma2.numel(), cfg.sweep.trials, st.problem.horizon

    gen = torch.Generator(device=device).manual_seed(cfg.sweep.seed)
    x0 = sample_mvn(st.x0, N, gen)
    with _bar(2 * T, cfg.progress, f"{cfg.name}: {cfg.controller.name}") as bar:
        tracked = _Progress(policy, bar)
        online = simulate(st.problem, tracked, x0, error, torch.Generator(device=device).manual_seed(cfg.sweep.seed + 1),
                          memory_budget=budget)
        offline = simulate(st.problem, tracked, x0, None, torch.Generator(device=device).manual_seed(cfg.sweep.seed + 1),
                           memory_budget=budget)
    on = online.total_cost.expand(B, S, N)
    off = offline.total_cost.reshape(-1, N).expand(B, N)
    metrics = {
        "cost_online": on.mean(-1), "cost_online_se": on.std(-1) / math.sqrt(N),
        "cost_offline": off.mean(-1)[:, None].expand(B, S),
    }
    metrics["delta_j"] = metrics["cost_online"] - metrics["cost_offline"]
    # The closed forms need Gaussian errors; replayed errors get Monte-Carlo costs only.
    exact = isinstance(policy, LinearGaussianPolicy) and isinstance(error, GaussianError)
    if exact:
        metrics["cost_online_exact"] = expected_cost(st.problem, policy, st.x0, error).expand(B, S)
        metrics["cost_offline_exact"] = expected_cost(st.problem, policy, st.x0).reshape(-1, 1).expand(B, S)
        metrics["delta_j_exact"] = metrics["cost_online_exact"] - metrics["cost_offline_exact"]
    if exact and cfg.bounds and cfg.controller.name == "lqbr":
        rec = theorem_bound(st.problem, policy, st.prior, st.x0, error, num_trials=cfg.bound_trials,
                            generator=torch.Generator(device=device).manual_seed(cfg.sweep.seed + 2))
        metrics["log10_bound"], metrics["gamma"] = rec.log10_bound.expand(B, S), rec.gamma.expand(B, S)
    if cfg.controller.name == "lqbr" and exact:
        star = beta_star(st.problem, st.prior, st.x0, error, objective="online_cost")
    else:
        star = beta_star(betas=beta, costs=metrics["cost_online"])
    rows = []
    for i, b in enumerate(beta.tolist()):
        for j, s in enumerate(sigma2.tolist()):
            row = {"controller": cfg.controller.name, "system": cfg.system.name, "beta": b, "sigma2": s}
            row.update({k: float(v[i, j]) for k, v in metrics.items()})
            row["n_trials"] = N
            rows.append(row)
    seconds = time.perf_counter() - start
    out_dir.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out_dir / "config.yaml", OmegaConf.to_yaml(cfg, resolve=True))
    results = {"beta": beta, "sigma2": sigma2, **metrics, "total_cost_online": on, "total_cost_offline": off,
               "beta_star": star.beta, "beta_star_cost": star.cost, "states_sample": online.states[..., :8, :, :]}
    # Own, compact CPU copies: a saved view would drag its whole storage along.
    results = {k: v.detach().cpu().clone() for k, v in results.items()}
    atomic_torch_save(out_dir / "results.pt", results)
    summary = {"beta_star": {f"{s:g}": float(b) for s, b in zip(sigma2.tolist(), star.beta.tolist())},
               "beta_star_method": star.method, "seconds": seconds, "controller": cfg.controller.name,
               "system": cfg.system.name, "grid": [B, S, N]}
    atomic_write_text(out_dir / "summary.json", json.dumps(summary, indent=2) + "\n")
    if cfg.tensorboard or cfg.figures:
        from torchbr.runner.tensorboard_log import log_job
        log_job(cfg, out_dir, rows, results, summary)
    atomic_write_csv(out_dir / METRICS, rows)
    for s, b in summary["beta_star"].items():
        print(f"torchbr: sigma2={s}: beta*={b:.6g} ({star.method})")
    print(f"torchbr: {B}x{S}x{N} grid in {seconds:.2f} s; results in {out_dir}; "
          f"tensorboard --logdir {out_dir.parent}")
    return {"skipped": False, "rows": rows, "out_dir": str(out_dir)}
