"""Sampling-based bounded-rational controllers of the sequence-level Gibbs measure.

At (x̂, t) each controller targets p_t(U)·exp(−β C_t(x̂, U)) over the remaining inputs
U = (u_t, …, u_{T−1}) (see :func:`torchbr.gibbs_sequence`) and applies the first input.
Batching follows the other policies: β's shape is the batch shape and broadcasts against the
leading dims of x̂ (right-aligned); the dims of x̂ left of it (trials) get independent random
numbers, shared across β (common random numbers). Samples and particles are an extra dim just
before the sequence dims: U (..., K, T−t, m). The time loop and the optimiser iterations are the
only Python loops.
"""

from __future__ import annotations

import copy

import torch
from torch import nn
from torch.distributions import MultivariateNormal

from torchbr.checks import as_beta, as_tensor, broadcast_batch, check_shape, check_time
from torchbr.distributions import box_muller, uniform_pairs
from torchbr.extensions import has_compiler
from torchbr.inference import draw_uniform, effective_sample_size, log_weights, resample
from torchbr.policies.descent import check_optimizer, descend
from torchbr.policies.linear_gaussian import noise_shape
from torchbr.policies.sequence_prior import SequencePrior
from torchbr.policies.svgd import ENGINES, SteinStep, choose_backend
from torchbr.policies.svgd.scalarize import SplitStackedStates
from torchbr.problem import Problem

#: Values of ``ImportanceSampling(backend=...)``: plain torch, or the sampling step as one
#: ``torch.compile`` graph per batch shape and t.
IS_BACKENDS = ("eager", "compiled")

#: Values of ``SVMPC(variant=...)``: this package's SV-MPC, and exactly what the paper's code runs.
VARIANTS = ("standard", "paper")

#: The paper code's SV-MPC: the variance added to every step's prior, and the padding's prior
#: N(0, PAPER_PADDING_VAR) on the entries past the remaining steps.
PAPER_PRIOR_JITTER, PAPER_PADDING_VAR = 1e-12, 1e-12


def _check_positive_int(value, name: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ValueError(f"{name}: expected a positive integer, got {value!r}")
    return value


def _first_input(U: torch.Tensor, idx: torch.Tensor, full: torch.Size) -> torch.Tensor:
    """u_t of the sample or particle ``idx`` (*full, 1) among U (..., K, T−t, m), shape (*full, m)."""
    first = U[..., 0, :].expand(full + U.shape[-3:-2] + U.shape[-1:])
    return first.gather(-2, idx[..., None].expand(full + (1, first.shape[-1])))[..., 0, :]


class SequenceSampler(nn.Module):
    """Shared set-up of the Gibbs samplers: problem, sequence prior, β and shapes."""

    def __init__(self, problem: Problem, prior: MultivariateNormal, beta):
        super().__init__()
        self.problem = problem
        self.prior = SequencePrior(prior, problem.horizon, problem.input_dim)
        self.register_buffer("beta", as_beta(beta))

    @property
    def batch_shape(self) -> torch.Size:
        return self.beta.shape

    @property
    def horizon(self) -> int:
        return self.problem.horizon

    def batch_slice(self, index: slice) -> "SequenceSampler":
        """This sampler restricted to ``index`` of its leading β dim; its settings are shared."""
        part = copy.copy(self)
        part._buffers = dict(self._buffers, beta=self.beta[index])
        return part

    def _start(self, x_hat: torch.Tensor, t: int):
        t = check_time(t, self.horizon)
        check_shape(x_hat, "x_hat", (self.problem.state_dim,), batch=True)
        lead = noise_shape(x_hat, self.batch_shape, 1)[:-1]
        full = broadcast_batch(x_hat=x_hat.shape[:-1], beta=self.batch_shape)
        return t, lead, full, self.beta.to(x_hat)


class ImportanceSampling(SequenceSampler):
    """Self-normalised importance sampling of the Gibbs measure with prior proposals.

    K = ``num_samples`` sequences U^k ~ p_t, log-weights −βC_t(x̂, U^k) normalised by logsumexp.
    ``mode="sample"`` returns the first input of one resampled U^k (a draw from the weighted
    empirical measure, what the theorem covers); ``mode="mean"`` returns the weighted mean of the
    first inputs (MPPI with λ = 1/β). β = 0 returns a prior sample, β = ∞ the best sample.
    Infinite costs get zero weight; when all K are infinite the weights fall back to uniform (a
    proposal sample). ``proposal`` (a ``MultivariateNormal`` of the prior's shape) draws the
    sequences from q instead of p, with weights corrected by log p(U) − log q(U): the same target,
    for problems where prior draws rarely have finite cost; a tensor of means (…, T, m) instead
    (one per trial or β, broadcasting like x̂) draws around each with the prior's covariances.

    ``warm_start=True`` makes the last call's weighted-mean ``plan`` (one per trial and β) the
    proposal mean of the next: shifted by one step, the new last step at the prior's mean when the
    call is at the same t (a receding horizon, ``simulate(..., steps=N)``), samples drawn around it
    with the prior's covariances and weighted by p/q. With a N(0, σ²I) prior, ``mode="mean"`` and
    β = 1/λ this is MPPI's update (whose first plan is a random draw; here the first call samples
    around the prior's mean). After each call ``plan`` (…, T−t, m), ``log_weights`` (…, K) and
    ``ess`` (…) hold the weighted-mean sequence, the normalised log-weights and the effective
    sample size, with the call's batch (…) = x̂'s leading dims broadcast with β's (inside
    ``simulate``: trials first); :meth:`reset` forgets the plan, and ``simulate`` calls it first.

    ``backend="compiled"`` runs the step after the draws as two ``torch.compile`` graphs per batch
    shape and t (the samples, p/q and the roll-out fused over the samples; then the weights and the
    plan): the same numbers to rounding, several times faster on large batches once built
    (seconds, on the first call); ``"eager"`` (the default) is plain torch.
    """

    def __init__(
        self,
        problem: Problem,
        prior: MultivariateNormal,
        beta,
        num_samples: int,
        mode: str = "sample",
        proposal: MultivariateNormal | None = None,
        warm_start: bool = False,
        backend: str = "eager",
    ):
        super().__init__(problem, prior, beta)
        self.num_samples = _check_positive_int(num_samples, "num_samples")
        if backend not in IS_BACKENDS:
            raise ValueError(f"backend: expected one of {IS_BACKENDS}, got {backend!r}")
        if backend == "compiled" and not has_compiler(ninja=False):
            raise ValueError("backend='compiled': torch.compile needs a C++ compiler on the CPU and none was found")
        self.backend = backend
        self._costs, self._weigh = self._costs_impl, self._weigh_impl
        if backend == "compiled":  # per batch shape and t: samples, p/q and roll-out; then weights and plan
            options = {"post_grad_custom_pre_pass": SplitStackedStates()}
            self._costs = torch.compile(self._costs_impl, dynamic=False, options=options)
            self._weigh = torch.compile(self._weigh_impl, dynamic=False)
        if mode not in ("sample", "mean"):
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
        self.reset()

    def reset(self) -> None:
        """Forget the last call's plan, weights and effective sample size."""
        self.plan = self.log_weights = None

    @property
    def ess(self) -> torch.Tensor | None:
        """Effective sample size 1/Σw² of the last call's weights (…), None before a call."""
        return None if self.log_weights is None else effective_sample_size(self.log_weights)

    def forward(self, x_hat: torch.Tensor, t: int, generator: torch.Generator | None = None) -> torch.Tensor:
        t, lead, full, beta = self._start(x_hat, t)
        center, uniforms, drift = self._draw(t, lead, full, generator, x_hat)
        shape = lead + (self.num_samples, self.horizon - t, self.problem.input_dim)
        U, log_w, plan = self._score(x_hat, center, uniforms, shape, t, beta, drift, full)  # U (*shape)
        self.plan, self.log_weights = plan.detach(), log_w.detach()
        if self.mode == "mean":
            return self.plan[..., 0, :]
        return _first_input(U, resample(log_w, draw_uniform(lead + (1,), generator, x_hat)), full)

    def _score(self, x_hat, center, uniforms, shape, t: int, beta, drift, full):
        """(U within the bounds, normalised log-weights (…, K), weighted-mean plan (…, T−t, m)) for
        the samples U = center + L ξ (L the prior's or the proposal's Cholesky factors), ξ of
        ``shape`` standard normal from the ``uniforms`` (:func:`torchbr.distributions.box_muller`)."""
        U, costs, ratio = self._costs(x_hat, center, uniforms, shape, t, drift)
        log_w, plan = self._weigh(U, costs.expand(full + (self.num_samples,)), ratio, beta)
        return U, log_w, plan

    def _costs_impl(self, x_hat, center, uniforms, shape, t: int, drift):
        """The samples within the input bounds, their costs and log p/q (None for prior samples).

        Costed, weighted and averaged within the input bounds: log p/q is taken at the saturated
        samples (MPPI's convention: the clipped perturbation enters its action cost). With
        ``drift`` (q = N(mean, S) around a shifted plan or given means) log p(V) − log q(V) =
        −Σ_s (V − μ)ᵀS⁻¹(mean − μ) + a constant per problem; with a proposal distribution, the
        difference of the log-densities.
        """
        source = self.proposal if self.proposal is not None and drift is None else self.prior
        U = self.problem.saturate(center[..., None, :, :] + source.scale(box_muller(uniforms, shape), t))
        if drift is not None:
            ratio = -((U - self.prior.mean[t:].to(U)) * drift).sum((-1, -2))
        elif self.proposal is not None:
            ratio = self.prior.log_prob(U, t) - self.proposal.log_prob(U, t)
        else:
            ratio = None
        return U, self.problem.sequence_cost(x_hat[..., None, :], U), ratio

    @staticmethod
    def _weigh_impl(U, costs, ratio, beta):
        """Normalised log-weights (…, K) and the weighted-mean plan Σ_k w_k U_k (…, T−t, m)."""
        log_w = log_weights(costs, beta, dim=-1, log_ratio=ratio)
        return log_w, (log_w.exp()[..., None, None] * U).sum(-3)

    def _draw(self, t, lead, full, generator, like):
        """The K sequences' centre (…, T−t, m), the uniforms of their standard-normal ξ (*lead, K,
        T−t, m), and S⁻¹(centre − μ) per step when they are drawn around a mean (the shifted plan or
        the given means) with the prior's covariances, else None (from the prior or the proposal)."""
        mean = self._shifted_plan(t, full)
        if mean is None and self.proposal_means is not None:
            mean = self.proposal_means[..., t:, :].to(like)
        uniforms = uniform_pairs(lead + (self.num_samples, self.horizon - t, self.problem.input_dim), generator, like)
        if mean is None:
            source = self.prior if self.proposal is None else self.proposal
            return source.mean[t:].to(like), uniforms, None
        prior_mean = self.prior.mean[t:].to(like)
        drift = ((mean - prior_mean)[..., None] * self.prior.precision[t:].to(like)).sum(-2)[..., None, :, :]
        return mean, uniforms, drift

    def _shifted_plan(self, t: int, full) -> torch.Tensor | None:
        """The last plan shifted by one step to the T − t steps needed now, or None (no warm start)."""
        plan, r = self.plan, self.horizon - t
        if not self.warm_start or plan is None or plan.shape[:-2] != full or plan.shape[-2] not in (r, r + 1):
            return None
        shifted = plan[..., 1:, :]
        if shifted.shape[-2] < r:  # the same t again: the new last step from the prior's mean
            last = self.prior.mean[-1].to(plan).expand(full + (1, plan.shape[-1]))
            shifted = torch.cat((shifted, last), -2)
        return shifted


class SVMPC(SequenceSampler):
    """Stein-variational MPC: SVGD particles of the sequence-level Gibbs measure.

    P = ``num_particles`` sequences start from the prior (or, with ``warm_start=True``, from the
    previous step's particles shifted by one step) and follow ``iterations`` steps of the Stein
    direction for log p_t(U) − βC_t(x̂, U) with an RBF kernel (``bandwidth`` a number or
    ``"median"``, recomputed at every iteration), through a ``torch.optim`` optimiser (name, class
    or callable) at learning rate ``lr``. ``clip`` projects each particle's direction onto the
    ball of that radius in the ``clip_norm`` norm ("inf": coordinatewise clamp, or "2").
    ``backend`` picks the engine (:mod:`torchbr.policies.svgd`): ``"eager"`` (any system),
    ``"compiled"`` (each iteration one ``torch.compile`` graph; any system whose cost has stage and
    terminal terms, any device), ``"native"`` (the whole optimisation in a C++ kernel; the planar
    quadrotor with a quadratic cost, Adam, CPU, the fastest there) or ``"auto"`` (the fastest that
    serves the problem and device). The faster engines give the eager numbers to rounding and
    build on the first call (once per process and batch shape, or once per machine for the
    kernel); ``backend`` holds the engine chosen. ``lr_decay`` lets the learning rate fall
    geometrically by that factor over the iterations, so the particles settle.

    Output: the first input of one particle chosen uniformly at random (the particles are the
    sampler's approximation of the Gibbs measure, so this is an approximate Gibbs draw). β = 0:
    the particles stay at their prior draws, so the output is an exact prior sample. β = ∞: the
    particles run independent clipped descent on C (no prior, no kernel) and the one of lowest
    cost is used. Gradients do not flow back through the sampler. ``particles`` holds the final
    particles of the last call, (..., P, T−t, m).

    ``variant="paper"`` runs exactly what the paper's code runs, on every engine: at every step t
    the particles hold the whole horizon's T·m inputs, the entries past the remaining T − t steps
    being padding with prior N(0, 1e-12) (never in the cost, whose
    terminal term is charged after the remaining steps; their prior gradient is huge); every
    step's prior variance gets +1e-12; the ∞-norm clip rescales each particle's whole direction
    (g ← c·g/‖g‖∞ when ‖g‖∞ ≥ c); the median bandwidth is numpy's median over all P² distances,
    the diagonal's zeros included, squared, over log P; β = ∞ uses −∇C/P; β = 0 runs SVGD on the
    prior alone. Particles are redrawn at every step (no ``warm_start``).
    """

    def __init__(
        self,
        problem: Problem,
        prior: MultivariateNormal,
        beta,
        num_particles: int,
        iterations: int,
        lr: float,
        optimizer="adam",
        bandwidth="median",
        clip=None,
        warm_start: bool = False,
        clip_norm: str = "inf",
        variant: str = "standard",
        lr_decay: float = 1.0,
        backend: str = "eager",
    ):
        super().__init__(problem, prior, beta)
        _check_svgd_settings(variant, warm_start, bandwidth, clip, clip_norm, optimizer, lr, lr_decay)
        self.variant = variant
        self.num_particles = _check_positive_int(num_particles, "num_particles")
        self.iterations = _check_positive_int(iterations, "iterations")
        self.lr, self.optimizer, self.bandwidth, self.lr_decay = float(lr), optimizer, bandwidth, float(lr_decay)
        self.clip, self.clip_norm, self.warm_start = clip, clip_norm, bool(warm_start)
        self.particles = None
        self.backend = choose_backend(backend, problem, optimizer, self.prior.mean.device, variant, self.iterations)
        paper = variant == "paper"
        step = SteinStep(
            "median_all" if paper and bandwidth == "median" else bandwidth,
            clip,
            "inf_rescale" if paper and clip_norm == "inf" else clip_norm,
            paper,
        )
        engine_prior = _paper_prior(self.prior) if paper else self.prior
        if paper:
            self.padded_prior = engine_prior  # a submodule, so that .to() moves it
        self.engine = ENGINES[self.backend](
            problem, engine_prior, step, self.iterations, optimizer, self.lr, self.lr_decay
        )

    def reset(self) -> None:
        """Forget the last call's particles (the warm start's)."""
        self.particles = None

    def _initial(self, lead, full, t, generator, like):
        P = self.num_particles
        prev = self.particles
        if (
            self.warm_start
            and t > 0
            and prev is not None
            and prev.shape[:-2] == full + (P,)
            and prev.shape[-2] == self.horizon - t + 1
        ):
            return prev[..., 1:, :]
        return self.prior.sample(lead + (P,), t, generator, like).expand(
            full + (P, self.horizon - t, self.problem.input_dim)
        )

    def forward(self, x_hat: torch.Tensor, t: int, generator: torch.Generator | None = None) -> torch.Tensor:
        t, lead, full, beta = self._start(x_hat, t)
        x = x_hat.detach()[..., None, :]
        if self.variant == "paper":  # particles on the padded full horizon, the cost on the remaining steps
            T, remaining = self.horizon, self.horizon - t
            U = self.engine.prior.sample(lead + (self.num_particles,), t, generator, x_hat, steps=T)
            U = self.engine.run(U.expand(full + U.shape[-3:]), x_hat, beta, t, remaining)[..., :remaining, :]
        else:
            U = self.engine.run(self._initial(lead, full, t, generator, x_hat), x_hat, beta, t)
        return self._output(x, U, lead, full, beta, generator, x_hat)

    def _output(self, x, U, lead, full, beta, generator, like) -> torch.Tensor:
        """Keep the particles U (..., P, T−t, m); the first input of a uniform pick, or the best at β = ∞."""
        self.particles = U
        costs = self.problem.sequence_cost(x, U).expand(full + (self.num_particles,))
        pick = (
            (draw_uniform(lead + (1,), generator, like) * self.num_particles).long().clamp(max=self.num_particles - 1)
        )
        idx = torch.where(torch.isinf(beta)[..., None], costs.argmin(-1, keepdim=True), pick.expand(full + (1,)))
        return self.problem.saturate(_first_input(U, idx, full))


def _check_svgd_settings(variant, warm_start, bandwidth, clip, clip_norm, optimizer, lr, lr_decay) -> None:
    """SVMPC's settings, each checked with a message naming it."""
    if variant not in VARIANTS:
        raise ValueError(f"variant: expected one of {VARIANTS}, got {variant!r}")
    if variant == "paper" and warm_start:
        raise ValueError(
            "warm_start: the paper variant redraws its particles at every step, as the paper's "
            "code does; use variant='standard' for warm starts"
        )
    if not (bandwidth == "median" or (isinstance(bandwidth, (int, float)) and bandwidth > 0)):
        raise ValueError(f"bandwidth: expected a positive number or 'median', got {bandwidth!r}")
    if clip is not None and not clip > 0:
        raise ValueError(f"clip: expected None or a positive radius, got {clip!r}")
    if clip_norm not in ("inf", "2"):  # the paper variant applies "inf" as the paper code's rescale
        raise ValueError(f"clip_norm: expected 'inf' or '2', got {clip_norm!r}")
    check_optimizer(optimizer, lr)
    if not (isinstance(lr_decay, (int, float)) and 0 < lr_decay <= 1):
        raise ValueError(
            f"lr_decay: expected a factor in (0, 1] (the last step's lr over the first's), got {lr_decay!r}"
        )


def _paper_prior(prior: SequencePrior) -> SequencePrior:
    """The paper code's padded prior, horizon 2T: the T steps' priors with +1e-12 on their
    covariances, then T padding steps N(0, 1e-12 I); the window t … t+T−1 is the step-t prior."""
    cov, mean = prior.cov, prior.mean
    eye = torch.eye(cov.shape[-1], dtype=cov.dtype, device=cov.device)
    covs = torch.cat((cov + PAPER_PRIOR_JITTER * eye, (PAPER_PADDING_VAR * eye).expand_as(cov)))
    full = MultivariateNormal(torch.cat((mean, torch.zeros_like(mean))), covariance_matrix=covs)
    return SequencePrior(full, 2 * mean.shape[0], mean.shape[-1])


class GradientMPC(nn.Module):
    """Shooting MPC, the β = ∞ baseline: minimise C_t(x̂, U) over U from ``init`` by gradient steps.

    ``init`` (T, m) is the initial full sequence (its steps t … T−1 are used at step t); default
    the cost's u_ref repeated (the hover input for a quadrotor cost about hover). Deterministic.
    """

    batch_shape = torch.Size()

    def __init__(self, problem: Problem, iterations: int, lr: float, optimizer="adam", init=None):
        super().__init__()
        self.problem = problem
        self.iterations = _check_positive_int(iterations, "iterations")
        check_optimizer(optimizer, lr)
        self.lr, self.optimizer = float(lr), optimizer
        T, m = problem.horizon, problem.input_dim
        if init is None:
            u_ref = getattr(problem.cost, "u_ref", None)
            init = torch.zeros(T, m, dtype=torch.float64) if u_ref is None else u_ref.expand(T, m)
        init = as_tensor(init, "init")
        check_shape(init, "init", (T, m))
        self.register_buffer("init", init.clone())

    @property
    def horizon(self) -> int:
        return self.problem.horizon

    def forward(self, x_hat: torch.Tensor, t: int, generator: torch.Generator | None = None) -> torch.Tensor:
        t = check_time(t, self.horizon)
        check_shape(x_hat, "x_hat", (self.problem.state_dim,), batch=True)
        x = x_hat.detach()
        U0 = self.init[t:].to(x).expand(x.shape[:-1] + self.init[t:].shape)
        U = descend(U0, lambda U: -self.problem.cost_and_grad(x, U)[1], self.iterations, self.optimizer, self.lr)
        return self.problem.saturate(U[..., 0, :])
