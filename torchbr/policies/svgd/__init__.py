"""SV-MPC's engines: one recipe per iteration (:class:`SteinStep`), three ways to run it.

- ``native`` (:class:`NativeEngine`): the whole Adam loop in C++, for the planar quadrotor with a
  quadratic cost, on the CPU, where a C++ compiler and ninja exist;
- ``compiled`` (:class:`CompiledEngine`): each iteration one ``torch.compile`` graph, for any
  system whose cost has stage and terminal terms, on CPU and CUDA;
- ``eager`` (:class:`EagerEngine`): any system, any ``torch.optim`` optimiser, any device.

``backend="auto"`` picks the fastest that serves the problem and device (:mod:`torchbr.backends`):
``native``, else ``compiled`` for runs of ``AUTO_COMPILED_ITERATIONS`` iterations or more (its first
call compiles, which pays on long runs), else ``eager``; when its pick fails to build, it falls
back to the next with one warning. A request an engine cannot serve is a ``ValueError`` naming
``backend``, what the engine serves and what would work. The compiled engine's modules (inductor,
dynamo, the C++ Stein operator) are imported only when it runs.
"""

from __future__ import annotations

from torchbr import backends
from torchbr.policies.svgd.compiled import AUTO_COMPILED_ITERATIONS, CompiledEngine
from torchbr.policies.svgd.eager import EagerEngine
from torchbr.policies.svgd.engine import Engine, Request
from torchbr.policies.svgd.native import NativeEngine
from torchbr.policies.svgd.step import SteinStep, beta_masks

#: The engines, fastest first.
ENGINES: dict[str, type[Engine]] = {e.name: e for e in (NativeEngine, CompiledEngine, EagerEngine)}
BACKENDS = backends.names(ENGINES)


def choose_backend(backend: str, request: Request) -> str:
    """The engine for ``backend`` (resolving ``"auto"``), or a ``ValueError`` saying what would work."""
    return backends.choose(ENGINES, backend, request)


__all__ = [
    "AUTO_COMPILED_ITERATIONS",
    "BACKENDS",
    "ENGINES",
    "CompiledEngine",
    "EagerEngine",
    "Engine",
    "NativeEngine",
    "Request",
    "SteinStep",
    "beta_masks",
    "choose_backend",
]
