"""Memory budgets: split a batch into slices whose working memory stays under a byte budget."""

from __future__ import annotations

import math
import re

#: The default working-memory budget of a batched sweep, in bytes (4 GiB).
DEFAULT_MEMORY_BUDGET = 4 * 2**30

_UNITS = {
    "": 1,
    "b": 1,
    "k": 10**3,
    "kb": 10**3,
    "kib": 2**10,
    "m": 10**6,
    "mb": 10**6,
    "mib": 2**20,
    "g": 10**9,
    "gb": 10**9,
    "gib": 2**30,
    "t": 10**12,
    "tb": 10**12,
    "tib": 2**40,
}


def parse_budget(budget, name: str = "memory_budget") -> int:
    """Bytes from an int, a float or a string such as ``"512MiB"`` or ``"4 GB"``; None is the default."""
    if budget is None:
        return DEFAULT_MEMORY_BUDGET
    if isinstance(budget, str):
        match = re.fullmatch(r"\s*([0-9]*\.?[0-9]+(?:[eE][+-]?[0-9]+)?)\s*([A-Za-z]*)\s*", budget)
        if match is None or match.group(2).lower() not in _UNITS:
            raise ValueError(f"{name}: expected bytes such as 4294967296, '512MiB' or '4GB', got {budget!r}")
        budget = float(match.group(1)) * _UNITS[match.group(2).lower()]
    if isinstance(budget, bool) or not isinstance(budget, (int, float)) or not budget > 0 or math.isinf(budget):
        raise ValueError(f"{name}: expected a positive number of bytes, got {budget!r}")
    return int(budget)


def chunk_slices(length: int, total_bytes: float, budget: int) -> list[slice]:
    """Slices of ``range(length)`` holding at most ``budget`` bytes each when ``total_bytes`` spread
    evenly over the length; one slice when it all fits (``slice(0, 0)`` for no elements), one
    element each at the least."""
    per_item = total_bytes / max(length, 1)
    size = max(1, length if per_item <= 0 else min(length, int(budget // per_item)))
    return [slice(i, min(i + size, length)) for i in range(0, max(length, 1), size)]
