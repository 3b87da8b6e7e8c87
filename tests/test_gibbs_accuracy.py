"""SV-MPC's particles against the exact Gibbs measure: the discrepancy diagnostics, the kernel
Stein discrepancy, and a decaying step size that lets the particles settle."""

import math

import pytest
import torch
from conftest import needs_compiler
from lq_random import random_lq
from torch.distributions import MultivariateNormal

import torchbr as br
from torchbr.distributions import sample_mvn
from torchbr.experiments.paper_setups import paper_quadrotor
from torchbr.inference import gibbs_discrepancy, kernel_stein_discrepancy

F64 = torch.float64


def _svmpc_fit(iterations: int, lr_decay: float, particles: int = 64):
    lq = random_lq(3, 2, 1, 3)
    beta = torch.tensor([0.3, 3.0], dtype=F64)
    svmpc = br.SVMPC(
        lq.problem, lq.prior, beta, num_particles=particles, iterations=iterations, lr=0.05, lr_decay=lr_decay
    )
    svmpc(lq.x0.mean, 0, generator=torch.Generator().manual_seed(0))
    target = br.gibbs_sequence(lq.problem, lq.prior, beta, lq.x0.mean, 0)
    U = svmpc.particles.flatten(-2)
    _, grad_c = lq.problem.cost_and_grad(lq.x0.mean, svmpc.particles)
    score = (svmpc.prior.grad_log_prob(svmpc.particles, 0) - beta[:, None, None, None] * grad_c).flatten(-2)
    return gibbs_discrepancy(U, target), kernel_stein_discrepancy(U, score)


def test_enough_particles_and_a_decaying_step_reach_the_gibbs_mean_and_spread():
    fit, _ = _svmpc_fit(1000, lr_decay=0.01)
    assert bool((fit.mean_error < 0.1).all()), fit.mean_error
    assert bool(((fit.variance_ratio > 1 / 1.3) & (fit.variance_ratio < 1.3)).all()), fit.variance_ratio


def test_the_kernel_stein_discrepancy_falls_as_the_particles_converge():
    ksd = [_svmpc_fit(n, lr_decay=0.01)[1] for n in (5, 50, 1000)]
    assert bool((ksd[1] < ksd[0]).all()) and bool((ksd[2] < ksd[1]).all()), ksd


def test_discrepancies_of_exact_and_shifted_samples():
    target = MultivariateNormal(torch.tensor([1.0, -2.0], dtype=F64), torch.tensor([[2.0, 0.5], [0.5, 1.0]], dtype=F64))
    x = sample_mvn(target, 4000, torch.Generator().manual_seed(0))
    exact = gibbs_discrepancy(x, target)
    assert bool((exact.mean_error < 0.1).all()) and bool(((exact.variance_ratio - 1).abs() < 0.1).all())
    assert exact.whitened_spread == pytest.approx(1.0, abs=0.05)
    wide = gibbs_discrepancy(target.mean + 3 * (x - target.mean), target)
    assert float(wide.whitened_spread) == pytest.approx(3.0, rel=0.05)
    score = lambda y: -torch.linalg.solve(target.covariance_matrix, (y - target.mean).T).T  # noqa: E731
    few = x[:200]
    shifted = few + torch.tensor([2.0, 0.0], dtype=F64)
    assert float(kernel_stein_discrepancy(few, score(few))) < 0.2 * float(
        kernel_stein_discrepancy(shifted, score(shifted))
    )
    with pytest.raises(ValueError, match="particles: expected 2 coordinates"):
        gibbs_discrepancy(torch.zeros(5, 3, dtype=F64), target)


def test_lr_decay_is_checked():
    lq = random_lq(3, 2, 1, 3)
    with pytest.raises(ValueError, match="lr_decay"):
        br.SVMPC(lq.problem, lq.prior, 1.0, num_particles=4, iterations=10, lr=0.1, lr_decay=0.0)


@needs_compiler
@pytest.mark.integration
def test_lr_decay_is_the_same_schedule_on_the_kernel_the_compiled_and_the_eager_paths():
    setup = paper_quadrotor()
    beta = torch.tensor([0.0, 1e4, math.inf], dtype=F64)[:, None]
    x = setup.x0.mean + 0.05 * torch.randn(2, 1, 1, 6, generator=torch.Generator().manual_seed(1), dtype=F64)
    kw = dict(num_particles=5, iterations=12, lr=0.1, clip=1.0, lr_decay=0.05)
    runs = []
    for backend in ("eager", "native"):
        svmpc = br.SVMPC(setup.problem, setup.prior, beta, backend=backend, **kw)
        svmpc(x, 3, generator=torch.Generator().manual_seed(2))
        runs.append(svmpc.particles)
    torch.testing.assert_close(runs[1], runs[0], rtol=1e-7, atol=1e-7)
    plain = br.SVMPC(setup.problem, setup.prior, beta, **dict(kw, lr_decay=1.0))
    plain(x, 3, generator=torch.Generator().manual_seed(2))
    assert not torch.allclose(plain.particles, runs[0])
