"""Random linear-quadratic problems and an independent numpy reference of the LQBR recursion."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch.distributions import MultivariateNormal

import torchbr as br


@dataclass
class RandomLQ:
    problem: br.Problem
    prior: MultivariateNormal
    x0: MultivariateNormal


def _spd(gen, k, floor=0.1):
    W = torch.randn(k, k, generator=gen, dtype=torch.float64)
    return W @ W.T / k + floor * torch.eye(k, dtype=torch.float64)


def random_lq(seed: int, n: int, m: int, horizon: int, offsets: bool = True) -> RandomLQ:
    gen = torch.Generator().manual_seed(seed)
    A = torch.randn(n, n, generator=gen, dtype=torch.float64)
    A = 1.1 * A / torch.linalg.eigvals(A).abs().max()
    B = torch.randn(n, m, generator=gen, dtype=torch.float64)
    x_ref = torch.randn(n, generator=gen, dtype=torch.float64) if offsets else None
    u_ref = torch.randn(m, generator=gen, dtype=torch.float64) if offsets else None
    cost = br.QuadraticCost(_spd(gen, n), _spd(gen, m), _spd(gen, n, 1.0), x_ref, u_ref)
    problem = br.Problem(br.LinearSystem(A, B), cost, horizon)
    prior_mean = torch.randn(horizon, m, generator=gen, dtype=torch.float64)
    prior_cov = torch.stack([_spd(gen, m, 0.05) for _ in range(horizon)])
    x0 = MultivariateNormal(torch.randn(n, generator=gen, dtype=torch.float64), _spd(gen, n, 0.05))
    return RandomLQ(problem, MultivariateNormal(prior_mean, prior_cov), x0)


def reference_lqbr(lq: RandomLQ, beta: float, propagate: str = "free_energy"):
    """The textbook recursion with explicit inverses in numpy: K, eta_mean, eta_cov, each (T, ...).

    ``propagate="expected_cost"`` carries E_π[H] backwards instead of the free energy: the kind
    of recursion that is not the minimiser of BR-MS (the tests show it loses).
    """
    p, c = lq.problem.dynamics, lq.problem.cost
    A, B, Q, R, Qf = (t.numpy() for t in (p.A, p.B, c.Q, c.R, c.Qf))
    xr, ur = c.x_ref.numpy(), c.u_ref.numpy()
    mu, S = lq.prior.mean.numpy(), lq.prior.covariance_matrix.numpy()
    P, b = Qf.copy(), -Qf @ xr
    Ks, etas, sigmas = [], [], []
    for t in reversed(range(lq.problem.horizon)):
        M = R + B.T @ P @ B
        Sinv = np.linalg.inv(S[t])
        if np.isinf(beta):
            sigma = np.zeros_like(M)
            K = -np.linalg.solve(M, B.T @ P @ A)
            eta = -np.linalg.solve(M, B.T @ b - R @ ur)
        else:
            sigma = np.linalg.inv(beta * M + Sinv)
            K = -beta * sigma @ B.T @ P @ A
            eta = sigma @ (Sinv @ mu[t] - beta * (B.T @ b - R @ ur))
        if propagate == "free_energy":
            F = B.T @ P @ A
            P, b = Q + A.T @ P @ A + F.T @ K, -Q @ xr + A.T @ b + F.T @ eta
        else:
            Acl = A + B @ K
            P, b = (Q + Acl.T @ P @ Acl + K.T @ R @ K, -Q @ xr + K.T @ R @ (eta - ur) + Acl.T @ P @ B @ eta + Acl.T @ b)
        Ks.append(K)
        etas.append(eta)
        sigmas.append(sigma)
    return np.stack(Ks[::-1]), np.stack(etas[::-1]), np.stack(sigmas[::-1])


def numpy_lqr_expected_cost(problem: br.Problem, x0: MultivariateNormal) -> float:
    """E[V₀(x₀)] = ½m₀ᵀP₀m₀ + ½tr(P₀C₀) of finite-horizon LQR (zero references), by numpy's Riccati."""
    A, B = problem.dynamics.A.numpy(), problem.dynamics.B.numpy()
    Q, R, P = problem.cost.Q.numpy(), problem.cost.R.numpy(), problem.cost.Qf.numpy()
    for _ in range(problem.horizon):
        K = -np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
        P = Q + K.T @ R @ K + (A + B @ K).T @ P @ (A + B @ K)
    m, C = x0.mean.numpy(), x0.covariance_matrix.numpy()
    return float(0.5 * m @ P @ m + 0.5 * np.trace(P @ C))
