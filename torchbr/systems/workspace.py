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
from torchbr.systems.parameters import register

MOVING, GOAL, CRASHED = 0.0, 1.0, 2.0

#: Values of ``BoxWorkspace(goal_rule=...)``.
GOAL_RULES = ("segment", "endpoint")


def _slab(p: torch.Tensor, d: torch.Tensor, lo, hi) -> tuple[torch.Tensor, torch.Tensor]:
    """The parameters (near, far) between which p + s·d lies in [lo, hi] along one axis.

    An axis with d = 0 keeps the whole line (−inf, inf) if p lies in the slab, nothing (inf, −inf)
    otherwise. Elementwise, so a compiled caller vectorises it over the batch.
    """
    flat = d == 0
    safe = torch.where(flat, torch.ones_like(d), d)
    t1, t2 = (lo - p) / safe, (hi - p) / safe
    inside = (p >= lo) & (p <= hi)
    near = torch.where(flat, torch.where(inside, -math.inf, math.inf), torch.minimum(t1, t2))
    far = torch.where(flat, torch.where(inside, math.inf, -math.inf), torch.maximum(t1, t2))
    return near, far


def _box_entry(px, py, dx, dy, box) -> torch.Tensor:
    """First s ∈ [0, 1] with (px, py) + s·(dx, dy) in the closed box (x_lo, y_lo, x_hi, y_hi); inf if none."""
    near_x, far_x = _slab(px, dx, box[0], box[2])
    near_y, far_y = _slab(py, dy, box[1], box[3])
    enter, leave = torch.maximum(near_x, near_y).clamp_min(0.0), torch.minimum(far_x, far_y)
    return torch.where((enter <= leave) & (enter <= 1.0), enter, torch.full_like(enter, math.inf))


def segment_box_entry(p: torch.Tensor, d: torch.Tensor, boxes: torch.Tensor) -> torch.Tensor:
    """First parameter s ∈ [0, 1] at which p + s·d lies in each closed box; inf if none.

    p, d (..., 2) and boxes (K, 4) → (..., K), by the slab method.
    """
    check_shape(boxes, "boxes", (None, 4))
    px, py, dx, dy = p[..., 0, None], p[..., 1, None], d[..., 0, None], d[..., 1, None]
    return _box_entry(px, py, dx, dy, boxes.mT)


def _exit_parameter(p: torch.Tensor, d: torch.Tensor, lo: float, hi: float) -> torch.Tensor:
    """Largest s ≤ 1 such that p + s·d stays in [lo, hi] along one axis (p inside); 1 if it never leaves."""
    up = torch.where(d > 0, (hi - p) / torch.where(d > 0, d, 1.0), math.inf)
    down = torch.where(d < 0, (lo - p) / torch.where(d < 0, d, -1.0), math.inf)
    return torch.minimum(up, down).clamp(max=1.0)


class BoxWorkspace(nn.Module):
    """p' = p + u in [lo, hi]² with closed box ``obstacles`` (K, 4) and a closed box ``goal`` (4,).

    Each step checks the segment p → p + u: it stops *at* the goal when it enters it first
    (status 1), stays put and is marked crashed (status 2) when it touches an obstacle or would
    leave the workspace, and otherwise moves. ``step`` also returns the length travelled.

    ``goal_rule="segment"`` (default) counts a step whose segment enters the goal before any
    obstacle, and charges it the length up to the goal's boundary. ``goal_rule="endpoint"`` is the
    paper code's: a step arrives only when its end point p + u lies in the goal (a segment that
    crosses the goal and ends outside it moves on), and the arriving step is charged nothing.

    ``obstacles`` and ``goal`` given as ``nn.Parameter`` are parameters of the module (the path
    length is differentiable in the boxes' edges where a step ends on one), else buffers.
    """

    state_dim = 3
    input_dim = 2

    def __init__(self, obstacles, goal, bounds: tuple[float, float] = (0.0, 1.0), goal_rule: str = "segment"):
        super().__init__()
        if goal_rule not in GOAL_RULES:
            raise ValueError(f"goal_rule: expected one of {GOAL_RULES}, got {goal_rule!r}")
        self.goal_rule = goal_rule
        obstacles = obstacles if isinstance(obstacles, nn.Parameter) else as_tensor(obstacles, "obstacles")
        goal = goal if isinstance(goal, nn.Parameter) else as_tensor(goal, "goal").to(obstacles)
        check_shape(obstacles, "obstacles", (None, 4))
        check_shape(goal, "goal", (4,))
        for name, b in (("obstacles", obstacles), ("goal", goal[None])):
            if bool((b[:, 2:] < b[:, :2]).detach().any()):
                raise ValueError(f"{name}: expected boxes (x_lo, y_lo, x_hi, y_hi) with lo <= hi")
        register(self, "obstacles", obstacles)  # an nn.Parameter is learnable (a box's position)
        register(self, "goal", goal)
        self.bounds = (float(bounds[0]), float(bounds[1]))

    def step(self, x: torch.Tensor, u: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(next state (..., 3), path length of this step (...)); absorbed states stay, length 0."""
        check_shape(x, "x", (3,), batch=True)
        check_shape(u, "u", (2,), batch=True)
        *nxt, length = self.step_components(x[..., 0], x[..., 1], x[..., 2], u[..., 0], u[..., 1])
        return torch.stack(nxt, -1), length

    def step_components(self, px, py, status, ux, uy) -> tuple[torch.Tensor, ...]:
        """``step`` on separate components, all of one broadcast shape: (p_x', p_y', status', length).

        Purely elementwise (one term per obstacle), so ``torch.compile`` fuses it into a single
        vectorised loop over contiguous component tensors.
        """
        goal = self.goal.to(px)
        t_goal = _box_entry(px, py, ux, uy, goal)
        obstacles = self.obstacles.to(px)
        t_obs = torch.full_like(t_goal, math.inf)
        for box in obstacles:
            t_obs = torch.minimum(t_obs, _box_entry(px, py, ux, uy, box))
        lo, hi = self.bounds
        t_exit = torch.minimum(_exit_parameter(px, ux, lo, hi), _exit_parameter(py, uy, lo, hi))
        moving = status == MOVING
        if self.goal_rule == "segment":
            reach = moving & (t_goal <= 1.0) & (t_goal < t_obs) & (t_goal <= t_exit)
        else:
            ex, ey = px + ux, py + uy
            inside = (ex >= goal[0]) & (ex <= goal[2]) & (ey >= goal[1]) & (ey <= goal[3])
            reach = moving & inside & (t_obs > 1.0) & (t_exit >= 1.0)
        crash = moving & ~reach & ((t_obs <= 1.0) | (t_exit < 1.0))
        move = moving & ~reach & ~crash
        s = torch.where(reach, t_goal, torch.where(move, torch.ones_like(t_goal), torch.zeros_like(t_goal)))
        if self.goal_rule == "endpoint":
            s = torch.where(reach, torch.ones_like(s), s)
        charged = s if self.goal_rule == "segment" else torch.where(reach, torch.zeros_like(s), s)
        new_status = torch.where(reach, GOAL, torch.where(crash, CRASHED, status))
        return px + s * ux, py + s * uy, new_status, charged * torch.sqrt(ux * ux + uy * uy)

    def forward(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        return self.step(x, u)[0]
