"""Structured configs of the experiment runner, registered in Hydra's ConfigStore.

A job's ``setup``, ``controller`` and ``error`` (and an experiment's ``task``) are nodes that name
what to build, ``{_target_: module.callable, key: value, …}`` (:mod:`torchbr.runner.targets`):
their schemas come from their targets' signatures and are checked when the job starts, before any
work. Everything else has a schema here: a wrong key or type fails at composition.
"""

from __future__ import annotations

import dataclasses
import typing
from dataclasses import dataclass, field
from typing import Any, Optional

from hydra.core.config_store import ConfigStore
from omegaconf import MISSING


@dataclass
class LogSpace:
    """β = 10^linspace(start, stop, num)."""

    start: float = MISSING
    stop: float = MISSING
    num: int = MISSING


@dataclass
class SweepConfig:
    """The β grid (``beta`` values plus an optional ``beta_logspace``; 0 and inf allowed), the σ²
    list, trials and seed (the defaults: β = ∞ alone, σ² = 0, 100 trials; the presets in
    ``conf/sweep`` give the paper's grids). ``chunks``/``chunk`` split the β grid across jobs of a multirun;
    ``memory_budget`` (bytes or "512MiB", "4GiB") bounds a job's working memory by slicing β.
    ``steps`` runs N receding-horizon steps (each replanning over the full horizon) instead of the
    shrinking horizon; the closed forms and the bound, which are for the latter, are then left out.
    ``tune`` searches β* within ``tune_budget`` closed loops instead (``tuning.json``)."""

    beta: list[float] = field(default_factory=list)
    beta_logspace: Optional[LogSpace] = None
    include_zero: bool = False
    include_inf: bool = True
    sigma2: list[float] = field(default_factory=lambda: [0.0])
    trials: int = 100
    seed: int = 0
    chunks: int = 1
    chunk: int = 0
    memory_budget: str = "4GiB"
    steps: Optional[int] = None  # null: the shrinking horizon; N: N receding-horizon steps
    tune: bool = False  # true: search β* (torchbr.tune_beta) instead of sweeping the β grid
    tune_budget: int = 100_000  # the search's closed loops, over every β and σ²


@dataclass
class Config:
    """A job. ``setup`` names a callable returning a :class:`torchbr.Setup`; ``controller`` a
    controller class or factory; ``error`` an error model or estimator; ``task`` (instead of the
    three) a function that runs an experiment of its own (the double slit)."""

    setup: Any = None
    controller: Any = None
    error: Any = None
    task: Any = None
    sweep: SweepConfig = MISSING
    name: str = "paper_linear"
    device: str = "cpu"
    dtype: str = "float64"
    bounds: bool = True
    bound_trials: int = 1024
    tensorboard: bool = True
    figures: bool = True
    progress: bool = True
    force: bool = False


#: The groups whose nodes name a target (their keys are checked against its signature).
TARGET_GROUPS = ("setup", "controller", "error", "task")


def register() -> None:
    """Store the schemas: ``base_config`` and ``base_sweep`` in the sweep group."""
    cs = ConfigStore.instance()
    cs.store(name="base_config", node=Config)
    cs.store(group="sweep", name="base_sweep", node=SweepConfig)


def unknown_keys(cfg, schema=Config, prefix: str = "") -> list[str]:
    """Dotted keys of ``cfg`` that ``schema`` (a dataclass) does not declare, recursively into the
    schema's dataclass fields: what ``+key=value`` adds to a job's config. The runner treats any as
    an error (the schema is closed)."""
    from omegaconf import OmegaConf

    hints = typing.get_type_hints(schema)
    names = {f.name for f in dataclasses.fields(schema)}
    out = []
    for key in cfg.keys():
        if key not in names:
            out.append(prefix + str(key))
            continue
        kind = hints[key]
        kind = next((a for a in typing.get_args(kind) if dataclasses.is_dataclass(a)), kind)
        value = cfg[key] if not OmegaConf.is_missing(cfg, key) else None
        if dataclasses.is_dataclass(kind) and value is not None and hasattr(value, "keys"):
            out += unknown_keys(value, kind, f"{prefix}{key}.")
    return out
