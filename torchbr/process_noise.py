"""The plant's process noise of a closed loop: x_{t+1} = f(x_t, u_t) + w_t, w_t ~ N(0, W)."""

from __future__ import annotations

import torch

from torchbr.checks import as_covariance
from torchbr.distributions import step_draws
from torchbr.policies.linear_gaussian import psd_sqrt


class ProcessNoise:
    """w ~ N(0, W) on every transition: W (n, n) or (*b, n, n) positive semi-definite, or None.

    Args:
        W: the covariance (n, n) or (*b, n, n), positive semi-definite, or None (no process noise).
        state_dim: n, the size of a state.

    Raises:
        TypeError: ``W`` is neither a tensor nor convertible to one.
        ValueError: ``W`` is not a positive semi-definite (..., n, n) matrix.
    """

    def __init__(self, W, state_dim: int):
        self.factor = None
        if W is not None:
            self.factor = psd_sqrt(as_covariance(W, "process_noise", state_dim), "process_noise")

    @property
    def batch_shape(self) -> torch.Size:
        """The covariance's batch shape (*b), empty without process noise."""
        return torch.Size() if self.factor is None else self.factor.shape[:-2]

    def draw(self, steps: int, trials: int, batch_dims: int, like: torch.Tensor, generator) -> torch.Tensor | None:
        """w_t (steps, trials, *batch, n) from standard-normal draws shared across the batch, or None.

        Args:
            steps: the number of steps T to draw for.
            trials: the number of closed loops N.
            batch_dims: the number of batch dims between the trials and the state.
            like: the states (..., n), whose dtype, device and size n the draws take.
            generator: the ``torch.Generator`` of the draws, or None (torch's default).

        Returns:
            w = chol(W)ξ (steps, trials, *batch, n), or None without process noise.
        """
        if self.factor is None:
            return None
        xi = step_draws(steps, trials, batch_dims, like.shape[-1], like, generator)
        return (self.factor.to(like) @ xi[..., None])[..., 0]
