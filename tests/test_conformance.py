"""Every shipped policy, engine and estimator through the same checks: the protocols they declare
(``batch_shape``, the call, the optional ``batch_slice`` and ``reset``), output shapes and dtype,
draws only from the generator (the same seed, the same answer), a slice equal to the slice of the
whole (what ``simulate`` relies on to stay within its memory budget), non-finite estimates
refused or passed through as NaN (never a silent prior sample), and each engine of each table
agreeing with the eager engine in float64 on what it serves."""

import math

import pytest
import torch
from torch.distributions import MultivariateNormal

import torchbr as br
from torchbr import protocols
from torchbr.extensions import has_compiler
from torchbr.policies import importance, svgd

F64 = dict(dtype=torch.float64)
T, N = 4, 5  # N trials, apart from the 3 β


def problem():
    quad = br.PlanarQuadrotor(dt=0.3, mass=0.03, gravity=9.82, inertia=1.43e-5)
    system = br.linearize(quad, torch.zeros(6, **F64), quad.hover_input())
    eye = torch.eye(6, **F64)
    return br.Problem(system, br.QuadraticCost(0.1 * eye, 0.01 * torch.eye(2, **F64), 10 * eye), horizon=T)


PROBLEM = problem()
X0 = MultivariateNormal(torch.tensor([1.0, -1, 0, 0, 0, 0], **F64), 1e-4 * torch.eye(6, **F64))
PRIOR = br.lqr_input_prior(PROBLEM, X0, floor=1e-4)
BETA = torch.tensor([0.0, 10.0, math.inf], **F64)[:, None]  # (3, 1): β = 0, finite and ∞


def lqbr():
    return br.LQBR(PROBLEM, PRIOR, BETA)


POLICIES = {
    "lqr": lambda: br.LQR(PROBLEM),
    "lqbr": lqbr,
    "linear_gaussian": lambda: br.LinearGaussianPolicy(lqbr().K, lqbr().eta_mean, lqbr().eta_cov),
    "importance_sampling": lambda: br.ImportanceSampling(PROBLEM, PRIOR, BETA, num_samples=32),
    "importance_sampling_mean": lambda: br.ImportanceSampling(PROBLEM, PRIOR, BETA, num_samples=32, mode="mean"),
    "svmpc": lambda: br.SVMPC(PROBLEM, PRIOR, BETA, num_particles=4, iterations=3, lr=0.1),
    "svmpc_warm": lambda: br.SVMPC(PROBLEM, PRIOR, BETA, num_particles=4, iterations=3, lr=0.1, warm_start=True),
    "gradient_mpc": lambda: br.GradientMPC(PROBLEM, iterations=3, lr=0.1),
}


def call(policy, x_hat, seed=0, t=1):
    return policy(x_hat, t, generator=torch.Generator().manual_seed(seed))


def estimate():
    return X0.mean + 0.1 * torch.arange(N * 6, **F64).reshape(N, 6).sin()  # (N, n): β × trials broadcast


@pytest.mark.parametrize("name", POLICIES)
def test_every_policy_follows_the_policy_protocol(name):
    policy = POLICIES[name]()
    assert isinstance(policy, protocols.Policy)
    batch = torch.Size(getattr(policy, "batch_shape", torch.Size()))
    u = call(policy, estimate())
    assert u.shape == torch.broadcast_shapes(batch, (N,)) + (2,) and u.dtype == torch.float64
    assert torch.isfinite(u).all()
    if isinstance(policy, protocols.Resettable):
        policy.reset()
    assert torch.equal(call(POLICIES[name](), estimate()), u)  # the same seed, the same command
    assert call(policy, estimate(), seed=0).shape == u.shape


SLICEABLE = [n for n, make in POLICIES.items() if isinstance(make(), protocols.Sliceable) and make().batch_shape]


@pytest.mark.parametrize("name", SLICEABLE)
def test_a_slice_of_a_policy_gives_the_slice_of_its_commands(name):
    """simulate slices a policy's batch over β and replays one generator state for every slice."""
    policy = POLICIES[name]()
    whole = call(policy, estimate())
    for piece in (slice(0, 1), slice(1, 3)):
        part = policy.batch_slice(piece)
        assert part.batch_shape == policy.batch_shape[:0] + (piece.stop - piece.start,) + policy.batch_shape[1:]
        assert torch.equal(call(part, estimate()), whole[piece])


@pytest.mark.parametrize("name", POLICIES)
def test_a_non_finite_estimate_is_refused_or_gives_nan_never_a_prior_sample(name):
    """At β > 0 a command depends on the estimate (at β = 0, the prior, it may not)."""
    bad = estimate().clone()
    bad[0, 1] = math.nan
    policy = POLICIES[name]()
    try:
        u = call(policy, bad)
    except ValueError as exc:
        assert "x_hat" in str(exc)
    else:
        informed = u[1:, 0] if getattr(policy, "batch_shape", ()) else u[0]  # β = 10 and ∞, trial 0
        assert torch.isnan(informed).any(-1).all(), "a NaN estimate gave a finite command"


def linear_kalman():
    return br.KalmanFilter(PROBLEM.dynamics, torch.eye(6, **F64)[:3], 0.1 * torch.eye(3, **F64), x0=X0)


ESTIMATORS = {
    "gaussian": lambda: br.GaussianError(torch.tensor([0.0, 1.0], **F64), torch.full((6,), 0.1, **F64)),
    "replay": lambda: br.ReplayError(0.1 * torch.randn(T, 6, **F64, generator=torch.Generator().manual_seed(1))),
    "shared": lambda: br.ReplayError.one_draw(torch.tensor([0.0, 1.0], **F64), torch.ones(6, **F64), PROBLEM),
    "kalman": linear_kalman,
    "extended_kalman": lambda: br.ExtendedKalmanFilter(
        PROBLEM.dynamics, lambda x: x[..., :3], 0.1 * torch.eye(3, **F64), x0=X0
    ),
}


@pytest.mark.parametrize("name", ESTIMATORS)
def test_every_error_model_and_estimator_follows_its_protocol(name):
    error = ESTIMATORS[name]()
    assert isinstance(error.batch_shape, torch.Size) and error.state_dim == 6
    x = X0.mean.expand(N, *(1,) * len(error.batch_shape), 6)
    draws = error.draw(T, N, len(error.batch_shape), x, torch.Generator().manual_seed(0))
    again = error.draw(T, N, len(error.batch_shape), x, torch.Generator().manual_seed(0))
    assert torch.equal(draws, again) and draws.shape[:2] in ((T, N), (T, 1)) and draws.dtype == torch.float64
    if hasattr(error, "start"):
        assert isinstance(error, protocols.Estimator)
        x_hat, belief = error.start(x, draws[0])
        u = torch.zeros(2, **F64)
        x_hat, belief = error.step(belief, u, PROBLEM.dynamics(x, u), draws[1])
    else:
        x_hat = error.perturb(x, draws[0])
    full = torch.broadcast_shapes(x.shape, (N,) + error.batch_shape + (6,))
    assert x_hat.shape == full and torch.isfinite(x_hat).all()


@pytest.mark.parametrize(
    "table, request_",
    [(svgd.ENGINES, svgd.Request(PROBLEM)), (importance.ENGINES, importance.Request(PROBLEM, torch.device("cpu")))],
    ids=["svmpc", "importance_sampling"],
)
def test_every_engine_table_says_what_each_engine_serves_and_why_not(table, request_):
    for name, engine in table.items():
        assert issubclass(engine, br.backends.Engine) and engine.name == name and engine.serves
        reason = engine.unsupported(request_)
        assert reason is None or (isinstance(reason, str) and reason)
    assert br.backends.choose(table, "auto", request_) in br.backends.serving(table, request_)


ENGINE_POLICIES = {
    "svmpc": lambda backend: br.SVMPC(
        br.Problem(br.PlanarQuadrotor(), PROBLEM.cost, T),
        PRIOR,
        BETA,
        num_particles=4,
        iterations=3,
        lr=0.1,
        backend=backend,
    ),
    "importance_sampling": lambda backend: br.ImportanceSampling(
        PROBLEM, PRIOR, BETA, num_samples=32, mode="mean", backend=backend
    ),
}


@pytest.mark.integration
@pytest.mark.parametrize(
    "controller, backend",
    [("svmpc", n) for n in svgd.ENGINES if n != "eager"]
    + [("importance_sampling", n) for n in importance.ENGINES if n != "eager"],
)
def test_every_engine_agrees_with_the_eager_engine_in_float64(controller, backend):
    if not has_compiler(ninja=False):
        pytest.skip("no C++ compiler: the compiled and native engines need one")
    make = ENGINE_POLICIES[controller]
    x_hat = estimate()
    try:
        policy = make(backend)
    except ValueError as exc:  # the engine does not serve this request: it must say so by name
        assert "backend" in str(exc)
        pytest.skip(str(exc))
    assert torch.allclose(call(policy, x_hat), call(make("eager"), x_hat), rtol=1e-7, atol=1e-9)
