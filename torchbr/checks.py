"""Argument checks shared by every module: tensors, shapes, β and positive-definite matrices.

Every failure raises ``ValueError`` (or ``TypeError``) naming the argument, what was expected and
what was received.
"""

from __future__ import annotations

import math
from typing import Sequence

import torch

Tensorish = torch.Tensor | float | int | Sequence


def as_tensor(
    value: Tensorish, name: str, dtype: torch.dtype | None = None, device: torch.device | None = None
) -> torch.Tensor:
    """Convert ``value`` to a floating tensor; non-tensors default to float64 (the LQ default)."""
    if isinstance(value, torch.Tensor):
        out = value
        if not out.is_floating_point():
            out = out.to(torch.float64)
    else:
        try:
            out = torch.as_tensor(value, dtype=torch.float64)
        except (TypeError, ValueError, RuntimeError) as exc:
            raise TypeError(f"{name}: expected a tensor or a number, got {type(value).__name__}") from exc
    if dtype is not None or device is not None:
        out = out.to(dtype=dtype or out.dtype, device=device or out.device)
    return out


def common_dtype(*tensors: torch.Tensor) -> torch.dtype:
    """The promoted floating dtype of several tensors."""
    dtype = tensors[0].dtype
    for t in tensors[1:]:
        dtype = torch.promote_types(dtype, t.dtype)
    return dtype


def check_shape(t: torch.Tensor, name: str, shape: tuple[int | None, ...], batch: bool = False) -> None:
    """Check the trailing dimensions of ``t`` against ``shape`` (None matches any size).

    With ``batch=False`` the tensor must have exactly ``len(shape)`` dimensions.
    """
    ok = t.dim() >= len(shape) if batch else t.dim() == len(shape)
    if ok:
        tail = t.shape[t.dim() - len(shape) :]
        ok = all(s is None or s == d for s, d in zip(shape, tail))
    if not ok:
        want = "(" + ", ".join("*" if s is None else str(s) for s in shape) + ")"
        if batch:
            want = "(..., " + want[1:]
        raise ValueError(f"{name}: expected shape {want}, got {tuple(t.shape)}")


def check_finite(t: torch.Tensor, name: str) -> None:
    if not bool(torch.isfinite(t).all()):
        got = t.detach().cpu().tolist() if t.numel() < 10 else "NaN or inf entries"
        raise ValueError(f"{name}: expected finite values, got {got}")


def check_spd(t: torch.Tensor, name: str, semi: bool = False) -> None:
    """Check that ``t`` (..., k, k) is symmetric and positive definite (or semi-definite)."""
    check_shape(t, name, (None, None), batch=True)
    if t.shape[-1] != t.shape[-2]:
        raise ValueError(f"{name}: expected a square matrix, got shape {tuple(t.shape)}")
    check_finite(t, name)
    d = t.detach()
    scale = d.abs().amax().clamp_min(torch.finfo(d.dtype).tiny)
    tol = 1e3 * torch.finfo(d.dtype).eps * scale
    if bool(((d - d.transpose(-1, -2)).abs() > tol).any()):
        raise ValueError(f"{name}: expected a symmetric matrix")
    if semi:
        ok = bool((torch.linalg.eigvalsh(d) >= -tol).all())
    else:
        ok = bool((torch.linalg.cholesky_ex(d).info == 0).all())
    if not ok:
        kind = "semi-definite" if semi else "definite"
        raise ValueError(
            f"{name}: expected a symmetric positive {kind} matrix; "
            f"smallest eigenvalue {torch.linalg.eigvalsh(d).min().item():.3g}"
        )


def batched(*tensors) -> bool:
    """Whether any of ``tensors`` is batched by ``torch.func.vmap``, where Python cannot branch on a
    tensor's values: the value checks are then skipped (the shape checks still run)."""
    return any(isinstance(t, torch.Tensor) and torch._C._functorch.is_batchedtensor(t) for t in tensors)


def as_beta(beta: Tensorish, name: str = "beta", positive: bool = False) -> torch.Tensor:
    """β as a float64 (or given floating dtype) tensor; inf allowed, NaN and negative values not,
    and 0 only when not ``positive``."""
    expected = (
        "positive inverse temperatures (inf allowed)"
        if positive
        else "non-negative inverse temperatures (0 and inf allowed)"
    )
    if isinstance(beta, float) and math.isnan(beta):
        raise ValueError(f"{name}: expected {expected}, got nan")
    b = as_tensor(beta, name)
    if not batched(b) and (bool(torch.isnan(b).any()) or bool((b < 0).any()) or (positive and bool((b == 0).any()))):
        bad = "negative, zero or NaN entries" if positive else "negative or NaN entries"
        raise ValueError(f"{name}: expected {expected}, got {b.detach().cpu().tolist() if b.numel() < 10 else bad}")
    return b


def check_time(t: int, horizon: int, name: str = "t") -> int:
    if isinstance(t, torch.Tensor):
        if t.numel() != 1:
            raise ValueError(f"{name}: expected an integer time step, got a tensor of shape {tuple(t.shape)}")
        t = int(t.item())
    if not isinstance(t, int) or isinstance(t, bool) or not 0 <= t < horizon:
        raise ValueError(f"{name}: expected an integer time step in [0, {horizon}), got {t!r}")
    return t


def broadcast_batch(**shapes) -> torch.Size:
    """The broadcast of named batch shapes, or a ``ValueError`` naming each and its shape.

    Plain Python over the sizes (``torch.broadcast_shapes`` costs tens of µs a call, and this runs
    at every control step)."""
    out: list[int] = []
    for shape in shapes.values():
        shape = tuple(shape)
        out = [1] * (len(shape) - len(out)) + out
        for i, size in enumerate(shape, start=len(out) - len(shape)):
            if size != out[i] and out[i] != 1 and size != 1:
                listed = ", ".join(f"{name} {tuple(s)}" for name, s in shapes.items())
                raise ValueError(f"batch shapes do not broadcast (right-aligned, like torch tensors): {listed}")
            if out[i] == 1:
                out[i] = size
    return torch.Size(out)


def as_covariance(value, name: str, size: int, dtype: torch.dtype | None = None) -> torch.Tensor:
    """``value`` as a positive semi-definite covariance (..., size, size), or a ``ValueError`` naming it."""
    cov = as_tensor(value, name, dtype=dtype)
    check_shape(cov, name, (size, size), batch=True)
    check_spd(cov, name, semi=True)
    return cov


def input_dtype(x: torch.Tensor, name: str, like: torch.Tensor) -> torch.dtype:
    """The dtype a module computes in for input ``x``: x's own (modules cast their tensors to it);
    a ``ValueError`` if x and the module's tensor ``like`` sit on different devices."""
    if x.device != like.device:
        raise ValueError(
            f"{name}: on device {x.device}, but the module's tensors are on {like.device}; move one with .to()"
        )
    return x.dtype
