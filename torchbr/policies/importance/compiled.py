"""The compiled engine of importance sampling: the samples, p/q, the roll-out and the weights as
one ``torch.compile`` graph for a whole closed loop.

The remaining steps t … T−1 are padded in front to the full horizon T (zero draws, masked out of
the cost, the prior and p/q: :meth:`~torchbr.Problem.masked_cost`), so every step t of a
shrinking horizon, and every step of a receding one, runs the same graph: one compile per batch
shape, not one per step. Inductor, dynamo and the graph pass are imported when it is built.
"""

from __future__ import annotations

import torch

from torchbr import backends
from torchbr.policies.importance.engine import Engine, weigh
from torchbr.policies.svgd.compiled import compile_unsupported


class CompiledSampling(Engine):
    """One compiled graph per batch shape for any system whose cost has stage and terminal terms."""

    name = "compiled"
    options: dict = {}  # inductor's, beyond the stacked-state pass
    serves = "any system whose cost has stage and terminal terms, any device, where torch.compile runs"

    def __init__(self, problem, prior, proposal, ess_target=None):
        super().__init__(problem, prior, proposal, ess_target)
        from torchbr.policies.svgd.scalarize import SplitStackedStates  # imports inductor: only when chosen

        self._step = backends.compile_method(
            self._step_impl, post_grad_custom_pre_pass=SplitStackedStates(), **self.options
        )
        self._modules = f"{type(problem.dynamics).__name__} with {type(problem.cost).__name__}"

    @classmethod
    def preferred(cls, request) -> bool:
        """Never ``auto``'s pick: its build grows with the horizon (the looped engine's does not)."""
        return False

    @classmethod
    def unsupported(cls, request) -> str | None:
        if request.adaptive:
            return "the adaptive temperature (ess_target) runs on the eager engine"
        return compile_unsupported(request.problem, request.device)

    def score(self, x_hat, center, xi, drift, t: int, beta, full):
        T, m = self.problem.horizon, self.problem.input_dim

        def padded(a: torch.Tensor) -> torch.Tensor:  # steps 0 … t−1 in front, zeros
            return torch.cat((a.new_zeros(a.shape[:-2] + (t, m)), a), -2) if t else a.contiguous()

        center = padded(center.expand(full + center.shape[-2:]))
        drift = center.new_zeros(full + (1, T, m)) if drift is None else padded(drift.expand(full + drift.shape[-3:]))
        on = torch.arange(T, device=xi.device) >= t
        x_hat = x_hat.expand(full + x_hat.shape[-1:]).contiguous()  # one layout for every step
        U, log_w, plan = backends.run_compiled(
            self._step, self._modules, x_hat, center, padded(xi), drift, on, beta, tuple(full)
        )
        return U[..., t:, :], log_w, plan[..., t:, :]

    def _step_impl(self, x_hat, center, xi, drift, on, beta, full):
        source = self.prior if self.proposal is None else self.proposal
        U = self.problem.saturate(center[..., None, :, :] + source.scale(xi, 0))
        ratio = -((U - self.prior.mean.to(U)) * drift).sum((-1, -2))  # 0 with no drift: the padding has none
        if self.proposal is not None:
            steps = self.prior.step_log_prob(U, 0) - self.proposal.step_log_prob(U, 0)
            ratio = ratio + torch.where(on, steps, torch.zeros_like(steps)).sum(-1)
        costs = self._costs(x_hat[..., None, :], U, on)
        return (U, *weigh(U, costs.expand(full + costs.shape[-1:]), ratio, beta))

    def _costs(self, x0, U, on):
        """The costs (…, K) of the padded samples U (…, K, T, m) from x0 (…, 1, n) over the active steps ``on``."""
        return self.problem.masked_cost(x0, U.unbind(-2), on)
