"""The Franka Emika Panda, 7 joints under joint-velocity control, its kinematics by pytorch-kinematics.

State q (..., 7) joint angles, input u (..., 7) joint velocities: q' = q + dt·u. The chain is
the package's ``panda.urdf``, written from the manufacturer's modified Denavit–Hartenberg table
(a joint's origin RotX(α)·TransX(a)·TransZ(d), then its rotation about z); pytorch-kinematics
loads it and computes the batched forward kinematics with gradients. pytorch-kinematics parses a
joint origin's rotation in float32, so the chain's fixed offsets are rebuilt in float64 from the
file's own numbers: float64 kinematics is then exact to rounding.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from pathlib import Path

import torch
from torch import nn

from torchbr.checks import check_shape
from torchbr.systems.parameters import register

URDF = Path(__file__).with_name("panda.urdf")

#: The published joint limits (rad) and joint-velocity limits (rad/s).
Q_MIN = (-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973)
Q_MAX = (2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973)
V_MAX = (2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61)
#: Franka's "ready" configuration: the flange about 0.31 m ahead of the base and 0.59 m up.
READY = (0.0, -math.pi / 4, 0.0, -3 * math.pi / 4, 0.0, math.pi / 2, math.pi / 4)
FRAMES = ("panda_link0",) + tuple(f"panda_link{i}" for i in range(1, 8)) + ("panda_flange",)
#: Collision spheres along the links: (frame a, frame b, s, radius) for a centre (1 − s)·p_a + s·p_b.
SPHERES = (
    ("panda_link2", "panda_link3", 0.5, 0.08),
    ("panda_link4", "panda_link4", 0.0, 0.08),
    ("panda_link4", "panda_link5", 1 / 3, 0.06),
    ("panda_link4", "panda_link5", 2 / 3, 0.06),
    ("panda_link5", "panda_link5", 0.0, 0.07),
    ("panda_link7", "panda_link7", 0.0, 0.06),
    ("panda_flange", "panda_flange", 0.0, 0.05),
)


def _origin(joint: ET.Element, dtype) -> torch.Tensor:
    """A URDF joint's fixed transform Trans(xyz)·Rot(rpy), from the file's numbers in ``dtype``.

    Returns:
        The homogeneous transform (4, 4).
    """
    origin = joint.find("origin")
    xyz = [float(v) for v in origin.get("xyz", "0 0 0").split()]
    (cr, cp, cy), (sr, sp, sy) = zip(
        *((math.cos(a), math.sin(a)) for a in map(float, origin.get("rpy", "0 0 0").split()))
    )
    rotation = [  # Rz(yaw)·Ry(pitch)·Rx(roll), URDF's convention
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ]
    return torch.tensor([row + [p] for row, p in zip(rotation, xyz)] + [[0.0, 0.0, 0.0, 1.0]], dtype=dtype)


def panda_chain(dtype=torch.float64, device=None):
    """The Panda's serial chain (base ``panda_link0`` to ``panda_flange``) from ``panda.urdf``.

    pytorch-kinematics builds it; each joint's fixed offset is then set from the file in ``dtype``
    (its parser rounds the rotations to float32).

    Args:
        dtype: the chain's dtype.
        device: the chain's device (None: the CPU).

    Returns:
        A ``pytorch_kinematics.SerialChain`` of 7 revolute joints.
    """
    import pytorch_kinematics as pk
    from pytorch_kinematics.transforms import Transform3d

    data = URDF.read_bytes()
    chain = pk.build_chain_from_urdf(data)
    joints = {j.get("name"): j for j in ET.fromstring(data).iter("joint")}
    for name in FRAMES:
        frame = chain.find_frame(name)
        if frame.joint.name in joints:
            frame.joint.offset = Transform3d(matrix=_origin(joints[frame.joint.name], dtype))
        frame.link.offset = None  # no link carries an origin of its own in the file
    return pk.SerialChain(chain, "panda_flange", dtype=dtype, device=device or "cpu")


class Panda(nn.Module):
    """q' = q + dt·u for the Panda's 7 joints; forward kinematics by pytorch-kinematics.

    ``dt`` is a buffer, or a parameter of the module when given as an ``nn.Parameter``. The joint
    and velocity limits are :data:`Q_MIN`, :data:`Q_MAX` and :data:`V_MAX` (buffers ``q_min``,
    ``q_max``, ``v_max``): the velocity limits bound the inputs through a problem's
    ``u_min``/``u_max`` (``Problem(arm, cost, T, u_min=-arm.v_max, u_max=arm.v_max)``), the joint
    limits are a cost's business.
    """

    def __init__(self, dt: float = 0.03):
        super().__init__()
        register(self, "dt", dt, positive=True)
        for name, value in (("q_min", Q_MIN), ("q_max", Q_MAX), ("v_max", V_MAX)):
            self.register_buffer(name, torch.tensor(value, dtype=torch.float64))
        self.state_dim = self.input_dim = 7
        self._chains: dict = {}
        index = {name: i for i, name in enumerate(FRAMES)}
        weights = torch.zeros(len(SPHERES), len(FRAMES), dtype=torch.float64)
        for i, (a, b, s, _) in enumerate(SPHERES):
            weights[i, index[a]] += 1 - s
            weights[i, index[b]] += s
        self.register_buffer("sphere_weights", weights)  # centres = weights @ frame origins
        self.register_buffer("sphere_radii", torch.tensor([r for *_, r in SPHERES], dtype=torch.float64))

    def forward(self, q: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """The next joint angles q + dt·u.

        Args:
            q: joint angles (..., 7).
            u: joint velocities (..., 7).

        Returns:
            q', shape broadcast(q, u).
        """
        check_shape(q, "q", (7,), batch=True)
        check_shape(u, "u", (7,), batch=True)
        return q + self.dt * u

    def frame_positions(self, q: torch.Tensor) -> torch.Tensor:
        """Origins of :data:`FRAMES` (base, links 1–7, flange) in the base frame, (..., 9, 3).

        The chain pytorch-kinematics loads (its fixed offsets S_f and joint order) composed as
        R_f = R_parent·S_f^R·Rz(q_j), p_f = p_parent + R_parent·s_f^p: the same transforms as its
        generic batched FK (a 4×4 product per frame), in a few ops per frame over the whole batch
        (entries first, so each op runs over one long contiguous row), differentiable in q.

        Args:
            q: joint angles (..., 7).

        Returns:
            The origins, (..., 9, 3).

        Raises:
            ValueError: q does not end in 7 entries.
        """
        return self._points(q, None)

    def _points(self, q: torch.Tensor, weights: torch.Tensor | None) -> torch.Tensor:
        """Points ``weights`` (P, 9) @ frame origins (or the origins themselves).

        Returns:
            The points, (..., P, 3) (P = 9 without weights).
        """
        check_shape(q, "q", (7,), batch=True)
        offsets, joints = self._chain_for(q)
        flat = q.reshape(-1, 7).T  # (7, B)
        c, s = torch.cos(flat), torch.sin(flat)
        rotation = offsets[0, :3, :3, None].expand(3, 3, flat.shape[1])  # (3 rows, 3 columns, B)
        position, origins = offsets[0, :3, 3, None].expand(3, flat.shape[1]), []
        for frame, joint in enumerate(joints):
            if frame:
                position = position + (rotation * offsets[frame, None, :3, 3, None]).sum(1)
                rotation = torch.matmul(offsets[frame, :3, :3].T, rotation)  # row i: (S^T R_i)
            if joint >= 0:  # a revolute joint about its frame's z: mix the first two columns
                x, y = rotation[:, 0], rotation[:, 1]
                rotation = torch.stack((c[joint] * x + s[joint] * y, c[joint] * y - s[joint] * x, rotation[:, 2]), 1)
            origins.append(position)
        points = torch.stack(origins)  # (9, 3, B)
        if weights is not None:
            points = (weights.to(q) @ points.reshape(len(origins), -1)).reshape(-1, 3, flat.shape[1])
        return points.permute(2, 0, 1).contiguous().reshape(q.shape[:-1] + points.shape[:2])

    def _chain_for(self, q: torch.Tensor) -> tuple[torch.Tensor, list[int]]:
        """The chain's fixed offsets and joint order, built once per dtype and device.

        Returns:
            The offsets (9, 4, 4) in q's dtype and device, and each frame's joint index (−1: fixed).

        Raises:
            ValueError: a joint of the file does not rotate about its own z.
        """
        key = (q.dtype, q.device)
        if key not in self._chains:
            chain = panda_chain(q.dtype, q.device)
            if not bool((chain.axes == chain.axes.new_tensor([0.0, 0.0, 1.0])).all()):
                raise ValueError("panda.urdf: every joint must rotate about its own z")
            eye = torch.eye(4, dtype=q.dtype, device=q.device)[None]
            pairs = zip(chain.link_offsets, chain.joint_offsets)
            offsets = torch.cat([(eye if lo is None else lo) @ (eye if jo is None else jo) for lo, jo in pairs])
            self._chains[key] = (offsets, chain.joint_indices.tolist())
        return self._chains[key]

    def flange_position(self, q: torch.Tensor) -> torch.Tensor:
        """The flange's position p(q) in the base frame.

        Args:
            q: joint angles (..., 7).

        Returns:
            p(q), (..., 3).
        """
        return self.frame_positions(q)[..., -1, :]

    def sphere_centers(self, q: torch.Tensor) -> torch.Tensor:
        """Centres of the collision spheres :data:`SPHERES` (radii ``sphere_radii``).

        Args:
            q: joint angles (..., 7).

        Returns:
            The centres, (..., 7, 3).
        """
        return self._points(q, self.sphere_weights)
