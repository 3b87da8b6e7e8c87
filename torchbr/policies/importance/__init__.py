"""Importance sampling's engines (:mod:`torchbr.backends`): ``compiled`` (one torch.compile graph
per batch shape for a whole closed loop) and ``eager`` (plain torch, any system)."""

from __future__ import annotations

from torchbr import backends
from torchbr.policies.importance.compiled import CompiledSampling
from torchbr.policies.importance.eager import EagerSampling
from torchbr.policies.importance.engine import Engine, Request, weigh

#: The engines, fastest first.
ENGINES: dict[str, type[Engine]] = {e.name: e for e in (CompiledSampling, EagerSampling)}
BACKENDS = backends.names(ENGINES)

__all__ = ["BACKENDS", "ENGINES", "CompiledSampling", "EagerSampling", "Engine", "Request", "weigh"]
