"""Every error of the ``torchbr`` command in one line: ``torchbr: error: KEY: what was expected``,
exit status 2, whether it comes from Hydra (a wrong override, key, type or group option), from a
config value the runner checks, or from a folder it cannot write. Ctrl-C ends with one line too,
saying what finished and that a rerun resumes.

Hydra reports its own errors through ``hydra._internal.utils.run_and_report`` (several lines and
exit status 1); :func:`install` puts :func:`report` in its place for this process.
"""

from __future__ import annotations

import functools
import os
import re
import signal
import sys

from hydra.errors import HydraException, MissingConfigException, OverrideParseException
from omegaconf.errors import OmegaConfBaseException

#: The exit status of a bad config, folder or command line.
USAGE = 2
#: The exit status after Ctrl-C (128 + SIGINT).
INTERRUPTED = 130


class ConfigError(ValueError):
    """A config value that does not fit; the runner prints it on one line and exits with status 2."""


_CONVERT = re.compile(r"Value '(.*)' of type '\w+' could not be converted to (\w+)")
_UNKNOWN = re.compile(r"Key '(.+)' not in '(\w+)'")


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip()
    return text.splitlines()[0].strip() if text else type(exc).__name__


def omegaconf_message(exc: OmegaConfBaseException) -> str:
    """``KEY: what was expected`` from an OmegaConf error that carries the key."""
    key = getattr(exc, "full_key", None) or ""
    line = _first_line(exc)
    convert, unknown = _CONVERT.search(line), _UNKNOWN.search(line)
    if convert:
        kind = convert.group(2).lower()
        line = f"expected {'an' if kind[0] in 'aeiou' else 'a'} {kind}, got {convert.group(1)!r}"
    elif unknown:
        schema, name = unknown.group(2), unknown.group(1)
        line = f"unknown config key ({schema} has no {name!r}; the schema is closed: check the spelling)"
    return f"{key}: {line}" if key else line


def _missing_option(exc: MissingConfigException) -> str:
    """``GROUP=NAME: no such option; expected one of …`` (the schemas' ``base_*`` entries left out)."""
    text = str(exc)
    found = re.search(r"Could not find '([^']+)/([^'/]+)'", text)
    listing = text.split("Available options in", 1)[1].split("\n\n")[0] if "Available options in" in text else ""
    listing = listing.split("Config search path")[0]
    options = [o.strip() for o in re.findall(r"^\t(.+)$", listing, re.M)]
    options = [o for o in options if not o.startswith("base_")]
    if not found:
        return _first_line(exc)
    group, name = found.groups()
    listed = f"; expected one of {', '.join(options)}" if options else ""
    return f"{group}={name}: no such option of {group}{listed}"


def message(exc: BaseException) -> str:
    """One line for any error the command reports (no ``torchbr: error:`` prefix)."""
    if isinstance(exc, MissingConfigException):
        return _missing_option(exc)
    if isinstance(exc, OverrideParseException):
        override = getattr(exc, "override", None) or "override"
        return f"{override}: cannot parse this override ({_first_line(exc)}; Hydra's syntax: key=value)"
    cause = exc.__cause__ if isinstance(exc, HydraException) else None
    if isinstance(exc, OmegaConfBaseException) and getattr(exc, "full_key", None):
        return omegaconf_message(exc)
    if isinstance(cause, OmegaConfBaseException):
        return omegaconf_message(cause)
    if isinstance(exc, OSError) and exc.filename:
        return f"{exc.filename}: {exc.strerror or _first_line(exc)}"
    return _first_line(exc)


def fail(text: str) -> None:
    """Print ``torchbr: error: text`` and exit with status 2."""
    print(f"torchbr: error: {text}", file=sys.stderr)
    sys.exit(USAGE)


#: The Ctrl-C signals this process received (see :func:`on_sigint`).
SIGINTS: list[int] = []


def on_sigint(signum, frame) -> None:
    """Python's own Ctrl-C (KeyboardInterrupt), remembered, so that an interrupt that a library
    caught and turned into another error (OmegaConf and Hydra's composition do) is still one."""
    SIGINTS.append(signum)
    signal.default_int_handler(signum, frame)


def reraise_interrupt(exc: BaseException) -> None:
    """Raise KeyboardInterrupt (from ``exc``) if Ctrl-C came before ``exc``: an error raised after
    an interrupt is the interrupt's, whatever a library made of it."""
    if SIGINTS:
        raise KeyboardInterrupt from exc


def report(func):
    """Hydra's ``run_and_report`` for this command: config, override and folder errors end in one
    line and status 2; other exceptions keep Hydra's report (a traceback: a bug to fix); any error
    after Ctrl-C is the interrupt (KeyboardInterrupt)."""
    try:
        return func()
    except (HydraException, OmegaConfBaseException, ConfigError, OSError) as exc:
        reraise_interrupt(exc)
        if os.environ.get("HYDRA_FULL_ERROR") == "1":
            raise
        fail(message(exc))
    except Exception as exc:  # any other: Hydra's own report, unchanged
        reraise_interrupt(exc)
        _HYDRA_REPORT[0](functools.partial(_reraise, exc))


def _reraise(exc: BaseException):
    raise exc


_HYDRA_REPORT: list = []


def install() -> None:
    """Put :func:`report` in place of Hydra's reporter in this process (once)."""
    import hydra._internal.utils as hydra_utils

    if not _HYDRA_REPORT:
        _HYDRA_REPORT.append(hydra_utils.run_and_report)
        hydra_utils.run_and_report = report
