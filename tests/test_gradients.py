"""expected_cost is differentiable in β, Q and R: autograd against central finite differences."""

import torch
from lq_random import random_lq

import torchbr as br


def _online_cost(paper, beta, Q=None, R=None):
    cost = paper.problem.cost
    qc = br.QuadraticCost(cost.Q if Q is None else Q, cost.R if R is None else R, cost.Qf)
    problem = br.Problem(paper.problem.dynamics, qc, paper.problem.horizon)
    error = br.GaussianError(torch.tensor([0.0, 1.0, 4.0], dtype=torch.float64), paper.error_scale)
    return br.expected_cost(problem, br.LQBR(problem, paper.prior, beta), paper.x0, error)


def test_gradient_in_beta_matches_central_differences(paper):
    for b0 in (0.3, 5.0, 80.0, 3e4):
        beta = torch.tensor(b0, dtype=torch.float64, requires_grad=True)
        J = _online_cost(paper, beta)
        grads = torch.stack([torch.autograd.grad(J[j], beta, retain_graph=True)[0] for j in range(3)])
        h = 1e-5 * b0
        with torch.no_grad():
            fd = (
                _online_cost(paper, torch.tensor(b0 + h, dtype=torch.float64))
                - _online_cost(paper, torch.tensor(b0 - h, dtype=torch.float64))
            ) / (2 * h)
        torch.testing.assert_close(grads, fd, rtol=1e-5, atol=1e-9 * float(J.detach().abs().max()) / b0)


def test_gradient_in_q_and_r_entries_matches_central_differences():
    lq = random_lq(5, 3, 2, 4)
    c = lq.problem.cost
    error = br.GaussianError(0.5, torch.ones(3, dtype=torch.float64))

    def J(Q, R):
        problem = br.Problem(lq.problem.dynamics, br.QuadraticCost(Q, R, c.Qf, c.x_ref, c.u_ref), 4)
        return br.expected_cost(problem, br.LQBR(problem, lq.prior, 3.0), lq.x0, error)

    Q = c.Q.clone().requires_grad_(True)
    R = c.R.clone().requires_grad_(True)
    gQ, gR = torch.autograd.grad(J(Q, R), (Q, R))
    h = 1e-6
    for mat, grad, which in ((c.Q, gQ, "Q"), (c.R, gR, "R")):
        k = mat.shape[0]
        for i in range(k):
            for j in range(i, k):
                E = torch.zeros(k, k, dtype=torch.float64)
                E[i, j] = E[j, i] = h
                plus = J(c.Q + E, c.R) if which == "Q" else J(c.Q, c.R + E)
                minus = J(c.Q - E, c.R) if which == "Q" else J(c.Q, c.R - E)
                fd = (plus - minus) / (2 * h)
                analytic = grad[i, j] + grad[j, i] if i != j else grad[i, i]
                torch.testing.assert_close(analytic, fd, rtol=1e-5, atol=1e-8)
