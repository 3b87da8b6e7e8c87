"""Counter-based random numbers: Threefry-2x32 with 20 rounds (Salmon et al., SC'11), in torch ops.

A draw is a pure function of a key and a counter, so the numbers of roll-out i at step t can be
made inside a fused kernel, on any number of threads, and made again later from (i, t) alone,
without storing them. Words are uint32 values held in int64 tensors (every sum is masked back
to 32 bits, so nothing overflows); the output equals the reference implementation's known
answers (tested).
"""

from __future__ import annotations

import math

import torch

MASK = 0xFFFFFFFF
_PARITY = 0x1BD11BDA
_ROTATIONS = (13, 15, 26, 6, 17, 29, 16, 24)


def _rotl(x: torch.Tensor, r: int) -> torch.Tensor:
    return ((x << r) | (x >> (32 - r))) & MASK


def threefry2x32(key: tuple, c0: torch.Tensor, c1: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The two output words of Threefry-2x32-20 for counters (c0, c1) and key (k0, k1): words in
    [0, 2³²) as int64 tensors (or ints, for the key), broadcast together."""
    k0, k1 = key
    ks = (k0, k1, (k0 ^ k1 ^ _PARITY) & MASK)
    x0, x1 = (c0 + ks[0]) & MASK, (c1 + ks[1]) & MASK
    for r in range(20):
        x0 = (x0 + x1) & MASK
        x1 = _rotl(x1, _ROTATIONS[r % 8]) ^ x0
        if r % 4 == 3:  # key injection i after every four rounds
            i = r // 4 + 1
            x0 = (x0 + ks[i % 3]) & MASK
            x1 = (x1 + ks[(i + 1) % 3] + i) & MASK
    return x0, x1


def key_from(generator: torch.Generator | None, device=None) -> tuple[torch.Tensor, torch.Tensor]:
    """A key (two words as 0-d int64 tensors) drawn from ``generator``, so a seeded generator
    gives reproducible counter-based draws."""
    words = torch.randint(0, 2**32, (2,), generator=generator, device=device, dtype=torch.int64)
    return words[0], words[1]


def normal_pair(
    key: tuple, c0: torch.Tensor, c1: torch.Tensor, dtype=torch.float32
) -> tuple[torch.Tensor, torch.Tensor]:
    """Two independent standard normals per counter, by Box–Muller from the two output words:
    u = (w + ½)/2³² ∈ (0, 1), r = √(−2 log u₁), (r cos 2πu₂, r sin 2πu₂)."""
    w0, w1 = threefry2x32(key, c0, c1)
    scale = 1.0 / 2**32
    u1 = (w0.to(torch.float64 if dtype == torch.float64 else torch.float32) + 0.5) * scale
    u2 = (w1.to(u1.dtype) + 0.5) * scale
    radius = (-2.0 * torch.log(u1)).sqrt()
    angle = (2.0 * math.pi) * u2
    return (radius * torch.cos(angle)).to(dtype), (radius * torch.sin(angle)).to(dtype)
