"""One job of the runner: a whole β × σ² grid as one batched computation, and its result files.

A job writes into its output folder ``metrics.csv`` (one row per controller, β, σ²),
``results.pt`` (tensors), ``config.yaml`` (resolved), ``summary.json`` (β* per σ²), a TensorBoard
run and figures, and last, atomically, ``job.json`` with the hash of its resolved config and of
the package version. A folder whose ``job.json`` has this config's hash is finished and a rerun
skips it (``force=true`` reruns); a different hash reruns it.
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
from torchbr.beta_star import exact_beta_star, grid_beta_star
from torchbr.bounds import mean_upper_bound, theorem_bound
from torchbr.chunking import parse_budget
from torchbr.distributions import sample_mvn
from torchbr.estimation import GaussianError
from torchbr.files import atomic_torch_save, atomic_write_csv, atomic_write_text, json_text, read_csv
from torchbr.filters import KalmanFilter
from torchbr.policies.linear_gaussian import LinearGaussianPolicy
from torchbr.runner import build
from torchbr.runner.errors import ConfigError
from torchbr.runner.tensorboard_log import fresh_log_dir
from torchbr.simulate import simulate, states_fit

METRICS = "metrics.csv"


class _Progress(nn.Module):
    """Wraps a policy to advance a progress bar at every time step."""

    def __init__(self, policy, bar):
        super().__init__()
        self.policy, self.bar, self.share = policy, bar, 1.0
        self.batch_shape = getattr(policy, "batch_shape", torch.Size())

    def reset(self) -> None:
        if callable(getattr(self.policy, "reset", None)):
            self.policy.reset()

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


JOB = "job.json"
#: Keys that change how a job runs or reports, not what it computes: left out of its hash.
UNHASHED = ("force", "progress")


def hashed_config(cfg) -> dict:
    """The resolved config without ``UNHASHED``, as plain data: what a job's hash covers."""
    data = OmegaConf.to_container(cfg, resolve=True)
    for key in UNHASHED:
        data.pop(key, None)
    return data


def config_hash(cfg) -> str:
    """SHA-256 of the resolved config (without ``UNHASHED``) and the package version."""
    import hashlib

    import torchbr

    text = json.dumps({"config": hashed_config(cfg), "torchbr": torchbr.__version__}, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()


def changed_keys(old: dict, new: dict, prefix: str = "") -> list[str]:
    """Dotted keys whose values differ between two nested configs."""
    keys = []
    for key in sorted(set(old) | set(new), key=str):
        a, b = old.get(key), new.get(key)
        if isinstance(a, dict) and isinstance(b, dict):
            keys += changed_keys(a, b, f"{prefix}{key}.")
        elif a != b:
            keys.append(f"{prefix}{key}")
    return keys


def job_record(out_dir: Path) -> dict | None:
    """The record a finished job wrote in ``out_dir`` (``job.json``), None if there is none; a
    ``ConfigError`` naming the file and the fix if it is not a torchbr job record (corrupted, or
    another program's)."""
    path = Path(out_dir) / JOB
    if not path.exists():
        return None
    try:
        record = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        record = None
    if not (isinstance(record, dict) and isinstance(record.get("config_hash"), str)):
        raise ConfigError(
            f"{path}: not a torchbr job record (corrupted, or written by another program); force=true reruns "
            f"the job and replaces it"
        )
    return record


def finished(out_dir: Path) -> bool:
    """Whether ``out_dir`` holds a finished job (a readable ``job.json`` and ``metrics.csv``)."""
    try:
        return job_record(out_dir) is not None and (Path(out_dir) / METRICS).exists()
    except ConfigError:
        return False


def finished_hash(out_dir: Path, force: bool = False) -> str | None:
    """The config hash a finished job recorded in ``out_dir``, or None if it has not finished
    (with ``force``, an unreadable record counts as none)."""
    try:
        record = job_record(out_dir)
    except ConfigError:
        if force:
            return None
        raise
    return record["config_hash"] if record is not None and (Path(out_dir) / METRICS).exists() else None


def run_job(cfg, out_dir: Path) -> dict:
    """Run the job of ``cfg`` into ``out_dir``, or skip it when the folder holds a finished run of
    the same config (hash) and not ``cfg.force``."""
    out_dir = Path(out_dir)
    digest, done = config_hash(cfg), finished_hash(out_dir, cfg.force)
    if done == digest and not cfg.force:
        print(f"torchbr: {out_dir} already holds this config's results; skipping (force=true reruns)")
        return {"skipped": True, "rows": read_csv(out_dir / METRICS), "out_dir": str(out_dir)}
    if done is not None or (out_dir / METRICS).exists():
        why = "force=true" if done == digest else _difference(out_dir, cfg)
        print(f"torchbr: rerunning {out_dir} ({why}); the old results are replaced")
    (out_dir / JOB).unlink(missing_ok=True)
    fresh_log_dir(out_dir)
    torch.set_num_threads(1)
    if cfg.task == "control":
        rows = control_job(cfg, out_dir)
    else:
        from torchbr.runner.tasks import run_task

        rows = run_task(cfg, out_dir)
    _finish(out_dir, digest, cfg)
    return {"skipped": False, "rows": rows, "out_dir": str(out_dir)}


def _dtype_device(cfg) -> tuple[torch.dtype, torch.device]:
    """``cfg.dtype`` and ``cfg.device``, checked."""
    if cfg.dtype not in ("float32", "float64"):
        raise ConfigError(f"dtype: expected float32 or float64, got {cfg.dtype!r}")
    if cfg.device.startswith("cuda") and not torch.cuda.is_available():
        raise ConfigError(f"device: {cfg.device} requested but CUDA is not available")
    return getattr(torch, cfg.dtype), torch.device(cfg.device)


def control_job(cfg, out_dir: Path) -> list[dict]:
    """The control task: the whole β × σ² × trial grid of ``cfg`` simulated online and offline,
    its metrics, β*, and the result files; returns the ``metrics.csv`` rows."""
    dtype, device = _dtype_device(cfg)
    start = time.perf_counter()
    st = build.setup(cfg, dtype, device)
    beta = build.beta_grid(cfg, dtype).to(device)
    sigma2 = build.sigma2_grid(cfg, dtype).to(device)
    error = build.error_model(cfg, st, sigma2)
    policy = build.controller(cfg, st, beta)
    online, offline = _closed_loops(cfg, st, policy, error, sigma2, device)
    boot = torch.Generator(device=device).manual_seed(cfg.sweep.seed + 3)
    metrics, totals = _monte_carlo(online.total_cost, offline.total_cost, beta.numel(), sigma2.numel(), boot)
    star = _theory(cfg, st, policy, error, beta, sigma2, offline, metrics, device)
    method = metrics.pop("bound_method", None)
    rows = _rows(cfg, beta, sigma2, metrics, online.total_cost.shape[-1])
    for row in rows if method else ():
        row["bound_method"] = method
    results = {
        "beta": beta,
        "sigma2": sigma2,
        **metrics,
        **totals,
        "beta_star": star.beta,
        "beta_star_cost": star.cost,
    }
    if online.states is not None:
        results["states_sample"] = online.states[..., :8, :, :]
    summary = {
        "beta_star": {f"{s:g}": float(b) for s, b in zip(sigma2.tolist(), star.beta.tolist())},
        "beta_star_method": star.method,
        "seconds": time.perf_counter() - start,
        "controller": cfg.controller.name,
        "system": cfg.system.name,
        "grid": [beta.numel(), sigma2.numel(), online.total_cost.shape[-1]],
    }
    _write(cfg, out_dir, rows, results, summary)
    for s, b in summary["beta_star"].items():
        print(f"torchbr: sigma2={s}: beta*={b:.6g} ({star.method})")
    B, S, N = summary["grid"]
    print(
        f"torchbr: {B}x{S}x{N} grid in {summary['seconds']:.2f} s; results in {out_dir}; tensorboard --logdir {out_dir}"
    )
    return rows


def _theory(cfg, st, policy, error, beta, sigma2, offline, metrics: dict, device):
    """Add the closed forms (LQ policies, in float64 whatever the job's dtype) or the estimated
    bound (sampling controllers) to ``metrics``; return β* (exact for LQBR, else over the grid)."""
    if cfg.sweep.steps is not None:  # a receding horizon: no closed form, no theorem
        return grid_beta_star(beta, metrics["cost_online"])
    exact = isinstance(policy, LinearGaussianPolicy) and isinstance(error, (GaussianError, KalmanFilter))
    if exact:
        st64 = build.setup(cfg, torch.float64, device)
        error64 = build.error_model(cfg, st64, sigma2.double())
        metrics.update(_exact(cfg, st64, error64, beta, device))
        if cfg.controller.name == "lqbr" and build.process_noise(cfg, st64) is None:
            return exact_beta_star(st64.problem, st64.prior, st64.x0, error64)
    elif cfg.bounds and cfg.controller.name in SAMPLERS and isinstance(error, GaussianError) and offline.states is None:
        print("torchbr: bounds skipped: the offline states exceed sweep.memory_budget, so only totals were kept")
    elif cfg.bounds and cfg.controller.name in SAMPLERS and isinstance(error, GaussianError):
        # Along the job's own offline closed loops; sampled l_t vary, so the largest is taken (a
        # lower quantile q would force γ ≥ (1 − q)·T).
        along = (offline.states, offline.inputs)
        metrics.update(_bound_columns(cfg, st, policy, error, device, offline=along, l_quantile=1.0))
    return grid_beta_star(beta, metrics["cost_online"])


def _closed_loops(cfg, st, policy, error, sigma2, device):
    """The online and offline closed loops. The offline run meets the same draws with zero error,
    so the policy's own random numbers are the online run's too (common random numbers): ΔJ is
    paired, and exactly 0 at σ² = 0. Both keep their states when the online run's fit in the
    memory budget, and only per-trial totals otherwise."""
    budget = parse_budget(cfg.sweep.memory_budget, "sweep.memory_budget")
    N, steps = build.trials(cfg), build.steps(cfg)
    T = steps or st.problem.horizon
    batch = (getattr(m, "batch_shape", torch.Size()) for m in (policy, error))
    cells = math.prod(torch.broadcast_shapes(*batch))
    keep = "states" if states_fit(st.problem, N * cells, st.x0.mean.element_size(), budget, steps) else "totals"
    x0 = sample_mvn(st.x0, N, torch.Generator(device=device).manual_seed(cfg.sweep.seed))
    # A filter's offline run sees the state itself (its ΔJ is then unpaired: no draws to share).
    filtered = cfg.error.name in build.FILTERS
    no_error = None if filtered else build.error_model(cfg, st, torch.zeros_like(sigma2[:1]))
    W = build.process_noise(cfg, st)
    runs = []
    with _bar(2 * T, cfg.progress, f"{cfg.name}: {cfg.controller.name}") as bar:
        tracked = _Progress(policy, bar)
        for model in (error, no_error):
            gen = torch.Generator(device=device).manual_seed(cfg.sweep.seed + 1)
            runs.append(
                simulate(st.problem, tracked, x0, model, gen, keep, memory_budget=budget, steps=steps, process_noise=W)
            )
    return runs


def _monte_carlo(online: torch.Tensor, offline: torch.Tensor, B: int, S: int, generator) -> tuple[dict, dict]:
    """Mean costs, their standard errors, the paired ΔJ and one-sided 95% upper confidence bounds on
    the online cost and ΔJ (bootstrap-t, :func:`torchbr.bounds.mean_upper_bound`) per (β, σ²), each
    (B, S), from per-trial totals; and the totals: ``total_cost_online`` (B, S, N),
    ``total_cost_offline`` (B, N)."""
    N = online.shape[-1]
    on = online.expand(B, S, N)
    off = offline.reshape(-1, N).expand(B, N)
    gap = on - off[:, None]
    metrics = {
        "cost_online": on.mean(-1),
        "cost_online_se": on.std(-1) / math.sqrt(N),
        "cost_offline": off.mean(-1)[:, None].expand(B, S),
        "delta_j": gap.mean(-1),
        "delta_j_se": gap.std(-1) / math.sqrt(N),
        "cost_online_ucb95": mean_upper_bound(on, 0.95, generator=generator),
        "delta_j_ucb95": mean_upper_bound(gap, 0.95, generator=generator),
    }
    return metrics, {"total_cost_online": on, "total_cost_offline": off}


def _rows(cfg, beta, sigma2, metrics: dict, trials: int) -> list[dict]:
    """One ``metrics.csv`` row per (β, σ²) with every metric, each of shape (B, S)."""
    rows = []
    for i, b in enumerate(beta.tolist()):
        for j, s in enumerate(sigma2.tolist()):
            row = {"controller": cfg.controller.name, "system": cfg.system.name, "beta": b, "sigma2": s}
            row.update({k: float(v[i, j]) for k, v in metrics.items()})
            row["n_trials"] = trials
            rows.append(row)
    return rows


def _write(cfg, out_dir: Path, rows: list[dict], results: dict, summary: dict) -> None:
    """config.yaml, results.pt, summary.json, TensorBoard and figures, then metrics.csv."""
    out_dir.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out_dir / "config.yaml", OmegaConf.to_yaml(cfg, resolve=True))
    # Own, compact CPU copies: a saved view would drag its whole storage along.
    results = {k: v.detach().cpu().clone() for k, v in results.items()}
    atomic_torch_save(out_dir / "results.pt", results)
    atomic_write_text(out_dir / "summary.json", json_text(summary))
    if cfg.tensorboard or cfg.figures:
        from torchbr.runner.tensorboard_log import log_job

        log_job(cfg, out_dir, rows, results, summary)
    atomic_write_csv(out_dir / METRICS, rows)


def _difference(out_dir: Path, cfg) -> str:
    """Why a finished folder does not match ``cfg``: the keys that changed, where it recorded them."""
    try:
        old = (job_record(out_dir) or {}).get("config")
    except ConfigError:
        old = None
    if not isinstance(old, dict):
        return "its config differs from the one there"
    keys = changed_keys(old, json.loads(json.dumps(hashed_config(cfg), default=str)))
    shown = ", ".join(keys[:5]) + (f" and {len(keys) - 5} more" if len(keys) > 5 else "")
    return f"changed: {shown}" if keys else "the package version differs"


def _finish(out_dir: Path, digest: str, cfg) -> None:
    """Mark the job finished with this config: ``job.json`` (its hash and the config), written last."""
    import torchbr

    record = {"config_hash": digest, "torchbr": torchbr.__version__, "config": hashed_config(cfg)}
    atomic_write_text(out_dir / JOB, json.dumps(record, default=str) + "\n")


def _exact(cfg, st, error, beta, device) -> dict:
    """The closed-form columns of a linear-Gaussian policy under Gaussian errors, from the float64
    set-up ``st`` and error model (a float32 job's Monte Carlo stays float32; its closed forms and
    β* do not lose digits)."""
    B, S, W = beta.numel(), error.batch_shape.numel(), build.process_noise(cfg, st)
    policy = build.controller(cfg, st, beta.double())
    out = {
        "cost_online_exact": expected_cost(st.problem, policy, st.x0, error, process_noise=W).expand(B, S),
        "cost_offline_exact": expected_cost(st.problem, policy, st.x0, process_noise=W).reshape(-1, 1).expand(B, S),
    }
    out["delta_j_exact"] = out["cost_online_exact"] - out["cost_offline_exact"]
    if cfg.bounds and cfg.controller.name == "lqbr" and W is None:  # the theorem has no process noise
        out.update(_bound_columns(cfg, st, policy, error, device, num_trials=cfg.bound_trials))
    return out


#: The controllers whose theorem terms are estimated from their own samples and offline closed loops.
SAMPLERS = ("importance_sampling", "svmpc")


def _bound_columns(cfg, st, policy, error, device, **how) -> dict:
    """The theorem's columns of the (B, S) grid (:func:`torchbr.bounds.theorem_bound`, ``how`` its
    options): log10 bound, γ, vacuous, the KL, its standard error and its importance sampler's
    effective sample size (∞ in closed form), and how they were computed."""
    gen = torch.Generator(device=device).manual_seed(cfg.sweep.seed + 2)
    rec = theorem_bound(st.problem, policy, st.prior, st.x0, error, generator=gen, **how)
    B, S = policy.batch_shape[0], error.batch_shape.numel()
    columns = ("log10_bound", "gamma", "vacuous", "kl", "kl_se", "kl_ess")
    return {k: getattr(rec, k).expand(B, S).to(rec.gamma.dtype) for k in columns} | {"bound_method": rec.method}
