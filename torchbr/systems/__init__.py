"""Dynamics: x_{t+1} = f(x_t, u_t) as batched ``nn.Module``s."""

from torchbr.systems.linear import LinearSystem, linearize
from torchbr.systems.panda import Panda
from torchbr.systems.quadrotor import PlanarQuadrotor
from torchbr.systems.workspace import BoxWorkspace, segment_box_entry

__all__ = ["LinearSystem", "linearize", "Panda", "PlanarQuadrotor", "BoxWorkspace", "segment_box_entry"]
