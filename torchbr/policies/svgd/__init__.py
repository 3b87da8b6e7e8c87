"""SV-MPC's engines: one recipe per iteration (:class:`SteinStep`), three ways to run it.

- ``eager`` (:class:`EagerEngine`): any system, any ``torch.optim`` optimiser, any device;
- ``compiled`` (:class:`CompiledEngine`): each iteration one ``torch.compile`` graph, for any
  system whose cost has stage and terminal terms, on CPU and CUDA;
- ``native`` (:class:`NativeEngine`): the whole Adam loop in C++, for the planar quadrotor with a
  quadratic cost, on the CPU, where a C++ compiler and ninja exist.

``backend="auto"`` picks the fastest that serves the problem and device: ``native``, else
``compiled``, else ``eager`` (the compiled engine's first call compiles, which pays on long runs;
``docs/performance.md`` has the figures). A request an engine cannot serve is a ``ValueError``
naming ``backend``, what the engine serves and what would work.
"""

from __future__ import annotations

import torch

from torchbr.policies.svgd.compiled import CompiledEngine
from torchbr.policies.svgd.eager import EagerEngine
from torchbr.policies.svgd.engine import Engine, has_compiler
from torchbr.policies.svgd.native import NativeEngine
from torchbr.policies.svgd.step import SteinStep, beta_masks

ENGINES: dict[str, type[Engine]] = {e.name: e for e in (EagerEngine, CompiledEngine, NativeEngine)}
BACKENDS = ("auto", *ENGINES)


def choose_backend(backend: str, problem, optimizer, device, variant: str = "standard") -> str:
    """The engine for ``backend`` (resolving ``"auto"``), or a ``ValueError`` saying what would work."""
    if backend not in BACKENDS:
        raise ValueError(f"backend: expected one of {BACKENDS}, got {backend!r}")
    device = torch.device(device)
    if backend == "auto":
        serving = (
            name
            for name in ("native", "compiled", "eager")
            if ENGINES[name].unsupported(problem, optimizer, device, variant) is None
        )
        return next(serving)
    reason = ENGINES[backend].unsupported(problem, optimizer, device, variant)
    if reason is not None:
        raise ValueError(
            f"backend: {backend!r} serves {ENGINES[backend].serves}, but {reason}; backend='eager' serves "
            f"{EagerEngine.serves}"
        )
    return backend


__all__ = [
    "BACKENDS",
    "ENGINES",
    "CompiledEngine",
    "EagerEngine",
    "Engine",
    "NativeEngine",
    "SteinStep",
    "beta_masks",
    "choose_backend",
    "has_compiler",
]
