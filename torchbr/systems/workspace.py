"""A planar single integrator among axis-aligned boxes, with an absorbing goal (the double slit).

State (p_x, p_y, status): status 0 while moving, 1 once the goal is reached, 2 after a crash
(a collision or leaving the workspace); both 1 and 2 are absorbing. Input u (..., 2): p' = p + u.
Boxes are closed sets, [x_lo, x_hi] × [y_lo, y_hi] given as (x_lo, y_lo, x_hi, y_hi): touching
an obstacle, grazing its corner or sliding along a face counts as a collision.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from torchbr.checks import as_tensor, check_shape

MOVING, GOAL, CRASHED = 0.0, 1.0, 2.0


def segment_box_entry(p: torch.Tensor, d: torch.Tensor, boxes: torch.Tensor) -> torch.Tensor:
    """First parameter s ∈ [0, 1] at which p + s·d lies in each closed box; inf if none.

    p, d (..., 2) and boxes (K, 4) → (..., K), by the slab method (an axis with d = 0 keeps the
    whole line if p lies in that slab, nothing otherwise).
    """
    check_shape(boxes, "boxes", (None, 4))
    lo, hi = boxes[:, :2], boxes[:, 2:]
    p, d = p[..., None, :], d[..., None, :]
    flat = d == 0
    safe = torch.where(flat, torch.ones_like(d), d)
    t1, t2 = (lo - p) / safe, (hi - p) / safe
    inside = (p >= lo) & (p <= hi)
    near = torch.where(flat, torch.where(inside, -math.inf, math.inf), torch.minimum(t1, t2))
    far = torch.where(flat, torch.where(inside, math.inf, -math.inf), torch.maximum(t1, t2))
    enter, leave = near.amax(-1).clamp_min(0.0), far.amin(-1)
    hit = (enter <= leave) & (enter <= 1.0)
    return torch.where(hit, enter, torch.full_like(enter, math.inf))


def _exit_parameter(p: torch.Tensor, d: torch.Tensor, lo: float, hi: float) -> torch.Tensor:
    """Largest s ≤ 1 such that p + s·d stays in [lo, hi]² (p inside); 1 if it never leaves."""
    big = torch.full_like(d, math.inf)
    t = torch.where(d > 0, (hi - p) / torch.where(d > 0, d, 1.0), big)
    t = torch.minimum(t, torch.where(d < 0, (lo - p) / torch.where(d < 0, d, -1.0), big))
    return t.amin(-1).clamp(max=1.0)


class BoxWorkspace(nn.Module):
    """p' = p + u in [lo, hi]² with closed box ``obstacles`` (K, 4) and a closed box ``goal`` (4,).

    Each step checks the segment p → p + u: it stops *at* the goal when it enters it first
    (status 1), stays put and is marked crashed (status 2) when it touches an obstacle or would
    leave the workspace, and otherwise moves. ``step`` also returns the length travelled.
    """

    state_dim = 3
    input_dim = 2

    def __init__(self, obstacles, goal, bounds: tuple[float, float] = (0.0, 1.0)):
        super().__init__()
        obstacles = as_tensor(obstacles, "obstacles")
        goal = as_tensor(goal, "goal")
        check_shape(obstacles, "obstacles", (None, 4))
        check_shape(goal, "goal", (4,))
        for name, b in (("obstacles", obstacles), ("goal", goal[None])):
            if bool((b[:, 2:] < b[:, :2]).any()):
                raise ValueError(f"{name}: expected boxes (x_lo, y_lo, x_hi, y_hi) with lo <= hi")
        self.register_buffer("obstacles", obstacles)
        self.register_buffer("goal", goal.to(obstacles))
        self.bounds = (float(bounds[0]), float(bounds[1]))

    def step(self, x: torch.Tensor, u: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(next state (..., 3), path length of this step (...)); absorbed states stay, length 0."""
        check_shape(x, "x", (3,), batch=True)
        check_shape(u, "u", (2,), batch=True)
        batch = torch.broadcast_shapes(x.shape[:-1], u.shape[:-1])
        x, u = x.expand(batch + (3,)), u.expand(batch + (2,))
        p, status = x[..., :2], x[..., 2]
        t_goal = segment_box_entry(p, u, self.goal[None].to(p))[..., 0]
        t_obs = segment_box_entry(p, u, self.obstacles.to(p)).amin(-1)
        t_exit = _exit_parameter(p, u, *self.bounds)
        moving = status == MOVING
        reach = moving & (t_goal <= 1.0) & (t_goal < t_obs) & (t_goal <= t_exit)
        crash = moving & ~reach & ((t_obs <= 1.0) | (t_exit < 1.0))
        move = moving & ~reach & ~crash
        s = torch.where(reach, t_goal, torch.where(move, torch.ones_like(t_goal), torch.zeros_like(t_goal)))
        new_p = p + s[..., None] * u
        new_status = torch.where(reach, GOAL, torch.where(crash, CRASHED, status))
        length = s * u.norm(dim=-1)
        return torch.cat((new_p, new_status[..., None]), -1), length

    def forward(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        return self.step(x, u)[0]


class PathLengthCost(nn.Module):
    """Path length until the goal is reached; +inf for a crash or for no goal by the horizon.

    stage(x, u): the length travelled this step, +inf on the step that crashes, 0 once absorbed;
    terminal(x): 0 at the goal, +inf otherwise. The samplers give +inf zero weight.
    ``sequence_cost`` evaluates whole input sequences with one workspace step per time step
    (``Problem.cost_to_go`` uses it); ``compile=True`` runs that step through ``torch.compile``.
    """

    def __init__(self, workspace: BoxWorkspace, compile: bool = False):
        super().__init__()
        self.workspace = workspace
        self.state_dim, self.input_dim = 3, 2
        self._step = torch.compile(workspace.step, dynamic=False) if compile else workspace.step

    def sequence_cost(self, x0: torch.Tensor, inputs: torch.Tensor) -> torch.Tensor:
        """Σ_s c(x_s, u_s) + c_T(x_S) for inputs (..., S, 2) from x0 (..., 3), shape (...)."""
        shape = torch.broadcast_shapes(x0.shape[:-1], inputs.shape[:-2])
        x = x0.expand(shape + (3,)).contiguous()
        steps = inputs.expand(shape + inputs.shape[-2:]).movedim(-2, 0).contiguous()   # same strides every step
        total = torch.zeros(shape, dtype=inputs.dtype, device=inputs.device)
        for u in steps:
            x, length = self._step(x, u)
            total = total + length
        return torch.where(x[..., 2] == GOAL, total, torch.full_like(total, math.inf))

    def stage(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        nxt, length = self.workspace.step(x, u)
        crashed_now = (nxt[..., 2] == CRASHED) & (x[..., 2] == MOVING)
        return torch.where(crashed_now, torch.full_like(length, math.inf), length)

    def terminal(self, x: torch.Tensor) -> torch.Tensor:
        return torch.where(x[..., 2] == GOAL, torch.zeros_like(x[..., 0]), torch.full_like(x[..., 0], math.inf))


#: The paper's double slit: a wall at x ∈ [0.475, 0.525] with pieces y ∈ [0, 0.1], [0.13, 0.53],
#: [0.9, 1]; the narrow slit is y ∈ [0.10, 0.13], the wide slit y ∈ [0.53, 0.90].
DOUBLE_SLIT_OBSTACLES = ((0.475, 0.0, 0.525, 0.1), (0.475, 0.13, 0.525, 0.53), (0.475, 0.9, 0.525, 1.0))
DOUBLE_SLIT_GOAL = (0.7625, 0.0, 1.0, 0.2)
DOUBLE_SLIT_START = (0.15, 0.4)
WIDE_SLIT = (0.53, 0.90)
NARROW_SLIT = (0.10, 0.13)
