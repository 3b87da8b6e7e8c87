"""A 3-link planar arm built from a small URDF with pytorch-kinematics, under joint-velocity control.

State q (..., 3) joint angles, input u (..., 3) joint velocities: q' = q + dt·u. Forward
kinematics (joint and end-effector positions, points along the links) come from
pytorch-kinematics' batched FK, with gradients through them. Its geometry is parsed in float32,
so float64 FK agrees with the closed form only to about 1e-8.
"""

from __future__ import annotations

import torch
from torch import nn

from torchbr.checks import check_shape
from torchbr.systems.parameters import register

LINKS = (0.4, 0.3, 0.2)


def planar_arm_urdf(lengths=LINKS) -> bytes:
    """URDF of a serial planar arm: revolute joints about z, links along x, an end-effector frame."""
    parts = ['<robot name="planar_arm"><link name="base"/>']
    parents, origins = ["base"] + [f"link{i}" for i in range(len(lengths) - 1)], [0.0] + list(lengths[:-1])
    for i, (parent, origin) in enumerate(zip(parents, origins)):
        parts.append(
            f'<link name="link{i}"/><joint name="joint{i}" type="revolute"><parent link="{parent}"/>'
            f'<child link="link{i}"/><origin xyz="{origin} 0 0"/><axis xyz="0 0 1"/>'
            f'<limit lower="-6.3" upper="6.3" effort="1" velocity="10"/></joint>'
        )
    parts.append(
        f'<link name="ee"/><joint name="tip" type="fixed"><parent link="link{len(lengths) - 1}"/>'
        f'<child link="ee"/><origin xyz="{lengths[-1]} 0 0"/></joint></robot>'
    )
    return "".join(parts).encode()


class PlanarArm(nn.Module):
    """q' = q + dt·u for a planar arm with link ``lengths``; FK by pytorch-kinematics.

    ``dt`` is a buffer, or a parameter of the module when given as an ``nn.Parameter``; the link
    lengths are the chain's geometry (fixed numbers)."""

    def __init__(self, dt: float = 0.1, lengths=LINKS):
        super().__init__()
        import pytorch_kinematics as pk

        register(self, "dt", dt, positive=True)  # an nn.Parameter is learned; the lengths shape the chain
        self.lengths = tuple(float(v) for v in lengths)
        self.chain = pk.build_serial_chain_from_urdf(planar_arm_urdf(self.lengths), "ee")
        self.frames = [f"link{i}" for i in range(1, len(self.lengths))] + ["ee"]  # each link's tip
        self.state_dim = self.input_dim = len(self.lengths)
        self._chain_key = None

    def _chain_for(self, q: torch.Tensor):
        key = (q.dtype, q.device)
        if key != self._chain_key:
            self.chain = self.chain.to(dtype=q.dtype, device=q.device)
            self._chain_key = key
        return self.chain

    def forward(self, q: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """q + dt·u, shape broadcast(q, u)."""
        check_shape(q, "q", (self.state_dim,), batch=True)
        check_shape(u, "u", (self.input_dim,), batch=True)
        return q + self.dt * u

    def joint_positions(self, q: torch.Tensor) -> torch.Tensor:
        """Planar positions of each link's tip (the next joint, then the end effector), (..., links, 2)."""
        check_shape(q, "q", (self.state_dim,), batch=True)
        flat = q.reshape(-1, self.state_dim)
        fk = self._chain_for(q).forward_kinematics(flat, end_only=False)
        pos = torch.stack([fk[name].get_matrix()[:, :2, 3] for name in self.frames], 1)
        return pos.reshape(q.shape[:-1] + pos.shape[1:])

    def link_points(self, q: torch.Tensor, per_link: int = 6) -> torch.Tensor:
        """``per_link`` points evenly along each link (endpoints included), (..., links·per_link, 2)."""
        joints = self.joint_positions(q)
        start = torch.cat((torch.zeros_like(joints[..., :1, :]), joints[..., :-1, :]), -2)
        s = torch.linspace(0.0, 1.0, per_link, dtype=q.dtype, device=q.device)[:, None]
        pts = start[..., :, None, :] + s * (joints - start)[..., :, None, :]
        return pts.flatten(-3, -2)


def box_depth(points: torch.Tensor, boxes: torch.Tensor) -> torch.Tensor:
    """Penetration depth of points (..., P, 2) in boxes (K, 4): min distance to a face inside, else 0;
    shape (..., P, K)."""
    p = points[..., None, :]
    lo, hi = boxes[:, :2], boxes[:, 2:]
    inside = torch.minimum(p - lo, hi - p).amin(-1)
    return inside.clamp_min(0.0)
