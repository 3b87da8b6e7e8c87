"""The native engine: SV-MPC's whole Adam loop as a C++ kernel for the planar quadrotor with a
quadratic cost, on the CPU.

One call runs all iterations, each independent problem (one β, one trial) in a few kilobytes of
per-thread scratch with the particle index innermost. It computes what the eager engine computes,
to rounding; the source is ``torchbr/csrc/svgd_quadrotor.cpp``, whose copy of the quadrotor
dynamics a test checks against :class:`~torchbr.systems.PlanarQuadrotor`. The extension is built
with ``torch.utils.cpp_extension`` on first use (a C++ compiler and ninja are needed), then cached
per machine and torch version: the analogue of torch.compile's first call.
"""

from __future__ import annotations

import torch

from torchbr.costs import QuadraticCost
from torchbr.extensions import CSRC, has_compiler
from torchbr.extensions import extension as build_extension
from torchbr.policies.descent import ADAM_BETAS, ADAM_EPS, is_adam, lr_gamma
from torchbr.policies.svgd.engine import Engine
from torchbr.systems.quadrotor import PlanarQuadrotor

SOURCE = CSRC / "svgd_quadrotor.cpp"


def extension():
    """The compiled extension module (built once per machine, then loaded from the cache)."""
    return build_extension(
        "svgd_quadrotor", "backend='native'", "backend='compiled' (torch.compile) or 'eager' run without it"
    )


def quadrotor_constants(problem) -> tuple[list[float], list[list[float]]]:
    """The kernel's constants: [dt, dt/mass, gravity, dt/inertia] and the flattened Q, R, Qf, x_ref, u_ref."""
    quad, cost = problem.dynamics, problem.cost
    dynamics = [float(quad.dt), float(quad.dt / quad.mass), float(quad.gravity), float(quad.dt / quad.inertia)]
    as_list = lambda name: getattr(cost, name).detach().cpu().double().flatten().tolist()  # noqa: E731
    return dynamics, [as_list(name) for name in ("Q", "R", "Qf", "x_ref", "u_ref")]


class NativeEngine(Engine):
    """The C++ kernel behind the :class:`Engine` interface; the clip rules of the kernel are
    0 (clamp each coordinate), 1 (rescale by the 2-norm) and 2 (rescale by the ∞-norm, the paper's)."""

    name = "native"
    serves = "the planar quadrotor with a quadratic cost, with Adam, on the CPU, where a C++ compiler and ninja exist"

    def __init__(self, problem, prior, step, iterations, optimizer="adam", lr=0.1, lr_decay=1.0):
        super().__init__(problem, prior, step, iterations, optimizer, lr, lr_decay)
        self.dynamics, self.weights = quadrotor_constants(problem)
        self.bandwidth = float(step.bandwidth) if not isinstance(step.bandwidth, str) else -1.0
        self.max_norm = -1.0 if step.max_norm is None else float(step.max_norm)
        self.clip_rule = {"inf": 0, "2": 1, "inf_rescale": 2}[step.norm]

    @classmethod
    def unsupported(cls, request) -> str | None:
        problem, optimizer, device = request.problem, request.optimizer, torch.device(request.device)
        if not (isinstance(problem.dynamics, PlanarQuadrotor) and isinstance(problem.cost, QuadraticCost)):
            return f"this problem is {type(problem.dynamics).__name__} with {type(problem.cost).__name__}"
        if problem.bounded:
            return "the problem has input bounds"
        if not is_adam(optimizer):
            return f"the optimizer is {optimizer!r}"
        if device.type != "cpu":
            return f"the device is {device}"
        return None if has_compiler() else "no C++ compiler and ninja were found"

    def run(self, U, x, beta, t, remaining=None):
        if U.device.type != "cpu":
            raise ValueError(
                f"U: the native SV-MPC kernel runs on the CPU, got device {U.device} (on a GPU use "
                f"SVMPC(backend='compiled'))"
            )
        full, H = U.shape[:-3], U.shape[-2]
        flat = lambda a, tail: a.expand(full + tail).reshape((-1,) + tail)  # noqa: E731
        window = slice(t, t + H)
        rows = extension().svgd_adam(
            flat(U, U.shape[-3:]).contiguous(),
            flat(x.detach(), x.shape[-1:]),
            flat(beta, ()),
            self.prior.mean[window],
            self.prior.precision[window],
            self.dynamics,
            *self.weights,
            self.iterations,
            self.lr,
            ADAM_BETAS[0],
            ADAM_BETAS[1],
            ADAM_EPS,
            self.bandwidth,
            self.max_norm,
            self.clip_rule,
            H if remaining is None else remaining,
            self.step.paper,
            lr_gamma(self.iterations, self.lr_decay),
            torch.get_num_threads(),
        )
        return rows.view(U.shape)
