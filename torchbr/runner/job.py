"""One job of the runner: a whole β × σ² grid as one batched computation, and its result files.

A job writes into its output folder ``metrics.csv`` (one row per controller, β, σ²),
``results.pt`` (tensors), ``config.yaml`` (resolved), ``summary.json`` (β* per σ²), a TensorBoard
run and figures, and last, atomically, ``job.json`` with the hash of its resolved config, of the
package version and of the source of every user module a target comes from. A folder whose
``job.json`` has this config's hash is finished and a rerun skips it (``force=true`` reruns); a
different hash reruns it.
"""

from __future__ import annotations

import json
from pathlib import Path

import torch
from omegaconf import OmegaConf

from torchbr.files import atomic_write_text, read_csv
from torchbr.runner import targets
from torchbr.runner.errors import ConfigError
from torchbr.runner.tensorboard_log import fresh_log_dir

METRICS = "metrics.csv"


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
    """SHA-256 of the resolved config (without ``UNHASHED``), the package version and the source of
    every user module a target comes from (:func:`torchbr.runner.targets.sources`)."""
    import hashlib

    import torchbr

    record = {"config": hashed_config(cfg), "torchbr": torchbr.__version__, "sources": targets.sources(cfg)}
    return hashlib.sha256(json.dumps(record, sort_keys=True, default=str).encode()).hexdigest()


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


def controller_option(cfg) -> str:
    """The name of the job's controller option (``controller=NAME``), else its target's last name."""
    from hydra.core.hydra_config import HydraConfig

    choice = HydraConfig.get().runtime.choices.get("controller") if HydraConfig.initialized() else None
    return choice if choice and choice != "null" else targets.target_name(cfg.controller).split(".")[-1]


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
    if cfg.task is None and cfg.sweep.tune:
        from torchbr.runner.control import dtype_device
        from torchbr.runner.tuning import tune_job

        rows = tune_job(cfg, out_dir, controller_option(cfg), *dtype_device(cfg))
    elif cfg.task is None:
        from torchbr.runner.control import control_job

        rows = control_job(cfg, out_dir, controller_option(cfg))
    else:
        from torchbr.runner.tasks import run_task

        rows = run_task(cfg, out_dir)
    _finish(out_dir, digest, cfg)
    return {"skipped": False, "rows": rows, "out_dir": str(out_dir)}


def _difference(out_dir: Path, cfg) -> str:
    """Why a finished folder does not match ``cfg``: the keys that changed, where it recorded them."""
    try:
        record = job_record(out_dir)
    except ConfigError:
        return f"its {JOB} is not a readable torchbr job record"
    old = (record or {}).get("config")
    if not isinstance(old, dict):
        return "its config differs from the one there"
    keys = changed_keys(old, json.loads(json.dumps(hashed_config(cfg), default=str)))
    shown = ", ".join(keys[:5]) + (f" and {len(keys) - 5} more" if len(keys) > 5 else "")
    if keys:
        return f"changed: {shown}"
    before = (record or {}).get("sources", {})
    edited = sorted(Path(p).name for p, h in targets.sources(cfg).items() if before.get(p) != h)
    return f"edited: {', '.join(edited)}" if edited else "the package version differs"


def _finish(out_dir: Path, digest: str, cfg) -> None:
    """Mark the job finished with this config: ``job.json`` (its hash and the config), written last."""
    import torchbr

    record = {
        "config_hash": digest,
        "torchbr": torchbr.__version__,
        "config": hashed_config(cfg),
        "sources": targets.sources(cfg),
    }
    atomic_write_text(out_dir / JOB, json.dumps(record, default=str) + "\n")
