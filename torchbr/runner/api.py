"""The runner from Python: :func:`run` composes and runs a job exactly as the ``torchbr`` command
does (the same configs, overrides, checks, folder and rerun rule) and returns its results;
:func:`load` reads a finished job's folder.

    from torchbr.runner import run
    result = run("paper_linear", "sweep.trials=200")
    result.rows[0]["cost_online"], result.summary["beta_star"], result.tensors["cost_online"]
"""

from __future__ import annotations

import json
import os
import sys
from dataclasses import dataclass, field
from pathlib import Path

import torch

from torchbr.files import read_csv
from torchbr.runner.job import JOB, METRICS

RESULTS = "results.pt"
SUMMARY = "summary.json"


@dataclass
class Result:
    """A finished job.

    Attributes:
        folder: its output folder.
        rows: ``metrics.csv``, one dict per row, numbers as floats (``inf``, ``nan`` included).
        summary: ``summary.json`` (β* per σ², timings, settings).
        skipped: whether this call found the job finished and did not redo it.
    """

    folder: Path
    rows: list[dict]
    summary: dict
    skipped: bool = False
    _tensors: dict | None = field(default=None, repr=False)

    @property
    def tensors(self) -> dict[str, torch.Tensor]:
        """``results.pt`` of a control job: β (B,), σ² (S,), every metric (B, S), β* (S,) and a
        sample of the closed loops; a task's job has none (an empty dict)."""
        if self._tensors is None:
            path = self.folder / RESULTS
            self._tensors = torch.load(path, weights_only=True) if path.exists() else {}
        return self._tensors

    def column(self, name: str) -> torch.Tensor:
        """One column of ``rows`` as a float64 tensor (R,)."""
        if self.rows and name not in self.rows[0]:
            raise KeyError(f"{name}: not a column of {self.folder / METRICS}; it has {', '.join(self.rows[0])}")
        return torch.tensor([float(r[name]) for r in self.rows], dtype=torch.float64)


def _value(text: str):
    try:
        return float(text)
    except ValueError:
        return text


def load(folder) -> Result:
    """The results of the finished job in ``folder``.

    Raises:
        FileNotFoundError: the folder holds no finished job (no ``job.json`` and ``metrics.csv``).
    """
    folder = Path(folder)
    if not ((folder / JOB).exists() and (folder / METRICS).exists()):
        raise FileNotFoundError(f"{folder}: no finished torchbr job here (no {JOB} and {METRICS})")
    rows = [{k: _value(v) for k, v in row.items()} for row in read_csv(folder / METRICS)]
    summary = json.loads((folder / SUMMARY).read_text()) if (folder / SUMMARY).exists() else {}
    return Result(folder, rows, summary)


def _composed(experiment: str, given: list[str], config_dir):
    """The job's config for ``experiment`` and the overrides ``given``, checked as the command checks
    it, with Hydra's part set as the job's ``HydraConfig`` and taken out of the config.

    Raises:
        ConfigError: a config the runner refuses, or one that Hydra cannot compose.
    """
    from hydra import compose, initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra
    from hydra.core.hydra_config import HydraConfig
    from hydra.errors import HydraException
    from omegaconf import open_dict
    from omegaconf.errors import OmegaConfBaseException

    from torchbr.runner import app, errors
    from torchbr.runner.config import register

    register()
    if os.getcwd() not in sys.path:
        sys.path.insert(0, os.getcwd())
    args = app.cli_overrides([f"experiment={experiment}", *given])
    if config_dir is not None:
        args.append(f"hydra.searchpath=[file://{Path(config_dir).resolve()}]")
    GlobalHydra.instance().clear()
    try:
        with initialize_config_dir(config_dir=str(app.config_dir()), version_base="1.3"):
            cfg = compose(config_name="config", overrides=args, return_hydra_config=True)
        HydraConfig.instance().set_config(cfg)
        with open_dict(cfg):
            del cfg["hydra"]
        app.check(cfg)
    except (HydraException, OmegaConfBaseException) as exc:
        raise errors.ConfigError(errors.message(exc)) from exc
    return cfg


def run(experiment: str = "paper_linear", *overrides: str, out_dir=None, config_dir=None) -> Result:
    """Run ``torchbr experiment=EXPERIMENT OVERRIDES…`` in this process.

    Args:
        experiment: a preset of ``conf/experiment`` (or of ``config_dir``).
        *overrides: command-line overrides, ``GROUP=OPTION`` or ``KEY=VALUE``, as for ``torchbr``.
        out_dir: the job's folder; None: ``outputs/NAME-OVERRIDES`` under the current folder, as
            the command names it.
        config_dir: a folder of the user's own options, as ``--config-dir`` (its modules
            importable from the current folder, as for the command).

    Returns:
        The job's :class:`Result`; a folder that already holds this config's finished job is
        read, not redone (``force=true`` reruns it).

    Raises:
        ValueError: a config the runner refuses (a ``ConfigError`` naming the key), or one that
            Hydra cannot compose (an unknown option or key).
    """
    from hydra.core.hydra_config import HydraConfig

    from torchbr.runner import app
    from torchbr.runner.job import run_job

    given = list(overrides)
    hydra = HydraConfig.instance()
    previous = hydra.cfg
    try:
        cfg = _composed(experiment, given, config_dir)
        folder = Path(out_dir) if out_dir is not None else Path("outputs") / app.job_dir(cfg.name, given)
        done = run_job(cfg, folder)
    finally:  # code after the job, or outside a job, does not see this job's Hydra config
        hydra.cfg = previous
    result = load(folder)
    result.skipped = done["skipped"]
    return result
