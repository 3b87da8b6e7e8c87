"""Policies called as ``policy(x_hat, t, generator=None)`` on estimates (..., n), returning (..., m)."""

from torchbr.policies.gibbs_sequence import gibbs_sequence
from torchbr.policies.gradient_mpc import GradientMPC
from torchbr.policies.importance_sampling import ImportanceSampling
from torchbr.policies.linear_gaussian import LinearGaussianPolicy, Moments
from torchbr.policies.lq import LQBR, LQR
from torchbr.policies.lq_trajectory import lq_trajectory
from torchbr.policies.prior import lqr_input_prior
from torchbr.policies.svmpc import SVMPC

__all__ = [
    "LinearGaussianPolicy",
    "Moments",
    "LQR",
    "LQBR",
    "lq_trajectory",
    "lqr_input_prior",
    "gibbs_sequence",
    "ImportanceSampling",
    "SVMPC",
    "GradientMPC",
]
