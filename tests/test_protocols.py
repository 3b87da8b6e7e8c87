"""The written protocols: Problem probes a new module once and says what is missing; LQ-ness is
declared by structure, so a user's own linear module gets the exact methods."""

import pytest
import torch
from torch import nn

import torchbr as br
from torchbr.protocols import Cost, Dynamics, ErrorModel, Policy

F64 = torch.float64
COST = br.QuadraticCost(torch.eye(2, dtype=F64), torch.eye(1, dtype=F64), torch.eye(2, dtype=F64))


class Integrator(nn.Module):
    """x' = x + dt·u on one axis (position, velocity); linear, declared by its A and B buffers."""

    state_dim, input_dim = 2, 1

    def __init__(self, dt=0.1):
        super().__init__()
        self.register_buffer("A", torch.tensor([[1.0, dt], [0.0, 1.0]], dtype=F64))
        self.register_buffer("B", torch.tensor([[0.0], [dt]], dtype=F64))

    def forward(self, x, u):
        return x @ self.A.mT + u @ self.B.mT


def test_a_users_linear_module_is_linear_quadratic_and_gets_exact_lqr():
    problem = br.Problem(Integrator(), COST, 10)
    assert problem.is_linear_quadratic and problem.gradient_method == "autograd"
    reference = br.LQR(br.Problem(br.LinearSystem(Integrator().A, Integrator().B), COST, 10))
    torch.testing.assert_close(br.LQR(problem).K, reference.K, rtol=0, atol=0)
    assert isinstance(Integrator(), Dynamics) and isinstance(COST, Cost)
    assert isinstance(br.LQR(problem), Policy) and isinstance(br.GaussianError(1.0, [1.0, 1.0]), ErrorModel)
    assert not br.Problem(
        br.PlanarQuadrotor(), br.QuadraticCost(torch.eye(6), torch.eye(2), torch.eye(6)), 3
    ).is_linear_quadratic


class NoDims(nn.Module):
    def forward(self, x, u):
        return x


class NoBroadcast(Integrator):
    def forward(self, x, u):  # treats u as one vector: breaks on a batch
        return x @ self.A.mT + self.B[:, 0] * u.reshape(-1)[0]


class Raises(Integrator):
    def forward(self, x, u):
        raise KeyError("theta")


class BadCost(nn.Module):
    def stage(self, x, u):
        return x.sum(-1)  # ignores u: no broadcast to u's batch


@pytest.mark.parametrize(
    "dynamics, cost, error, match",
    [
        (NoDims(), COST, TypeError, "dynamics: NoDims needs integer attributes state_dim and input_dim"),
        (
            NoBroadcast(),
            COST,
            ValueError,
            r"must broadcast x \(2, 1, 2\) with u \(1, 3, 1\) and return shape \(2, 3, 2\)",
        ),
        (Raises(), COST, ValueError, r"dynamics: Raises\(x, u\) failed on a probe batch .*KeyError: 'theta'"),
        (Integrator(), BadCost(), TypeError, "cost: BadCost needs terminal"),
    ],
)
def test_a_module_that_does_not_fit_fails_at_construction_saying_what_is_missing(dynamics, cost, error, match):
    with pytest.raises(error, match=match):
        br.Problem(dynamics, cost, 5)


def test_a_cost_whose_stage_does_not_broadcast_is_named():
    class Terminal(BadCost):
        def terminal(self, x):
            return x.sum(-1)

    with pytest.raises(ValueError, match=r"cost: stage\(x, u\) must broadcast .* return shape \(2, 3\), got \(2, 1\)"):
        br.Problem(Integrator(), Terminal(), 5)
