"""The ``torchbr`` command: a Hydra app over the configs in ``conf/``.

    torchbr                                   # experiment=paper_linear
    torchbr experiment=paper_quadrotor_quick
    torchbr -m controller=lqr,lqbr error.sigma2=0,1,4,9 hydra/launcher=joblib

Set ``TORCHBR_CONFIG_DIR`` to use another config folder.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import hydra
from hydra.core.hydra_config import HydraConfig

from torchbr.runner.config import register

_DEFAULT_CONF = Path(__file__).resolve().parents[2] / "conf"


def config_dir() -> Path:
    """``TORCHBR_CONFIG_DIR`` or the repository's ``conf/`` (an editable install finds it)."""
    path = Path(os.environ.get("TORCHBR_CONFIG_DIR", _DEFAULT_CONF))
    if not (path / "config.yaml").exists():
        raise SystemExit(f"torchbr: error: no config.yaml in {path}; set TORCHBR_CONFIG_DIR to the conf/ folder")
    return path


def task(cfg) -> None:
    from torchbr.runner.job import run_job

    try:
        run_job(cfg, Path(HydraConfig.get().runtime.output_dir))
    except (ValueError, TypeError) as exc:
        print(f"torchbr: error: {exc}".splitlines()[0], file=sys.stderr)
        sys.exit(2)


def main() -> None:
    register()
    hydra.main(config_path=str(config_dir()), config_name="config", version_base="1.3")(task)()


if __name__ == "__main__":
    main()
