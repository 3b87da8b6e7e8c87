"""Linear-Gaussian feedback policies u_t = K_t x̂ + η_t, η_t ~ N(η̄_t, Σ_t), and their moments."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from torchbr.checks import batched, broadcast_batch, check_shape, check_time, input_dtype
from torchbr.distributions import broadcast_stack, symmetrize


@dataclass
class Moments:
    """Mean and covariance of states and inputs along a linear-Gaussian closed loop.

    ``state_mean`` (..., T+1, n), ``state_cov`` (..., T+1, n, n), ``input_mean`` (..., T, m),
    ``input_cov`` (..., T, m, m); ``estimate_cov`` (..., T, n, n) is the covariance of the state
    estimate x̂_t the policy sees (state covariance plus the error covariance).
    """

    state_mean: torch.Tensor
    state_cov: torch.Tensor
    input_mean: torch.Tensor
    input_cov: torch.Tensor
    estimate_cov: torch.Tensor

    @classmethod
    def from_steps(cls, state_means, state_covs, input_means, input_covs, estimate_covs) -> "Moments":
        """The moments from per-step lists (each entry broadcast to a common shape, then stacked).

        Args:
            state_means: T + 1 state means (..., n).
            state_covs: T + 1 state covariances (..., n, n).
            input_means: T input means (..., m).
            input_covs: T input covariances (..., m, m).
            estimate_covs: T covariances (..., n, n) of the estimates x̂_t.

        Returns:
            The :class:`Moments`, each list stacked along a new step dim before its event dims.
        """
        lists = ((state_means, 1), (state_covs, 2), (input_means, 1), (input_covs, 2), (estimate_covs, 2))
        return cls(*(broadcast_stack(v, -d - 1) for v, d in lists))


def noise_shape(x_hat: torch.Tensor, batch_shape: torch.Size, event: int) -> tuple[int, ...]:
    """Shape of a policy's random draw: x̂'s leading (sample) dims, 1 over the policy's batch.

    The draw is shared across the policy's batch (common random numbers over β) and independent
    over the dimensions of x̂ to the left of it (trials, samples).

    Args:
        x_hat: the estimates (..., n) the policy is called on.
        batch_shape: the policy's batch shape.
        event: the size of one draw (m).

    Returns:
        x̂'s dims left of the batch, then 1 for each batch dim x̂ covers, then ``event``.
    """
    lead = max(x_hat.dim() - 1 - len(batch_shape), 0)
    return tuple(x_hat.shape[:lead]) + (1,) * (x_hat.dim() - 1 - lead) + (event,)


class LinearGaussianPolicy(nn.Module):
    """u_t = K_t x̂ + η_t, η_t ~ N(η̄_t, Σ_t): the form of LQR (Σ = 0) and LQBR policies.

    ``K`` (..., T, m, n), ``eta_mean`` (..., T, m), ``eta_cov`` (..., T, m, m) positive
    semi-definite; the leading dims are the policy's ``batch_shape`` and broadcast against the
    leading dims of x̂ like torch tensors (right-aligned), so trial or sample dims go in front.

    Args:
        K: the feedback gains (..., T, m, n).
        eta_mean: the feed-forward means η̄_t (..., T, m).
        eta_cov: the covariances Σ_t (..., T, m, m), each positive definite or all zero; None: zero
            (a deterministic policy).
        eta_scale_tril: lower Cholesky factors of ``eta_cov`` (..., T, m, m), where already known;
            None: computed (:func:`psd_sqrt`).

    Raises:
        ValueError: a tensor has the wrong shape, or a covariance of ``eta_cov`` is neither positive
            definite nor all zero (when ``eta_scale_tril`` is None).
        RuntimeError: the batch shapes of ``K``, ``eta_mean`` and ``eta_cov`` do not broadcast.
    """

    def __init__(
        self,
        K: torch.Tensor,
        eta_mean: torch.Tensor,
        eta_cov: torch.Tensor | None = None,
        eta_scale_tril: torch.Tensor | None = None,
    ):
        super().__init__()
        check_shape(K, "K", (None, None, None), batch=True)
        T, m, n = K.shape[-3:]
        check_shape(eta_mean, "eta_mean", (T, m), batch=True)
        if eta_cov is None:
            eta_cov = torch.zeros(eta_mean.shape + (m,), dtype=K.dtype, device=K.device)
        check_shape(eta_cov, "eta_cov", (T, m, m), batch=True)
        if eta_scale_tril is None:
            eta_scale_tril = psd_sqrt(eta_cov, "eta_cov")
        batch = torch.broadcast_shapes(K.shape[:-3], eta_mean.shape[:-2], eta_cov.shape[:-3])
        self.register_buffer("K", K.expand(batch + K.shape[-3:]))
        self.register_buffer("eta_mean", eta_mean.expand(batch + eta_mean.shape[-2:]))
        self.register_buffer("eta_cov", eta_cov.expand(batch + eta_cov.shape[-3:]))
        self.register_buffer("eta_scale_tril", eta_scale_tril.expand(batch + eta_cov.shape[-3:]))
        self.stochastic = batched(eta_cov) or bool((eta_cov != 0).any())  # under vmap: assume so

    @property
    def batch_shape(self) -> torch.Size:
        """The policy's batch shape (the leading dims of K)."""
        return self.K.shape[:-3]

    @property
    def horizon(self) -> int:
        """T, the number of steps."""
        return self.K.shape[-3]

    def batch_slice(self, index: slice) -> "LinearGaussianPolicy":
        """The policy restricted to ``index`` of its leading batch dim (for memory-bounded sweeps).

        Args:
            index: a slice of the leading batch dim.

        Returns:
            A :class:`LinearGaussianPolicy` of the sliced gains and noise.
        """
        return LinearGaussianPolicy(
            self.K[index], self.eta_mean[index], self.eta_cov[index], self.eta_scale_tril[index]
        )

    def forward(self, x_hat: torch.Tensor, t: int, generator: torch.Generator | None = None) -> torch.Tensor:
        """Inputs (broadcast(x̂ dims, batch_shape), m) for estimates x̂ (..., n) at step t.

        The noise draw is shared across the batch and independent over x̂'s dims to its left
        (:func:`noise_shape`).

        Args:
            x_hat: the estimates x̂ (..., n), on the policy's device.
            t: the step, an integer in [0, T).
            generator: the ``torch.Generator`` of η's draw, or None.

        Returns:
            u_t, shape broadcast(x̂'s leading dims, batch_shape) + (m,), in x̂'s dtype.

        Raises:
            ValueError: ``t`` is not a step in [0, T), ``x_hat`` does not end in n entries, its leading
                dims do not broadcast with the batch shape, or it is on another device.
        """
        t = check_time(t, self.horizon)
        check_shape(x_hat, "x_hat", (self.K.shape[-1],), batch=True)
        broadcast_batch(x_hat=x_hat.shape[:-1], policy=self.batch_shape)
        dtype = input_dtype(x_hat, "x_hat", self.K)
        u = (self.K[..., t, :, :].to(dtype) @ x_hat[..., None])[..., 0] + self.eta_mean[..., t, :].to(dtype)
        if self.stochastic:
            xi = torch.randn(
                noise_shape(x_hat, self.batch_shape, self.K.shape[-2]),
                dtype=u.dtype,
                device=u.device,
                generator=generator,
            )
            u = u + (self.eta_scale_tril[..., t, :, :].to(dtype) @ xi[..., None])[..., 0]
        return u

    def moments(
        self,
        A: torch.Tensor,
        B: torch.Tensor,
        x0_mean: torch.Tensor,
        x0_cov: torch.Tensor,
        error_cov: torch.Tensor | None = None,
        process_cov: torch.Tensor | None = None,
    ) -> Moments:
        """Exact moments of x_{t+1} = A x_t + B u_t + w_t, u_t = K_t(x_t + e_t) + η_t from x₀ ~ N(m₀, C₀).

        ū = K m + η̄, C_u = K(C + Σ_e)Kᵀ + Σ_η, m' = (A+BK)m + Bη̄,
        C' = (A+BK)C(A+BK)ᵀ + BKΣ_eKᵀBᵀ + BΣ_ηBᵀ + W. ``error_cov`` Σ_e (..., n, n) or None;
        ``process_cov`` W (..., n, n) of w_t ~ N(0, W) or None.

        Args:
            A: the state matrix (n, n).
            B: the input matrix (n, m).
            x0_mean: m₀ (..., n).
            x0_cov: C₀ (..., n, n).
            error_cov: Σ_e (..., n, n) of the estimation error e_t ~ N(0, Σ_e), or None (x̂ = x).
            process_cov: W (..., n, n) of w_t ~ N(0, W), or None.

        Returns:
            The :class:`Moments` (batch: the broadcast of the policy's and the arguments' batch dims).
        """
        means, covs, u_means, u_covs, e_covs = [x0_mean], [x0_cov], [], [], []
        for t in range(self.horizon):
            K, m, C = self.K[..., t, :, :], means[-1], covs[-1]
            Ce = C if error_cov is None else C + error_cov
            u_mean = (K @ m[..., None])[..., 0] + self.eta_mean[..., t, :]
            u_cov = symmetrize(K @ Ce @ K.mT + self.eta_cov[..., t, :, :])
            cross = C @ K.mT
            means.append((A @ m[..., None])[..., 0] + (B @ u_mean[..., None])[..., 0])
            cov = A @ C @ A.mT + A @ cross @ B.mT + B @ cross.mT @ A.mT + B @ u_cov @ B.mT
            covs.append(symmetrize(cov if process_cov is None else cov + process_cov))
            u_means.append(u_mean)
            u_covs.append(u_cov)
            e_covs.append(Ce)
        return Moments.from_steps(means, covs, u_means, u_covs, e_covs)


def psd_sqrt(cov: torch.Tensor, name: str) -> torch.Tensor:
    """A lower factor L with LLᵀ = cov for positive semi-definite cov (..., k, k), zero where cov = 0.

    Args:
        cov: covariances (..., k, k), each positive definite or all zero.
        name: the argument's name, for the message.

    Returns:
        L (..., k, k): the Cholesky factor, or zeros where cov is all zero.

    Raises:
        ValueError: a covariance is neither positive definite nor all zero.
    """
    zero = (cov == 0).all(-1).all(-1)
    eye = torch.eye(cov.shape[-1], dtype=cov.dtype, device=cov.device)
    tril, info = torch.linalg.cholesky_ex(torch.where(zero[..., None, None], eye, cov))
    if bool((info != 0).any()):
        raise ValueError(f"{name}: expected positive definite (or all-zero) covariance matrices")
    return torch.where(zero[..., None, None], torch.zeros_like(tril), tril)
