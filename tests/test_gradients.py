"""Gradients against central finite differences: expected_cost in β, Q and R; a quadrotor whose
mass is an nn.Parameter through linearize and the exact cost; importance sampling's command
(mode "mean", both engines) and SV-MPC's (unrolled, both engines, truncated) in a cost weight and
in β with the same draws; the Monte Carlo closed-loop gradient of LQBR in β, a cost weight and the
mass against the exact gradient; and torch.func (grad, vmap, functional_call) on LQBR and importance
sampling."""

import math

import pytest
import torch
from lq_random import random_lq
from torch import nn
from torch.distributions import MultivariateNormal

import torchbr as br
from torchbr.distributions import sample_mvn
from torchbr.experiments.paper_setups import paper_quadrotor
from torchbr.policies.svgd import ENGINES, Request

F64 = torch.float64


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


def test_physical_parameters_given_as_nn_parameters_are_learned_and_others_are_buffers():
    mass = nn.Parameter(torch.tensor(0.03, dtype=F64))
    quad = br.PlanarQuadrotor(mass=mass)
    assert [n for n, _ in quad.named_parameters()] == ["mass"] and quad.mass is mass
    assert {n for n, _ in quad.named_buffers()} == {"dt", "gravity", "inertia"}
    assert set(quad.state_dict()) == {"dt", "mass", "gravity", "inertia"}
    assert quad.to(torch.float32).inertia.dtype == torch.float32
    A = nn.Parameter(torch.eye(2, dtype=F64))
    system = br.LinearSystem(A, torch.ones(2, 1, dtype=F64))
    assert [n for n, _ in system.named_parameters()] == ["A"] and [n for n, _ in system.named_buffers()] == ["B"]
    with pytest.raises(ValueError, match="mass: expected a positive number"):
        br.PlanarQuadrotor(mass=nn.Parameter(torch.tensor(-1.0, dtype=F64)))


def _linearised(mass):
    quad = br.PlanarQuadrotor(mass=mass)
    system = br.linearize(quad, torch.zeros(6, dtype=F64), quad.hover_input())  # hover depends on the mass
    eye = torch.eye(6, dtype=F64)
    return br.Problem(system, br.QuadraticCost(0.1 * eye, 0.01 * torch.eye(2, dtype=F64), 10 * eye), horizon=12)


X0 = MultivariateNormal(torch.tensor([1.0, -1, 0, 0, 0, 0], dtype=F64), 1e-2 * torch.eye(6, dtype=F64))
ERROR = br.GaussianError(torch.tensor([1.0], dtype=F64), torch.full((6,), 0.1, dtype=F64))


def _exact_in_mass(mass, beta=100.0):
    problem = _linearised(mass)
    prior = br.lqr_input_prior(problem, X0, floor=1e-4)
    return br.expected_cost(problem, br.LQBR(problem, prior, torch.as_tensor(beta, dtype=F64)), X0, ERROR).sum()


def test_the_mass_of_a_quadrotor_learns_through_linearize_and_the_exact_cost():
    mass = nn.Parameter(torch.tensor(0.03, dtype=F64))
    (grad,) = torch.autograd.grad(_exact_in_mass(mass), mass)
    h = 1e-7
    with torch.no_grad():
        fd = (_exact_in_mass(torch.tensor(0.03 + h, dtype=F64)) - _exact_in_mass(torch.tensor(0.03 - h, dtype=F64))) / (
            2 * h
        )
    torch.testing.assert_close(grad, fd, rtol=1e-6, atol=0.0)
    assert not br.linearize(br.PlanarQuadrotor(), torch.zeros(6, dtype=F64), torch.zeros(2, dtype=F64)).A.requires_grad


def _command(paper, q, beta, backend):
    cost = paper.problem.cost
    problem = br.Problem(paper.problem.dynamics, br.QuadraticCost(q * torch.eye(6, dtype=F64), cost.R, cost.Qf), 12)
    policy = br.ImportanceSampling(problem, paper.prior, beta, num_samples=64, mode="mean", backend=backend)
    x_hat = paper.x0.mean + 0.05 * torch.arange(18, dtype=F64).reshape(3, 6).cos()
    return policy(x_hat, 2, generator=torch.Generator().manual_seed(0))


# The compiled engine's gradients in the slow tier: on a machine without inductor's cache their
# graphs (forward and backward) take a minute to build; the fast tier checks its numbers elsewhere.
@pytest.mark.parametrize(
    "backend", ["eager", pytest.param("compiled", marks=[pytest.mark.integration, pytest.mark.slow])]
)
def test_importance_samplings_command_differentiates_in_a_cost_weight_and_beta(paper, backend):
    """The exact gradient of the estimator given the draws: the same generator on every side."""
    q = torch.tensor(0.1, dtype=F64, requires_grad=True)
    beta = torch.tensor(0.05, dtype=F64, requires_grad=True)  # a temperature where the weights are spread
    u = _command(paper, q, beta, backend)
    weights = torch.tensor([1.0, -2.0], dtype=F64)  # a scalar of the (3, 2) command
    grad_q, grad_beta = torch.autograd.grad((u * weights).sum(), (q, beta))
    with torch.no_grad():
        for value, grad, h, which in ((0.1, grad_q, 1e-6, "q"), (0.05, grad_beta, 1e-6, "beta")):
            at = (
                (lambda v: _command(paper, torch.tensor(v, dtype=F64), 0.05, backend))
                if which == "q"
                else (lambda v: _command(paper, torch.tensor(0.1, dtype=F64), torch.tensor(v, dtype=F64), backend))
            )
            fd = ((at(value + h) - at(value - h)) * weights).sum() / (2 * h)
            torch.testing.assert_close(grad, fd, rtol=1e-5, atol=1e-12)
    assert not _command(paper, 0.1, 0.05, backend).requires_grad  # nothing recorded when nothing requires grad


def _monte_carlo_in(beta, q, mass, trials, seed):
    problem = _linearised(mass)
    cost = problem.cost
    problem = br.Problem(problem.dynamics, br.QuadraticCost(q * torch.eye(6, dtype=F64), cost.R, cost.Qf), 12)
    prior = br.lqr_input_prior(problem, X0, floor=1e-4)
    gen = torch.Generator().manual_seed(seed)
    sim = br.simulate(problem, br.LQBR(problem, prior, beta), sample_mvn(X0, trials, gen), ERROR, gen, keep="costs")
    return sim.total_cost.mean(), problem, prior


def test_the_monte_carlo_closed_loop_gradient_agrees_with_the_exact_one():
    """Pathwise gradients of simulate (common random numbers) in β, a cost weight and the mass: ten
    independent batches against the exact gradient of expected_cost, within 4 standard errors."""
    params = lambda: (  # noqa: E731
        torch.tensor(100.0, dtype=F64, requires_grad=True),
        torch.tensor(0.1, dtype=F64, requires_grad=True),
        nn.Parameter(torch.tensor(0.03, dtype=F64)),
    )
    samples = []
    for seed in range(10):
        p = params()
        mean, _, _ = _monte_carlo_in(*p, trials=2000, seed=seed)
        samples.append(torch.stack(torch.autograd.grad(mean, p)))
    samples = torch.stack(samples)
    p = params()
    _, problem, prior = _monte_carlo_in(*p, trials=2, seed=0)
    exact = br.expected_cost(problem, br.LQBR(problem, prior, p[0]), X0, ERROR).sum()
    exact = torch.stack(torch.autograd.grad(exact, p))
    se = samples.std(0) / math.sqrt(len(samples))
    assert ((samples.mean(0) - exact).abs() <= 4 * se).all(), (samples.mean(0), exact, se)
    assert (se < 0.1 * exact.abs()).all()  # the test has power: the gradients are resolved


def _svmpc(q, beta=10.0, *, backend="eager", x_hat=None, **settings):
    """SV-MPC's command on the nonlinear quadrotor whose state weight is q·I, at step 2 of 6."""
    setup = paper_quadrotor(horizon=6)
    cost = setup.problem.cost
    qc = br.QuadraticCost(q * torch.eye(6, dtype=F64), cost.R, cost.Qf, x_ref=cost.x_ref, u_ref=cost.u_ref)
    problem = br.Problem(setup.problem.dynamics, qc, 6)
    settings = {"num_particles": 4, "iterations": 5, "lr": 0.05} | settings
    policy = br.SVMPC(problem, setup.prior, beta, backend=backend, **settings)
    x_hat = setup.x0.mean + 0.05 * torch.arange(12, dtype=F64).reshape(2, 6).cos() if x_hat is None else x_hat
    return policy(x_hat, 2, generator=torch.Generator().manual_seed(0)), policy


# The compiled engine's gradients in the slow tier: on a machine without inductor's cache their
# graphs (forward and backward) take a minute to build; the fast tier checks its numbers elsewhere.
@pytest.mark.parametrize(
    "backend", ["eager", pytest.param("compiled", marks=[pytest.mark.integration, pytest.mark.slow])]
)
def test_sv_mpcs_command_differentiates_in_a_cost_weight_and_beta(backend):
    """Unrolled through the Stein iterations: against central differences with the same draws, the
    same command as the detached path, and with grad_iterations=2 the gradient of the last two only."""
    q = torch.tensor(0.7, dtype=F64, requires_grad=True)
    beta = torch.tensor(10.0, dtype=F64, requires_grad=True)
    u, _ = _svmpc(q, beta, backend=backend)
    weights = torch.tensor([1.0, -2.0], dtype=F64)  # a scalar of the (2, 2) command
    grad_q, grad_beta = torch.autograd.grad((u * weights).sum(), (q, beta))
    with torch.no_grad():
        plain, _ = _svmpc(torch.tensor(0.7, dtype=F64), 10.0, backend=backend)
        torch.testing.assert_close(u.detach(), plain, rtol=0.0, atol=1e-10)
        h = 1e-6
        fd_q = ((_svmpc(0.7 + h, backend=backend)[0] - _svmpc(0.7 - h, backend=backend)[0]) * weights).sum() / (2 * h)
        fd_beta = ((_svmpc(0.7, 10.0 + h)[0] - _svmpc(0.7, 10.0 - h)[0]) * weights).sum() / (2 * h)
    torch.testing.assert_close(grad_q, fd_q, rtol=1e-5, atol=1e-10)
    torch.testing.assert_close(grad_beta, fd_beta, rtol=1e-5, atol=1e-10)
    assert grad_q.abs() > 1e-6 and not plain.requires_grad
    truncated, _ = _svmpc(q, beta, backend=backend, grad_iterations=2)
    (grad_last,) = torch.autograd.grad((truncated * weights).sum(), q)
    torch.testing.assert_close(truncated.detach(), plain, rtol=0.0, atol=1e-10)
    assert (grad_last - grad_q).abs() > 1e-9  # a different (truncated) gradient of the same command


def test_sv_mpc_refuses_a_gradient_on_the_native_kernel_and_auto_unrolls():
    q = torch.tensor(0.7, dtype=F64, requires_grad=True)
    if "native" in ENGINES and ENGINES["native"].unsupported(Request(_svmpc(0.7)[1].problem)) is None:
        with pytest.raises(ValueError, match="backend: the native kernel does not differentiate.*'eager'"):
            _svmpc(q, backend="native")
    u, policy = _svmpc(q, backend="auto")
    (grad,) = torch.autograd.grad(u.sum(), q)
    (expected,) = torch.autograd.grad(_svmpc(q)[0].sum(), q)
    torch.testing.assert_close(grad, expected, rtol=1e-9, atol=1e-12)


def test_a_command_that_cannot_unroll_says_once_that_it_is_detached():
    """Asked for a gradient with an optimiser the unrolled descent does not run, SV-MPC says so once."""
    import warnings

    from torchbr.policies import sampler

    sampler._DETACHED_WARNED.discard("SVMPC")
    q = torch.tensor(0.7, dtype=F64, requires_grad=True)
    with pytest.warns(UserWarning, match="SVMPC returns a detached command.*optimizer='rmsprop'"):
        u, _ = _svmpc(q, optimizer="rmsprop")
    assert not u.requires_grad
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        _svmpc(q, optimizer="rmsprop")  # once


def _gradient_mpc(paper, q, x_hat):
    cost = paper.problem.cost
    problem = br.Problem(paper.problem.dynamics, br.QuadraticCost(q * torch.eye(6, dtype=F64), cost.R, cost.Qf), 12)
    return br.GradientMPC(problem, iterations=30, lr=0.05)(x_hat, 3)


def test_gradient_mpc_unrolls_its_steps_when_a_gradient_is_asked(paper):
    """The same command as the detached path, and its gradient in a cost weight and in the
    estimate against central differences (second derivatives of the cost through 30 Adam steps)."""
    x0 = paper.x0.mean + 0.05 * torch.arange(12, dtype=F64).reshape(2, 6).cos()
    q = torch.tensor(0.1, dtype=F64, requires_grad=True)
    x_hat = x0.clone().requires_grad_(True)
    u = _gradient_mpc(paper, q, x_hat)
    weights = torch.tensor([1.0, -2.0], dtype=F64)
    grad_q, grad_x = torch.autograd.grad((u * weights).sum(), (q, x_hat))
    with torch.no_grad():
        plain = _gradient_mpc(paper, torch.tensor(0.1, dtype=F64), x0)
        torch.testing.assert_close(u.detach(), plain, rtol=0.0, atol=1e-12)
        h = 1e-6
        fd_q = ((_gradient_mpc(paper, 0.1 + h, x0) - _gradient_mpc(paper, 0.1 - h, x0)) * weights).sum() / (2 * h)
        e = torch.zeros_like(x0)
        e[1, 2] = h
        fd_x = ((_gradient_mpc(paper, 0.1, x0 + e) - _gradient_mpc(paper, 0.1, x0 - e)) * weights).sum() / (2 * h)
    torch.testing.assert_close(grad_q, fd_q, rtol=1e-6, atol=1e-12)
    torch.testing.assert_close(grad_x[1, 2], fd_x, rtol=1e-6, atol=1e-12)
    assert not plain.requires_grad


def test_torch_func_grad_vmap_and_functional_call_on_lqbr_and_importance_sampling(paper):
    """torch.func on the exact LQBR cost (grad in β, vmap over β) and on importance sampling without
    warm start (vmap over estimates with randomness="same" and a generator: common random numbers;
    "different": independent draws; functional_call with another cost weight, and grad through it)."""
    error = br.GaussianError(torch.tensor([1.0], dtype=F64), paper.error_scale)
    cost = lambda b: br.expected_cost(paper.problem, br.LQBR(paper.problem, paper.prior, b), paper.x0, error).sum()  # noqa: E731
    beta = torch.tensor([10.0, 190.0, 3e3], dtype=F64)
    batched = br.expected_cost(paper.problem, br.LQBR(paper.problem, paper.prior, beta[:, None]), paper.x0, error)
    torch.testing.assert_close(torch.vmap(cost)(beta), batched[:, 0], rtol=1e-12, atol=0.0)
    b = beta[1].clone().requires_grad_(True)
    (expected,) = torch.autograd.grad(cost(b), b)
    torch.testing.assert_close(torch.func.grad(cost)(beta[1]), expected, rtol=1e-12, atol=0.0)

    c = paper.problem.cost
    problem = br.Problem(paper.problem.dynamics, br.QuadraticCost(nn.Parameter(c.Q.clone()), c.R, c.Qf), 12)
    policy = br.ImportanceSampling(problem, paper.prior, 0.5, num_samples=64, mode="mean")
    x_hat = paper.x0.mean + 0.05 * torch.arange(18, dtype=F64).reshape(3, 6).cos()
    command = lambda x: policy(x, 3, torch.Generator().manual_seed(0))  # noqa: E731
    with torch.no_grad():
        same = torch.vmap(command, randomness="same")(x_hat)
        torch.testing.assert_close(same, torch.stack([command(x) for x in x_hat]), rtol=1e-12, atol=0.0)
        twice = torch.vmap(lambda x: policy(x, 3), randomness="different")(x_hat[:1].expand(2, 6))
        assert not torch.equal(twice[0], twice[1])  # the same estimate, independent draws

        def swapped(Q):
            return torch.func.functional_call(
                policy, {"problem.cost.Q": Q}, (x_hat[0], 3, torch.Generator().manual_seed(0))
            )

        other = br.Problem(paper.problem.dynamics, br.QuadraticCost(3 * c.Q, c.R, c.Qf), 12)
        rebuilt = br.ImportanceSampling(other, paper.prior, 0.5, num_samples=64, mode="mean")
        torch.testing.assert_close(
            swapped(3 * c.Q), rebuilt(x_hat[0], 3, torch.Generator().manual_seed(0)), rtol=1e-12, atol=0.0
        )
    (autograd,) = torch.autograd.grad(command(x_hat[0]).sum(), problem.cost.Q)
    torch.testing.assert_close(torch.func.grad(lambda Q: swapped(Q).sum())(c.Q), autograd, rtol=1e-10, atol=1e-15)


def test_recomputed_steps_give_the_same_closed_loop_gradient_in_far_less_memory(paper):
    """simulate(recompute=True): each step's controller call runs again during back-propagation with
    its draws replayed, so the pathwise gradient is the one without recomputation; what autograd keeps
    (counted by a saved-tensors hook) shrinks to the loop's own tensors. A warm start is refused."""
    q = torch.tensor(0.1, dtype=F64, requires_grad=True)
    cost = paper.problem.cost
    weighted = lambda: br.Problem(  # noqa: E731  (a fresh graph from q per run)
        paper.problem.dynamics, br.QuadraticCost(q * torch.eye(6, dtype=F64), cost.R, cost.Qf), 12
    )
    x0 = sample_mvn(paper.x0, 16, torch.Generator().manual_seed(0))
    error = br.GaussianError(torch.tensor([0.0, 1.0], dtype=F64), paper.error_scale)

    def gradient(recompute):
        problem = weighted()
        policy = br.ImportanceSampling(problem, paper.prior, 50.0, num_samples=256, mode="mean")
        saved = []
        with torch.autograd.graph.saved_tensors_hooks(lambda t: saved.append(t.nbytes) or t, lambda t: t):
            sim = br.simulate(problem, policy, x0, error, torch.Generator().manual_seed(1), recompute=recompute)
            (grad,) = torch.autograd.grad(sim.total_cost.mean(), q)
        return grad, sum(saved)

    plain, plain_bytes = gradient(False)
    again, recomputed_bytes = gradient(True)
    torch.testing.assert_close(again, plain, rtol=1e-12, atol=0.0)
    assert plain.abs() > 0 and recomputed_bytes < plain_bytes / 20, (recomputed_bytes, plain_bytes)
    problem = weighted()
    warm = br.ImportanceSampling(problem, paper.prior, 50.0, num_samples=16, mode="mean", warm_start=True)
    with pytest.raises(ValueError, match="recompute: a warm-started policy"):
        br.simulate(problem, warm, x0, error, torch.Generator().manual_seed(1), recompute=True, steps=3)


def _closed_loop_mean(paper, q, beta):
    """Importance sampling's mean closed-loop cost (recomputed steps) in the weight q and β."""
    cost = paper.problem.cost
    problem = br.Problem(paper.problem.dynamics, br.QuadraticCost(q * torch.eye(6, dtype=F64), cost.R, cost.Qf), 12)
    policy = br.ImportanceSampling(problem, paper.prior, beta, num_samples=16, mode="mean")
    x0 = sample_mvn(paper.x0, 4, torch.Generator().manual_seed(0))
    error = br.GaussianError(torch.tensor([1.0], dtype=F64), paper.error_scale)
    sim = br.simulate(problem, policy, x0, error, torch.Generator().manual_seed(1), recompute=True)
    return sim.total_cost.mean()


@pytest.mark.parametrize(
    "path",
    ["lqbr exact cost", "importance sampling", "sv-mpc", "gradient mpc", "closed loop, recomputed", "imitation"],
)
def test_gradcheck_on_every_differentiable_path(paper, path):
    """torch.autograd.gradcheck (float64, small sizes, the draws fixed by the generator's seed)."""
    q, beta = torch.tensor(0.7, dtype=F64, requires_grad=True), torch.tensor(5.0, dtype=F64, requires_grad=True)
    x_hat = (paper.x0.mean + 0.05 * torch.arange(6, dtype=F64).cos()).requires_grad_(True)
    functions = {
        "lqbr exact cost": (lambda b: _online_cost(paper, b[None]).sum(), (beta,)),
        "importance sampling": (lambda q, b: _command(paper, q, b, "eager"), (q, beta)),
        "sv-mpc": (lambda q, b: _svmpc(q, b, iterations=3)[0], (q, beta)),
        "gradient mpc": (lambda x: _gradient_mpc(paper, 0.1, x), (x_hat,)),
        "closed loop, recomputed": (lambda q, b: _closed_loop_mean(paper, q, b), (q, beta)),
    }
    if path == "imitation":
        from torchbr.experiments import learning

        data = torch.load(learning.IMITATION_DATA)
        B = data["B0"][:2].clone().requires_grad_(True)  # two rows of B, the rest fixed
        problem = lambda rows: learning.imitation_problem(data["A0"], torch.cat((rows, data["B0"][2:])))  # noqa: E731
        f = lambda rows: learning.inputs(problem(rows), data["x0"][:2]).sum()  # noqa: E731
        functions[path] = (f, (B,))
    f, inputs = functions[path]
    assert torch.autograd.gradcheck(f, inputs, eps=1e-6, atol=1e-6, rtol=1e-5)


def test_the_workspace_boxes_learn_and_the_path_length_differentiates_in_the_goal():
    """BoxWorkspace(obstacles=nn.Parameter, goal=nn.Parameter): both are parameters; a step that
    enters the goal is charged its length up to the goal's edge, differentiable in that edge."""
    from torchbr.systems.workspace import BoxWorkspace

    obstacles = nn.Parameter(torch.tensor([[0.4, 0.0, 0.45, 0.3]], dtype=F64))
    goal = nn.Parameter(torch.tensor([0.8, 0.4, 0.9, 0.6], dtype=F64))
    world = BoxWorkspace(obstacles, goal)
    assert {n for n, _ in world.named_parameters()} == {"obstacles", "goal"}
    x, u = torch.tensor([0.6, 0.5, 0.0], dtype=F64), torch.tensor([0.3, 0.05], dtype=F64)
    (grad,) = torch.autograd.grad(world.step(x, u)[1], goal)
    with torch.no_grad():
        h, e = 1e-6, torch.tensor([1.0, 0.0, 0.0, 0.0], dtype=F64)
        length = lambda g: BoxWorkspace(obstacles, g).step(x, u)[1]  # noqa: E731
        fd = (length(goal + h * e) - length(goal - h * e)) / (2 * h)
    torch.testing.assert_close(grad[0], fd, rtol=1e-6, atol=1e-12)
    assert grad[0] > 0 and torch.equal(grad[1:], torch.zeros(3, dtype=F64))  # the entered edge only
