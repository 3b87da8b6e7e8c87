"""A set-up: everything a sweep over β and the estimation error needs to know about a problem.

The command line's ``setup`` key names a callable that returns one (``_target_: mymodule.make_setup``),
so a user's own system runs through the same runner, certificates, bounds and TensorBoard runs as
the package's presets (see the design note's "one mechanism").
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field, fields
from typing import Callable

import torch
from torch.distributions import MultivariateNormal

from torchbr.checks import as_covariance, as_tensor, check_finite, check_shape
from torchbr.problem import Problem


def _gaussian(dist, name: str, event: int, batch: tuple[int, ...] | None = None) -> None:
    if not isinstance(dist, MultivariateNormal):
        raise TypeError(f"{name}: expected a torch.distributions.MultivariateNormal, got {type(dist).__name__}")
    if tuple(dist.event_shape) != (event,) or (batch is not None and tuple(dist.batch_shape) != batch):
        want = f"batch shape {batch} and " if batch is not None else ""
        raise ValueError(
            f"{name}: expected {want}event shape ({event},), got batch shape {tuple(dist.batch_shape)} and event "
            f"shape {tuple(dist.event_shape)}"
        )


def _moved(dist: MultivariateNormal | None, dtype, device) -> MultivariateNormal | None:
    """A ``MultivariateNormal`` in another dtype or device (its factor moved, so a zero-spread x₀ stays one).

    Returns:
        The moved distribution (``validate_args=False``), or None for None.
    """
    if dist is None:
        return None
    move = lambda t: t.to(dtype=dtype or t.dtype, device=device or t.device)  # noqa: E731
    return MultivariateNormal(move(dist.mean), scale_tril=move(dist.scale_tril), validate_args=False)


@dataclass
class Setup:
    """A problem with its initial distribution, its controllers' prior and its estimation error.

    Args:
        problem: the plant and cost (:class:`~torchbr.Problem`) the closed loops run on.
        x0: the initial state's distribution, a ``MultivariateNormal`` of event shape (n,) (a fixed
            start: zero ``scale_tril`` with ``validate_args=False``).
        prior: the sampling controllers' input prior, a ``MultivariateNormal`` of batch shape (T,)
            and event shape (m,).
        error_scale: v (n,), the per-coordinate variance scale of x̂ = x + N(0, σ² diag(v)).
        linear_problem: a linear-quadratic problem for the exact columns and the LQ controllers
            (LQR, LQBR), which run on it; the problem itself when that is LQ, else None (the LQ
            controllers then refuse the set-up).
        linear_prior: the LQ controllers' prior where it differs from ``prior`` (the nonlinear
            quadrotor's sampler prior is shifted to hover); None: ``prior``.
        name: titles and file names; None: the experiment's name.
        metrics: per-trial metrics of the closed loops, ``metrics(trajectories)`` → {name: (..., N)}
            (a success indicator, say), reported per (β, σ²) as means with standard errors;
            None: none. It needs the states, so it is skipped when they exceed the memory budget.
        process_noise: W (n, n), positive semi-definite: the plant adds w_t ~ N(0, W) at every
            step, and a Kalman filter's model assumes it; None: none.
        figure: a picture of the closed loops in the set-up's own terms (the arm's final poses,
            say), ``figure(results)`` → a matplotlib figure, from a runner job's results: β (B,),
            σ² (S,), ``states_sample`` (B, S, ≤8, T+1, n) and every metric (B, S); the runner
            saves it as ``NAME.png`` beside its own figures. None: none. It needs the states, so
            it is skipped when they exceed the memory budget.

    Raises:
        TypeError: an argument of the wrong kind, named: ``problem`` not a :class:`~torchbr.Problem`,
            ``x0``, ``prior`` or ``linear_prior`` not a ``MultivariateNormal``, ``linear_problem``
            not a linear-quadratic problem, ``name`` not a string, ``metrics`` or ``figure`` not
            callable, or a tensor argument not convertible to a tensor.
        ValueError: an argument of the wrong shape or value, named: a law's batch or event shape,
            ``error_scale`` not (n,) finite and non-negative, ``linear_problem`` of other sizes
            or horizon, or ``process_noise`` not a positive semi-definite (..., n, n) matrix.
    """

    problem: Problem
    x0: MultivariateNormal
    prior: MultivariateNormal
    error_scale: torch.Tensor
    linear_problem: Problem | None = None
    linear_prior: MultivariateNormal | None = None
    name: str | None = None
    metrics: Callable | None = field(default=None, repr=False)
    process_noise: torch.Tensor | None = None
    figure: Callable | None = field(default=None, repr=False)

    def __post_init__(self):
        if not isinstance(self.problem, Problem):
            raise TypeError(f"problem: expected a torchbr.Problem, got {type(self.problem).__name__}")
        n, m, T = self.problem.state_dim, self.problem.input_dim, self.problem.horizon
        _gaussian(self.x0, "x0", n)
        _gaussian(self.prior, "prior", m, (T,))
        self.error_scale = as_tensor(self.error_scale, "error_scale", dtype=self.x0.mean.dtype)
        check_shape(self.error_scale, "error_scale", (n,))
        check_finite(self.error_scale, "error_scale")
        if bool((self.error_scale < 0).any()):
            raise ValueError(f"error_scale: expected non-negative variances, got {self.error_scale.tolist()}")
        if self.linear_problem is None and self.problem.is_linear_quadratic:
            self.linear_problem = self.problem
        if self.linear_problem is not None:
            lin = self.linear_problem
            if not (isinstance(lin, Problem) and lin.is_linear_quadratic):
                kind = type(lin).__name__
                raise TypeError(f"linear_problem: expected a linear-quadratic torchbr.Problem, got {kind}")
            if (lin.state_dim, lin.input_dim, lin.horizon) != (n, m, T):
                raise ValueError(
                    f"linear_problem: expected n, m, T = {n}, {m}, {T} (the problem's), got "
                    f"{lin.state_dim}, {lin.input_dim}, {lin.horizon}"
                )
        if self.linear_prior is not None:
            _gaussian(self.linear_prior, "linear_prior", m, (T,))
        if self.name is not None and not isinstance(self.name, str):
            raise TypeError(f"name: expected a string or None, got {type(self.name).__name__}")
        for key in ("metrics", "figure"):
            value = getattr(self, key)
            if value is not None and not callable(value):
                raise TypeError(f"{key}: expected a callable of the closed loops, got {type(value).__name__}")
        if self.process_noise is not None:
            self.process_noise = as_covariance(self.process_noise, "process_noise", n, self.x0.mean.dtype)

    @property
    def linear(self) -> bool:
        """Whether the problem itself is linear-quadratic (its closed loops have exact costs)."""
        return self.problem is self.linear_problem

    @property
    def lq_prior(self) -> MultivariateNormal:
        """The LQ controllers' prior: ``linear_prior`` or ``prior``."""
        return self.prior if self.linear_prior is None else self.linear_prior

    def to(self, dtype: torch.dtype | None = None, device=None) -> "Setup":
        """This set-up in another dtype and/or on another device.

        A new ``Setup`` whose problems are copies (the originals stay as they are).

        Args:
            dtype: the floating dtype to move to; None: each tensor keeps its own.
            device: the device to move to; None: each tensor stays where it is.

        Returns:
            The moved :class:`Setup`.
        """

        def move(t):
            return None if t is None else t.to(dtype=dtype or t.dtype, device=device or t.device)

        def moved(p):
            return None if p is None else copy.deepcopy(p).to(dtype=dtype, device=device)

        problem = moved(self.problem)
        values = {f.name: getattr(self, f.name) for f in fields(self)}
        values.update(
            problem=problem,
            linear_problem=problem if self.linear else moved(self.linear_problem),
            x0=_moved(self.x0, dtype, device),
            prior=_moved(self.prior, dtype, device),
            linear_prior=_moved(self.linear_prior, dtype, device),
            error_scale=move(self.error_scale),
            process_noise=move(self.process_noise),
        )
        return Setup(**values)
