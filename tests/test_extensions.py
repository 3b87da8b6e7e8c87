"""The C++ kernel cache is keyed by what a build is made from: two checkouts of different source
sharing one cache each load their own build, whatever the files' dates, and an unchanged source
loads its build without rebuilding."""

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import needs_compiler

pytestmark = [needs_compiler, pytest.mark.integration]

# A plain CPython module (no torch headers: it builds in a second) whose answer comes from a header.
SOURCE = """
#include <Python.h>
#include "marker.h"
#define STR2(x) #x
#define STR(x) STR2(x)
#define CAT2(a, b) a##b
#define CAT(a, b) CAT2(a, b)
static PyObject* marker(PyObject*, PyObject*) { return PyLong_FromLong(MARKER); }
static PyMethodDef methods[] = {{"marker", marker, METH_NOARGS, ""}, {nullptr, nullptr, 0, nullptr}};
static PyModuleDef def = {PyModuleDef_HEAD_INIT, STR(TORCH_EXTENSION_NAME), nullptr, -1, methods};
PyMODINIT_FUNC CAT(PyInit_, TORCH_EXTENSION_NAME)(void) { return PyModule_Create(&def); }
"""

LOAD = "import sys; from torchbr.extensions import load; m = load(sys.argv[1]); print(m.marker(), m.__file__)"


def checkout(folder: Path, marker: int) -> Path:
    folder.mkdir()
    (folder / "kernel.cpp").write_text(SOURCE)
    (folder / "marker.h").write_text(f"#define MARKER {marker}\n")
    return folder / "kernel.cpp"


def load_in_a_fresh_process(source: Path, cache: Path) -> tuple[int, Path]:
    env = dict(os.environ, TORCH_EXTENSIONS_DIR=str(cache))
    proc = subprocess.run(
        [sys.executable, "-c", LOAD, str(source)], capture_output=True, text=True, env=env, timeout=600
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    marker, library = proc.stdout.split()
    return int(marker), Path(library)


def test_two_sources_share_one_cache_and_each_process_maps_its_own_build(tmp_path):
    cache = tmp_path / "cache"
    first, second = checkout(tmp_path / "a", 1), checkout(tmp_path / "b", 2)  # they differ in a header only
    assert load_in_a_fresh_process(first, cache)[0] == 1
    assert load_in_a_fresh_process(second, cache)[0] == 2
    builds = sorted(p for p in cache.iterdir() if not p.name.startswith("."))
    assert len(builds) == 2
    stamps = {lib: lib.stat().st_mtime_ns for lib in cache.rglob("*.so")}
    # Dates do not decide: the first checkout's files made newer than every build, the second's older.
    future, past = time.time() + 10**6, 10**6
    for path, when in ((first, future), (first.with_name("marker.h"), future)):
        os.utime(path, (when, when))
    for path in (second, second.with_name("marker.h")):
        os.utime(path, (past, past))
    marker, library = load_in_a_fresh_process(first, cache)
    assert marker == 1 and library in stamps
    assert load_in_a_fresh_process(second, cache)[0] == 2
    assert {lib: lib.stat().st_mtime_ns for lib in cache.rglob("*.so")} == stamps  # nothing was rebuilt
    # An edited header is a new build, beside the others.
    (tmp_path / "a" / "marker.h").write_text("#define MARKER 3\n")
    assert load_in_a_fresh_process(first, cache)[0] == 3
    assert len([p for p in cache.iterdir() if not p.name.startswith(".")]) == 3


def test_an_interrupted_build_leaves_nothing_that_a_later_one_trusts_or_waits_for(tmp_path):
    from torchbr.extensions import build_key

    cache = tmp_path / "cache"
    source = checkout(tmp_path / "a", 7)
    # What a killed build leaves: its private folder with a lock and a half-written library.
    name = f"torchbr_kernel_{build_key(source)}"
    stale = cache / f".{name}-killed"
    stale.mkdir(parents=True)
    (stale / "lock").touch()
    (stale / f"{name}.so").write_bytes(b"half a library")
    assert load_in_a_fresh_process(source, cache)[0] == 7


def test_the_key_covers_the_source_its_headers_and_the_flags(tmp_path):
    from torchbr.extensions import build_key, included

    source = checkout(tmp_path / "a", 1)
    assert included(source) == [(tmp_path / "a" / "marker.h").resolve()]
    key = build_key(source)
    assert build_key(source, ["-DEXTRA"]) != key
    source.write_text(SOURCE + "\n// an edit\n")
    assert build_key(source) != key
    shipped = Path(__file__).resolve().parents[1] / "torchbr" / "csrc" / "svgd_quadrotor.cpp"
    assert {p.name for p in included(shipped)} == {"stein.h", "vector_math.h", "workers.h"}


def test_a_failed_build_names_the_option_and_what_runs_instead(tmp_path, monkeypatch):
    import torchbr.extensions as ext

    monkeypatch.setattr(ext, "CSRC", tmp_path)
    ext._module.cache_clear()
    (tmp_path / "broken.cpp").write_text("this is not C++\n")
    monkeypatch.setenv("TORCH_EXTENSIONS_DIR", str(tmp_path / "cache"))
    try:
        with pytest.raises(ext.KernelBuildError, match="backend='native': building the C.. kernel broken.cpp failed"):
            ext.extension("broken", "backend='native'", "backend='eager' runs without it")
    finally:
        ext._module.cache_clear()
    assert not [p for p in (tmp_path / "cache").iterdir() if not p.name.startswith(".")]
