"""What the sampling controllers of the sequence-level Gibbs measure share.

At (x̂, t) each controller targets p_t(U)·exp(−β C_t(x̂, U)) over the remaining inputs
U = (u_t, …, u_{T−1}) (see :func:`torchbr.gibbs_sequence`) and applies the first input.
Batching follows the other policies: β's shape is the batch shape and broadcasts against the
leading dims of x̂ (right-aligned); the dims of x̂ left of it (trials) get independent random
numbers, shared across β (common random numbers). Samples and particles are an extra dim just
before the sequence dims: U (..., K, T−t, m). The time loop and the optimiser iterations are the
only Python loops. A NaN estimate gives NaN inputs (NaN in, NaN out), never a prior draw.
"""

from __future__ import annotations

import copy
import warnings

import torch
from torch import nn
from torch.distributions import MultivariateNormal

from torchbr.checks import as_beta, broadcast_batch, check_shape, check_time
from torchbr.policies.linear_gaussian import noise_shape
from torchbr.policies.sequence_prior import SequencePrior
from torchbr.problem import Problem
from torchbr.systems.parameters import requires_grad


def check_positive_int(value, name: str) -> int:
    """``value`` if it is a positive integer, else a ``ValueError`` naming ``name``."""
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ValueError(f"{name}: expected a positive integer, got {value!r}")
    return value


def first_input(U: torch.Tensor, idx: torch.Tensor, full: torch.Size) -> torch.Tensor:
    """u_t of the sample or particle ``idx`` (*full, 1) among U (..., K, T−t, m), shape (*full, m)."""
    first = U[..., 0, :].expand(full + U.shape[-3:-2] + U.shape[-1:])
    return first.gather(-2, idx[..., None].expand(full + (1, first.shape[-1])))[..., 0, :]


class SequenceSampler(nn.Module):
    """Shared set-up of the Gibbs samplers: problem, sequence prior, β and shapes."""

    def __init__(self, problem: Problem, prior: MultivariateNormal, beta):
        super().__init__()
        self.problem = problem
        self.prior = SequencePrior(prior, problem.horizon, problem.input_dim)
        self.register_buffer("beta", as_beta(beta))

    @property
    def batch_shape(self) -> torch.Size:
        return self.beta.shape

    @property
    def horizon(self) -> int:
        return self.problem.horizon

    def batch_slice(self, index: slice) -> "SequenceSampler":
        """This sampler restricted to ``index`` of its leading β dim; its settings are shared."""
        part = copy.copy(self)
        part._buffers = dict(self._buffers, beta=self.beta[index])
        return part

    def _start(self, x_hat: torch.Tensor, t: int):
        t = check_time(t, self.horizon)
        check_shape(x_hat, "x_hat", (self.problem.state_dim,), batch=True)
        lead = noise_shape(x_hat, self.batch_shape, 1)[:-1]
        full = broadcast_batch(x_hat=x_hat.shape[:-1], beta=self.batch_shape)
        return t, lead, full, self.beta.to(x_hat)


_DETACHED_WARNED: set[str] = set()


def gradient_asked(problem: Problem, *tensors) -> bool:
    """Whether a command is to carry a graph: grad mode on and one of ``tensors`` (the estimate,
    β, the prior's), the cost or the dynamics requiring grad."""
    if not torch.is_grad_enabled():
        return False
    asked = any(isinstance(t, torch.Tensor) and t.requires_grad for t in tensors)
    return asked or requires_grad(problem.dynamics) or requires_grad(problem.cost)


def warn_detached(who: str, why: str) -> None:
    """Warn once per controller class that a command asked for a gradient is detached, and ``why``
    (instead of zero gradients without a word)."""
    if who not in _DETACHED_WARNED:
        _DETACHED_WARNED.add(who)
        warnings.warn(
            f"{who} returns a detached command: gradients do not flow through it with {why}; "
            "Adam or SGD unroll its steps with their graph",
            stacklevel=3,
        )
