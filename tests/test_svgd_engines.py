"""SV-MPC's engines: each against the eager engine on float64 iterations, on the package's
quadrotor and on systems written as plain user modules; what ``backend="auto"`` picks; what an
engine says when it cannot serve a request."""

import math

import pytest
import torch
from conftest import needs_compiler
from torch import nn
from torch.distributions import MultivariateNormal

import torchbr as br
from torchbr.experiments.double_slit import double_slit
from torchbr.experiments.paper_setups import paper_linear, paper_quadrotor
from torchbr.policies.svgd import ENGINES, Request

F64 = torch.float64


class Pendulum(nn.Module):
    """A user's module in the unbind/stack style: θ'' = −(g/l) sin θ − cθ' + u, explicit Euler."""

    state_dim, input_dim = 2, 1

    def forward(self, x, u):
        shape = torch.broadcast_shapes(x.shape[:-1], u.shape[:-1])
        th, w = x.expand(shape + (2,)).unbind(-1)
        acc = -9.81 * torch.sin(th) - 0.1 * w + u.expand(shape + (1,))[..., 0]
        return torch.stack((th + 0.05 * w, w + 0.05 * acc), -1)


class InPlacePendulum(Pendulum):
    """The same but scaling its input state in place, which no autograd of the roll-out allows."""

    def forward(self, x, u):
        y = super().forward(x, u)
        x.mul_(1.0)
        return y


class BranchingPendulum(Pendulum):
    """The same with a Python branch on a tensor's value and a number taken out with ``.item()``."""

    def forward(self, x, u):
        y = super().forward(x, u)
        return y * (1.0 + 0.0 * x.abs().max().item()) if bool(x.sum() > -100) else -y


def _pendulum(module=None):
    eye = torch.eye(2, dtype=F64)
    problem = br.Problem(module or Pendulum(), br.QuadraticCost(eye, 0.1 * torch.eye(1, dtype=F64), 10 * eye), 8)
    prior = MultivariateNormal(torch.zeros(8, 1, dtype=F64), 0.5 * torch.eye(1, dtype=F64).expand(8, 1, 1))
    return problem, prior


def _run(problem, prior, backend, x, ts, **kw):
    beta = torch.tensor([0.0, 30.0, 3e3, math.inf], dtype=F64)[:, None]
    policy = br.SVMPC(problem, prior, beta, backend=backend, **kw)
    outs = []
    for t in ts:
        outs.append((policy(x, t, torch.Generator().manual_seed(2)), policy.particles))
    return outs


@pytest.mark.integration
@needs_compiler
@pytest.mark.parametrize(
    "settings",
    [
        dict(num_particles=5, iterations=6, lr=0.05, clip=1.0),
        dict(num_particles=3, iterations=4, lr=0.05, clip=0.5, clip_norm="2", bandwidth=0.7, lr_decay=0.1),
        dict(num_particles=4, iterations=4, lr=0.05, optimizer="sgd"),  # the compiled direction, torch.optim's step
    ],
)
def test_the_compiled_engine_equals_eager_on_a_plain_user_module(settings):
    problem, prior = _pendulum()
    x = torch.tensor([[0.5, 0.0], [-0.3, 0.2], [1.0, -0.5]], dtype=F64)[:, None, None, :]
    eager = _run(problem, prior, "eager", x, (0, 5), **settings)
    compiled = _run(problem, prior, "compiled", x, (0, 5), **settings)
    for (u_e, p_e), (u_c, p_c) in zip(eager, compiled):
        torch.testing.assert_close(p_c, p_e, rtol=1e-9, atol=1e-10)
        torch.testing.assert_close(u_c, u_e, rtol=1e-9, atol=1e-10)


@pytest.mark.integration
@needs_compiler
def test_every_engine_equals_eager_on_the_quadrotor():
    setup = paper_quadrotor()
    x = setup.x0.mean + 0.05 * torch.randn(2, 1, 1, 6, generator=torch.Generator().manual_seed(1), dtype=F64)
    kw = dict(num_particles=4, iterations=8, lr=0.1, clip=1.0)
    eager = _run(setup.problem, setup.prior, "eager", x, (0, 7), **kw)
    for backend in ("compiled", "native"):
        for (u_e, p_e), (u, p) in zip(eager, _run(setup.problem, setup.prior, backend, x, (0, 7), **kw)):
            torch.testing.assert_close(p, p_e, rtol=1e-7, atol=1e-8)
            torch.testing.assert_close(u, u_e, rtol=1e-7, atol=1e-8)


@pytest.mark.integration
@needs_compiler
def test_the_compiled_engine_runs_branching_modules_and_names_what_it_cannot_run():
    x = torch.tensor([[0.5, 0.0]], dtype=F64)
    problem, prior = _pendulum(BranchingPendulum())
    eager = br.SVMPC(problem, prior, 1.0, num_particles=3, iterations=2, lr=0.05)(
        x, 0, torch.Generator().manual_seed(0)
    )
    compiled = br.SVMPC(problem, prior, 1.0, num_particles=3, iterations=2, lr=0.05, backend="compiled")(
        x, 0, torch.Generator().manual_seed(0)
    )
    torch.testing.assert_close(compiled, eager, rtol=1e-9, atol=1e-10)
    with pytest.raises(ValueError, match=r"dynamics: InPlacePendulum\(x, u\) updated its input x in place"):
        _pendulum(InPlacePendulum())  # the probe catches it before any engine runs


@needs_compiler
def test_auto_picks_the_fastest_engine_that_serves_the_problem():
    quad, linear = paper_quadrotor(), paper_linear()
    pend, pend_prior = _pendulum()
    slit = double_slit()

    def pick(problem, prior, n=200, **kw):
        return br.SVMPC(problem, prior, 1.0, num_particles=4, iterations=n, lr=0.1, backend="auto", **kw).backend

    assert pick(quad.problem, quad.prior) == "native"
    assert pick(quad.problem, quad.prior, optimizer="sgd") == "compiled"
    assert pick(linear.problem, linear.prior) == "compiled"
    assert pick(pend, pend_prior) == "compiled" and pick(pend, pend_prior, n=199) == "eager"  # compiling pays off
    assert pick(slit.problem, slit.prior) == "eager"  # its cost evaluates whole sequences


def test_an_engine_that_cannot_serve_says_what_it_serves_and_what_would_work():
    quad, linear, slit = paper_quadrotor(), paper_linear(), double_slit()
    with pytest.raises(ValueError, match="backend: expected one of"):
        br.SVMPC(quad.problem, quad.prior, 1.0, num_particles=4, iterations=5, lr=0.1, backend="fast")
    with pytest.raises(ValueError, match="backend: 'native' serves .* with Adam.* but the optimizer is 'sgd'"):
        br.SVMPC(
            quad.problem, quad.prior, 1.0, num_particles=4, iterations=5, lr=0.1, optimizer="sgd", backend="native"
        )
    with pytest.raises(
        ValueError,
        match="backend: 'native' serves the planar quadrotor .* but this problem is LinearSystem with "
        "QuadraticCost; backend='compiled' serves any system .*, and backend='eager' any system",
    ):
        br.SVMPC(linear.problem, linear.prior, 1.0, num_particles=4, iterations=5, lr=0.1, backend="native")
    with pytest.raises(ValueError, match="backend: 'compiled' serves .* but the cost PathLengthCost evaluates whole"):
        br.SVMPC(slit.problem, slit.prior, 1.0, num_particles=4, iterations=5, lr=0.1, backend="compiled")
    assert set(ENGINES) == {"eager", "compiled", "native"}
    for engine in ENGINES.values():
        assert engine.serves and engine.unsupported(Request(linear.problem)) in (
            None,
            "this problem is LinearSystem with QuadraticCost",
        )


@pytest.mark.integration
@needs_compiler
def test_a_closed_loop_through_the_compiled_engine_compiles_one_graph():
    from torch._dynamo.utils import counters

    problem, prior = _pendulum()
    policy = br.SVMPC(
        problem,
        prior,
        torch.tensor([1.0, 10.0], dtype=F64)[:, None],
        num_particles=4,
        iterations=3,
        lr=0.05,
        backend="compiled",
    )
    error = br.GaussianError(torch.tensor([0.0, 0.1], dtype=F64), torch.ones(2, dtype=F64))
    torch._dynamo.reset()  # graphs compiled by earlier tests for the same code would be reused
    counters.clear()
    br.simulate(problem, policy, torch.randn(5, 2, dtype=F64), error, torch.Generator().manual_seed(0))
    assert counters["stats"]["unique_graphs"] == 1  # every step t and batch shape of the loop: one graph
