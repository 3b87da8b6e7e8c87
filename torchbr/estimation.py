"""State-estimation error models: the controller sees x̂ ~ X̂(x) instead of x."""

from __future__ import annotations

import torch
from torch import nn

from torchbr.checks import as_tensor, check_finite, check_shape


class GaussianError(nn.Module):
    """x̂ = x + e, e ~ N(0, σ²·diag(v)).

    ``sigma2`` σ² is a non-negative float or a tensor whose shape is the batch shape (a σ² grid);
    ``scale`` v (n,) holds non-negative per-coordinate variances. Batch shapes broadcast with the
    state's leading dimensions like torch tensors (right-aligned).
    """

    def __init__(self, sigma2, scale):
        super().__init__()
        sigma2 = as_tensor(sigma2, "sigma2")
        scale = as_tensor(scale, "scale")
        check_shape(scale, "scale", (None,))
        for name, t in (("sigma2", sigma2), ("scale", scale)):
            check_finite(t, name)
            if bool((t < 0).any()):
                raise ValueError(f"{name}: expected non-negative variances, got {t.detach().cpu().tolist()}")
        self.register_buffer("sigma2", sigma2)
        self.register_buffer("scale", scale.to(dtype=sigma2.dtype, device=sigma2.device))

    @property
    def batch_shape(self) -> torch.Size:
        return self.sigma2.shape

    @property
    def state_dim(self) -> int:
        return self.scale.shape[0]

    @property
    def std(self) -> torch.Tensor:
        """Per-coordinate standard deviations sqrt(σ² v), shape (*batch_shape, n)."""
        return (self.sigma2[..., None] * self.scale).sqrt()

    @property
    def cov(self) -> torch.Tensor:
        """Σ_e = σ²·diag(v), shape (*batch_shape, n, n)."""
        return torch.diag_embed(self.sigma2[..., None] * self.scale)

    def apply(self, x: torch.Tensor, noise: torch.Tensor) -> torch.Tensor:
        """x̂ = x + sqrt(σ² v)·ξ from standard-normal draws ξ; x, ξ broadcast to (..., n)."""
        check_shape(x, "x", (self.state_dim,), batch=True)
        return x + self.std.to(x.dtype) * noise

    def forward(self, x: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
        """A draw of x̂ for states x (..., n); one ξ of x's shape is shared across the σ² grid."""
        noise = torch.randn(x.shape, dtype=x.dtype, device=x.device, generator=generator)
        return self.apply(x, noise)
