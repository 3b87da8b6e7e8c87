"""The engines that run SV-MPC's optimisation, what each can serve, and ``backend="auto"``.

- ``eager``: any dynamics and cost modules, any ``torch.optim`` optimiser, any device;
- ``compiled``: each iteration as one ``torch.compile`` graph (:class:`torchbr.fused.FusedSVGD`),
  for the planar quadrotor with a quadratic cost, the standard variant, on any device;
- ``native``: the whole Adam loop in C++ (:class:`torchbr.native_svgd.NativeSVGD`), for the planar
  quadrotor with a quadratic cost, Adam, on the CPU, where a C++ compiler and ninja exist.

``auto`` picks the fastest that serves the request: ``native`` on a CPU, ``compiled`` on a GPU,
else ``eager``. A request that an engine cannot serve is a ``ValueError`` naming ``backend``, what
the engine serves and what would work.
"""

from __future__ import annotations

import importlib.util
import os
import shutil

import torch

from torchbr.costs import QuadraticCost
from torchbr.problem import Problem
from torchbr.systems.quadrotor import PlanarQuadrotor

BACKENDS = ("auto", "eager", "compiled", "native")

SERVES = {
    "eager": "any system, optimiser and device",
    "compiled": "the planar quadrotor with a quadratic cost (variant 'standard'), on any device",
    "native": "the planar quadrotor with a quadratic cost, with Adam, on the CPU, where a C++ compiler and ninja exist",
}


def has_compiler() -> bool:
    """Whether the native kernel can be built here: a C++ compiler and ninja."""
    return bool(shutil.which(os.environ.get("CXX", "c++")) and importlib.util.find_spec("ninja"))


def unsupported(backend: str, problem: Problem, optimizer, device: torch.device, variant: str) -> str | None:
    """Why ``backend`` cannot serve this request, or None if it can."""
    if backend == "eager":
        return None
    if not (isinstance(problem.dynamics, PlanarQuadrotor) and isinstance(problem.cost, QuadraticCost)):
        return f"this problem is {type(problem.dynamics).__name__} with {type(problem.cost).__name__}"
    if backend == "compiled":
        return "the paper variant has no compiled engine" if variant == "paper" else None
    if optimizer != "adam":
        return f"the optimizer is {optimizer!r}"
    if device.type != "cpu":
        return f"the device is {device}"
    return None if has_compiler() else "no C++ compiler and ninja were found"


def choose_backend(backend: str, problem: Problem, optimizer, device, variant: str = "standard") -> str:
    """The engine for ``backend`` (resolving ``"auto"``), or a ``ValueError`` saying what would work."""
    if backend not in BACKENDS:
        raise ValueError(f"backend: expected one of {BACKENDS}, got {backend!r}")
    device = torch.device(device)
    if backend == "auto":
        order = ("native", "eager") if device.type == "cpu" else ("compiled", "eager")
        return next(name for name in order if unsupported(name, problem, optimizer, device, variant) is None)
    reason = unsupported(backend, problem, optimizer, device, variant)
    if reason is not None:
        raise ValueError(
            f"backend: {backend!r} serves {SERVES[backend]}, but {reason}; backend='eager' serves {SERVES['eager']}"
        )
    return backend
