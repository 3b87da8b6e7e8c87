"""Importance sampling's engines (:mod:`torchbr.backends`): ``looped`` (one torch.compile graph per
batch shape for a whole closed loop, its roll-out a loop over the steps: ``auto``'s pick for a
receding horizon), ``compiled`` (the same graph with the roll-out unrolled: differentiable, built
in a time that grows with the horizon) and ``eager`` (plain torch, any system)."""

from __future__ import annotations

from torchbr import backends
from torchbr.policies.importance.compiled import CompiledSampling
from torchbr.policies.importance.eager import EagerSampling
from torchbr.policies.importance.engine import Engine, Request, weigh
from torchbr.policies.importance.looped import LoopedSampling

#: The engines, fastest first.
ENGINES: dict[str, type[Engine]] = {e.name: e for e in (LoopedSampling, CompiledSampling, EagerSampling)}
BACKENDS = backends.names(ENGINES)

__all__ = ["BACKENDS", "ENGINES", "CompiledSampling", "EagerSampling", "Engine", "LoopedSampling", "Request", "weigh"]
