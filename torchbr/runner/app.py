"""The ``torchbr`` command: a Hydra app over the configs in ``conf/``.

    torchbr                                   # experiment=paper_linear
    torchbr experiment=paper_quadrotor_quick
    torchbr --config-dir DIR experiment=NAME  # a set-up, controller or error model of your own
    torchbr -m controller=lqr,lqbr error.sigma2=0,1,4,9 hydra/launcher=joblib

Set ``TORCHBR_CONFIG_DIR`` to replace the shipped config folder (``--config-dir`` adds one of
yours). A bad config ends a single run with one
``torchbr: error: …`` line and exit status 2; in a multirun the failing job records its error in
its folder (``error.txt``), the others finish, and the sweep exits non-zero naming it.
"""

from __future__ import annotations

import os
import signal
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
#: The config groups of the command (their options are picked with GROUP=OPTION).
GROUPS = ("setup", "controller", "error", "sweep", "task")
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
    """Errors a config can show before any work: keys the schema lacks, a job without its parts."""
    extra = unknown_keys(cfg)
    if extra:
        raise errors.ConfigError(
            f"{', '.join(extra)}: unknown config key{'s' if len(extra) > 1 else ''} (the schema is "
            f"closed, '+' cannot add keys; check the spelling)"
        )
    groups = ("task",) if cfg.task is not None else ("setup", "controller", "error")
    for group in groups:
        node = cfg[group]
        if node is None:
            raise errors.ConfigError(f"{group}: missing; pick an option ({group}=NAME) or give {group}._target_")
        if not OmegaConf.is_dict(node) or "_target_" not in node:
            raise errors.ConfigError(f"{group}._target_: missing; {group} needs a node naming what to build")


def job_dir(name: str, overrides) -> str:
    """A job's folder name: ``name`` (the experiment's), then the overrides that differ from the
    preset (not ``experiment=``, ``hydra.*``, ``force`` or ``progress``): the options picked first,
    then the groups' keys, then the job's own settings; a long value cut to its file name or its
    first characters, a long whole ended by a hash of it. A run's folder is never inside another's."""
    import hashlib

    picked, keys, flags = [], [], []
    for item in overrides or ():
        key, _, value = str(item).lstrip("+~").partition("=")
        if key in ("experiment", "force", "progress") or key.startswith(("hydra.", "hydra/")) or key == "hydra":
            continue
        if len(value) > 24:
            value = Path(value).name if "/" in value and len(Path(value).name) <= 24 else value[:20] + "…"
        kind = picked if key in GROUPS else keys if "." in key else flags
        kind.append(f"{key.replace('/', '_')}={value}")
    text = ",".join(picked + keys + flags)
    if len(text) > 80:
        whole = ",".join(map(str, overrides))
        text = text[:70] + "-" + hashlib.sha1(whole.encode()).hexdigest()[:8]
    return f"{name}-{text}" if text else name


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
        try:
            check(cfg)
            run_job(cfg, out_dir)
            FINISHED.append(out_dir)
            (out_dir / ERROR).unlink(missing_ok=True)
        except Exception as exc:
            errors.reraise_interrupt(exc)
            raise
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


#: The groups whose keys set a target's arguments: ``GROUP.KEY=VALUE`` on the command line sets
#: the key whether or not the preset lists it (the job checks it against the target's signature).
ARGUMENT_GROUPS = ("setup", "controller", "error", "task")


def cli_overrides(args: list[str]) -> list[str]:
    """The command line with ``GROUP.KEY=VALUE`` of :data:`ARGUMENT_GROUPS` as ``++GROUP.KEY=VALUE``
    (set or add), so an argument the preset leaves at its default is set like any other."""
    out = []
    for arg in args:
        key = arg.split("=", 1)[0]
        plain = "=" in arg and not arg.startswith(("-", "+", "~"))
        if plain and "." in key and key.split(".", 1)[0] in ARGUMENT_GROUPS:
            arg = "++" + arg
        out.append(arg)
    return out


def main(experiment: str | None = None) -> None:
    """The ``torchbr`` command; with ``experiment``, the command for that preset (a script's
    ``main(experiment="double_slit")`` is ``torchbr experiment=double_slit`` with its arguments)."""
    if experiment is not None and not any(a.startswith("experiment=") for a in sys.argv[1:]):
        sys.argv[1:1] = [f"experiment={experiment}"]
    register()
    errors.install()
    OmegaConf.register_new_resolver("torchbr_dir", job_dir, replace=True)
    # A user's module beside their configs is importable, here and in every launcher's workers.
    cwd = os.getcwd()
    if cwd not in sys.path:
        sys.path.insert(0, cwd)
    os.environ["PYTHONPATH"] = os.pathsep.join(p for p in (cwd, os.environ.get("PYTHONPATH")) if p)
    sys.argv[1:] = cli_overrides(sys.argv[1:])
    signal.signal(signal.SIGINT, errors.on_sigint)
    try:
        hydra.main(config_path=str(config_dir()), config_name="config", version_base="1.3")(task)()
    except KeyboardInterrupt:
        print(f"torchbr: {interrupted_line()}", file=sys.stderr)
        sys.exit(errors.INTERRUPTED)


if __name__ == "__main__":
    main()
