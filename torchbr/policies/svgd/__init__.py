"""SV-MPC's engines: one recipe per iteration (:class:`SteinStep`), three ways to run it.

- ``eager`` (:class:`EagerEngine`): any system, any ``torch.optim`` optimiser, any device;
- ``compiled`` (:class:`CompiledEngine`): each iteration one ``torch.compile`` graph, for any
  system whose cost has stage and terminal terms, on CPU and CUDA;
- ``native`` (:class:`NativeEngine`): the whole Adam loop in C++, for the planar quadrotor with a
  quadratic cost, on the CPU, where a C++ compiler and ninja exist.

``backend="auto"`` picks the fastest that serves the problem and device: ``native``, else
``compiled`` for runs of ``AUTO_COMPILED_ITERATIONS`` iterations or more (its first call
compiles, which pays on long runs), else ``eager``. A request an engine cannot serve is a ``ValueError``
naming ``backend``, what the engine serves and what would work.
"""

from __future__ import annotations

import torch

from torchbr.extensions import has_compiler
from torchbr.policies.svgd.compiled import CompiledEngine
from torchbr.policies.svgd.eager import EagerEngine
from torchbr.policies.svgd.engine import Engine
from torchbr.policies.svgd.native import NativeEngine
from torchbr.policies.svgd.step import SteinStep, beta_masks

ENGINES: dict[str, type[Engine]] = {e.name: e for e in (EagerEngine, CompiledEngine, NativeEngine)}
BACKENDS = ("auto", *ENGINES)


#: ``backend="auto"`` picks the compiled engine from this many iterations per call on (its first call compiles).
AUTO_COMPILED_ITERATIONS = 200


def choose_backend(backend: str, problem, optimizer, device, variant: str = "standard", iterations=None) -> str:
    """The engine for ``backend`` (resolving ``"auto"``: native, else compiled from
    ``AUTO_COMPILED_ITERATIONS`` iterations on, else eager), or a ``ValueError`` saying what would work."""
    if backend not in BACKENDS:
        raise ValueError(f"backend: expected one of {BACKENDS}, got {backend!r}")
    device = torch.device(device)
    serving = [
        n
        for n in ("native", "compiled", "eager")
        if ENGINES[n].unsupported(problem, optimizer, device, variant) is None
    ]
    if backend == "auto":
        if iterations is not None and iterations < AUTO_COMPILED_ITERATIONS and "compiled" in serving:
            serving.remove("compiled")
        return serving[0]
    reason = ENGINES[backend].unsupported(problem, optimizer, device, variant)
    if reason is not None:
        best = serving[0]
        raise ValueError(
            f"backend: {backend!r} serves {ENGINES[backend].serves}, but {reason}; backend={best!r} serves "
            f"{ENGINES[best].serves}" + ("" if best == "eager" else ", and backend='eager' any system")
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
