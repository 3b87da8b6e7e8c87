"""Freed memory handed back to the system between a job's phases.

Tensors freed by one phase (the closed loops, the bootstrap, the bound) leave pages in the C heap
that the next phase may not fit its own tensors into; glibc's ``malloc_trim`` returns every free
page, so a job's peak resident memory is its largest phase's, not the sum of their fragments. A
C library without ``malloc_trim`` (not glibc) is left as it is.
"""

from __future__ import annotations

import ctypes
import functools


@functools.cache
def _malloc_trim():
    """glibc's ``malloc_trim``, found among the process's own symbols, or None where there is none."""
    try:
        return ctypes.CDLL(None).malloc_trim
    except (OSError, AttributeError):
        return None


def release_free_memory() -> None:
    """Return the C heap's free pages to the system (``malloc_trim(0)``); nothing without glibc."""
    trim = _malloc_trim()
    if trim is not None:
        trim(0)
