"""Recomputation per step, for gradients of long closed loops within memory.

A step run through :func:`recomputed` keeps none of its intermediate tensors for back-propagation
(``torch.utils.checkpoint``, non-reentrant): they are computed again when the gradient reaches the
step, with the step's draws from its ``torch.Generator`` replayed, so the gradient is the same and
what stays in memory is the loop's states and inputs, not every controller's samples or particles.
"""

from __future__ import annotations

from typing import Callable

import torch
from torch.utils.checkpoint import checkpoint


def recomputed(fn: Callable, generator: torch.Generator | None) -> Callable:
    """``fn`` run under ``torch.utils.checkpoint``, its draws from ``generator`` replayed.

    The generator's state is taken now: the recomputation during back-propagation starts from it
    and leaves the generator where back-propagation found it. Without a generator the default
    generators' states are replayed by the checkpoint itself (``preserve_rng_state``).

    Args:
        fn: the step, ``fn(*tensors)``; it must not change state that a later step reads.
        generator: the ``torch.Generator`` of its draws, or None.

    Returns:
        A function of ``fn``'s arguments with ``fn``'s outputs.
    """
    saved = None if generator is None else generator.get_state()
    calls = 0

    def replay(*args):
        nonlocal calls
        calls += 1
        if saved is None or calls == 1:  # the forward pass
            return fn(*args)
        now = generator.get_state()
        generator.set_state(saved)
        try:
            return fn(*args)
        finally:
            generator.set_state(now)

    return lambda *args: checkpoint(replay, *args, use_reentrant=False, preserve_rng_state=True)
