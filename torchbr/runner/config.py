"""Structured configs of the experiment runner, registered in Hydra's ConfigStore.

The YAML files in ``conf/`` extend these schemas (``defaults: [base_<group>]``), so a wrong key
or a wrong type fails with Hydra's message before any work is done.
"""

from __future__ import annotations

import dataclasses
import typing
from dataclasses import dataclass, field
from typing import Any, Optional

from hydra.core.config_store import ConfigStore
from omegaconf import MISSING

from torchbr.runner.tasks import tasks


@dataclass
class SystemConfig:
    """A planar quadrotor problem: ``dynamics`` "linearized" (about hover) or "nonlinear"."""

    name: str = MISSING
    dynamics: str = "linearized"
    dt: float = 0.3
    mass: float = 0.03
    gravity: float = 9.82
    inertia: float = 1.43e-5
    horizon: int = 12
    q: float = 0.1
    r: float = 0.01
    qf: float = 10.0
    x0_mean: list[float] = field(default_factory=lambda: [1.0, -1.0, 0.0, 0.0, 0.0, 0.0])
    x0_std: list[float] = field(default_factory=lambda: [0.1, 0.1, 1e-3, 1e-2, 1e-2, 1e-4])
    error_scale: list[float] = field(default_factory=lambda: [0.25, 0.25, 0.1, 0.25, 0.25, 0.1])


@dataclass
class ControllerConfig:
    """lqr | lqbr | importance_sampling | svmpc | mpc, with the sampler settings."""

    name: str = MISSING
    num_samples: int = 1024
    mode: str = "sample"
    num_particles: int = 16
    iterations: int = 2000
    lr: float = 0.1
    clip: Optional[float] = 1.0
    bandwidth: str = "median"
    optimizer: str = "adam"
    warm_start: bool = False
    backend: str = "eager"  # SV-MPC's engine: eager | compiled | native | auto; importance sampling: eager | compiled
    variant: str = "standard"  # SV-MPC: standard | paper (exactly what the paper's code runs)


@dataclass
class ErrorConfig:
    """``gaussian``: x̂ = x + N(0, σ² diag(scale)); ``replay``: x̂_t = x_t + σ·e_t with the errors e
    of ``file`` (a .pt or .npy array (T, n), one sequence for every trial, or (N, T, n), one per
    trial), so σ² = 1 replays them as they are; ``kalman`` / ``ekf``: a (extended) Kalman filter
    measuring the coordinates ``measured`` with noise σ² diag(scale) on them, ``process_noise`` w
    adding N(0, w·I) to the plant and the filter's model. ``sigma2`` set here fixes one σ²."""

    name: str = "gaussian"
    sigma2: Optional[float] = None
    scale: Optional[list[float]] = None
    file: Optional[str] = None
    measured: Optional[list[int]] = None
    process_noise: Optional[float] = None


@dataclass
class PriorConfig:
    """The LQR input prior: ``floor`` an absolute variance added to every step's input covariance
    (the paper's code: 1e-11); null adds only the jitter the Cholesky factorisation needs."""

    floor: Optional[float] = None


@dataclass
class LogSpace:
    start: float = 1.0
    stop: float = 2.7
    num: int = 50


@dataclass
class SweepConfig:
    """The β grid (``beta`` values plus an optional ``beta_logspace``; 0 and inf allowed), the σ²
    list, trials and seed. ``chunks``/``chunk`` split the β grid across jobs of a multirun;
    ``memory_budget`` (bytes or "512MiB", "4GiB") bounds a job's working memory by slicing β.
    ``steps`` runs N receding-horizon steps (each replanning over the full horizon) instead of the
    shrinking horizon; the closed forms and the bound, which are for the latter, are then left out."""

    beta: list[float] = field(default_factory=list)
    beta_logspace: Optional[LogSpace] = None
    include_zero: bool = False
    include_inf: bool = True
    sigma2: list[float] = field(default_factory=lambda: [0.0, 1.0, 4.0, 9.0])
    trials: int = 1000
    seed: int = 0
    chunks: int = 1
    chunk: int = 0
    memory_budget: str = "4GiB"
    steps: Optional[int] = None  # null: the paper's shrinking horizon; N: N receding-horizon steps


@dataclass
class Config:
    task: str = "control"
    #: The settings of a task other than control (its module's ``RunnerSettings``, set by its preset).
    params: Any = None
    system: SystemConfig = MISSING
    controller: ControllerConfig = MISSING
    error: ErrorConfig = MISSING
    sweep: SweepConfig = MISSING
    prior: PriorConfig = field(default_factory=PriorConfig)
    name: str = "paper_linear"
    device: str = "cpu"
    dtype: str = "float64"
    bounds: bool = True
    bound_trials: int = 1024
    tensorboard: bool = True
    figures: bool = True
    progress: bool = True
    force: bool = False


def register() -> None:
    """Store the schemas: ``base_config``, ``base_<group>`` in each group, and each experiment
    task's settings as ``params/<task>``."""
    cs = ConfigStore.instance()
    cs.store(name="base_config", node=Config)
    for group, node in (
        ("system", SystemConfig),
        ("controller", ControllerConfig),
        ("error", ErrorConfig),
        ("sweep", SweepConfig),
    ):
        cs.store(group=group, name=f"base_{group}", node=node)
    for name, module in tasks().items():
        cs.store(group="params", name=name, node=module.RunnerSettings)


def unknown_keys(cfg, schema=Config, prefix: str = "") -> list[str]:
    """Dotted keys of ``cfg`` that ``schema`` (a dataclass) does not declare, recursively: what
    ``+key=value`` adds to a job's config. The runner treats any as an error (the schema is closed)."""
    hints = typing.get_type_hints(schema)
    names = {f.name for f in dataclasses.fields(schema)}
    out = []
    for key in cfg.keys():
        if key not in names:
            out.append(prefix + str(key))
            continue
        kind = hints[key]
        kind = next((a for a in typing.get_args(kind) if dataclasses.is_dataclass(a)), kind)
        value = cfg[key] if key in cfg and not _missing(cfg, key) else None
        if dataclasses.is_dataclass(kind) and value is not None and hasattr(value, "keys"):
            out += unknown_keys(value, kind, f"{prefix}{key}.")
    return out


def _missing(cfg, key) -> bool:
    from omegaconf import OmegaConf

    return OmegaConf.is_missing(cfg, key)
