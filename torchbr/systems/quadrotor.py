"""Planar quadrotor in the Y-Z plane, discretised by explicit Euler."""

from __future__ import annotations

import torch
from torch import nn

from torchbr.checks import check_shape
from torchbr.systems.parameters import register


class PlanarQuadrotor(nn.Module):
    """Planar quadrotor x_{t+1} = x_t + dt·ẋ(x_t, u_t).

    State x = (y, z, θ, ẏ, ż, θ̇), shape (..., 6); input u = (thrust F, moment M), shape (..., 2);
    leading dimensions broadcast. The continuous dynamics are
    ÿ = −F sin θ / mass, z̈ = F cos θ / mass − gravity, θ̈ = M / inertia.
    The defaults are the Crazyflie 2.0 of the paper (SI units). Each parameter is a number or a
    0-dim tensor; one given as an ``nn.Parameter`` is a parameter of the module (learned through
    the dynamics, ``linearize`` and every differentiable controller), any other a buffer.

    Args:
        dt: the Euler step in seconds, positive.
        mass: in kg, positive.
        gravity: the gravitational acceleration in m/s².
        inertia: the moment of inertia about the axis normal to the Y-Z plane in kg·m², positive.

    Raises:
        ValueError: ``dt``, ``mass`` or ``inertia`` is not positive.
        TypeError: a parameter is neither a number nor a tensor (None, say).
    """

    state_dim = 6
    input_dim = 2

    def __init__(self, dt: float = 0.3, mass: float = 0.03, gravity: float = 9.82, inertia: float = 1.43e-5):
        super().__init__()
        for name, value in (("dt", dt), ("mass", mass), ("gravity", gravity), ("inertia", inertia)):
            register(self, name, value, positive=name != "gravity")

    def derivative(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """ẋ(x, u), shape broadcast(x, u)[:-1] + (6,).

        Args:
            x: states (..., 6).
            u: inputs (..., 2), broadcasting with x's leading dims.

        Returns:
            ẋ = (ẏ, ż, θ̇, ÿ, z̈, θ̈), shape broadcast(x, u)[:-1] + (6,).

        Raises:
            ValueError: ``x`` does not end in 6 entries or ``u`` in 2.
        """
        check_shape(x, "x", (6,), batch=True)
        check_shape(u, "u", (2,), batch=True)
        batch = torch.broadcast_shapes(x.shape[:-1], u.shape[:-1])
        x, u = x.expand(batch + (6,)), u.expand(batch + (2,))
        theta, vel = x[..., 2], x[..., 3:]
        thrust, moment = u[..., 0], u[..., 1]
        acc = torch.stack(
            (
                -thrust * torch.sin(theta) / self.mass,
                thrust * torch.cos(theta) / self.mass - self.gravity,
                moment / self.inertia,
            ),
            dim=-1,
        )
        return torch.cat((vel, acc), dim=-1)

    def forward(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """Next state x + dt·ẋ(x, u), shape broadcast(x, u)[:-1] + (6,).

        Args:
            x: states (..., 6).
            u: inputs (..., 2), broadcasting with x's leading dims.

        Returns:
            The next states, shape broadcast(x, u)[:-1] + (6,).

        Raises:
            ValueError: ``x`` does not end in 6 entries or ``u`` in 2.
        """
        dx = self.derivative(x, u)
        return x + self.dt * dx

    def vjp(self, x: torch.Tensor, u: torch.Tensor, adjoint: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(∂f/∂x)ᵀλ and (∂f/∂u)ᵀλ at (x, u) for λ = ``adjoint`` (..., 6), by hand (no autograd).

        Args:
            x: states (..., 6).
            u: inputs (..., 2).
            adjoint: λ (..., 6), broadcasting with x and u.

        Returns:
            ((∂f/∂x)ᵀλ (..., 6), (∂f/∂u)ᵀλ (..., 2)).
        """
        theta, thrust = x[..., 2], u[..., 0]
        s, c = torch.sin(theta), torch.cos(theta)
        l_y, l_z, l_th, l_vy, l_vz, l_w = adjoint.unbind(-1)
        k = self.dt / self.mass
        grad_x = torch.stack(
            (
                l_y,
                l_z,
                l_th - k * thrust * (c * l_vy + s * l_vz),
                self.dt * l_y + l_vy,
                self.dt * l_z + l_vz,
                self.dt * l_th + l_w,
            ),
            dim=-1,
        )
        grad_u = torch.stack((k * (c * l_vz - s * l_vy), (self.dt / self.inertia) * l_w), dim=-1)
        return grad_x, grad_u

    def hover_input(self, dtype: torch.dtype = torch.float64, device=None) -> torch.Tensor:
        """The input (mass·gravity, 0) that holds any level state still, shape (2,).

        Args:
            dtype: the result's dtype.
            device: the result's device; None: the default device.

        Returns:
            (mass·gravity, 0), shape (2,).
        """
        weight = (self.mass * self.gravity).to(dtype=dtype, device=device)
        return torch.stack((weight, torch.zeros_like(weight)))

    def extra_repr(self) -> str:
        """The physical constants, for the module's repr.

        Returns:
            ``"dt=…, mass=…, gravity=…, inertia=…"``.
        """
        return ", ".join(f"{k}={float(getattr(self, k).detach()):g}" for k in ("dt", "mass", "gravity", "inertia"))
