"""Inference primitives: weights, ESS, resampling, Stein direction, bandwidth, clipping."""

import math

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from torchbr.inference import (
    clip,
    effective_sample_size,
    log_weights,
    median_bandwidth,
    pairwise_sq_dists,
    resample,
    stein_direction,
)

F64 = torch.float64


def test_log_weights_limits_and_infinite_costs():
    costs = torch.tensor([[1.0, 2.0, math.inf, 1.0], [math.inf] * 4], dtype=F64)
    for beta in (0.0, 0.7, math.inf):
        lw = log_weights(costs, torch.tensor(beta, dtype=F64))
        assert not bool(torch.isnan(lw).any())
        torch.testing.assert_close(lw.exp().sum(-1), torch.ones(2, dtype=F64))
        assert float(lw[0, 2].exp()) == 0.0  # a collision never counts
        torch.testing.assert_close(lw[1].exp(), torch.full((4,), 0.25, dtype=F64))  # all infinite: uniform
    torch.testing.assert_close(
        log_weights(costs, torch.tensor(0.0, dtype=F64))[0].exp(), torch.tensor([1 / 3, 1 / 3, 0, 1 / 3], dtype=F64)
    )
    torch.testing.assert_close(
        log_weights(costs, torch.tensor(math.inf, dtype=F64))[0].exp(), torch.tensor([0.5, 0, 0, 0.5], dtype=F64)
    )
    w = log_weights(costs[:1, [0, 1, 3]], torch.tensor(0.7, dtype=F64)).exp()
    ref = torch.softmax(-0.7 * costs[0, [0, 1, 3]], 0)
    torch.testing.assert_close(w[0], ref)


def test_log_weights_broadcast_beta_and_huge_costs():
    costs = torch.tensor([1e300, 2e300, 3e300], dtype=F64)
    lw = log_weights(costs.expand(2, 3), torch.tensor([1e12, 1.0], dtype=F64))
    assert bool(torch.isfinite(lw.logsumexp(-1)).all())
    assert float(lw[0, 0].exp()) == 1.0


@settings(max_examples=30, deadline=None)
@given(st.lists(st.floats(-20, 20), min_size=2, max_size=30))
def test_ess_between_one_and_k(logits):
    lw = torch.log_softmax(torch.tensor(logits, dtype=F64), 0)
    ess = float(effective_sample_size(lw))
    assert 1 - 1e-9 <= ess <= len(logits) + 1e-9


def test_resample_frequencies_match_weights():
    w = torch.tensor([0.1, 0.6, 0.0, 0.3], dtype=F64)
    gen = torch.Generator().manual_seed(0)
    idx = resample(w.log(), torch.rand(1, 200_000, generator=gen, dtype=F64))
    freq = torch.bincount(idx.flatten(), minlength=4).double() / idx.numel()
    se = (w * (1 - w) / idx.numel()).sqrt()
    assert bool(((freq - w).abs() <= 4 * se + 1e-12).all())
    assert int((idx == 2).sum()) == 0


def test_stein_direction_matches_the_definition_by_autograd():
    gen = torch.Generator().manual_seed(1)
    x = torch.randn(3, 7, 4, generator=gen, dtype=F64)
    g = torch.randn(3, 7, 4, generator=gen, dtype=F64)
    h = torch.tensor([0.5, 1.0, 2.0], dtype=F64)
    phi = stein_direction(x, g, h)
    ref = torch.zeros_like(x)
    for b in range(3):
        for i in range(7):
            for j in range(7):
                xj = x[b, j].clone().requires_grad_(True)
                k = torch.exp(-((xj - x[b, i]) ** 2).sum() / h[b])
                (dk,) = torch.autograd.grad(k, xj)
                ref[b, i] += (k.detach() * g[b, j] + dk) / 7
    torch.testing.assert_close(phi, ref)


def test_median_bandwidth_and_pairwise_distances():
    x = torch.tensor([[0.0], [1.0], [3.0]], dtype=F64)
    d2 = pairwise_sq_dists(x)
    torch.testing.assert_close(d2, torch.tensor([[0, 1, 9], [1, 0, 4], [9, 4, 0]], dtype=F64))
    assert float(median_bandwidth(d2)) == pytest.approx(4 / math.log(3))
    with pytest.raises(ValueError, match="bandwidth"):
        stein_direction(x, x, "silverman")


def test_clip_projects_onto_the_ball():
    v = torch.tensor([[3.0, -0.5], [0.3, 0.4]], dtype=F64)
    torch.testing.assert_close(clip(v, 1.0, "inf"), torch.tensor([[1.0, -0.5], [0.3, 0.4]], dtype=F64))
    out = clip(v, 1.0, "2")
    torch.testing.assert_close(out.norm(dim=-1), torch.tensor([1.0, 0.5], dtype=F64))
    torch.testing.assert_close(out[0] / out[0].norm(), v[0] / v[0].norm())
    assert clip(v, None) is v
    with pytest.raises(ValueError, match="norm"):
        clip(v, 1.0, "1")


def test_box_muller_normals_have_the_standard_normal_moments_and_tails():
    """standard_normal (Box–Muller from uniforms) over 400,000 draws: mean, variance, the fourth
    moment and the tail beyond 3 within 4 s.e. of N(0, 1)'s; an odd count keeps its shape."""
    from torchbr.distributions import standard_normal

    like = torch.zeros((), dtype=torch.float64)
    z = standard_normal((400_001,), torch.Generator().manual_seed(0), like)
    assert z.shape == (400_001,) and bool(torch.isfinite(z).all())
    n = z.numel()
    for stat, want, var in ((z, 0.0, 1.0), (z**2, 1.0, 2.0), (z**4, 3.0, 96.0)):
        assert abs(float(stat.mean()) - want) < 4 * math.sqrt(var / n)
    tail = float((z.abs() > 3).double().mean())
    p = 0.0026997960632601866
    assert abs(tail - p) < 4 * math.sqrt(p * (1 - p) / n)
