"""Helpers of the benchmark scripts: medians after warm-up and JSON reports."""

from __future__ import annotations

import json
import statistics
import time
from typing import Callable


def median_seconds(fn: Callable[[], object], repeats: int, warmup: int = 3) -> float:
    """Median wall time of ``fn()`` over ``repeats`` calls after ``warmup`` untimed calls."""
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def report(results: dict, path: str | None) -> None:
    """Print ``results`` as JSON and also write it to ``path`` when given."""
    text = json.dumps(results, indent=2)
    print(text)
    if path:
        with open(path, "w") as fh:
            fh.write(text + "\n")
