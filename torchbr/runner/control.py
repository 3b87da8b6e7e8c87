"""The control job: a set-up's whole β × σ² × trial grid simulated online and offline as one
batched computation, its Monte Carlo metrics and certificates, the closed forms and the theorem's
bound where they apply, β*, and the result files."""

from __future__ import annotations

import math
import sys
import time
from pathlib import Path

import torch
from omegaconf import OmegaConf
from torch import nn

from torchbr.analytic import expected_cost
from torchbr.beta_star import exact_beta_star, monte_carlo_beta_star
from torchbr.bounds import mean_upper_bound, theorem_bound
from torchbr.chunking import parse_budget
from torchbr.closed_loop import simulate
from torchbr.distributions import sample_mvn
from torchbr.files import atomic_torch_save, atomic_write_csv, atomic_write_text, json_text
from torchbr.loop_memory import states_fit
from torchbr.policies.lq import LQBR
from torchbr.protocols import Sliceable, is_additive_gaussian, is_gibbs_sampler, is_linear_filter
from torchbr.runner import build
from torchbr.runner.build import Parts
from torchbr.runner.errors import ConfigError
from torchbr.runner.heap import release_free_memory

METRICS = "metrics.csv"
#: The trials whose states ``results.pt`` keeps as ``states_sample`` (the figures' sample).
SAMPLE_TRIALS = 8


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

    def __getattr__(self, name):
        if name == "batch_slice" and callable(getattr(self.policy, "batch_slice", None)):
            inner = self.policy.batch_slice

            def batch_slice(index: slice) -> "_Progress":
                part = _Progress(inner(index), self.bar)
                part.share = (index.stop - index.start) / self.batch_shape[0]
                return part

            return batch_slice
        return super().__getattr__(name)


def _bar(total: int, enabled: bool, desc: str):
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, disable=not (enabled and sys.stderr.isatty()), leave=False)


def dtype_device(cfg) -> tuple[torch.dtype, torch.device]:
    """``cfg.dtype`` and ``cfg.device``, checked."""
    if cfg.dtype not in ("float32", "float64"):
        raise ConfigError(f"dtype: expected float32 or float64, got {cfg.dtype!r}")
    if cfg.device.startswith("cuda") and not torch.cuda.is_available():
        raise ConfigError(f"device: {cfg.device} requested but CUDA is not available")
    return getattr(torch, cfg.dtype), torch.device(cfg.device)


def control_job(cfg, out_dir: Path, controller_option: str) -> list[dict]:
    """The control task of ``cfg``: every closed loop, its metrics, β* and the result files;
    returns the ``metrics.csv`` rows."""
    dtype, device = dtype_device(cfg)
    start = time.perf_counter()
    job = build.parts(cfg, dtype, device, controller_option)
    online, offline = _closed_loops(cfg, job, device)
    release_free_memory()  # between phases: the peak is the largest phase's, not their fragments'
    boot = torch.Generator(device=device).manual_seed(cfg.sweep.seed + 3)
    B, S = job.beta.numel(), job.sigma2.numel()
    metrics, totals = _monte_carlo(online.total_cost, offline.total_cost, B, S, boot)
    metrics.update(_trial_metrics(job, online, B, S))
    release_free_memory()
    star = _theory(cfg, job, offline, metrics, totals["total_cost_online"], device)
    release_free_memory()
    wide = metrics.pop(WIDE_CURVE, {})
    method = metrics.pop("bound_method", None)
    rows = _rows(job, metrics, online.total_cost.shape[-1])
    for row in rows if method else ():
        row["bound_method"] = method
    results = {"beta": job.beta, "sigma2": job.sigma2, **metrics, **totals, "beta_star": star.beta}
    results["beta_star_cost"] = star.cost
    results.update(wide)
    if online.states is not None:
        results["states_sample"] = online.states[..., :SAMPLE_TRIALS, :, :]
    x_ref = getattr(job.plant.cost, "x_ref", None)
    if isinstance(x_ref, torch.Tensor) and x_ref.shape == (job.plant.state_dim,):
        results["x_ref"] = x_ref  # the trajectories figure marks it as the goal
    summary = {
        "beta_star": {f"{s:g}": float(b) for s, b in zip(job.sigma2.tolist(), star.beta.tolist())},
        "beta_star_method": star.method,
        "seconds": time.perf_counter() - start,
        "controller": job.controller,
        "setup": job.name,
        "plant": "problem" if job.plant is job.setup.problem else "linear_problem",
        "grid": [B, S, online.total_cost.shape[-1]],
    }
    _write(cfg, job, out_dir, rows, results, summary)
    for s, b in summary["beta_star"].items():
        print(f"torchbr: sigma2={s}: beta*={b:.6g} ({star.method})")
    print(f"torchbr: {B}x{S}x{summary['grid'][2]} grid in {summary['seconds']:.2f} s; results in {out_dir}")
    if cfg.tensorboard:
        from torchbr.runner.tensorboard_view import view_url

        print(f"torchbr: tensorboard --logdir {out_dir.parent}, then open {view_url('http://localhost:6006')}")
    return rows


#: The closed loops' working set in bytes: ``simulate`` runs the β grid of a sliceable policy in
#: slices of about this size (the same numbers), so each step's temporaries do not grow with the
#: trials times the grid (a compiled engine builds one graph per slice shape, two at most).
WORKING_SET = 64 << 20


def _closed_loops(cfg, job: Parts, device):
    """The online and offline closed loops. The offline run meets the same draws with zero error,
    so the policy's own random numbers are the online run's too (common random numbers): ΔJ is
    paired, and exactly 0 at σ² = 0. When the online run's states fit in the memory budget, both
    keep their per-step costs, the online run the states of :data:`SAMPLE_TRIALS` trials, and each
    the states of every trial where they are read (the set-up's metrics online, the estimated
    bound offline); otherwise only per-trial totals."""
    budget = parse_budget(cfg.sweep.memory_budget, "sweep.memory_budget")
    N, steps = build.trials(cfg), build.steps(cfg)
    T = steps or job.plant.horizon
    batches = (getattr(m, "batch_shape", torch.Size()) for m in (job.policy, job.error))
    cells = math.prod(torch.broadcast_shapes(*batches))
    fits = states_fit(job.plant, N * cells, job.setup.x0.mean.element_size(), budget, steps)
    # A policy that cannot be sliced runs whole under the sweep's budget (simulate warns above it).
    working = min(budget, WORKING_SET) if isinstance(job.policy, Sliceable) else budget
    x0 = sample_mvn(job.setup.x0, N, torch.Generator(device=device).manual_seed(cfg.sweep.seed))
    runs = []
    with _bar(2 * T, cfg.progress, f"{job.name}: {job.controller}") as bar:
        tracked = _Progress(job.policy, bar)
        for model, read, sample in (
            (job.error, job.setup.metrics is not None, SAMPLE_TRIALS),
            (job.no_error, _bound_offline(cfg, job), 0),
        ):
            gen = torch.Generator(device=device).manual_seed(cfg.sweep.seed + 1)
            runs.append(
                simulate(
                    job.plant,
                    tracked,
                    x0,
                    model,
                    gen,
                    keep=("states" if read else "costs") if fits else "totals",
                    memory_budget=working,
                    steps=steps,
                    process_noise=job.process_noise,
                    sample_states=sample if fits else 0,
                )
            )
    return runs


def _bound_offline(cfg, job: Parts) -> bool:
    """Whether the theorem's bound is estimated along the job's offline closed loops (a Gibbs
    sampler under a Gaussian error, with no closed form), which then keep their states."""
    closed_form = job.exact and (is_additive_gaussian(job.error) or is_linear_filter(job.error))
    sampled = cfg.bounds and is_gibbs_sampler(job.policy) and is_additive_gaussian(job.error)
    return cfg.sweep.steps is None and not closed_form and sampled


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
        "cost_online_ucb95": mean_upper_bound(on, level=0.95, generator=generator),
        "delta_j_ucb95": mean_upper_bound(gap, level=0.95, generator=generator),
    }
    return metrics, {"total_cost_online": on, "total_cost_offline": off}


def _trial_metrics(job: Parts, online, B: int, S: int) -> dict:
    """The set-up's own per-trial metrics (``Setup.metrics``) as means and standard errors per (β, σ²)."""
    if job.setup.metrics is None:
        return {}
    if online.states is None or online.states.shape[-3] != online.total_cost.shape[-1]:
        print("torchbr: the set-up's metrics skipped: the states exceed sweep.memory_budget, so only totals were kept")
        return {}
    out = {}
    for key, value in job.setup.metrics(online).items():
        value = torch.as_tensor(value).to(online.states.dtype)
        value = value.expand(torch.broadcast_shapes(value.shape, (B, S, value.shape[-1])))
        out[key] = value.mean(-1)
        out[f"{key}_se"] = value.std(-1) / math.sqrt(value.shape[-1])
    return out


def _theory(cfg, job: Parts, offline, metrics: dict, online_totals: torch.Tensor, device):
    """Add the closed forms (LQ policies, in float64 whatever the job's dtype) or the estimated
    bound (Gibbs samplers) to ``metrics``; return β* (exact for LQBR, else by the runner's rule on
    the paired Monte Carlo totals, :func:`torchbr.beta_star.monte_carlo_beta_star`)."""
    monte_carlo = lambda: monte_carlo_beta_star(job.beta, online_totals)  # noqa: E731
    if cfg.sweep.steps is not None:  # a receding horizon: no closed form, no theorem
        return monte_carlo()
    if job.exact and (is_additive_gaussian(job.error) or is_linear_filter(job.error)):
        exact = job if job.beta.dtype == torch.float64 else build.parts(cfg, torch.float64, device, job.controller)
        metrics.update(_exact(cfg, exact, device))
        if isinstance(exact.policy, LQBR) and exact.process_noise is None:
            metrics[WIDE_CURVE] = _wide_curve(exact)
            return exact_beta_star(exact.plant, exact.prior, exact.setup.x0, exact.error)
    elif _bound_offline(cfg, job):
        if offline.states is None:
            print("torchbr: bounds skipped: the offline states exceed sweep.memory_budget, so only totals were kept")
        else:
            # Along the job's own offline closed loops; sampled l_t vary, so the largest is taken (a
            # lower quantile q would force γ ≥ (1 − q)·T).
            along = (offline.states, offline.inputs)
            metrics.update(_bound_columns(cfg, job, device, offline=along, l_quantile=1.0))
    return monte_carlo()


#: The key under which _theory hands the exact wide curve to the job (no set-up metric is named so).
WIDE_CURVE = "_exact_wide_curve"
#: LQBR's exact curve for the figure: β = 10^linspace(−6, 12, 361), decades either side of any grid.
WIDE_LOG10_BETA = (-6.0, 12.0, 361)


def _wide_curve(job: Parts) -> dict:
    """LQBR's exact online cost over :data:`WIDE_LOG10_BETA` and LQR's, per σ² (float64 parts)."""
    start, stop, num = WIDE_LOG10_BETA
    dtype, device = job.beta.dtype, job.beta.device
    finite = 10.0 ** torch.linspace(start, stop, num, dtype=dtype, device=device)
    beta = torch.cat((finite, torch.tensor([math.inf], dtype=dtype, device=device)))
    cost = expected_cost(job.plant, LQBR(job.plant, job.prior, beta[:, None]), job.setup.x0, job.error)
    return {"wide_beta": beta[:-1], "wide_cost": cost[:-1], "wide_lqr_cost": cost[-1]}


def _exact(cfg, job: Parts, device) -> dict:
    """The closed-form columns of a linear-Gaussian policy under Gaussian errors or a Kalman filter,
    from the float64 parts (a float32 job's Monte Carlo stays float32; its closed forms and β* do
    not lose digits)."""
    B, S, W = job.beta.numel(), job.sigma2.numel(), job.process_noise
    x0 = job.setup.x0
    out = {
        "cost_online_exact": expected_cost(job.plant, job.policy, x0, job.error, process_noise=W).expand(B, S),
        "cost_offline_exact": expected_cost(job.plant, job.policy, x0, process_noise=W).reshape(-1, 1).expand(B, S),
    }
    out["delta_j_exact"] = out["cost_online_exact"] - out["cost_offline_exact"]
    if cfg.bounds and isinstance(job.policy, LQBR) and W is None:  # the theorem has no process noise
        out.update(_bound_columns(cfg, job, device, num_trials=cfg.bound_trials))
    return out


def _bound_columns(cfg, job: Parts, device, **how) -> dict:
    """The theorem's columns of the (B, S) grid (:func:`torchbr.bounds.theorem_bound`, ``how`` its
    options): log10 bound, γ, vacuous, the KL, its standard error and its importance sampler's
    effective sample size (∞ in closed form), and how they were computed."""
    gen = torch.Generator(device=device).manual_seed(cfg.sweep.seed + 2)
    rec = theorem_bound(job.plant, job.policy, job.prior, job.setup.x0, job.error, generator=gen, **how)
    B, S = job.beta.numel(), job.sigma2.numel()
    columns = ("log10_bound", "gamma", "vacuous", "kl", "kl_se", "kl_ess")
    return {k: getattr(rec, k).expand(B, S).to(rec.gamma.dtype) for k in columns} | {"bound_method": rec.method}


def _rows(job: Parts, metrics: dict, trials: int) -> list[dict]:
    """One ``metrics.csv`` row per (β, σ²) with every metric, each of shape (B, S)."""
    rows = []
    for i, b in enumerate(job.beta.tolist()):
        for j, s in enumerate(job.sigma2.tolist()):
            row = {"controller": job.controller, "setup": job.name, "beta": b, "sigma2": s}
            row.update({k: float(v[i, j]) for k, v in metrics.items()})
            row["n_trials"] = trials
            rows.append(row)
    return rows


def _write(cfg, job: Parts, out_dir: Path, rows: list[dict], results: dict, summary: dict) -> None:
    """config.yaml, results.pt, summary.json, TensorBoard and figures, then metrics.csv."""
    out_dir.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out_dir / "config.yaml", OmegaConf.to_yaml(cfg, resolve=True))
    # Own, compact CPU copies: a saved view would drag its whole storage along.
    results = {k: v.detach().cpu().clone() for k, v in results.items()}
    atomic_torch_save(out_dir / "results.pt", results)
    atomic_write_text(out_dir / "summary.json", json_text(summary))
    if cfg.tensorboard or cfg.figures:
        from torchbr.runner.tensorboard_log import log_job

        log_job(cfg, out_dir, rows, results, summary, job.setup.figure)
    atomic_write_csv(out_dir / METRICS, rows)
