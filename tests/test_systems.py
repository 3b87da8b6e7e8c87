"""Dynamics modules: shapes, hover, linearisation against the hand-derived Jacobian."""

import math

import torch
from hypothesis import given, settings
from hypothesis import strategies as st

import torchbr as br


def test_linearize_matches_hand_derived_hover_jacobian():
    quad = br.PlanarQuadrotor(dt=0.3, mass=0.03, gravity=9.82, inertia=1.43e-5)
    sys = br.linearize(quad, torch.zeros(6, dtype=torch.float64), quad.hover_input())
    dt, m, g, inertia = 0.3, 0.03, 9.82, 1.43e-5
    A = torch.eye(6, dtype=torch.float64)
    A[0, 3] = A[1, 4] = A[2, 5] = dt
    A[3, 2] = -dt * g  # ∂ÿ/∂θ = −F cos θ / m = −g at hover
    B = torch.zeros(6, 2, dtype=torch.float64)
    B[4, 0] = dt / m  # ∂z̈/∂F
    B[5, 1] = dt / inertia  # ∂θ̈/∂M
    torch.testing.assert_close(sys.A, A, rtol=1e-14, atol=1e-12)
    torch.testing.assert_close(sys.B, B, rtol=1e-14, atol=1e-12)
    assert isinstance(sys, br.LinearSystem) and sys.A.dtype == torch.float64


def test_linearize_away_from_hover_matches_finite_differences():
    quad = br.PlanarQuadrotor(mass=1.0, inertia=1.0)
    x = torch.tensor([0.3, -0.2, 0.4, 0.1, -0.5, 0.2], dtype=torch.float64)
    u = torch.tensor([8.0, 0.3], dtype=torch.float64)
    sys = br.linearize(quad, x, u)
    h = 1e-6
    for i in range(6):
        e = torch.zeros(6, dtype=torch.float64)
        e[i] = h
        torch.testing.assert_close(sys.A[:, i], (quad(x + e, u) - quad(x - e, u)) / (2 * h), rtol=1e-6, atol=1e-8)
    for j in range(2):
        e = torch.zeros(2, dtype=torch.float64)
        e[j] = h
        torch.testing.assert_close(sys.B[:, j], (quad(x, u + e) - quad(x, u - e)) / (2 * h), rtol=1e-6, atol=1e-8)


def test_hover_is_an_equilibrium_and_batches_broadcast():
    quad = br.PlanarQuadrotor()
    x = torch.zeros(4, 1, 6, dtype=torch.float64)
    x[..., 0] = torch.arange(4.0)[:, None]
    u = quad.hover_input().expand(3, 2)
    nxt = quad(x, u)
    assert nxt.shape == (4, 3, 6)
    torch.testing.assert_close(nxt, x.expand(4, 3, 6), rtol=0, atol=1e-12)


@settings(max_examples=30, deadline=None)
@given(st.floats(-3, 3), st.floats(-3, 3), st.floats(-math.pi, math.pi), st.floats(0, 1), st.floats(-1, 1))
def test_euler_step_matches_the_continuous_dynamics(y, z, theta, thrust, moment):
    quad = br.PlanarQuadrotor(dt=0.1, mass=0.5, gravity=9.82, inertia=0.2)
    x = torch.tensor([y, z, theta, 0.5, -0.2, 0.1], dtype=torch.float64)
    u = torch.tensor([thrust, moment], dtype=torch.float64)
    acc = torch.tensor(
        [-thrust * math.sin(theta) / 0.5, thrust * math.cos(theta) / 0.5 - 9.82, moment / 0.2], dtype=torch.float64
    )
    torch.testing.assert_close(quad(x, u), x + 0.1 * torch.cat((x[3:], acc)))


def test_linear_system_and_rollout_shapes():
    A = torch.tensor([[1.0, 0.1], [0.0, 1.0]], dtype=torch.float64)
    B = torch.tensor([[0.0], [0.1]], dtype=torch.float64)
    cost = br.QuadraticCost(torch.eye(2), torch.eye(1), torch.eye(2))
    problem = br.Problem(br.LinearSystem(A, B), cost, 4)
    x0 = torch.ones(5, 2, dtype=torch.float64)
    U = torch.zeros(3, 5, 4, 1, dtype=torch.float64)
    states = problem.rollout(x0, U)
    assert states.shape == (3, 5, 5, 2)
    torch.testing.assert_close(states[0, 0, -1], torch.linalg.matrix_power(A, 4) @ x0[0])
    total = problem.sequence_cost(x0, U)
    assert total.shape == (3, 5)
