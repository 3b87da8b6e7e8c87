"""The paper's input prior: the input marginals of the LQR closed loop."""

from __future__ import annotations

import torch
from torch.distributions import MultivariateNormal

from torchbr.checks import as_tensor, check_finite
from torchbr.policies.lq import LQR
from torchbr.problem import Problem

#: The absolute variance floor the paper's code adds to every per-step input covariance.
PAPER_FLOOR = 1e-11


def lqr_input_prior(
    problem: Problem, x0: MultivariateNormal, *, floor=None, jitter: float | None = None, max_tries: int = 12
) -> MultivariateNormal:
    """N(K_t m_t + k_t, K_t C_t K_tᵀ + ε_t I), batch shape (T,), event shape (m,).

    "Projecting the initial distribution through the LQR solution": m_t, C_t are the state
    moments of the noise-free LQR closed loop from x₀ ~ N(m₀, C₀). K_t C_t K_tᵀ is nearly singular
    (on the paper's problem the moment input's variance is 1e-16…1e-11), and the bounded-rational
    policy is sensitive to its small eigenvalues: whatever is added to it decides how far the
    moment input may follow the state estimate. Two choices:

    - ``floor`` (a float, or a tensor broadcasting to the T steps): ε_t = floor, an absolute
      variance added to every step. The paper's code uses ``floor=PAPER_FLOOR`` (1e-11) and
      nothing else. A floor too small for the Cholesky factorisation is a ``ValueError``.
    - ``floor=None`` (the minimal prior): ε_t = ``jitter``·tr(K_t C_t K_tᵀ)/m with ``jitter``
      defaulting to the dtype's machine epsilon, multiplied by 10 (only at the steps that need it,
      at most ``max_tries`` times) until the Cholesky factorisation succeeds.

    Args:
        problem: an unbounded linear-quadratic problem (its LQR solution is projected).
        x0: the initial-state law N(m₀, C₀), a ``MultivariateNormal`` of event shape (n,).
        floor: ε_t, a non-negative float or a tensor broadcasting to (T,); None: the minimal prior.
        jitter: the minimal prior's first relative level (None: the dtype's machine epsilon); only
            with ``floor=None``.
        max_tries: how many times the minimal prior's jitter may grow tenfold.

    Returns:
        The prior, a ``MultivariateNormal`` of batch shape (T,) and event shape (m,).

    Raises:
        TypeError: ``x0`` is not a ``MultivariateNormal``, the problem is not linear-quadratic, or
            ``floor`` is neither a number nor a tensor.
        ValueError: both ``floor`` and ``jitter`` are given, the problem has input bounds, ``floor``
            is negative, non-finite, does not broadcast to (T,) or leaves a covariance singular, or
            the minimal prior's covariances stay singular after ``max_tries`` tries.
    """
    if not isinstance(x0, MultivariateNormal):
        raise TypeError(f"x0: expected a torch.distributions.MultivariateNormal, got {type(x0).__name__}")
    if floor is not None and jitter is not None:
        raise ValueError(
            f"jitter: applies to the minimal prior (floor=None) only, got floor={floor!r} and jitter={jitter!r}"
        )
    lqr = LQR(problem)
    A, B = problem.dynamics.A, problem.dynamics.B
    dtype = lqr.K.dtype
    mom = lqr.moments(A.to(dtype), B.to(dtype), x0.mean.to(dtype), x0.covariance_matrix.to(dtype))
    cov = mom.input_cov
    T, m = cov.shape[-3], cov.shape[-1]
    eye = torch.eye(m, dtype=dtype, device=cov.device)
    if floor is not None:
        return MultivariateNormal(mom.input_mean, covariance_matrix=cov + _floor(floor, T, cov)[:, None, None] * eye)
    scale = cov.diagonal(dim1=-2, dim2=-1).mean(-1) + torch.finfo(dtype).tiny
    level = torch.full_like(scale, torch.finfo(dtype).eps if jitter is None else jitter)
    for _ in range(max_tries):
        jittered = cov + (level * scale)[..., None, None] * eye
        failed = torch.linalg.cholesky_ex(jittered).info != 0
        if not bool(failed.any()):
            return MultivariateNormal(mom.input_mean, covariance_matrix=jittered)
        level = torch.where(failed, 10 * level, level)
    raise ValueError("x0: the LQR input covariances stay singular after jitter; check x0's covariance")


def _floor(floor, T: int, cov: torch.Tensor) -> torch.Tensor:
    """``floor`` checked (finite, ≥ 0, broadcasting to (T,)) and broadcast to (T,).

    The floored covariances must factorise.

    Returns:
        The floor, shape (T,), in cov's dtype and device.

    Raises:
        ValueError: the floor is non-finite, negative, does not broadcast to (T,), or leaves an input
            covariance singular.
    """
    value = as_tensor(floor, "floor", dtype=cov.dtype, device=cov.device)
    check_finite(value, "floor")
    try:
        value = value.expand(T)
    except RuntimeError as exc:
        raise ValueError(
            f"floor: expected a float or a tensor broadcasting to the {T} steps, got shape {tuple(value.shape)}"
        ) from exc
    if bool((value < 0).any()):
        raise ValueError(f"floor: expected non-negative variances, got {value.tolist()}")
    eye = torch.eye(cov.shape[-1], dtype=cov.dtype, device=cov.device)
    failed = torch.linalg.cholesky_ex(cov + value[:, None, None] * eye).info != 0
    if bool(failed.any()):
        steps = failed.nonzero().flatten().tolist()
        raise ValueError(
            f"floor: {value.tolist() if value.numel() < 13 else 'the floor'} leaves the input "
            f"covariance of steps {steps} singular; use a larger floor or floor=None"
        )
    return value
