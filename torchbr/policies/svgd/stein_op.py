"""The Stein direction as a C++ operator (``torchbr::stein_direction``) that the compiled engine
calls inside its graph on the CPU: each problem's particles in cache with the particle index
innermost, the problems over torch's thread pool. It computes what
:func:`torchbr.inference.stein_direction` computes, to rounding (source ``torchbr/csrc/stein_op.cpp``,
built on first use like the native engine's kernel)."""

from __future__ import annotations

import functools

import torch

from torchbr.extensions import extension as build_extension
from torchbr.extensions import has_compiler
from torchbr.inference import check_bandwidth_rule


def extension():
    """The compiled operator's module (built once per machine, then loaded from the cache)."""
    return build_extension("stein_op", "the Stein operator", "the compiled engine uses torch's Stein direction")


@functools.cache
def available() -> bool:
    """Whether the operator can be built or loaded here (a C++ compiler and ninja, and a build that works)."""
    if not has_compiler():
        return False
    try:
        extension()
    except RuntimeError:
        return False
    return True


# Exact strides: inductor hands over the particles and gradients in the layout they were traced
# in (coordinate-first in the compiled engine), which the operator then reads in place.
@torch.library.custom_op("torchbr::stein_direction", mutates_args=(), tags=(torch.Tag.needs_exact_strides,))
def _stein(x: torch.Tensor, grad: torch.Tensor, bandwidth: float, paper: bool) -> torch.Tensor:
    return extension().stein_direction(x, grad, bandwidth, paper)


@_stein.register_fake
def _(x, grad, bandwidth, paper):
    return torch.empty_like(x)


def serves(device: torch.device, bandwidth) -> bool:
    """Whether the operator serves particles on ``device`` with ``bandwidth`` (a rule or a number,
    on the CPU, where it builds). Asked outside the graph: the check loads the extension."""
    return torch.device(device).type == "cpu" and isinstance(bandwidth, (str, int, float)) and available()


def native_stein_direction(x: torch.Tensor, grad_log_p: torch.Tensor, bandwidth="median") -> torch.Tensor:
    """:func:`torchbr.inference.stein_direction` by the C++ operator, for particles where it
    :func:`serves`. x and ∇log p (..., P, d); returns (..., P, d)."""
    check_bandwidth_rule(bandwidth)
    fixed = -1.0 if isinstance(bandwidth, str) else float(bandwidth)
    flat = lambda a: a.reshape((-1,) + x.shape[-2:])  # noqa: E731  (a view where the batch dims merge)
    return _stein(flat(x), flat(grad_log_p.to(x)), fixed, bandwidth == "median_all").view(x.shape)
