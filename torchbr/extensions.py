"""The package's C++ kernels: built with ``torch.utils.cpp_extension`` on first use, then loaded
from the per-machine cache (one entry per torch version, so a build against another torch's ABI
never loads)."""

from __future__ import annotations

import functools
import importlib.util
import os
import platform
import re
import shutil
from pathlib import Path

import torch

CSRC = Path(__file__).resolve().parent / "csrc"


@functools.cache
def has_compiler(ninja: bool = True) -> bool:
    """Whether C++ code can be built here: a C++ compiler (what inductor needs on a CPU) and, with
    ``ninja``, ninja too (what the native kernels' build needs)."""
    return bool(shutil.which(os.environ.get("CXX", "c++")) and (not ninja or importlib.util.find_spec("ninja")))


def _flags() -> list[str]:
    flags = ["-O3", "-march=native", "-fno-math-errno", "-funroll-loops"]
    if platform.machine().lower() in ("x86_64", "amd64"):
        # Some -march=native tunings (AMD Zen 1) split unaligned 256-bit loads and stores in two.
        flags += ["-mno-avx256-split-unaligned-load", "-mno-avx256-split-unaligned-store"]
    return flags


def _cached(name: str, source: Path):
    """The built module when the cache holds one newer than its source (no ninja run), else None."""
    from torch.utils.cpp_extension import _get_build_directory

    built = Path(_get_build_directory(name, verbose=False)) / f"{name}.so"
    newest = max(path.stat().st_mtime for path in [source, *CSRC.glob("*.h")])
    if not built.exists() or built.stat().st_mtime < newest:
        return None
    spec = importlib.util.spec_from_file_location(name, built)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@functools.cache
def _module(stem: str):
    """The module built from ``torchbr/csrc/<stem>.cpp``, loaded once per process."""
    from torch.utils.cpp_extension import load

    source = CSRC / f"{stem}.cpp"
    name = f"torchbr_{stem}_" + re.sub(r"\W", "_", torch.__version__)
    module = _cached(name, source)
    return module if module is not None else load(name=name, sources=[str(source)], extra_cflags=_flags())


def extension(stem: str, who: str, instead: str):
    """The module built from ``torchbr/csrc/<stem>.cpp``; the error raised when the build fails
    names ``who`` (the option that needs it) and what runs ``instead``."""
    try:
        return _module(stem)
    except (OSError, RuntimeError) as exc:
        raise RuntimeError(
            f"{who}: building the C++ kernel {stem}.cpp failed (it needs a C++ compiler and ninja); {instead}"
        ) from exc
