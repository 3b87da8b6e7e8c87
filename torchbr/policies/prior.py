"""The paper's input prior: the input marginals of the LQR closed loop."""

from __future__ import annotations

import torch
from torch.distributions import MultivariateNormal

from torchbr.policies.lq import LQR
from torchbr.problem import Problem


def lqr_input_prior(problem: Problem, x0: MultivariateNormal, jitter: float = 1e-9) -> MultivariateNormal:
    """N(K_t m_t + k_t, K_t C_t K_tᵀ + εI), batch shape (T,), event shape (m,).

    "Projecting the initial distribution through the LQR solution": m_t, C_t are the state
    moments of the noise-free LQR closed loop from x₀ ~ N(m₀, C₀). K_t C_t K_tᵀ can be nearly
    singular; ε = ``jitter``·tr(K_t C_t K_tᵀ)/m (relative, plus the dtype's smallest normal
    number) keeps every covariance positive definite.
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
    scale = cov.diagonal(dim1=-2, dim2=-1).mean(-1)[..., None, None]
    cov = cov + (jitter * scale + torch.finfo(dtype).tiny) * eye
    return MultivariateNormal(mom.input_mean, covariance_matrix=cov)
