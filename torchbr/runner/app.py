"""The ``torchbr`` command: a Hydra app over the configs in ``conf/``.

    torchbr                                   # experiment=paper_linear
    torchbr experiment=paper_quadrotor_quick
    torchbr -m controller=lqr,lqbr error.sigma2=0,1,4,9 hydra/launcher=joblib

Set ``TORCHBR_CONFIG_DIR`` to use another config folder. A bad config ends a single run with one
``torchbr: error: …`` line and exit status 2; in a multirun the failing job records its error in
its folder (``error.txt``), the others finish, and the sweep exits non-zero naming it.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import hydra
from hydra.core.hydra_config import HydraConfig
from hydra.types import RunMode
from omegaconf import OmegaConf
from omegaconf.errors import OmegaConfBaseException

from torchbr.runner import errors
from torchbr.runner.config import register, unknown_keys

_PACKAGE_CONF = Path(__file__).resolve().parents[1] / "conf"
ERROR = "error.txt"
#: Set by the sweep callback for the jobs of one multirun: the file each job appends its folder to.
MANIFEST_ENV = "TORCHBR_SWEEP_MANIFEST"


def config_dir() -> Path:
    """``TORCHBR_CONFIG_DIR`` or the configs shipped with the package (``torchbr/conf``, the
    repository's ``conf/``)."""
    path = Path(os.environ.get("TORCHBR_CONFIG_DIR", _PACKAGE_CONF))
    if not (path / "config.yaml").exists():
        raise SystemExit(f"torchbr: error: no config.yaml in {path}; set TORCHBR_CONFIG_DIR to the conf/ folder")
    return path


def check(cfg) -> None:
    """Errors a config can show before any work: keys the schema lacks, values left missing."""
    from torchbr.runner.build import CONTROLLERS, ConfigError

    extra = unknown_keys(cfg)
    if extra:
        raise ConfigError(
            f"{', '.join(extra)}: unknown config key{'s' if len(extra) > 1 else ''} (the schema is "
            f"closed, '+' cannot add keys; check the spelling)"
        )
    if cfg.task != "control":
        _check_task(cfg)
    elif cfg.params is not None:
        raise ConfigError("params: only experiment tasks take params.* (for instance experiment=double_slit)")
    missing = sorted(OmegaConf.missing_keys(cfg))
    if missing:
        hint = f" (pick one: controller={'|'.join(CONTROLLERS)})" if "controller.name" in missing else ""
        raise ConfigError(f"{', '.join(missing)}: missing value{'s' if len(missing) > 1 else ''}{hint}")


def _check_task(cfg) -> None:
    from torchbr.runner.build import ConfigError
    from torchbr.runner.tasks import tasks

    found = tasks()
    if cfg.task not in found:
        raise ConfigError(f"task: expected control or one of {', '.join(found)}, got {cfg.task!r}")
    if cfg.params is None or OmegaConf.get_type(cfg.params) is not found[cfg.task].RunnerSettings:
        raise ConfigError(f"params: task={cfg.task} needs its settings (run experiment={cfg.task})")
    extra = unknown_keys(cfg.params, found[cfg.task].RunnerSettings, "params.")
    if extra:
        raise ConfigError(
            f"{', '.join(extra)}: unknown key of task {cfg.task} (the schema is closed; check the spelling)"
        )


def task(cfg) -> None:
    from torchbr.runner.job import run_job

    hc = HydraConfig.get()
    out_dir = Path(hc.runtime.output_dir)
    multirun = hc.mode == RunMode.MULTIRUN
    manifest = os.environ.get(MANIFEST_ENV)
    if multirun and manifest:
        with open(manifest, "a") as fh:
            fh.write(f"{out_dir.resolve()}\n")
    try:
        check(cfg)
        run_job(cfg, out_dir)
        FINISHED.append(out_dir)
        (out_dir / ERROR).unlink(missing_ok=True)
    except (ValueError, TypeError, OSError, OmegaConfBaseException) as exc:
        message = errors.message(exc)
        if not multirun:
            errors.fail(message)
        out_dir.mkdir(parents=True, exist_ok=True)
        (out_dir / ERROR).write_text(message + "\n")
        print(f"torchbr: error in {out_dir}: {message}", file=sys.stderr)


#: The output folders of the jobs this process finished, for the line printed after Ctrl-C.
FINISHED: list[Path] = []


def interrupted_line() -> str:
    """What Ctrl-C leaves: the jobs of this sweep (or process) that finished keep their results,
    and a rerun skips them and resumes with the rest."""
    manifest = os.environ.get(MANIFEST_ENV)
    started = (
        [Path(line) for line in Path(manifest).read_text().split()] if manifest and Path(manifest).exists() else []
    )
    from torchbr.runner.job import finished

    done = sorted({p for p in [*started, *FINISHED] if finished(p)})
    if not done:
        return "interrupted before any job finished; nothing was kept, and a rerun starts again"
    if len(done) == 1:
        return f"interrupted: 1 job finished and kept its results (in {done[0]}); a rerun skips it and resumes"
    return (
        f"interrupted: {len(done)} jobs finished and kept their results (in {done[0].parent}); a rerun skips "
        f"them and resumes with the rest"
    )


def main() -> None:
    register()
    errors.install()
    try:
        hydra.main(config_path=str(config_dir()), config_name="config", version_base="1.3")(task)()
    except KeyboardInterrupt:
        print(f"torchbr: {interrupted_line()}", file=sys.stderr)
        sys.exit(errors.INTERRUPTED)


if __name__ == "__main__":
    main()
