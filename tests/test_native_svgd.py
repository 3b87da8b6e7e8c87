"""The C++ SV-MPC kernel (SVMPC(backend="native")) against the eager path and torch's math."""

import math

import pytest
import torch
from conftest import needs_compiler
from hypothesis import given, settings
from hypothesis import strategies as st

import torchbr as br
from torchbr.distributions import sample_mvn
from torchbr.experiments.paper_setups import paper_quadrotor
from torchbr.policies.svgd.native import extension, quadrotor_constants

pytestmark = [pytest.mark.integration, needs_compiler]


@pytest.mark.parametrize("dtype, span, exp_floor", [(torch.float32, 1e3, -87.0), (torch.float64, 1e6, -708.0)])
def test_vector_sin_cos_exp_log_are_accurate_to_the_last_places(dtype, span, exp_floor):
    x = torch.cat([torch.linspace(-10, 10, 20001, dtype=dtype), torch.linspace(-span, span, 20001, dtype=dtype)])
    sin, cos, exp, _ = extension().vector_math(x)
    eps, ref = torch.finfo(dtype).eps, x.double()
    assert (sin.double() - ref.sin()).abs().max() <= 2 * eps  # |sin| ≤ 1: absolute error in ulps of 1
    assert (cos.double() - ref.cos()).abs().max() <= 2 * eps
    y = torch.linspace(exp_floor, 0, 20001, dtype=dtype)
    _, _, e, _ = extension().vector_math(y)
    torch.testing.assert_close(e.double(), y.double().exp(), rtol=4 * eps, atol=0)
    _, _, below, _ = extension().vector_math(torch.tensor([exp_floor - 1, -1e30], dtype=dtype))
    assert torch.equal(below, torch.zeros(2, dtype=dtype))
    tiny, eps = torch.finfo(dtype).tiny, torch.finfo(dtype).eps
    z = torch.cat([torch.rand(20001, dtype=dtype).clamp_min(tiny), torch.logspace(-30, 30, 2001, dtype=dtype)])
    z = torch.cat([z, torch.tensor([1.0, 2.0, 0.5, math.sqrt(2.0), math.sqrt(0.5)], dtype=dtype)])
    log = extension().vector_math(z)[3]  # the Box–Muller radius of the double slit's kernel
    torch.testing.assert_close(log.double(), z.double().log(), rtol=2 * eps, atol=eps)
    assert float(log[-5]) == 0.0


@settings(max_examples=60, deadline=None)
@given(
    st.integers(1, 130),
    st.sampled_from(["spread", "ties", "close"]),
    st.integers(0, 2**31 - 1),
    st.sampled_from([torch.float32, torch.float64]),
)
def test_radix_select_gives_torch_median(n, kind, seed, dtype):
    gen = torch.Generator().manual_seed(seed)
    if kind == "spread":  # magnitudes over many binades
        x = torch.rand(n, generator=gen, dtype=dtype) ** 8 * 10.0 ** torch.randint(-20, 20, (n,), generator=gen)
    elif kind == "ties":
        x = torch.randint(0, 4, (n,), generator=gen).to(dtype)
    else:  # equal but for the last bits
        x = 1.0 + torch.randint(0, 8, (n,), generator=gen).to(dtype) * torch.finfo(dtype).eps
    assert torch.equal(extension().lower_median(x), x.median())


def _policies(setup, beta, backends, **kw):
    return [br.SVMPC(setup.problem, setup.prior, beta, backend=b, **kw) for b in backends]


@pytest.mark.parametrize(
    "particles, settings",
    [
        (16, dict(clip=1.0)),  # the paper's settings
        (5, dict(clip=0.5, clip_norm="2", bandwidth=0.7)),  # padded SIMD lanes, 2-norm clip, fixed h
        (3, dict(clip=None)),
        (1, dict(clip=1.0)),  # one particle: h = 1, no pairs
    ],
)
def test_native_path_equals_the_eager_path(particles, settings):
    setup = paper_quadrotor()
    beta = torch.tensor([0.0, 1e3, 1e4, math.inf], dtype=torch.float64)[:, None]
    x = setup.x0.mean + 0.05 * torch.randn(3, 1, 1, 6, generator=torch.Generator().manual_seed(1), dtype=torch.float64)
    eager, native = _policies(
        setup, beta, ("eager", "native"), num_particles=particles, iterations=15, lr=0.1, **settings
    )
    for t in (0, 7, 11):
        u_e = eager(x, t, generator=torch.Generator().manual_seed(2))
        u_n = native(x, t, generator=torch.Generator().manual_seed(2))
        torch.testing.assert_close(native.particles, eager.particles, rtol=1e-7, atol=1e-7)
        torch.testing.assert_close(u_n, u_e, rtol=1e-7, atol=1e-7)
    # β = 0: the particles are the prior draws, unchanged.
    start = native.prior.sample((3, 1, 1, particles), 11, torch.Generator().manual_seed(2), x)
    assert torch.equal(native.particles[:, 0], start[:, 0])


def test_native_float32_agrees_up_to_adams_sign_flips_and_ignores_the_thread_count():
    """float32 rounds differently in the kernel and in eager torch, and wherever a gradient
    component is near zero Adam's first steps are ±lr: one rounding difference flips such a step
    and moves that coordinate by up to 2·lr. So in float32 nearly every coordinate agrees to
    float32 precision and none is further apart than 2·lr per iteration, on every CPU; the paths
    themselves are compared in float64 (test_native_path_equals_the_eager_path)."""
    setup = paper_quadrotor(torch.float32)
    beta = torch.tensor([1e3, 1e4, math.inf])[:, None]
    x = setup.x0.mean + 0.05 * torch.randn(6, 1, 1, 6, generator=torch.Generator().manual_seed(3))
    lr, iterations = 0.1, 3
    eager, native = _policies(
        setup, beta, ("eager", "native"), num_particles=16, iterations=iterations, lr=lr, clip=1.0
    )
    eager(x, 3, generator=torch.Generator().manual_seed(4))
    threads = torch.get_num_threads()
    outs, particles = [], []
    try:
        for n in (1, 2):
            torch.set_num_threads(n)
            outs.append(native(x, 3, generator=torch.Generator().manual_seed(4)))
            particles.append(native.particles)
    finally:
        torch.set_num_threads(threads)
    assert torch.equal(outs[0], outs[1]) and torch.equal(*particles)  # one problem per task: no shared sums
    gap = (particles[0] - eager.particles).abs()
    close = gap <= 1e-4 * (1 + eager.particles.abs())
    assert float(close.float().mean()) >= 0.98, int((~close).sum())
    assert float(gap.max()) <= 2 * lr * iterations


def test_native_warm_start_and_closed_loop_run_through_simulate():
    setup = paper_quadrotor()
    beta = torch.tensor([1e4, math.inf], dtype=torch.float64)[:, None]
    x0 = sample_mvn(setup.x0, 4, torch.Generator().manual_seed(0))
    error = br.GaussianError(torch.tensor([0.0, 1.0], dtype=torch.float64), setup.error_scale**2)
    costs = []
    for backend in ("eager", "native"):
        policy = br.SVMPC(
            setup.problem,
            setup.prior,
            beta,
            num_particles=8,
            iterations=5,
            lr=0.1,
            clip=1.0,
            warm_start=True,
            backend=backend,
        )
        costs.append(
            br.simulate(setup.problem, policy, x0, error, torch.Generator().manual_seed(5), keep="costs").total_cost
        )
    torch.testing.assert_close(costs[1], costs[0], rtol=1e-7, atol=1e-7)


def test_the_kernels_dynamics_and_adjoint_equal_the_python_quadrotor_by_autograd():
    """The C++ copy of the quadrotor's roll-out and adjoint against PlanarQuadrotor.forward, by
    autograd through Problem.sequence_cost (no hand-written gradient on the Python side)."""
    setup = paper_quadrotor()
    problem = setup.problem
    gen = torch.Generator().manual_seed(3)
    for active in (12, 5, 1):
        U = setup.prior.mean[:12] + 0.3 * torch.randn(7, 12, 2, generator=gen, dtype=torch.float64)
        x = setup.x0.mean + 0.2 * torch.randn(6, generator=gen, dtype=torch.float64)
        dynamics, weights = quadrotor_constants(problem)
        got = extension().cost_gradient(U, x, dynamics, *weights, active)
        V = U[:, :active].clone().requires_grad_(True)
        (want,) = torch.autograd.grad(problem.sequence_cost(x, V).sum(), V)
        torch.testing.assert_close(got[:, :active], want, rtol=1e-10, atol=1e-10)
        assert bool((got[:, active:] == 0).all())  # padding is not in the cost


@settings(max_examples=40, deadline=None)
@given(
    st.integers(1, 20),
    st.integers(1, 9),
    st.integers(1, 4),
    st.sampled_from(["median", "median_all", 0.7]),
    st.sampled_from([torch.float32, torch.float64]),
    st.booleans(),
    st.integers(0, 2**31 - 1),
)
def test_the_stein_operator_equals_torchs_stein_direction(particles, coords, batch, bandwidth, dtype, first, seed):
    from torchbr.inference import stein_direction
    from torchbr.policies.svgd.stein_op import native_stein_direction

    gen = torch.Generator().manual_seed(seed)
    x = torch.randn(coords, batch, particles, generator=gen, dtype=dtype)
    grad = torch.randn(coords, batch, particles, generator=gen, dtype=dtype)
    if first:  # stored coordinate-first, as the compiled engine keeps them: strided views
        x, grad = x.permute(1, 2, 0), grad.permute(1, 2, 0)
    else:
        x, grad = x.permute(1, 2, 0).contiguous(), grad.permute(1, 2, 0).contiguous()
    got = native_stein_direction(x[None], grad[None], bandwidth)[0]
    want = stein_direction(x, grad, bandwidth)
    eps = torch.finfo(dtype).eps
    assert got.shape == want.shape
    torch.testing.assert_close(got, want, rtol=200 * eps, atol=200 * eps)


def test_the_stein_operator_gives_the_same_directions_on_two_threads():
    """A call large enough to start threads: the threads share the problems, not the answer."""
    from torchbr.policies.svgd.stein_op import native_stein_direction

    gen = torch.Generator().manual_seed(0)
    x, grad = (torch.randn(64, 16, 64, generator=gen, dtype=torch.float64) for _ in range(2))
    threads = torch.get_num_threads()
    try:
        torch.set_num_threads(1)
        one = native_stein_direction(x, grad, "median")
        torch.set_num_threads(2)
        two = native_stein_direction(x, grad, "median")
    finally:
        torch.set_num_threads(threads)
    assert torch.equal(one, two) and bool(one.abs().sum() > 0)
