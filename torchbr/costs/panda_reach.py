"""The Panda's reaching cost: the flange to a goal, around sphere obstacles, inside the joint limits."""

from __future__ import annotations

import torch
from torch import nn

from torchbr.systems.panda import Panda


class PandaReachCost(nn.Module):
    """Bring the Panda's flange to ``goal`` (3,) without touching the sphere ``obstacles`` (K, 4: x, y, z, radius).

    c(q, u) = ½ w‖p(q) − g‖² + ½ r‖u‖² + κ Σ_{i,k} max(0, ε − d_ik(q))² + κ_q Σ_j limit_j(q)²,
    c_T(q) the same without the input term, where p(q) is the flange position, d_ik the signed
    distance between the arm's collision sphere i and obstacle k (‖c_i − o_k‖ − r_i − r_k), and
    limit_j how far q_j is inside the margin δ of its joint limits. Smooth, so SV-MPC has
    gradients; every term one batched call over all leading dims (the steps of a roll-out too), so
    compiled engines evaluate it once over a roll-out's stacked steps (``stack_steps``).
    """

    #: :meth:`~torchbr.Problem.masked_cost` calls the stage cost once over all steps, not per step.
    stack_steps = True

    def __init__(
        self,
        arm: Panda,
        goal,
        obstacles,
        w: float = 5000.0,
        r: float = 0.01,
        kappa: float = 1e5,
        margin: float = 0.03,
        kappa_limits: float = 1e3,
        limit_margin: float = 0.05,
    ):
        super().__init__()
        self.arm = arm
        self.register_buffer("goal", torch.as_tensor(goal, dtype=torch.float64))
        self.register_buffer("obstacles", torch.as_tensor(obstacles, dtype=torch.float64).reshape(-1, 4))
        self.w, self.r, self.kappa, self.margin = float(w), float(r), float(kappa), float(margin)
        self.kappa_limits, self.limit_margin = float(kappa_limits), float(limit_margin)
        self.state_dim = self.input_dim = arm.state_dim

    def distances(self, q: torch.Tensor) -> torch.Tensor:
        """Signed distances d_ik between the arm's spheres and the obstacles.

        Args:
            q: joint angles (..., 7).

        Returns:
            d (..., spheres, K), negative inside an obstacle.
        """
        return self._distances(self.arm.sphere_centers(q))

    def _distances(self, centers: torch.Tensor) -> torch.Tensor:
        obstacles = self.obstacles.to(centers)
        gap = (centers[..., :, None, :] - obstacles[:, :3]).norm(dim=-1)
        return gap - self.arm.sphere_radii.to(centers)[:, None] - obstacles[:, 3]

    def collision(self, q: torch.Tensor) -> torch.Tensor:
        """The collision term κ Σ max(0, ε − d)².

        Args:
            q: joint angles (..., 7).

        Returns:
            The term, shape q.shape[:-1].
        """
        return self.kappa * (self.margin - self.distances(q)).clamp_min(0).square().sum((-1, -2))

    def limits(self, q: torch.Tensor) -> torch.Tensor:
        """The joint-limit term κ_q Σ_j (max(0, q_j − q_max,j + δ) + max(0, q_min,j + δ − q_j))².

        Args:
            q: joint angles (..., 7).

        Returns:
            The term, shape q.shape[:-1].
        """
        lo, hi = self.arm.q_min.to(q) + self.limit_margin, self.arm.q_max.to(q) - self.limit_margin
        return self.kappa_limits * ((q - hi).clamp_min(0) + (lo - q).clamp_min(0)).square().sum(-1)

    def _state(self, q: torch.Tensor) -> torch.Tensor:
        centers = self.arm.sphere_centers(q)  # the flange's sphere is the last: one FK call for both terms
        reach = 0.5 * self.w * (centers[..., -1, :] - self.goal.to(q)).square().sum(-1)
        depth = (self.margin - self._distances(centers)).clamp_min(0)
        return reach + self.kappa * depth.square().sum((-1, -2)) + self.limits(q)

    def stage(self, q: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """The stage cost c(q, u).

        Args:
            q: joint angles (..., 7).
            u: joint velocities (..., 7).

        Returns:
            c, shape broadcast(q, u)[:-1].
        """
        return self._state(q) + 0.5 * self.r * u.square().sum(-1)

    def terminal(self, q: torch.Tensor) -> torch.Tensor:
        """The terminal cost c_T(q).

        Args:
            q: joint angles (..., 7).

        Returns:
            c_T, shape q.shape[:-1].
        """
        return self._state(q)
