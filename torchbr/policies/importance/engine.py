"""What every importance-sampling engine is: K sequences drawn around a centre, their costs, the
self-normalised weights and the weighted-mean plan; and a statement of what it can serve."""

from __future__ import annotations

import abc
from dataclasses import dataclass

import torch

from torchbr import backends
from torchbr.inference import ess_temperature, log_weights
from torchbr.policies.sequence_prior import SequencePrior
from torchbr.problem import Problem


@dataclass(frozen=True)
class Request:
    """What decides which engine can run an importance sampler: the problem, the device, an
    adaptive temperature, and whether it serves a receding horizon (a warm start)."""

    problem: Problem
    device: torch.device = torch.device("cpu")
    adaptive: bool = False  # an adaptive temperature (ess_target)
    receding: bool = False  # a warm start: one command per step of a receding horizon


def weigh(U: torch.Tensor, costs: torch.Tensor, ratio, beta: torch.Tensor, ess_target: float | None = None):
    """Normalised log-weights (…, K) of costs (…, K) and the weighted-mean plan Σ_k w_k U_k (…, S, m)
    of the samples U (…, K, S, m); ``ratio`` log p/q (…, K) of proposal samples, or None; with
    ``ess_target`` f the temperature of each batch element is the one keeping an effective sample
    size of f·K, at most β (:func:`torchbr.inference.ess_temperature`)."""
    if ess_target is not None:
        beta = ess_temperature(costs, ess_target, beta, log_ratio=ratio)
    log_w = log_weights(costs, beta, dim=-1, log_ratio=ratio)
    return log_w, (log_w.exp()[..., None, None] * U).sum(-3)


class Engine(backends.Engine):
    """Scores K sequences for :class:`~torchbr.ImportanceSampling`.

    The samples are U = centre + L ξ, L the Cholesky factors of ``prior`` (or of ``proposal``,
    a distribution to draw from instead), within the problem's input bounds; their log p/q is
    −Σ_s (U_s − μ_s)ᵀ drift_s when they are drawn around a mean (a shifted plan or given means:
    drift = S⁻¹(centre − μ)), else the difference of the prior's and the proposal's log-densities.
    Subclasses implement :meth:`score`.
    """

    def __init__(
        self, problem: Problem, prior: SequencePrior, proposal: SequencePrior | None, ess_target: float | None = None
    ):
        self.problem, self.prior, self.proposal, self.ess_target = problem, prior, proposal, ess_target

    @abc.abstractmethod
    def score(self, x_hat, center, xi, drift, t: int, beta, full):
        """(U (…, K, T−t, m) within the bounds, normalised log-weights (…, K), the weighted-mean
        plan (…, T−t, m)) at estimates x̂ (…, n) and step t, for the samples centre (…, T−t, m) +
        L ξ, ξ (*lead, K, T−t, m) standard normal; ``drift`` (…, 1, T−t, m) or None (see above);
        β broadcasting to ``full``, the call's batch."""
