"""The SV-MPC inner loop as a C++ kernel for the planar quadrotor with a quadratic cost (CPU).

:class:`NativeSVGD` runs all ``iterations`` Adam steps of the clipped SVGD direction in one call,
each independent problem (one β, one trial) in a few kilobytes of per-thread scratch with the
particle index innermost. It computes what the eager :class:`torchbr.SVMPC` computes, to
rounding; the source is ``torchbr/csrc/svgd_quadrotor.cpp``. The extension is built with
``torch.utils.cpp_extension`` on first use (a C++ compiler and ninja are needed), then cached
per machine and torch version: the analogue of torch.compile's first call.
"""

from __future__ import annotations

import functools
import platform
import re
from pathlib import Path

import torch

from torchbr.fused import ADAM_BETAS, ADAM_EPS, QuadrotorCostAndGrad, lr_gamma
from torchbr.problem import Problem

SOURCE = Path(__file__).with_name("csrc") / "svgd_quadrotor.cpp"


@functools.cache
def extension():
    """The compiled extension module (built once per machine, then loaded from the cache)."""
    from torch.utils.cpp_extension import load

    flags = ["-O3", "-march=native", "-fno-math-errno"]
    if platform.machine().lower() in ("x86_64", "amd64"):
        # Some -march=native tunings (AMD Zen 1) split unaligned 256-bit loads and stores in two.
        flags += ["-mno-avx256-split-unaligned-load", "-mno-avx256-split-unaligned-store"]
    # One cache entry per torch version: an extension built against another torch's ABI must not load.
    name = "torchbr_svgd_quadrotor_" + re.sub(r"\W", "_", torch.__version__)
    try:
        return load(name=name, sources=[str(SOURCE)], extra_cflags=flags, verbose=False)
    except (OSError, RuntimeError) as exc:
        raise RuntimeError(
            f"backend='native': building the C++ kernel {SOURCE.name} failed (it needs a C++ "
            f"compiler and ninja); backend='compiled' (torch.compile) or 'eager' run without "
            f"it"
        ) from exc


class NativeSVGD:
    """SVGD with Adam for a :class:`~torchbr.systems.PlanarQuadrotor` problem with a
    :class:`~torchbr.costs.QuadraticCost` and a per-step Gaussian prior, on the CPU.

    ``prior_mean`` (T', 2) and ``prior_precision`` (T', 2, 2) are the prior's per step; ``bandwidth``
    a positive number or ``"median"``; ``clip`` None or a radius in ``clip_norm`` ("inf" or "2").
    ``paper=True`` runs the paper code's variant (see :class:`torchbr.SVMPC`): the prior given is
    its padded one (T' = 2T), the ∞-norm clip rescales, the median is over all P² distances,
    β = ∞ uses −∇C/P and β = 0 runs SVGD on the prior.
    """

    def __init__(
        self,
        problem: Problem,
        prior_mean: torch.Tensor,
        prior_precision: torch.Tensor,
        bandwidth,
        clip: float | None,
        clip_norm: str,
        paper: bool = False,
    ):
        sweep = QuadrotorCostAndGrad(problem)
        self.dynamics = [sweep.dt, sweep.dt / sweep.mass, sweep.gravity, sweep.dt / sweep.inertia]
        self.weights = [sum(W, []) for W in (sweep.Q, sweep.R, sweep.Qf)] + [sweep.x_ref, sweep.u_ref]
        self.prior_mean, self.prior_precision = prior_mean, prior_precision
        self.bandwidth = -1.0 if bandwidth == "median" else float(bandwidth)
        self.max_norm = -1.0 if clip is None else float(clip)
        # The kernel's clip rules: 0 clamp each coordinate, 1 rescale by the 2-norm, 2 rescale by the ∞-norm.
        self.clip_rule = 1 if clip_norm == "2" else (2 if paper else 0)
        self.paper = paper

    def adam(
        self,
        U: torch.Tensor,
        x: torch.Tensor,
        beta: torch.Tensor,
        t: int,
        iterations: int,
        lr: float,
        active: int | None = None,
        lr_decay: float = 1.0,
    ) -> torch.Tensor:
        """Particles after ``iterations`` Adam steps from U (N, P, H, 2) holding u_t … u_{t+H−1},
        for states x (N, 6) and β (N,) (0 and ∞ included), one problem per row; same shape out.
        Only the first ``active`` steps (default H) enter the cost; the rest is padding. The
        learning rate falls geometrically by ``lr_decay`` over the run."""
        if U.device.type != "cpu":
            raise ValueError(
                f"U: the native SV-MPC kernel runs on the CPU, got device {U.device} "
                f"(on a GPU use SVMPC(backend='compiled'))"
            )
        H = U.shape[-2]
        window = slice(t, t + H)
        return extension().svgd_adam(
            U.contiguous(),
            x,
            beta,
            self.prior_mean[window],
            self.prior_precision[window],
            self.dynamics,
            *self.weights,
            iterations,
            lr,
            ADAM_BETAS[0],
            ADAM_BETAS[1],
            ADAM_EPS,
            self.bandwidth,
            self.max_norm,
            self.clip_rule,
            H if active is None else active,
            self.paper,
            lr_gamma(iterations, lr_decay),
            torch.get_num_threads(),
        )
