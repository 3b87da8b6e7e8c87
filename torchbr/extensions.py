"""The package's C++ kernels: built with ``torch.utils.cpp_extension`` on first use, then loaded
from a cache keyed by what a build is made from.

A build's folder is named by a hash of its source, every header it includes (recursively, by
``#include "…"``), the compiler flags, the compiler, the torch and Python versions and the CPU's
instruction-set flags (the kernels are built with ``-march=native``). Two checkouts or versions of
the package therefore never load each other's build, whatever the files' dates, and an unchanged
source loads its build without running ninja. A build runs in a private temporary folder under the
cache root and is renamed into place when it is complete, so an interrupted build leaves nothing
that a later one would trust or wait for (no lock files).
"""

from __future__ import annotations

import functools
import hashlib
import importlib.util
import os
import platform
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import torch

CSRC = Path(__file__).resolve().parent / "csrc"
_INCLUDE = re.compile(r'^\s*#\s*include\s+"([^"]+)"', re.M)


@functools.cache
def has_compiler(ninja: bool = True) -> bool:
    """Whether C++ code can be built here: a C++ compiler (what inductor needs on a CPU) and, with
    ``ninja``, ninja too (what the native kernels' build needs)."""
    return bool(shutil.which(os.environ.get("CXX", "c++")) and (not ninja or importlib.util.find_spec("ninja")))


def flags() -> list[str]:
    """The C++ compiler flags of every kernel."""
    out = ["-O3", "-march=native", "-fno-math-errno", "-funroll-loops"]
    if platform.machine().lower() in ("x86_64", "amd64"):
        # Some -march=native tunings (AMD Zen 1) split unaligned 256-bit loads and stores in two.
        out += ["-mno-avx256-split-unaligned-load", "-mno-avx256-split-unaligned-store"]
    return out


def included(source: Path) -> list[Path]:
    """The headers ``source`` includes with ``#include "…"``, recursively, relative to each
    including file's folder (those that exist), in a fixed order."""
    seen: dict[Path, None] = {}
    todo = [source]
    while todo:
        path = todo.pop()
        for name in _INCLUDE.findall(path.read_text()):
            header = (path.parent / name).resolve()
            if header.is_file() and header not in seen:
                seen[header] = None
                todo.append(header)
    return sorted(seen)


@functools.cache
def _toolchain() -> str:
    """What else a build depends on: compiler, torch, Python, machine and its CPU's flags."""
    compiler = os.environ.get("CXX", "c++")
    try:
        version = subprocess.run([compiler, "--version"], capture_output=True, text=True, timeout=30).stdout
    except (OSError, subprocess.SubprocessError):
        version = "no compiler"
    cpu = ""
    if os.path.exists("/proc/cpuinfo"):
        cpu = next((line for line in Path("/proc/cpuinfo").read_text().splitlines() if line.startswith("flags")), "")
    return "\n".join([compiler, version, torch.__version__, sys.version, platform.machine(), cpu])


def build_key(source: Path, extra_flags: list[str] | None = None) -> str:
    """The hash that names a build of ``source``: its text, its headers' names and texts, the
    flags and the toolchain (:func:`_toolchain`)."""
    digest = hashlib.sha256()
    for path in [source, *included(source)]:
        digest.update(path.name.encode() + b"\0" + path.read_bytes() + b"\0")
    digest.update("\0".join(flags() + list(extra_flags or [])).encode() + b"\0" + _toolchain().encode())
    return digest.hexdigest()[:20]


def cache_root() -> Path:
    """Where builds live: ``TORCH_EXTENSIONS_DIR`` if set, else torch's default build root."""
    from torch.utils.cpp_extension import get_default_build_root

    return Path(os.environ.get("TORCH_EXTENSIONS_DIR") or get_default_build_root())


def _import(name: str, library: Path):
    spec = importlib.util.spec_from_file_location(name, library)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def load(source: Path):
    """The module built from the C++ file ``source``: its cached build when the cache holds one with
    this :func:`build_key`, else a fresh build (into a private folder, renamed into place)."""
    source = Path(source).resolve()
    key = build_key(source)
    stem = re.sub(r"\W", "_", source.stem)
    name = f"torchbr_{stem}_{key}"
    root = cache_root()
    final = root / name
    if (final / f"{name}.so").is_file():
        return _import(name, final / f"{name}.so")
    from torch.utils.cpp_extension import load as build

    root.mkdir(parents=True, exist_ok=True)
    private = Path(tempfile.mkdtemp(prefix=f".{name}-", dir=root))
    try:
        module = build(name=name, sources=[str(source)], extra_cflags=flags(), build_directory=str(private))
        try:
            private.rename(final)  # atomic; a process that finished first keeps its (identical) build
        except OSError:
            if not (final / f"{name}.so").is_file():
                raise
    finally:
        shutil.rmtree(private, ignore_errors=True)
    return module


@functools.cache
def _module(stem: str):
    """The module built from ``torchbr/csrc/<stem>.cpp``, loaded once per process."""
    return load(CSRC / f"{stem}.cpp")


class KernelBuildError(RuntimeError):
    """A C++ kernel could not be built or loaded; the message names the option that needs it and
    what runs instead."""


def extension(stem: str, who: str, instead: str):
    """The module built from ``torchbr/csrc/<stem>.cpp``; the error raised when the build fails
    names ``who`` (the option that needs it) and what runs ``instead``."""
    try:
        return _module(stem)
    except (OSError, RuntimeError, ImportError, subprocess.SubprocessError) as exc:
        raise KernelBuildError(
            f"{who}: building the C++ kernel {stem}.cpp failed (it needs a C++ compiler and ninja); {instead}"
        ) from exc
