"""The eager engine of importance sampling: plain torch on the remaining steps."""

from __future__ import annotations

from torchbr.policies.importance.engine import Engine, weigh


class EagerSampling(Engine):
    """Samples, p/q, the roll-out (``Problem.sequence_cost``) and the weights in plain torch."""

    name = "eager"
    serves = "any system and device"

    @classmethod
    def unsupported(cls, request) -> str | None:
        return None

    def score(self, x_hat, center, xi, drift, t: int, beta, full):
        source = self.proposal if self.proposal is not None and drift is None else self.prior
        U = self.problem.saturate(center[..., None, :, :] + source.scale(xi, t))
        # Weighted within the bounds: log p/q at the saturated samples (MPPI's convention: the
        # clipped perturbation enters its action cost).
        if drift is not None:
            ratio = -((U - self.prior.mean[t:].to(U)) * drift).sum((-1, -2))
        elif self.proposal is not None:
            ratio = self.prior.log_prob(U, t) - self.proposal.log_prob(U, t)
        else:
            ratio = None
        costs = self.problem.sequence_cost(x_hat[..., None, :], U)
        log_w, plan = weigh(U, costs.expand(full + costs.shape[-1:]), ratio, beta, self.ess_target)
        return U, log_w, plan
