"""Policies called as ``policy(x_hat, t, generator=None)`` on estimates (..., n), returning (..., m)."""

from torchbr.policies.linear_gaussian import LinearGaussianPolicy, Moments
from torchbr.policies.lq import LQBR, LQR
from torchbr.policies.prior import lqr_input_prior

__all__ = ["LinearGaussianPolicy", "Moments", "LQR", "LQBR", "lqr_input_prior"]
