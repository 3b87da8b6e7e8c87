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
from typing import Callable

import torch
from torch import nn
from torch.distributions import MultivariateNormal

from torchbr.checks import as_beta, as_tensor, broadcast_batch, check_shape, check_time
from torchbr.fused import FusedSVGD, active_steps, lr_gamma, to_batch_major, to_time_major
from torchbr.inference import clip, draw_uniform, effective_sample_size, log_weights, resample, stein_direction
from torchbr.native_svgd import NativeSVGD
from torchbr.policies.linear_gaussian import noise_shape
from torchbr.policies.sequence_prior import SequencePrior
from torchbr.policies.svgd_backends import choose_backend
from torchbr.problem import Problem

#: Values of ``SVMPC(variant=...)``: this package's SV-MPC, and exactly what the paper's code runs.
VARIANTS = ("standard", "paper")

#: The paper code's SV-MPC: the variance added to every step's prior, and the padding's prior
#: N(0, PAPER_PADDING_VAR) on the entries past the remaining steps.
PAPER_PRIOR_JITTER, PAPER_PADDING_VAR = 1e-12, 1e-12

_OPTIMIZERS = {
    "adam": torch.optim.Adam,
    "adamw": torch.optim.AdamW,
    "sgd": torch.optim.SGD,
    "rmsprop": torch.optim.RMSprop,
    "adagrad": torch.optim.Adagrad,
}


def make_optimizer(spec, params: list[torch.Tensor], lr: float) -> torch.optim.Optimizer:
    """A ``torch.optim`` optimiser from a name (adam, adamw, sgd, rmsprop, adagrad), a class, or a
    callable ``(params, lr) -> Optimizer``."""
    if isinstance(spec, str):
        if spec.lower() not in _OPTIMIZERS:
            raise ValueError(f"optimizer: expected one of {sorted(_OPTIMIZERS)} or a torch.optim class, got {spec!r}")
        return _OPTIMIZERS[spec.lower()](params, lr=lr)
    if callable(spec):
        return spec(params, lr=lr)
    raise TypeError(f"optimizer: expected a name, a torch.optim class or a callable, got {type(spec).__name__}")


def _check_positive_int(value, name: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ValueError(f"{name}: expected a positive integer, got {value!r}")
    return value


def _check_optimizer(optimizer, lr: float) -> None:
    if not lr > 0:
        raise ValueError(f"lr: expected a positive learning rate, got {lr!r}")
    make_optimizer(optimizer, [torch.zeros(1, requires_grad=True)], lr)


def _first_input(U: torch.Tensor, idx: torch.Tensor, full: torch.Size) -> torch.Tensor:
    """u_t of the sample or particle ``idx`` (*full, 1) among U (..., K, T−t, m), shape (*full, m)."""
    first = U[..., 0, :].expand(full + U.shape[-3:-2] + U.shape[-1:])
    return first.gather(-2, idx[..., None].expand(full + (1, first.shape[-1])))[..., 0, :]


def descend(
    U: torch.Tensor,
    direction: Callable[[torch.Tensor], torch.Tensor],
    iterations: int,
    optimizer,
    lr: float,
    lr_decay: float = 1.0,
) -> torch.Tensor:
    """Run ``iterations`` optimiser steps on a copy of U along ``direction(U)`` (an ascent direction),
    the learning rate falling geometrically by ``lr_decay`` over the run."""
    U = U.detach().clone().requires_grad_(True)
    opt = make_optimizer(optimizer, [U], lr)
    schedule = torch.optim.lr_scheduler.ExponentialLR(opt, lr_gamma(iterations, lr_decay)) if lr_decay != 1 else None
    for _ in range(iterations):
        U.grad = -direction(U.detach())
        opt.step()
        if schedule is not None:
            schedule.step()
    return U.detach()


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
    for problems where prior draws rarely have finite cost. ``last_ess`` holds the effective
    sample size of the last call.
    """

    def __init__(
        self,
        problem: Problem,
        prior: MultivariateNormal,
        beta,
        num_samples: int,
        mode: str = "sample",
        proposal: MultivariateNormal | None = None,
    ):
        super().__init__(problem, prior, beta)
        self.num_samples = _check_positive_int(num_samples, "num_samples")
        if mode not in ("sample", "mean"):
            raise ValueError(f"mode: expected 'sample' or 'mean', got {mode!r}")
        self.mode = mode
        self.proposal = None if proposal is None else SequencePrior(proposal, problem.horizon, problem.input_dim)
        self.last_ess = None

    def forward(self, x_hat: torch.Tensor, t: int, generator: torch.Generator | None = None) -> torch.Tensor:
        t, lead, full, beta = self._start(x_hat, t)
        source = self.prior if self.proposal is None else self.proposal
        U = source.sample(lead + (self.num_samples,), t, generator, x_hat)  # (*lead, K, r, m)
        costs = self.problem.sequence_cost(x_hat[..., None, :], U).expand(full + (self.num_samples,))
        ratio = None if self.proposal is None else self.prior.log_prob(U, t) - self.proposal.log_prob(U, t)
        log_w = log_weights(costs, beta, dim=-1, log_ratio=ratio)
        self.last_ess = effective_sample_size(log_w).detach()
        if self.mode == "mean":
            return (log_w.exp()[..., None] * U[..., 0, :]).sum(-2)
        return _first_input(U, resample(log_w, draw_uniform(lead + (1,), generator, x_hat)), full)


class SVMPC(SequenceSampler):
    """Stein-variational MPC: SVGD particles of the sequence-level Gibbs measure.

    P = ``num_particles`` sequences start from the prior (or, with ``warm_start=True``, from the
    previous step's particles shifted by one step) and follow ``iterations`` steps of the Stein
    direction for log p_t(U) − βC_t(x̂, U) with an RBF kernel (``bandwidth`` a number or
    ``"median"``, recomputed at every iteration), through a ``torch.optim`` optimiser (name, class
    or callable) at learning rate ``lr``. ``clip`` projects each particle's direction onto the
    ball of that radius in the ``clip_norm`` norm ("inf": coordinatewise clamp, or "2").
    ``backend`` picks the engine (:mod:`torchbr.policies.svgd_backends`): ``"eager"`` (any system),
    ``"compiled"`` (each iteration one ``torch.compile`` graph on particles padded to the full
    horizon, :class:`torchbr.fused.FusedSVGD`; the planar quadrotor, any device), ``"native"`` (the
    whole optimisation in a C++ kernel, one problem per thread task,
    :class:`torchbr.native_svgd.NativeSVGD`; the planar quadrotor, Adam, CPU, the fastest there) or
    ``"auto"`` (the fastest that serves the problem and device). The faster engines give the eager
    numbers to rounding and build on the first call (once per process, or once per machine for
    the kernel); ``backend`` holds the engine chosen. ``lr_decay`` lets the learning rate fall
    geometrically by that factor over the iterations, so the particles settle.

    Output: the first input of one particle chosen uniformly at random (the particles are the
    sampler's approximation of the Gibbs measure, so this is an approximate Gibbs draw). β = 0:
    the particles stay at their prior draws, so the output is an exact prior sample. β = ∞: the
    particles run independent clipped descent on C (no prior, no kernel) and the one of lowest
    cost is used. Gradients do not flow back through the sampler. ``particles`` holds the final
    particles of the last call, (..., P, T−t, m).

    ``variant="paper"`` runs exactly what the paper's code runs, on the eager path or the C++
    kernel: at every step t the particles hold the whole horizon's T·m inputs, the entries past
    the remaining T − t steps being padding with prior N(0, 1e-12) (never in the cost, whose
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
        self.backend = choose_backend(backend, problem, optimizer, self.prior.mean.device, variant)
        self._fused = self._native = None
        self._paper_prior = _paper_prior(self.prior) if variant == "paper" else None
        if self.backend == "native":
            used = self.prior if self._paper_prior is None else self._paper_prior
            self._native = NativeSVGD(
                problem, used.mean, used.precision, bandwidth, clip, clip_norm, paper=variant == "paper"
            )
        elif self.backend == "compiled":
            self._fused = FusedSVGD(problem, self.prior.mean, self.prior.precision, _svgd_step)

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
        b = beta.reshape(beta.shape + (1, 1, 1))
        zero, infinite = b == 0, torch.isinf(b)
        b_finite = torch.where(infinite, torch.zeros_like(b), b)

        def direction(U):
            _, grad_c = self.problem.cost_and_grad(x, U)
            return _svgd_step(
                U,
                grad_c,
                self.prior.grad_log_prob(U, t),
                b_finite,
                zero,
                infinite,
                self.bandwidth,
                self.clip,
                self.clip_norm,
            )

        if self._paper_prior is not None:
            return self._forward_paper(x_hat, t, lead, full, beta, generator)
        U = self._initial(lead, full, t, generator, x_hat)
        if self._native is not None:
            U = self._run_native(U, x_hat, beta, full, t)
        elif self._fused is None:
            U = descend(U, direction, self.iterations, self.optimizer, self.lr, self.lr_decay)
        else:
            T = self.horizon
            active = active_steps(T, T - t, U.device)
            padded = to_time_major(torch.cat((U.new_zeros(U.shape[:-2] + (t, U.shape[-1])), U), -2)).contiguous()
            args = (x, active, b_finite, zero, infinite, self.bandwidth, self.clip, self.clip_norm)
            if self.optimizer == "adam":
                V = self._fused.adam(padded, self.iterations, self.lr, *args, lr_decay=self.lr_decay)
            else:
                V = descend(
                    padded, lambda V: self._fused(V, *args), self.iterations, self.optimizer, self.lr, self.lr_decay
                )
            U = to_batch_major(V)[..., t:, :]
        return self._output(x, U, lead, full, beta, generator, x_hat)

    def _run_native(self, U, x_hat, beta, full, t, active=None) -> torch.Tensor:
        """The C++ kernel on every (β, trial) problem as one row: particles U (*full, P, H, m) out."""
        flat = lambda a, tail: a.expand(full + tail).reshape((-1,) + tail)  # noqa: E731
        rows = self._native.adam(
            flat(U, U.shape[-3:]),
            flat(x_hat.detach(), x_hat.shape[-1:]),
            flat(beta, ()),
            t,
            self.iterations,
            self.lr,
            active=active,
            lr_decay=self.lr_decay,
        )
        return rows.view(U.shape)

    def _output(self, x, U, lead, full, beta, generator, like) -> torch.Tensor:
        """Keep the particles U (..., P, T−t, m); the first input of a uniform pick, or the best at β = ∞."""
        self.particles = U
        costs = self.problem.sequence_cost(x, U).expand(full + (self.num_particles,))
        pick = (
            (draw_uniform(lead + (1,), generator, like) * self.num_particles).long().clamp(max=self.num_particles - 1)
        )
        idx = torch.where(torch.isinf(beta)[..., None], costs.argmin(-1, keepdim=True), pick.expand(full + (1,)))
        return _first_input(U, idx, full)

    def _forward_paper(self, x_hat, t, lead, full, beta, generator) -> torch.Tensor:
        """The paper code's SV-MPC step: particles on the padded full horizon (see the class doc)."""
        T, m, P = self.horizon, self.problem.input_dim, self.num_particles
        remaining = T - t
        x = x_hat.detach()[..., None, :]
        b = beta.reshape(beta.shape + (1, 1, 1))
        infinite = torch.isinf(b)
        b_finite = torch.where(infinite, torch.zeros_like(b), b)
        prior = self._paper_prior
        U = prior.sample(lead + (P,), t, generator, x_hat, steps=T).expand(full + (P, T, m))
        bandwidth = "median_all" if self.bandwidth == "median" else self.bandwidth
        norm = "inf_rescale" if self.clip_norm == "inf" else self.clip_norm

        def direction(U):
            _, grad_c = self.problem.cost_and_grad(x, U[..., :remaining, :])
            grad_c = torch.cat((grad_c, grad_c.new_zeros(grad_c.shape[:-2] + (t, m))), -2)
            return _svgd_step(
                U,
                grad_c,
                prior.grad_log_prob(U, t),
                b_finite,
                torch.zeros_like(infinite),
                infinite,
                bandwidth,
                self.clip,
                norm,
                paper=True,
            )

        if self._native is not None:
            U = self._run_native(U, x_hat, beta, full, t, active=remaining)
        else:
            U = descend(U, direction, self.iterations, self.optimizer, self.lr, self.lr_decay)
        return self._output(x, U[..., :remaining, :], lead, full, beta, generator, x_hat)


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
    _check_optimizer(optimizer, lr)
    if not (isinstance(lr_decay, (int, float)) and 0 < lr_decay <= 1):
        raise ValueError(
            f"lr_decay: expected a factor in (0, 1] (the last step's lr over the first's), got {lr_decay!r}"
        )


def _svgd_step(U, grad_c, grad_log_prior, beta, zero, infinite, bandwidth, max_norm, norm, paper=False):
    """The per-particle direction: Stein for finite β > 0, 0 at β = 0, −∇C at β = ∞, then clipped.
    ``paper``: Stein at β = 0 too, −∇C/P at β = ∞ (the paper code's)."""
    grad = grad_log_prior - beta * grad_c
    phi = stein_direction(U.flatten(-2), grad.flatten(-2), bandwidth).view_as(U)
    if paper:
        step = torch.where(infinite, -grad_c / U.shape[-3], phi)
    else:
        step = torch.where(zero, torch.zeros_like(phi), torch.where(infinite, -grad_c, phi))
    return clip(step.flatten(-2), max_norm, norm).view_as(U)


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
        _check_optimizer(optimizer, lr)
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
        return U[..., 0, :]
