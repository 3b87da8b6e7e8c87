"""Dynamics: x_{t+1} = f(x_t, u_t) as batched ``nn.Module``s."""

from torchbr.systems.linear import LinearSystem, linearize
from torchbr.systems.quadrotor import PlanarQuadrotor

__all__ = ["LinearSystem", "linearize", "PlanarQuadrotor"]
