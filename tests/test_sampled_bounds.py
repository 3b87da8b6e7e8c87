"""The theorem's terms estimated for sampling controllers, and the certificate on the online cost
and ΔJ: estimates against the closed forms on LQ problems, finite logs, coverage over seeds."""

import math

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from lq_random import random_lq

import torchbr as br
from torchbr import bounds
from torchbr.distributions import sample_mvn
from torchbr.experiments.paper_setups import paper_linear

F64 = torch.float64


def test_free_energy_gradient_converges_to_the_lqbr_value_functions():
    """On an LQ problem V_{t+1} is LQBR's soft value ½yᵀPy + bᵀy + d, so ∇ₓH_t(x, u) =
    (Q + AᵀPA)x + AᵀPBu + Aᵀb − Qx_r exactly; the sampled estimate must converge to its norm."""
    lq = random_lq(5, 2, 1, 3)
    beta = torch.tensor([0.5, 5.0], dtype=F64)[:, None]
    lqbr = br.LQBR(lq.problem, lq.prior, beta)
    sim = br.simulate(
        lq.problem,
        lqbr,
        sample_mvn(lq.x0, 64, torch.Generator().manual_seed(0)),
        None,
        torch.Generator().manual_seed(1),
    )
    got = bounds.free_energy_lipschitz(
        lq.problem,
        lq.prior,
        beta[..., None],
        sim.states,
        sim.inputs,
        num_samples=20000,
        generator=torch.Generator().manual_seed(2),
    )
    A, B, Q, x_ref = lq.problem.dynamics.A, lq.problem.dynamics.B, lq.problem.cost.Q, lq.problem.cost.x_ref
    want = []
    for t in range(3):
        P, b = lqbr.P[..., None, t + 1, :, :], lqbr.b[..., None, t + 1, :]
        x, u = sim.states[..., t, :], sim.inputs[..., t, :]
        y = x @ A.mT + u @ B.mT
        grad = (x - x_ref) @ Q + ((y[..., None, :] @ P)[..., 0, :] + b) @ A
        want.append(grad.norm(dim=-1))
    want = torch.stack(want, -1)
    assert got.shape == want.shape == (2, 1, 64, 3)
    torch.testing.assert_close(got, want, rtol=0.03, atol=0.03 * float(want.mean()))


def test_a_sampling_controllers_bound_is_estimated_and_finite_up_to_beta_1e12():
    lq = random_lq(6, 2, 1, 3)
    beta = torch.tensor([1.0, 1e6, 1e12], dtype=F64)[:, None]
    sampler = br.ImportanceSampling(lq.problem, lq.prior, beta, num_samples=256)
    error = br.GaussianError(torch.tensor([0.01, 1.0], dtype=F64), torch.ones(2, dtype=F64))
    rec = bounds.theorem_bound(
        lq.problem, sampler, lq.prior, lq.x0, error, num_trials=64, generator=torch.Generator().manual_seed(0)
    )
    assert rec.method == "estimated" and rec.log10_bound.shape == (3, 2)
    assert bool(torch.isfinite(rec.log10_bound).all()) and bool((rec.kl_se[0] > 0).all())  # at β ≥ 1e6 KL = log K
    assert bool(torch.isnan(rec.delta_j).all())  # no closed form for a sampler's gap
    closed = bounds.theorem_bound(
        lq.problem, br.LQBR(lq.problem, lq.prior, beta), lq.prior, lq.x0, error, num_trials=64
    )
    assert closed.method == "closed form" and bool((closed.kl_se == 0).all())
    with pytest.raises(ValueError, match="single-step statement"):
        bounds.theorem_bound(lq.problem, sampler, lq.prior, lq.x0, error, statement="single")


@pytest.mark.slow
@pytest.mark.integration
def test_the_certificate_covers_the_exact_gap_and_cost_in_95_percent_of_seeds():
    """400 seeds × 1000 paired trials of LQBR on the paper's linear quadrotor: the bootstrap-t
    bound must lie above the exact ΔJ and online cost in 95% of seeds, up to the coverage
    estimate's own Monte Carlo error (2 standard errors, 0.022 at 400 seeds)."""
    st = paper_linear()
    seeds, N = 400, 1000
    for beta, sigma2 in ((100.0, 4.0), (1e4, 9.0)):
        policy = br.LQBR(st.problem, st.prior, beta)
        error = br.GaussianError(torch.tensor(sigma2, dtype=F64), st.error_scale)
        no_error = br.GaussianError(torch.tensor(0.0, dtype=F64), st.error_scale)
        exact_on = br.expected_cost(st.problem, policy, st.x0, error)
        exact_gap = exact_on - br.expected_cost(st.problem, policy, st.x0)
        x0 = sample_mvn(st.x0, seeds * N, torch.Generator().manual_seed(1))
        on, off = (
            br.simulate(st.problem, policy, x0, e, torch.Generator().manual_seed(2), keep="costs").total_cost.reshape(
                seeds, N
            )
            for e in (error, no_error)
        )
        gen = torch.Generator().manual_seed(3)
        gap_cover = (exact_gap <= bounds.mean_upper_bound(on - off, generator=gen)).double().mean()
        cost_cover = (exact_on <= bounds.mean_upper_bound(on, generator=gen)).double().mean()
        margin = 2 * math.sqrt(0.95 * 0.05 / seeds)
        assert float(gap_cover) >= 0.95 - margin and float(cost_cover) >= 0.95 - margin, (gap_cover, cost_cover)


def test_the_certificate_is_the_mean_for_constant_samples_nan_for_few_trials_and_equal_for_equal_samples():
    samples = torch.stack((torch.zeros(50, dtype=F64), torch.full((50,), 3.0, dtype=F64)))
    torch.testing.assert_close(bounds.mean_upper_bound(samples), torch.tensor([0.0, 3.0], dtype=F64))
    assert bool(torch.isnan(bounds.mean_upper_bound(torch.ones(3, bounds.MIN_CERTIFICATE_TRIALS - 1))).all())
    skewed = torch.randn(200, dtype=F64, generator=torch.Generator().manual_seed(0)).exp()
    ucb = bounds.mean_upper_bound(torch.stack((skewed, skewed, 2 * skewed)), generator=torch.Generator().manual_seed(1))
    assert float(ucb[0]) == float(ucb[1]) and math.isclose(float(ucb[2]), 2 * float(ucb[0]), rel_tol=1e-12)
    assert float(ucb[0]) > float(skewed.mean())


def _gathered_bound(samples, generator, level=0.95, resamples=1000):
    """The bootstrap-t bound by its definition: every resample gathered, its mean and its two-pass
    standard deviation taken one by one."""
    N = samples.shape[-1]
    idx = torch.randint(N, (resamples, N), generator=generator)
    boot = samples[:, idx]  # (rows, resamples, N)
    t = (boot.mean(-1) - samples.mean(-1, keepdim=True)) / (boot.std(-1) / math.sqrt(N))
    q = torch.quantile(torch.nan_to_num(t, nan=0.0, posinf=1e6, neginf=-1e6), 1.0 - level, dim=-1)
    return samples.mean(-1) - q * samples.std(-1) / math.sqrt(N)


@settings(max_examples=25, deadline=None)
@given(
    st.integers(bounds.MIN_CERTIFICATE_TRIALS, 300),
    st.integers(0, 2**31 - 1),
    st.sampled_from(["lognormal", "few values", "one outlier"]),
    st.sampled_from([1, 7, 2000]),
)
def test_the_certificate_from_counts_is_the_bootstrap_of_gathered_resamples(N, seed, kind, max_elements):
    """mean_upper_bound's two matrix products over the resamples' counts against the gathered
    resamples, on skewed samples and on samples with ties (resamples whose draws are all equal
    count as t* = ±10⁶ on both sides), in chunks of rows or not."""
    gen = torch.Generator().manual_seed(seed)
    if kind == "lognormal":
        samples = torch.randn(5, N, generator=gen, dtype=F64).exp() * 10.0 ** torch.randint(
            -3, 4, (5, 1), generator=gen
        )
    elif kind == "few values":
        samples = torch.randint(3, (5, N), generator=gen).to(F64) * 0.7 - 2.0
    else:
        samples = torch.zeros(5, N, dtype=F64)
        samples[torch.arange(5), torch.randint(N, (5,), generator=gen)] = torch.rand(5, generator=gen, dtype=F64) + 0.5
    ucb = bounds.mean_upper_bound(samples, generator=torch.Generator().manual_seed(seed), max_elements=max_elements)
    torch.testing.assert_close(ucb, _gathered_bound(samples, torch.Generator().manual_seed(seed)), rtol=1e-12, atol=0.0)


def test_the_certificates_gradient_is_that_of_the_gathered_bootstrap_row_by_row():
    """With samples that require grad every row is its own, equal rows included: each bound's
    gradient lands on its own row, as the gathered bootstrap's does."""
    skewed = torch.randn(2, 60, dtype=F64, generator=torch.Generator().manual_seed(4)).exp()
    samples = torch.cat((skewed, skewed[:1])).requires_grad_()
    weights = torch.tensor([1.0, -2.0, 3.0], dtype=F64)
    ucb = bounds.mean_upper_bound(samples, generator=torch.Generator().manual_seed(5))
    (grad,) = torch.autograd.grad((weights * ucb).sum(), samples)
    (want,) = torch.autograd.grad((weights * _gathered_bound(samples, torch.Generator().manual_seed(5))).sum(), samples)
    torch.testing.assert_close(grad, want, rtol=1e-9, atol=1e-12)
    assert float(ucb[0].detach()) == float(ucb[2].detach())


def test_rho_without_the_estimates_is_the_same_in_slices():
    """estimation_samples(keep_estimates=False) computes ρ in slices of the leading dims without
    forming the estimates: the same numbers as with them, bit for bit, from the same draws."""
    from torchbr.bounds.sampled import _sliced_rho

    setup = paper_linear()
    gen = torch.Generator().manual_seed(0)
    states = torch.randn(7, 1, 50, 13, 6, generator=gen, dtype=torch.float64)
    error = br.GaussianError(torch.tensor([0.0, 1.0, 9.0], dtype=torch.float64), setup.error_scale)
    full = bounds.estimation_samples(states, error, torch.Generator().manual_seed(1))
    lean = bounds.estimation_samples(states, error, torch.Generator().manual_seed(1), keep_estimates=False)
    assert lean[0] is None and lean[1].shape == full[1].shape == (7, 3, 50, 12)
    assert torch.equal(lean[1], full[1])
    xi = torch.randn(50, 12, 6, generator=gen, dtype=torch.float64)
    std = error.std.reshape(3, 1, 1, 6).expand(7, 3, 1, 1, 6)
    x = states[..., :-1, :].expand(7, 3, 50, 12, 6)
    assert torch.equal(_sliced_rho(x, std, xi, budget=5000 * 8), bounds.rho(x, x + std * xi))
