"""Counter-based normals: Threefry-2x32-20 against the reference known answers, and the normals'
distribution."""

import math

import pytest
import torch

from torchbr.threefry import key_from, normal_pair, threefry2x32

# Random123's known-answer vectors for threefry2x32, 20 rounds: counter, key, output.
KNOWN = [
    ((0x00000000, 0x00000000), (0x00000000, 0x00000000), (0x6B200159, 0x99BA4EFE)),
    ((0xFFFFFFFF, 0xFFFFFFFF), (0xFFFFFFFF, 0xFFFFFFFF), (0x1CB996FC, 0xBB002BE7)),
    ((0x243F6A88, 0x85A308D3), (0x13198A2E, 0x03707344), (0xC4923A9C, 0x483DF7A0)),
]


@pytest.mark.parametrize("counter, key, expected", KNOWN)
def test_threefry_matches_the_reference_known_answers(counter, key, expected):
    c0, c1 = (torch.tensor([c], dtype=torch.int64) for c in counter)
    out = threefry2x32(key, c0, c1)
    assert (int(out[0]), int(out[1])) == expected
    as_tensors = threefry2x32(tuple(torch.tensor(k, dtype=torch.int64) for k in key), c0, c1)
    assert (int(as_tensors[0]), int(as_tensors[1])) == expected


def test_counter_normals_are_standard_normal_and_reproducible():
    key = key_from(torch.Generator().manual_seed(4))
    assert key_from(torch.Generator().manual_seed(4)) == key
    ids = torch.arange(200_000, dtype=torch.int64)
    zx, zy = normal_pair(key, ids, torch.tensor(3, dtype=torch.int64), torch.float64)
    n = ids.numel()
    for z in (zx, zy):  # moments within 4 standard errors
        assert abs(float(z.mean())) < 4 / math.sqrt(n)
        assert abs(float(z.var()) - 1) < 4 * math.sqrt(2 / n)
        assert abs(float((z**4).mean()) - 3) < 4 * math.sqrt(96 / n)
    assert abs(float((zx * zy).mean())) < 4 / math.sqrt(n)
    # Kolmogorov–Smirnov distance to Φ, below its 0.1% critical value 1.95/√n.
    ordered = zx.sort().values
    cdf = 0.5 * (1 + torch.erf(ordered / math.sqrt(2)))
    grid = torch.arange(1, n + 1, dtype=torch.float64) / n
    assert float(torch.maximum((grid - cdf).abs(), (grid - 1 / n - cdf).abs()).max()) < 1.95 / math.sqrt(n)
    # Neighbouring counters are uncorrelated, and the same counter gives the same number.
    next_step = normal_pair(key, ids, torch.tensor(4, dtype=torch.int64), torch.float64)[0]
    assert abs(float((zx * next_step).mean())) < 4 / math.sqrt(n)
    assert torch.equal(normal_pair(key, ids[:10], torch.tensor(3, dtype=torch.int64), torch.float64)[0], zx[:10])
