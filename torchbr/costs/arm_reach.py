"""The planar arm's cost: reach a goal with the end effector, a smooth penalty for touching boxes."""

from __future__ import annotations

import torch
from torch import nn

from torchbr.systems.arm import PlanarArm, box_depth


class ArmReachCost(nn.Module):
    """Reach ``goal`` with the end effector without touching ``obstacles`` (K, 4).

    c_t(q, u) = ½ r‖u‖² + κ Σ_points depth², c_T(q) = ½ w‖ee − goal‖² + κ Σ_points depth²: a smooth
    penalty from points along the links, so SV-MPC has gradients and importance sampling weights.
    """

    def __init__(
        self, arm: PlanarArm, goal, obstacles, r: float = 0.05, w: float = 200.0, kappa: float = 2e4, per_link: int = 6
    ):
        super().__init__()
        self.arm = arm
        self.register_buffer("goal", torch.as_tensor(goal, dtype=torch.float64))
        self.register_buffer("obstacles", torch.as_tensor(obstacles, dtype=torch.float64))
        self.r, self.w, self.kappa, self.per_link = float(r), float(w), float(kappa), per_link
        self.state_dim = self.input_dim = arm.state_dim

    def collision(self, q: torch.Tensor) -> torch.Tensor:
        """κ Σ depth² over the link points, shape q.shape[:-1]."""
        depth = box_depth(self.arm.link_points(q, self.per_link), self.obstacles.to(q))
        return self.kappa * depth.square().sum((-1, -2))

    def stage(self, q: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        return 0.5 * self.r * u.square().sum(-1) + self.collision(q)

    def terminal(self, q: torch.Tensor) -> torch.Tensor:
        ee = self.arm.joint_positions(q)[..., -1, :]
        return 0.5 * self.w * (ee - self.goal.to(q)).square().sum(-1) + self.collision(q)
