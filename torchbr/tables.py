"""Exact cost tables of LQBR policies over a β grid × an error grid, in torch or one C++ call."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch.distributions import MultivariateNormal

from torchbr import backends
from torchbr.analytic import expected_cost
from torchbr.checks import as_beta
from torchbr.estimation import GaussianError
from torchbr.extensions import KernelBuildError, extension, has_compiler
from torchbr.policies.lq import LQBR, check_lqbr
from torchbr.problem import Problem


@dataclass(frozen=True)
class Request:
    """A cost table to compute: the problem, the prior, the β grid (B,), x₀ and the error (or None)."""

    problem: Problem
    prior: MultivariateNormal
    beta: torch.Tensor
    x0: MultivariateNormal
    error: GaussianError | None


class NativeTable(backends.Engine):
    """The whole table in one C++ call (:mod:`torchbr.csrc.lq_table`)."""

    name = "native"
    serves = (
        "one prior of batch shape (T,), float64 on the CPU, without gradients, where a C++ compiler and ninja exist"
    )

    @classmethod
    def unsupported(cls, request: Request) -> str | None:
        """Why the C++ table cannot serve ``request``, or None (:func:`native_unsupported`).

        Args:
            request: the table to compute.

        Returns:
            The reason in words, or None where the engine serves it.
        """
        return native_unsupported(request.problem, request.prior, request.beta, request.x0, request.error)


class TorchTable(backends.Engine):
    """:func:`~torchbr.analytic.expected_cost` of the batched LQBR policy: differentiable, any device."""

    name = "torch"
    serves = "any LQBR table, differentiable, on any device and dtype"

    @classmethod
    def unsupported(cls, request: Request) -> str | None:
        """None: the torch table serves every request.

        Args:
            request: the table to compute.

        Returns:
            None.
        """
        return None


#: The engines, fastest first.
ENGINES: dict[str, type[backends.Engine]] = {e.name: e for e in (NativeTable, TorchTable)}
BACKENDS = backends.names(ENGINES)


def cost_table(
    problem: Problem, prior: MultivariateNormal, beta, x0: MultivariateNormal, error=None, backend: str = "auto"
) -> torch.Tensor:
    """E[Σ_t c_t + c_T] of ``LQBR(problem, prior, β)`` for every β of ``beta`` and every error cell.

    The cells are those of a ``GaussianError``'s grid: shape (B, *error.batch_shape), or (B,)
    offline (no error). J_on(β, Σ_e) = J_off(β) + tr(G(β)Σ_e)
    (:func:`torchbr.analytic.error_cost_weight`).
    ``backend``: ``"torch"`` (:func:`~torchbr.analytic.expected_cost`; differentiable, any device
    and dtype), ``"native"`` (one C++ call over the grid, float64 on the CPU, no gradients; built
    on first use, about 25 s, and then cached) or ``"auto"`` (native where it serves, else torch;
    torch with one warning if the kernel does not build). Both give the same numbers to rounding,
    in the problem's dtype.

    Args:
        problem: an unbounded linear-quadratic problem.
        prior: the per-step input prior, a ``MultivariateNormal`` of batch shape (T,) and event
            shape (m,).
        beta: the β grid (B,), non-negative (0 and inf allowed).
        x0: the initial-state law, a ``MultivariateNormal`` of event shape (n,).
        error: a ``GaussianError`` (its σ² grid gives the trailing dims) or None (offline costs).
        backend: ``"torch"``, ``"native"`` or ``"auto"``.

    Returns:
        The expected costs, shape (B, *error.batch_shape), or (B,) without error.

    Raises:
        TypeError: the problem is not linear-quadratic, ``prior`` or ``x0`` is not a
            ``MultivariateNormal``, ``error`` is not a ``GaussianError`` or None, or ``beta`` is
            neither a number nor a tensor.
        ValueError: the problem has input bounds, the prior has the wrong shapes or covariances that
            are not positive definite, ``beta`` is not a 1-D grid of non-negative values, ``backend``
            is unknown or does not serve the request, or the native recursion meets a matrix that is
            not positive definite.
        KernelBuildError: ``backend="native"`` and the C++ kernel does not build
            (:class:`torchbr.extensions.KernelBuildError`, a ``RuntimeError``).
    """
    check_lqbr(problem, prior, "cost_table")
    beta = as_beta(beta)
    if beta.dim() != 1:
        raise ValueError(f"beta: expected a 1-D grid (B,) of inverse temperatures, got shape {tuple(beta.shape)}")
    if error is not None and not isinstance(error, GaussianError):
        raise TypeError(f"error: a cost table takes a GaussianError or None, got {type(error).__name__}")
    if not isinstance(x0, MultivariateNormal):
        raise TypeError(f"x0: expected a torch.distributions.MultivariateNormal, got {type(x0).__name__}")
    request = Request(problem, prior, beta, x0, error)
    chosen = backends.choose(ENGINES, backend, request)
    if chosen == "native":
        try:
            dtype = torch.promote_types(problem.dynamics.A.dtype, problem.cost.Q.dtype)  # as the torch path's
            return _native_table(problem, prior, beta, x0, error).to(dtype)
        except KernelBuildError as exc:
            if backend != backends.AUTO:
                raise
            backends.fallback_warning("cost_table", "native", "torch", exc)
    shape = (-1,) + (1,) * (0 if error is None else len(error.batch_shape))
    return expected_cost(problem, LQBR(problem, prior, beta.reshape(shape)), x0, error)


def native_unsupported(problem: Problem, prior, beta: torch.Tensor, x0, error) -> str | None:
    """Why the C++ table cannot serve these inputs, or None.

    Args:
        problem: the problem of the table.
        prior: its input prior (the kernel takes one of batch shape (T,)).
        beta: the β grid (B,).
        x0: the initial-state law.
        error: a ``GaussianError`` or None.

    Returns:
        The reason in words (a tensor off the CPU or requiring grad, a batched prior, no compiler),
        or None where the kernel serves them.
    """
    tensors = [problem.dynamics.A, problem.dynamics.B, prior.mean, prior.covariance_matrix, beta, x0.mean]
    tensors += list(problem.cost.parameters()) + list(problem.cost.buffers())
    tensors += [] if error is None else [error.sigma2, error.scale]
    if any(t.device.type != "cpu" for t in tensors):
        return "it runs on the CPU only"
    if any(t.requires_grad for t in tensors):
        return "it computes no gradients"
    if len(prior.batch_shape) != 1:
        return f"it takes one prior of batch shape (T,), got {tuple(prior.batch_shape)}"
    if not has_compiler():
        return "no C++ compiler and ninja were found"
    return None


def kernel():
    """The C++ table kernel ``lq_table`` (built on first use, then cached).

    Returns:
        The kernel function.

    Raises:
        KernelBuildError: the kernel does not build (:class:`torchbr.extensions.KernelBuildError`).
    """
    return extension("lq_table", "backend='native'", "backend='torch' runs without it").lq_table


def _native_table(problem: Problem, prior, beta: torch.Tensor, x0, error) -> torch.Tensor:
    dyn, cost = problem.dynamics, problem.cost
    mats = (dyn.A, dyn.B, cost.Q, cost.R, cost.Qf, cost.x_ref, cost.u_ref, prior.mean, prior.covariance_matrix)
    *f64, S = (t.detach().to(torch.float64).contiguous() for t in mats)
    m0, C0, beta64 = (t.detach().to(torch.float64).contiguous() for t in (x0.mean, x0.covariance_matrix, beta))
    offline, G, ok = kernel()(*f64, S, torch.linalg.cholesky(S).contiguous(), m0, C0, beta64)
    if not bool(ok.all()):
        bad = beta[~ok][:5].tolist()
        raise ValueError(f"beta: the soft Riccati recursion met a matrix that is not positive definite at β = {bad}")
    if error is None:
        return offline
    n = G.shape[-1]
    Sigma = error.cov.detach().to(torch.float64).reshape(-1, n * n)
    return (offline[:, None] + G.reshape(-1, n * n) @ Sigma.mT).reshape(beta.shape + error.batch_shape)
