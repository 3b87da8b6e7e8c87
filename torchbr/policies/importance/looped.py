"""The looped engine of importance sampling: the compiled engine's graph with the roll-out as a
loop over chunks of steps (:data:`torchbr.problem.LOOP_CHUNK`), so that the graph holds the same
few steps whatever the horizon.

Its build takes seconds at any horizon (where the compiled engine's unrolled roll-out takes
minutes at a horizon of 100), and a command pays about 0.1 ms per pass of the loop beyond the
arithmetic; horizons up to two chunks are unrolled. The loop carries no gradient: a call where
the estimate, β, the prior or a parameter or buffer of the problem's modules requires grad runs
on the eager engine instead (the same numbers to rounding, and the exact gradient). A tensor
captured in a plain function's closure (``Problem.from_functions``) is not seen: differentiate
through one with ``backend="eager"`` or ``"compiled"``.
"""

from __future__ import annotations

import torch

from torchbr.policies.importance.compiled import CompiledSampling
from torchbr.policies.importance.eager import EagerSampling


class LoopedSampling(CompiledSampling):
    """One compiled graph per batch shape, its roll-out a loop (:meth:`~torchbr.Problem.looped_cost`)."""

    name = "looped"
    serves = (
        "any system whose cost has stage and terminal terms, any device, where torch.compile runs "
        "(a call that needs a gradient runs eagerly)"
    )

    #: inductor's options: the while_loop's graphs cached on disk like any other (its bodies are
    #: submodules of the graph, so they are part of the cache key), keyed by the torch version.
    options = {"unsafe_marked_cacheable_functions": {"torch.ops.higher_order.while_loop": torch.__version__}}

    def __init__(self, problem, prior, proposal, ess_target=None):
        super().__init__(problem, prior, proposal, ess_target)
        self._eager = EagerSampling(problem, prior, proposal, ess_target)
        modules = (problem, prior) if proposal is None else (problem, prior, proposal)
        self._held = [a for m in modules for a in (*m.parameters(), *m.buffers())]

    @classmethod
    def preferred(cls, request) -> bool:
        """``auto`` picks it for a receding horizon (a warm start), where one build serves every command."""
        return request.receding

    def score(self, x_hat, center, xi, drift, t: int, beta, full):
        if torch.is_grad_enabled() and self._needs_grad(x_hat, center, drift, beta):
            return self._eager.score(x_hat, center, xi, drift, t, beta, full)
        with torch.no_grad():
            return super().score(x_hat, center, xi, drift, t, beta, full)

    def _needs_grad(self, *tensors) -> bool:
        """Whether a call's tensors, the prior's or the problem's parameters and buffers require grad."""
        return any(isinstance(a, torch.Tensor) and a.requires_grad for a in (*tensors, *self._held))

    def _costs(self, x0, U, on):
        return self.problem.looped_cost(x0, U, (~on).sum())
