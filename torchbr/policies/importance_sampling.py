"""Self-normalised importance sampling of the sequence-level Gibbs measure (MPPI with λ = 1/β)."""

from __future__ import annotations

import torch
from torch.distributions import MultivariateNormal

from torchbr import backends
from torchbr.checks import check_shape
from torchbr.distributions import box_muller, uniform_pairs
from torchbr.inference import draw_uniform, effective_sample_size, resample
from torchbr.policies.importance import ENGINES, Request
from torchbr.policies.sampler import SequenceSampler, check_positive_int, first_input
from torchbr.policies.sequence_prior import SequencePrior
from torchbr.problem import Problem

#: Values of ``ImportanceSampling(mode=...)``.
MODES = ("sample", "mean")


class ImportanceSampling(SequenceSampler, backends.EngineChoice):
    """Self-normalised importance sampling of the Gibbs measure with prior proposals.

    K = ``num_samples`` sequences U^k ~ p_t, log-weights −βC_t(x̂, U^k) normalised by logsumexp.
    ``mode="sample"`` returns the first input of one resampled U^k (a draw from the weighted
    empirical measure, what the theorem covers); ``mode="mean"`` returns the weighted mean of the
    first inputs (MPPI with λ = 1/β). β = 0 returns a prior sample, β = ∞ the best sample.
    Infinite costs get zero weight; when all K are infinite the weights fall back to uniform (a
    proposal sample). A NaN estimate gives NaN inputs. ``proposal`` (a ``MultivariateNormal`` of
    the prior's shape) draws the sequences from q instead of p, with weights corrected by
    log p(U) − log q(U): the same target, for problems where prior draws rarely have finite cost;
    a tensor of means (…, T, m) instead (one per trial or β, broadcasting like x̂) draws around
    each with the prior's covariances.

    ``warm_start=True`` makes the last call's weighted-mean ``plan`` (one per trial and β) the
    proposal mean of the next: shifted by one step, the new last step at the prior's mean when the
    call is at the same t (a receding horizon, ``simulate(..., steps=N)``), samples drawn around it
    with the prior's covariances and weighted by p/q. With a N(0, σ²I) prior, ``mode="mean"`` and
    β = 1/λ this is MPPI's update (whose first plan is a random draw; here the first call samples
    around the prior's mean). After each call ``plan`` (…, T−t, m), ``log_weights`` (…, K) and
    ``ess`` (…) hold the weighted-mean sequence, the normalised log-weights and the effective
    sample size, with the call's batch (…) = x̂'s leading dims broadcast with β's (inside
    ``simulate``: trials first); :meth:`reset` forgets the plan, and ``simulate`` calls it first.

    Gradients: with ``mode="mean"`` the command is differentiable (the exact gradient of the
    estimator given the draws) with respect to the estimate, β, the cost's and the dynamics'
    tensors and the prior's mean and covariance, on both engines; with ``mode="sample"`` it is the
    pathwise gradient of the selected sample (through the prior's mean and scale and a warm
    start's plan), the selection itself having none, so β and the cost get no gradient. Nothing is
    recorded when nothing requires grad. Without warm start it runs under ``torch.func`` (grad,
    ``vmap`` with ``randomness="same"``, a generator allowed, or ``"different"``, and
    ``functional_call``).

    ``backend`` picks the engine (:mod:`torchbr.policies.importance`): ``"auto"`` (the default)
    runs ``"looped"`` for a receding horizon (``warm_start=True``) and ``"eager"`` otherwise, and
    falls back to eager with one warning if a compile fails. ``"eager"`` is plain torch, any
    system. ``"looped"`` is the samples, p/q, the roll-out (a loop over the steps) and the weights
    as one ``torch.compile`` graph per batch shape for a whole closed loop: a build of seconds on
    the first call whatever the horizon, then a fraction of eager's time per command; a call that
    needs a gradient runs eagerly. ``"compiled"`` is the same graph with the roll-out unrolled:
    differentiable, several times faster than eager on large batches, but its build grows with
    the horizon (tens of seconds at T = 15, minutes at T = 100).

    Args:
        problem: the problem whose sequence-level Gibbs measure is sampled.
        prior: the per-step input prior p_t, a ``MultivariateNormal`` of batch shape (T,) and event
            shape (m,) with positive-definite covariances.
        beta: β, a non-negative float (0 and inf allowed) or a tensor of them (the batch shape).
        num_samples: K, the sequences per call, a positive integer.
        mode: ``"sample"`` (a resampled first input) or ``"mean"`` (the weighted mean, MPPI).
        proposal: None (the prior proposes), a ``MultivariateNormal`` q of the prior's shape, or
            proposal means (…, T, m).
        warm_start: propose around the last call's plan (not with ``proposal``).
        ess_target: None, or a fraction f in (0, 1): each call's temperature is then the one whose
            weights keep an effective sample size of f·K, at most β (an adaptive-temperature
            heuristic; β = ∞ leaves it free). Such a controller targets no fixed Gibbs measure.
        backend: ``"auto"``, ``"looped"``, ``"compiled"`` or ``"eager"``.

    Raises:
        TypeError: ``prior`` (or a non-tensor ``proposal``) is not a ``MultivariateNormal``, or
            ``beta`` is neither a number nor a tensor.
        ValueError: the prior (or proposal) has the wrong shapes or covariances that are not
            positive definite, ``beta`` has negative or NaN entries, ``num_samples`` is not a
            positive integer, ``mode`` is unknown, both ``proposal`` and ``warm_start`` are given,
            ``ess_target`` is not a fraction in (0, 1),
            proposal means do not end in (T, m), or ``backend`` is unknown or does not serve the
            problem and device.
    """

    #: Targets the sequence-level Gibbs measure p(U)·exp(−βC): the theorem's terms are estimated for it.
    targets_gibbs = True

    def __init__(
        self,
        problem: Problem,
        prior: MultivariateNormal,
        beta,
        *,
        num_samples: int,
        mode: str = "sample",
        proposal: MultivariateNormal | torch.Tensor | None = None,
        warm_start: bool = False,
        ess_target: float | None = None,
        backend: str = "auto",
    ):
        super().__init__(problem, prior, beta)
        if ess_target is not None and not (isinstance(ess_target, (int, float)) and 0 < ess_target < 1):
            raise ValueError(f"ess_target: expected None or a fraction of the samples in (0, 1), got {ess_target!r}")
        self.ess_target = None if ess_target is None else float(ess_target)
        if self.ess_target is not None:
            self.targets_gibbs = False  # the temperature changes with every call: no fixed Gibbs measure
        self.num_samples = check_positive_int(num_samples, "num_samples")
        if mode not in MODES:
            raise ValueError(f"mode: expected 'sample' or 'mean', got {mode!r}")
        if warm_start and proposal is not None:
            raise ValueError("proposal: a warm start makes its own proposal; give proposal or warm_start=True")
        self.mode, self.warm_start = mode, bool(warm_start)
        self.proposal = self.proposal_means = None
        if isinstance(proposal, torch.Tensor):
            check_shape(proposal, "proposal", (problem.horizon, problem.input_dim), batch=True)
            self.proposal_means = proposal
        elif proposal is not None:
            self.proposal = SequencePrior(proposal, problem.horizon, problem.input_dim)
        request = Request(problem, self.prior.mean.device, self.ess_target is not None, self.warm_start)
        make = lambda name: ENGINES[name](problem, self.prior, self.proposal, self.ess_target)  # noqa: E731
        self._choose_engine(ENGINES, backend, request, make)
        self.reset()

    def reset(self) -> None:
        """Forget the last call's plan, weights and effective sample size."""
        self.plan = self.log_weights = None

    @property
    def ess(self) -> torch.Tensor | None:
        """Effective sample size 1/Σw² of the last call's weights (…), None before a call."""
        return None if self.log_weights is None else effective_sample_size(self.log_weights)

    def forward(self, x_hat: torch.Tensor, t: int, generator: torch.Generator | None = None) -> torch.Tensor:
        """The input u_t for estimates x̂ (..., n) at step t: a resampled first input or the weighted mean.

        Sets ``plan``, ``log_weights`` (and so ``ess``) for the call's batch.

        Args:
            x_hat: the estimates x̂ (..., n).
            t: the step, an integer in [0, T).
            generator: the ``torch.Generator`` of the samples and the resampling, or None.

        Returns:
            u_t, shape broadcast(x̂'s leading dims, β's shape) + (m,), within the problem's bounds; NaN
            where the estimate is NaN.

        Raises:
            ValueError: ``t`` is not a step in [0, T), ``x_hat`` does not end in n entries or its leading
                dims do not broadcast with β's shape, or (a compiled backend) the problem's modules
                fail under torch.compile (:class:`torchbr.backends.CompileError`).
        """
        t, lead, full, beta = self._start(x_hat, t)
        center, xi, drift = self._draw(t, lead, full, generator, x_hat)
        U, log_w, plan = self._run_engine(
            "ImportanceSampling", lambda engine: engine.score(x_hat, center, xi, drift, t, beta, full)
        )
        # The plan keeps its graph for the next call's warm start (exact gradients through it).
        self.plan, self.log_weights = plan, log_w.detach()
        if self.mode == "mean":  # a mean of saturated samples, clamped again against its rounding
            return self.problem.saturate(plan[..., 0, :])
        u = first_input(U, resample(log_w, draw_uniform(lead + (1,), generator, x_hat)), full)
        return torch.where(torch.isnan(log_w[..., :1]), torch.full_like(u, float("nan")), u)  # NaN in, NaN out

    def _draw(self, t, lead, full, generator, like):
        """The K sequences' centre, their standard normals and the drift of a proposal mean.

        The centre is (…, T−t, m); the standard normals ξ (*lead, K, T−t, m) come from uniforms by
        :func:`torchbr.distributions.box_muller`; the drift S⁻¹(centre − μ) per step is there when
        they are drawn around a mean (the shifted plan or the given means), else None.

        Returns:
            (centre, ξ, drift or None).
        """
        shape = lead + (self.num_samples, self.horizon - t, self.problem.input_dim)
        xi = box_muller(uniform_pairs(shape, generator, like), shape)
        mean = self._shifted_plan(t, full)
        if mean is None and self.proposal_means is not None:
            mean = self.proposal_means[..., t:, :].to(like)
        if mean is None:
            source = self.prior if self.proposal is None else self.proposal
            return source.mean[t:].to(like), xi, None
        prior_mean = self.prior.mean[t:].to(like)
        drift = ((mean - prior_mean)[..., None] * self.prior.precision[t:].to(like)).sum(-2)[..., None, :, :]
        return mean, xi, drift

    def _shifted_plan(self, t: int, full) -> torch.Tensor | None:
        """The last plan shifted by one step to the T − t steps needed now, or None (no warm start).

        Returns:
            The shifted plan (…, T−t, m), or None.
        """
        plan, r = self.plan, self.horizon - t
        if not self.warm_start or plan is None or plan.shape[:-2] != full or plan.shape[-2] not in (r, r + 1):
            return None
        shifted = plan[..., 1:, :]
        if shifted.shape[-2] < r:  # the same t again: the new last step from the prior's mean
            last = self.prior.mean[-1].to(plan).expand(full + (1, plan.shape[-1]))
            shifted = torch.cat((shifted, last), -2)
        return shifted
