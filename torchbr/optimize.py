"""Batched bounded scalar minimisation: a grid to bracket the global minimum, then golden section."""

from __future__ import annotations

import math
from typing import Callable

import torch

_INV_PHI = (math.sqrt(5.0) - 1.0) / 2.0


def golden_section(
    f: Callable[[torch.Tensor], torch.Tensor], lo: torch.Tensor, hi: torch.Tensor, iterations: int = 80
) -> tuple[torch.Tensor, torch.Tensor]:
    """Minimise f on [lo, hi] elementwise; f maps a tensor of lo's shape to values of that shape.

    Every element runs its own search in the same batched calls of f. Returns (argmin, min)
    after the bracket has shrunk by 0.618^iterations (exact for unimodal f on the bracket).
    """
    a, b = lo.clone(), hi.clone()
    c, d = b - _INV_PHI * (b - a), a + _INV_PHI * (b - a)
    fc, fd = f(c), f(d)
    for _ in range(iterations):
        left = fc < fd
        b = torch.where(left, d, b)
        a = torch.where(left, a, c)
        new = torch.where(left, b - _INV_PHI * (b - a), a + _INV_PHI * (b - a))
        fnew = f(new)
        c, d, fc, fd = (
            torch.where(left, new, d),
            torch.where(left, c, new),
            torch.where(left, fnew, fd),
            torch.where(left, fc, fnew),
        )
    x = torch.where(fc < fd, c, d)
    return x, torch.minimum(fc, fd)


def grid_then_golden(
    f: Callable[[torch.Tensor], torch.Tensor],
    lo: float,
    hi: float,
    shape: torch.Size,
    *,
    grid: int = 101,
    iterations: int = 80,
    dtype=torch.float64,
    device=None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Global bounded minimisation of f over [lo, hi] for a batch of independent problems.

    f maps points of shape (*P, *shape) (for any leading P) to values of the same shape. A grid
    of ``grid`` points finds the best cell for each problem; golden section refines within the
    two neighbouring cells. Returns (argmin, min), each of ``shape``.
    """
    pts = torch.linspace(lo, hi, grid, dtype=dtype, device=device)
    vals = f(pts.reshape((grid,) + (1,) * len(shape)).expand((grid,) + tuple(shape)))
    best = vals.argmin(0)
    step = (hi - lo) / (grid - 1)
    centre = pts[best]
    left = (centre - step).clamp(min=lo)
    right = (centre + step).clamp(max=hi)
    x, fx = golden_section(f, left, right, iterations)
    grid_min = vals.gather(0, best[None])[0]
    better = grid_min < fx
    return torch.where(better, centre, x), torch.where(better, grid_min, fx)
