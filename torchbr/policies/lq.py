"""Exact linear-quadratic policies: finite-horizon LQR and the bounded-rational LQBR policy."""

from __future__ import annotations

import torch
from torch import nn
from torch.distributions import MultivariateNormal

from torchbr.checks import as_beta, check_spd
from torchbr.policies.linear_gaussian import LinearGaussianPolicy
from torchbr.policies.riccati import LQModel, lqr_riccati, soft_riccati
from torchbr.problem import Problem


def _solve(problem: Problem, beta: torch.Tensor | None, prior: MultivariateNormal | None):
    """The soft Riccati solution at ``beta`` with ``prior``, in the problem's promoted dtype.

    Returns:
        The :class:`~torchbr.policies.riccati.SoftRiccatiSolution`; β None: plain LQR's (the same
        bits as β = ∞ without a prior).
    """
    dyn, cost = problem.dynamics, problem.cost
    dtype = torch.promote_types(dyn.A.dtype, cost.Q.dtype)
    device = dyn.A.device
    mats = [t.to(dtype=dtype, device=device) for t in (dyn.A, dyn.B, cost.Q, cost.R, cost.Qf, cost.x_ref, cost.u_ref)]
    mean = cov = None
    if prior is not None:
        mean, cov = prior.mean.to(dtype=dtype, device=device), prior.covariance_matrix.to(dtype=dtype, device=device)
    if beta is None:
        return lqr_riccati(LQModel(*mats, problem.horizon))
    return soft_riccati(
        LQModel(*mats, problem.horizon), beta.to(dtype=dtype, device=device), prior_mean=mean, prior_cov=cov
    )


def check_lqbr(problem: Problem, prior, who: str) -> None:
    """Check for an unbounded LQ problem and a ``MultivariateNormal`` prior of batch (..., T), event (m,).

    The prior's covariances must be positive definite; otherwise an error names what is wrong.

    Args:
        problem: the problem, which must be linear-quadratic without input bounds.
        prior: the per-step input prior, batch shape (..., T) and event shape (m,).
        who: the caller's name, for the messages.

    Raises:
        TypeError: the problem is not linear-quadratic, or ``prior`` is not a ``MultivariateNormal``.
        ValueError: the problem has input bounds, the prior has the wrong batch or event shape, or its
            covariances are not positive definite.
    """
    problem.require_linear_quadratic(who)
    if not isinstance(prior, MultivariateNormal):
        raise TypeError(f"prior: expected a torch.distributions.MultivariateNormal, got {type(prior).__name__}")
    T, m = problem.horizon, problem.input_dim
    if tuple(prior.event_shape) != (m,) or len(prior.batch_shape) < 1 or prior.batch_shape[-1] != T:
        raise ValueError(
            f"prior: expected batch shape (..., {T}) and event shape ({m},), got batch shape "
            f"{tuple(prior.batch_shape)} and event shape {tuple(prior.event_shape)}"
        )
    check_spd(prior.covariance_matrix, "prior covariance")


class LQR(LinearGaussianPolicy):
    """Finite-horizon LQR u_t = K_t x̂ + k_t (the β = ∞ policy), K (T, m, n), k = ``eta_mean`` (T, m).

    P_T = Q_f, K_t = −(R + BᵀPB)⁻¹BᵀPA, P ← Q + AᵀPA + AᵀPBK (reference offsets give k_t);
    ``eta_cov`` is zero. ``P``, ``b``, ``d`` give the cost-to-go ½xᵀP_t x + b_tᵀx + d_t.

    Args:
        problem: an unbounded linear-quadratic problem (linear dynamics A, B and a quadratic cost).

    Raises:
        TypeError: the problem is not linear-quadratic.
        ValueError: the problem has input bounds.
    """

    #: Built from, and exact on, a linear-quadratic problem (the runner hands it the set-up's).
    needs_linear_quadratic = True

    def __init__(self, problem: Problem):
        problem.require_linear_quadratic("LQR")
        sol = _solve(problem, None, None)
        super().__init__(sol.K, sol.eta_mean, sol.eta_cov, sol.eta_scale_tril)
        self.register_buffer("P", sol.P)
        self.register_buffer("b", sol.b)
        self.register_buffer("d", sol.d)

    @property
    def k(self) -> torch.Tensor:
        """Feed-forward term k_t (T, m), zero without reference offsets."""
        return self.eta_mean


class LQBR(LinearGaussianPolicy):
    """Linear-quadratic bounded-rational policy: the exact minimiser of E[Σc] + KL(traj ‖ prior)/β.

    π_t(u | x) = N(K_t x + η̄_t, Σ_t) from the soft Riccati recursion (see
    :mod:`torchbr.policies.riccati`). ``prior`` is a ``MultivariateNormal`` with batch shape
    (..., T) and event shape (m,); ``beta`` a float (0 and ``math.inf`` allowed) or a tensor whose
    shape (broadcast with the prior's leading batch dims) becomes the batch shape: ``K``
    (..., T, m, n), ``eta_mean`` (..., T, m), ``eta_cov`` (..., T, m, m). ``P``, ``b``, ``d`` give
    the free energy V_t(x) = ½xᵀP_t x + b_tᵀx + d_t, the optimal objective from x at step t.
    A tensor β that requires grad (or an ``nn.Parameter``) keeps the gains differentiable in β.

    Args:
        problem: an unbounded linear-quadratic problem.
        prior: the per-step input prior, a ``MultivariateNormal`` of batch shape (..., T) and event
            shape (m,) with positive-definite covariances.
        beta: β, a non-negative float (0 and ``math.inf`` allowed) or a tensor of them (the batch
            shape); an ``nn.Parameter`` stays a parameter of the policy.

    Raises:
        TypeError: the problem is not linear-quadratic, ``prior`` is not a ``MultivariateNormal``, or
            ``beta`` is neither a number nor a tensor.
        ValueError: the problem has input bounds, the prior has the wrong shapes or covariances that
            are not positive definite, or ``beta`` has negative or NaN entries.
    """

    #: Built from, and exact on, a linear-quadratic problem (the runner hands it the set-up's).
    needs_linear_quadratic = True

    def __init__(self, problem: Problem, prior: MultivariateNormal, beta):
        check_lqbr(problem, prior, "LQBR")
        beta_t = as_beta(beta)
        sol = _solve(problem, beta_t, prior)
        super().__init__(sol.K, sol.eta_mean, sol.eta_cov, sol.eta_scale_tril)
        self.stochastic = True
        if isinstance(beta, nn.Parameter):
            self.beta = beta
        else:
            self.register_buffer("beta", beta_t)
        self.register_buffer("P", sol.P)
        self.register_buffer("b", sol.b)
        self.register_buffer("d", sol.d)

    def free_energy(self, x: torch.Tensor, t: int = 0) -> torch.Tensor:
        """V_t(x) = ½xᵀP_t x + b_tᵀx + d_t for x (..., n), batch dims broadcast.

        Args:
            x: states (..., n), whose leading dims broadcast with the policy's batch.
            t: the step, 0 … T (T: the terminal cost).

        Returns:
            V_t(x), shape the broadcast of x's leading dims and the batch shape.
        """
        P, b, d = self.P[..., t, :, :], self.b[..., t, :], self.d[..., t]
        return 0.5 * ((x[..., None, :] @ P @ x[..., None])[..., 0, 0]) + (b * x).sum(-1) + d
