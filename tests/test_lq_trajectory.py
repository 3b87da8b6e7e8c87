"""lq_trajectory: the noise-free LQR / LQBR-mean closed loop and its KKT gradient, against rolling
out the policies' gains and against autograd through the unrolled Riccati recursion."""

from __future__ import annotations

import math

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from lq_random import random_lq

import torchbr as br
from torchbr.policies.lq_trajectory import lq_trajectory


def _rollout(policy, A, B, x0):
    """x_{t+1} = Ax + B(K_t x + η̄_t) with the policy's gains, written out here."""
    x, xs, us = x0, [x0], []
    for t in range(policy.K.shape[-3]):
        u = (policy.K[..., t, :, :] @ x[..., None])[..., 0] + policy.eta_mean[..., t, :]
        x = (A @ x[..., None])[..., 0] + (B @ u[..., None])[..., 0]
        xs.append(x), us.append(u)
    return torch.stack(torch.broadcast_tensors(*xs), -2), torch.stack(us, -2)


def _problem(lq, A, B, Q=None):
    c = lq.problem.cost
    cost = br.QuadraticCost(c.Q if Q is None else Q, c.R, c.Qf, c.x_ref, c.u_ref)
    return br.Problem(br.LinearSystem(A, B), cost, lq.problem.horizon)


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 10_000), n=st.integers(1, 4), m=st.integers(1, 3), horizon=st.integers(1, 6))
def test_the_trajectory_is_the_policies_closed_loop_and_its_gradient_autograds(seed, n, m, horizon):
    lq = random_lq(seed, n, m, horizon)
    gen = torch.Generator().manual_seed(seed)
    x0 = torch.randn(5, 1, n, generator=gen, dtype=torch.float64)
    beta = torch.tensor([0.3, 4.0, math.inf], dtype=torch.float64)
    weights = torch.randn(5, 3, horizon, m, generator=gen, dtype=torch.float64)
    dyn = lq.problem.dynamics
    grads = []
    for exact in (True, False):
        A, B = (t.clone().requires_grad_(True) for t in (dyn.A, dyn.B))
        b = beta.clone().requires_grad_(True)
        problem = _problem(lq, A, B)
        if exact:
            xs, us = lq_trajectory(problem, x0, prior=lq.prior, beta=b)
        else:
            xs, us = _rollout(br.LQBR(problem, lq.prior, b), A, B, x0)
        loss = (us * weights).sum() + xs[..., -1, :].pow(2).sum()
        grads.append(torch.autograd.grad(loss, (A, B, b)) + (xs.detach(), us.detach()))
    for got, want in zip(*grads):
        assert got.shape == want.shape
        torch.testing.assert_close(got, want, rtol=1e-8, atol=1e-10 * (1 + want.abs().max().item()))


def test_lqr_is_beta_infinity_without_a_prior():
    lq = random_lq(3, 3, 2, 5)
    x0 = torch.randn(4, 3, dtype=torch.float64, generator=torch.Generator().manual_seed(1))
    xs, us = lq_trajectory(lq.problem, x0)
    want_x, want_u = _rollout(br.LQR(lq.problem), lq.problem.dynamics.A, lq.problem.dynamics.B, x0)
    torch.testing.assert_close(us, want_u, rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(xs, want_x, rtol=1e-12, atol=1e-12)
    assert xs.shape == (4, 6, 3) and us.shape == (4, 5, 2)


def test_gradcheck_in_every_input():
    lq = random_lq(7, 3, 2, 4)
    dyn, cost = lq.problem.dynamics, lq.problem.cost
    W = torch.linalg.cholesky(cost.Q).clone().requires_grad_(True)
    A, B = (t.clone().requires_grad_(True) for t in (dyn.A, dyn.B))
    x0 = torch.randn(2, 3, dtype=torch.float64, generator=torch.Generator().manual_seed(2)).requires_grad_(True)
    mu = lq.prior.mean.clone().requires_grad_(True)
    beta = torch.tensor(2.0, dtype=torch.float64, requires_grad=True)
    x_ref = cost.x_ref.clone().requires_grad_(True)

    def f(A, B, W, x0, mu, beta, x_ref):
        c = br.QuadraticCost(W @ W.mT, cost.R, cost.Qf, x_ref, cost.u_ref)
        prior = torch.distributions.MultivariateNormal(mu, lq.prior.covariance_matrix)
        return lq_trajectory(br.Problem(br.LinearSystem(A, B), c, 4), x0, prior=prior, beta=beta)

    assert torch.autograd.gradcheck(f, (A, B, W, x0, mu, beta, x_ref))


def test_its_errors_name_the_argument():
    lq = random_lq(0, 2, 1, 3)
    x0 = torch.zeros(2, dtype=torch.float64)
    with pytest.raises(ValueError, match=r"beta: expected positive inverse temperatures \(inf allowed\), got 0.0"):
        lq_trajectory(lq.problem, x0, prior=lq.prior, beta=0.0)
    with pytest.raises(ValueError, match="beta: a finite β needs LQBR's prior"):
        lq_trajectory(lq.problem, x0, beta=1.0)
    with pytest.raises(ValueError, match=r"x0: expected shape \(\.\.\., 2\)"):
        lq_trajectory(lq.problem, torch.zeros(3, dtype=torch.float64))
    with pytest.raises(ValueError, match="x0"):
        lq_trajectory(lq.problem, torch.full((2,), math.nan, dtype=torch.float64))
    with pytest.raises(ValueError, match="beta"):
        lq_trajectory(lq.problem, x0, prior=lq.prior, beta=-1.0)
    batched = torch.distributions.MultivariateNormal(lq.prior.mean.expand(2, 3, 1), lq.prior.covariance_matrix)
    with pytest.raises(ValueError, match=r"prior: expected one prior per step, batch shape \(3,\)"):
        lq_trajectory(lq.problem, x0, prior=batched, beta=1.0)
