"""The prior over a remaining input sequence: independent Gaussians per step."""

from __future__ import annotations

import math

import torch
from torch import nn
from torch.distributions import MultivariateNormal

from torchbr.checks import check_spd
from torchbr.distributions import standard_normal


class SequencePrior(nn.Module):
    """p_t(U) = Π_{s=t}^{T−1} N(u_s; μ_s, S_s) from a ``MultivariateNormal`` of batch (T,), event (m,)."""

    def __init__(self, prior: MultivariateNormal, horizon: int, input_dim: int):
        super().__init__()
        if not isinstance(prior, MultivariateNormal):
            raise TypeError(f"prior: expected a torch.distributions.MultivariateNormal, got {type(prior).__name__}")
        if tuple(prior.batch_shape) != (horizon,) or tuple(prior.event_shape) != (input_dim,):
            raise ValueError(
                f"prior: expected batch shape ({horizon},) and event shape ({input_dim},), got batch "
                f"shape {tuple(prior.batch_shape)} and event shape {tuple(prior.event_shape)}"
            )
        check_spd(prior.covariance_matrix, "prior covariance")
        self.register_buffer("mean", prior.mean)
        self.register_buffer("cov", prior.covariance_matrix)
        self.register_buffer("scale_tril", prior.scale_tril)
        self.register_buffer("precision", torch.cholesky_inverse(prior.scale_tril))
        eye = torch.eye(input_dim, dtype=prior.mean.dtype, device=prior.mean.device)
        self.register_buffer("whitener", torch.linalg.solve_triangular(prior.scale_tril, eye, upper=False))

    def sample(
        self,
        shape: tuple[int, ...],
        t: int,
        generator: torch.Generator | None,
        like: torch.Tensor,
        steps: int | None = None,
    ) -> torch.Tensor:
        """Draws of the remaining sequence u_t … u_{T−1}, shape (*shape, T−t, m), in like's dtype
        (of u_t … u_{t+steps−1} with ``steps``)."""
        window = slice(t, None if steps is None else t + steps)
        return self.mean[window].to(like) + self.noise(shape, t, generator, like, steps)

    def noise(self, shape, t: int, generator, like: torch.Tensor, steps: int | None = None) -> torch.Tensor:
        """Zero-mean draws with the prior's covariances: :meth:`sample` minus the prior's mean (the
        standard normals by :func:`torchbr.distributions.standard_normal`, as importance sampling
        draws them)."""
        stop = self.mean.shape[0] if steps is None else t + steps
        return self.scale(standard_normal(tuple(shape) + (stop - t, self.mean.shape[-1]), generator, like), t)

    def scale(self, xi: torch.Tensor, t: int) -> torch.Tensor:
        """L_s ξ_s for standard-normal ξ (..., S, m) holding steps t … t+S−1 (elementwise: no batch
        of tiny matmuls)."""
        return (self.scale_tril[t : t + xi.shape[-2]].to(xi) * xi[..., None, :]).sum(-1)

    def grad_log_prob(self, U: torch.Tensor, t: int) -> torch.Tensor:
        """∇_U log p_t(U) = −S⁻¹(U − μ) per step, for U (..., S, m) holding u_t … u_{t+S−1}
        (S = T − t: the remaining sequence; S⁻¹ from the Cholesky factor)."""
        window = slice(t, t + U.shape[-2])
        dev = U - self.mean[window].to(U)
        return -torch.einsum("...si,sij->...sj", dev, self.precision[window].to(U))

    def log_prob(self, U: torch.Tensor, t: int) -> torch.Tensor:
        """log p_t(U) = Σ_s log N(u_s; μ_s, S_s) for U (..., T−t, m), shape (...)."""
        return self.step_log_prob(U, t).sum(-1)

    def step_log_prob(self, U: torch.Tensor, t: int) -> torch.Tensor:
        """log N(u_s; μ_s, S_s) per step for U (..., S, m) holding steps t … t+S−1, shape (..., S).

        Whitened by the inverse Cholesky factors L_s⁻¹, computed once: one einsum, no per-sample solve.
        """
        window = slice(t, t + U.shape[-2])
        dev = U - self.mean[window].to(U)
        white = torch.einsum("sij,...sj->...si", self.whitener[window].to(U), dev)  # L_s⁻¹(u_s − μ_s)
        logdet = self.scale_tril[window].to(U).diagonal(dim1=-2, dim2=-1).log().sum(-1)
        return -0.5 * white.square().sum(-1) - logdet - 0.5 * U.shape[-1] * math.log(2 * math.pi)
