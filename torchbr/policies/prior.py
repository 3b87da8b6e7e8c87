"""The paper's input prior: the input marginals of the LQR closed loop."""

from __future__ import annotations

import torch
from torch.distributions import MultivariateNormal

from torchbr.policies.lq import LQR
from torchbr.problem import Problem


def lqr_input_prior(problem: Problem, x0: MultivariateNormal, jitter: float | None = None,
                    max_tries: int = 12) -> MultivariateNormal:
    """N(K_t m_t + k_t, K_t C_t K_tᵀ + ε_t I), batch shape (T,), event shape (m,).

    "Projecting the initial distribution through the LQR solution": m_t, C_t are the state
    moments of the noise-free LQR closed loop from x₀ ~ N(m₀, C₀). K_t C_t K_tᵀ can be nearly
    singular, and the bounded-rational policy is sensitive to its small eigenvalues (on the
    paper's problem a relative jitter of 1e-9 moves the online cost by 1.5%), so the jitter is as
    small as works: ε_t = ``jitter``·tr(K_t C_t K_tᵀ)/m with ``jitter`` defaulting to the dtype's
    machine epsilon, multiplied by 10 (only at the steps that need it, at most ``max_tries``
    times) until the Cholesky factorisation succeeds.
    """
    if not isinstance(x0, MultivariateNormal):
        raise TypeError(f"x0: expected a torch.distributions.MultivariateNormal, got {type(x0).__name__}")
    lqr = LQR(problem)
    A, B = problem.dynamics.A, problem.dynamics.B
    dtype = lqr.K.dtype
    mom = lqr.moments(A.to(dtype), B.to(dtype), x0.mean.to(dtype), x0.covariance_matrix.to(dtype))
    cov = mom.input_cov
    m = cov.shape[-1]
    eye = torch.eye(m, dtype=dtype, device=cov.device)
    scale = cov.diagonal(dim1=-2, dim2=-1).mean(-1) + torch.finfo(dtype).tiny
    level = torch.full_like(scale, torch.finfo(dtype).eps if jitter is None else jitter)
    for _ in range(max_tries):
        jittered = cov + (level * scale)[..., None, None] * eye
        failed = torch.linalg.cholesky_ex(jittered).info != 0
        if not bool(failed.any()):
            return MultivariateNormal(mom.input_mean, covariance_matrix=jittered)
        level = torch.where(failed, 10 * level, level)
    raise ValueError("x0: the LQR input covariances stay singular after jitter; check x0's covariance")
