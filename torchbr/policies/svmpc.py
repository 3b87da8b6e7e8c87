"""Stein-variational MPC: SVGD particles of the sequence-level Gibbs measure."""

from __future__ import annotations

import torch
from torch.distributions import MultivariateNormal

from torchbr import backends
from torchbr.inference import draw_uniform
from torchbr.policies.descent import check_optimizer, unrolls
from torchbr.policies.sampler import SequenceSampler, check_positive_int, first_input, gradient_asked, warn_detached
from torchbr.policies.sequence_prior import SequencePrior
from torchbr.policies.svgd import ENGINES, Request, SteinStep
from torchbr.problem import Problem

#: Values of ``SVMPC(variant=...)``: this package's SV-MPC, and exactly what the paper's code runs.
VARIANTS = ("standard", "paper")

#: The paper code's SV-MPC: the variance added to every step's prior, and the padding's prior
#: N(0, PAPER_PADDING_VAR) on the entries past the remaining steps.
PAPER_PRIOR_JITTER, PAPER_PADDING_VAR = 1e-12, 1e-12


class SVMPC(SequenceSampler, backends.EngineChoice):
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
    cost is used. ``particles`` holds the final particles of the last call, (..., P, T−t, m).

    Gradients: when the estimate, β, the prior or the problem requires grad (and grad mode is on)
    and the optimiser is Adam or SGD, the iterations are unrolled with their graph (the cost's
    gradient by autograd, with its own graph): the command is then differentiable, exactly for
    the iterations computed given the draws, with respect to all of these (through the chosen
    particle; the pick itself has no gradient). ``grad_iterations=k`` keeps the graph of the last
    k iterations only (truncated back-propagation: cheaper, the earlier iterations held fixed).
    The eager and compiled engines then run the same recipe in torch ops; the native kernel
    refuses (``backend="auto"`` runs it on such calls). Other optimisers return a detached
    command with one warning. Nothing is recorded when nothing requires grad.

    ``variant="paper"`` runs exactly what the paper's code runs, on every engine: at every step t
    the particles hold the whole horizon's T·m inputs, the entries past the remaining T − t steps
    being padding with prior N(0, 1e-12) (never in the cost, whose
    terminal term is charged after the remaining steps; their prior gradient is huge); every
    step's prior variance gets +1e-12; the ∞-norm clip rescales each particle's whole direction
    (g ← c·g/‖g‖∞ when ‖g‖∞ ≥ c); the median bandwidth is numpy's median over all P² distances,
    the diagonal's zeros included, squared, over log P; β = ∞ uses −∇C/P; β = 0 runs SVGD on the
    prior alone. Particles are redrawn at every step (no ``warm_start``).

    Args:
        problem: the problem whose sequence-level Gibbs measure is sampled.
        prior: the per-step input prior p_t, a ``MultivariateNormal`` of batch shape (T,) and event
            shape (m,) with positive-definite covariances.
        beta: β, a non-negative float (0 and inf allowed) or a tensor of them (the batch shape).
        num_particles: P, a positive integer.
        iterations: the Stein steps per call, a positive integer.
        lr: the optimiser's learning rate, positive.
        optimizer: a ``torch.optim`` name (adam, adamw, sgd, rmsprop, adagrad), class, or callable
            ``(params, lr) -> Optimizer``.
        bandwidth: the RBF kernel's bandwidth, a positive number or ``"median"``.
        clip: the radius each particle's direction is projected onto, or None (no clip).
        warm_start: start from the previous step's particles shifted by one step (not with
            ``variant="paper"``).
        clip_norm: the clip's norm, ``"inf"`` or ``"2"``.
        variant: ``"standard"`` or ``"paper"`` (exactly the paper code's SV-MPC).
        lr_decay: the last iteration's learning rate over the first's, in (0, 1].
        backend: ``"eager"``, ``"compiled"``, ``"native"`` or ``"auto"``.
        grad_iterations: when a gradient is asked, how many of the last iterations keep their
            graph, a positive integer; None: all.

    Raises:
        TypeError: ``prior`` is not a ``MultivariateNormal``, ``beta`` is neither a number nor a
            tensor, or ``optimizer`` is neither a name, a ``torch.optim`` class nor a callable.
        ValueError: the prior has the wrong shapes or covariances that are not positive definite,
            ``beta`` has negative or NaN entries, ``num_particles`` or ``iterations`` is not a
            positive integer, a setting is out of range (``variant``, ``bandwidth``, ``clip``,
            ``clip_norm``, ``lr``, an optimiser name, ``lr_decay``), ``warm_start`` is given with
            the paper variant, ``backend`` is unknown or does not serve the problem and device, or
            ``grad_iterations`` is not None or a positive integer.
    """

    #: Targets the sequence-level Gibbs measure p(U)·exp(−βC): the theorem's terms are estimated for it.
    targets_gibbs = True

    def __init__(
        self,
        problem: Problem,
        prior: MultivariateNormal,
        beta,
        *,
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
        grad_iterations: int | None = None,
    ):
        super().__init__(problem, prior, beta)
        settings = dict(variant=variant, warm_start=warm_start, bandwidth=bandwidth, clip=clip, clip_norm=clip_norm)
        _check_svgd_settings(**settings, optimizer=optimizer, lr=lr, lr_decay=lr_decay)
        self.variant = variant
        self.num_particles = check_positive_int(num_particles, "num_particles")
        self.iterations = check_positive_int(iterations, "iterations")
        self.grad_iterations = (
            None if grad_iterations is None else check_positive_int(grad_iterations, "grad_iterations")
        )
        self.lr, self.optimizer, self.bandwidth, self.lr_decay = float(lr), optimizer, bandwidth, float(lr_decay)
        self.clip, self.clip_norm, self.warm_start = clip, clip_norm, bool(warm_start)
        self.particles = None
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
        request = Request(problem, optimizer, self.prior.mean.device, self.iterations)
        make = lambda name: ENGINES[name](  # noqa: E731
            problem, engine_prior, step, self.iterations, optimizer, self.lr, self.lr_decay
        )
        self._choose_engine(ENGINES, backend, request, make)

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
        """The input u_t for estimates x̂ (..., n) at step t: the first input of a particle.

        A particle picked uniformly at random (the lowest-cost one at β = ∞), after the Stein
        iterations; ``particles`` keeps them.

        Args:
            x_hat: the estimates x̂ (..., n).
            t: the step, an integer in [0, T).
            generator: the ``torch.Generator`` of the initial particles and the pick, or None.

        Returns:
            u_t, shape broadcast(x̂'s leading dims, β's shape) + (m,), saturated to the problem's bounds.

        Raises:
            ValueError: ``t`` is not a step in [0, T), ``x_hat`` does not end in n entries or its leading
                dims do not broadcast with β's shape, or (``backend="compiled"``) the problem's modules
                fail under torch.compile (:class:`torchbr.backends.CompileError`).
            KernelBuildError: ``backend="native"`` and the C++ kernel does not build
                (:class:`torchbr.extensions.KernelBuildError`, a ``RuntimeError``).
        """
        t, lead, full, beta = self._start(x_hat, t)
        run = self._runner(x_hat, beta, t)
        x = x_hat.detach()[..., None, :]
        if self.variant == "paper":  # particles on the padded full horizon, the cost on the remaining steps
            T, remaining = self.horizon, self.horizon - t
            U = self.engine.prior.sample(lead + (self.num_particles,), t, generator, x_hat, steps=T)
            U = run(U.expand(full + U.shape[-3:]), remaining)[..., :remaining, :]
        else:
            U = run(self._initial(lead, full, t, generator, x_hat), None)
        return self._output(x, U, lead, full, beta, generator, x_hat)

    def _runner(self, x_hat: torch.Tensor, beta: torch.Tensor, t: int):
        """The particles' run for this call: the engine's, or its unrolled recipe with the graph.

        The unrolled recipe where a gradient is asked and the optimiser unrolls (Adam, SGD).

        Returns:
            The function ``run(U0, remaining)``.

        Raises:
            ValueError: a gradient is asked of the native engine chosen by name.
        """
        if gradient_asked(self.problem, x_hat, beta, self.prior.mean, self.prior.scale_tril):
            if unrolls(self.optimizer):
                if self.backend == "native" and not self._auto:
                    raise ValueError(
                        "backend: the native kernel does not differentiate, and the estimate, β, the prior or "
                        "the problem requires grad; use backend='eager' or 'compiled' (or 'auto', which "
                        "unrolls such calls)"
                    )
                return lambda U0, remaining: self.engine.run_unrolled(
                    U0, x_hat, beta, t, remaining, self.grad_iterations
                )
            warn_detached("SVMPC", f"optimizer={self.optimizer!r}")
        return lambda U0, remaining: self._run_engine("SVMPC", lambda e: e.run(U0, x_hat, beta, t, remaining))

    def _output(self, x, U, lead, full, beta, generator, like) -> torch.Tensor:
        """Keep the particles U (..., P, T−t, m); the first input of a uniform pick, or the best at β = ∞.

        Returns:
            u_t (*full, m), saturated to the problem's bounds.
        """
        self.particles = U
        costs = self.problem.sequence_cost(x, U).expand(full + (self.num_particles,))
        pick = (
            (draw_uniform(lead + (1,), generator, like) * self.num_particles).long().clamp(max=self.num_particles - 1)
        )
        idx = torch.where(torch.isinf(beta)[..., None], costs.argmin(-1, keepdim=True), pick.expand(full + (1,)))
        return self.problem.saturate(first_input(U, idx, full))


def _check_svgd_settings(*, variant, warm_start, bandwidth, clip, clip_norm, optimizer, lr, lr_decay) -> None:
    """SVMPC's settings, each checked with a message naming it.

    Raises:
        ValueError: an unknown ``variant``, ``warm_start`` with the paper variant, a bandwidth that is
            neither positive nor ``"median"``, a non-positive ``clip``, an unknown ``clip_norm``, a
            non-positive ``lr`` or unknown optimiser name, or ``lr_decay`` outside (0, 1].
        TypeError: ``optimizer`` is neither a name, a ``torch.optim`` class nor a callable.
    """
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
    """The paper code's padded prior, horizon 2T.

    The T steps' priors with +1e-12 on their covariances, then T padding steps N(0, 1e-12 I); the
    window t … t+T−1 is the step-t prior.

    Returns:
        The padded :class:`~torchbr.policies.sequence_prior.SequencePrior` of horizon 2T.
    """
    cov, mean = prior.cov, prior.mean
    eye = torch.eye(cov.shape[-1], dtype=cov.dtype, device=cov.device)
    covs = torch.cat((cov + PAPER_PRIOR_JITTER * eye, (PAPER_PADDING_VAR * eye).expand_as(cov)))
    full = MultivariateNormal(torch.cat((mean, torch.zeros_like(mean))), covariance_matrix=covs)
    return SequencePrior(full, 2 * mean.shape[0], mean.shape[-1])
