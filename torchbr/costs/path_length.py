"""The double slit's cost: path length until an absorbing goal, +inf for a crash or no arrival."""

from __future__ import annotations

import math

import torch
from torch import nn

from torchbr.systems.workspace import CRASHED, GOAL, MOVING, BoxWorkspace


class PathLengthCost(nn.Module):
    """Path length until the goal is reached; +inf for a crash or for no goal by the horizon.

    stage(x, u): the length travelled this step, +inf on the step that crashes, 0 once absorbed;
    terminal(x): 0 at the goal, +inf otherwise. The samplers give +inf zero weight.
    ``sequence_cost`` evaluates whole input sequences with one workspace step per time step
    (``Problem.sequence_cost`` uses it); ``compile=True`` runs that step through ``torch.compile``.
    """

    def __init__(self, workspace: BoxWorkspace, compile: bool = False):
        super().__init__()
        self.workspace = workspace
        self.state_dim, self.input_dim = 3, 2
        step = workspace.step_components
        self._step = torch.compile(step, dynamic=False) if compile else step

    def sequence_cost(self, x0: torch.Tensor, inputs: torch.Tensor) -> torch.Tensor:
        """Σ_s c(x_s, u_s) + c_T(x_S) for inputs (..., S, 2) from x0 (..., 3), shape (...).

        Runs on contiguous components (``BoxWorkspace.step_components``), one step per time step.
        """
        shape = torch.broadcast_shapes(x0.shape[:-1], inputs.shape[:-2])
        px, py, status = (x0[..., i].expand(shape).contiguous() for i in range(3))
        steps = inputs.expand(shape + inputs.shape[-2:]).movedim(-2, 0).movedim(-1, 0).contiguous()  # (2, S, ...)
        total = torch.zeros(shape, dtype=inputs.dtype, device=inputs.device)
        for ux, uy in zip(steps[0], steps[1]):
            px, py, status, length = self._step(px, py, status, ux, uy)
            total = total + length
        return torch.where(status == GOAL, total, torch.full_like(total, math.inf))

    def stage(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        nxt, length = self.workspace.step(x, u)
        crashed_now = (nxt[..., 2] == CRASHED) & (x[..., 2] == MOVING)
        return torch.where(crashed_now, torch.full_like(length, math.inf), length)

    def terminal(self, x: torch.Tensor) -> torch.Tensor:
        return torch.where(x[..., 2] == GOAL, torch.zeros_like(x[..., 0]), torch.full_like(x[..., 0], math.inf))
