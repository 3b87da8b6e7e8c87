"""Costs: ``stage(x, u)`` and ``terminal(x)`` as batched ``nn.Module``s.

- :class:`QuadraticCost`: the LQR cost with the ½ convention (:mod:`.quadratic`);
- :class:`PathLengthCost`: the double slit's path length to an absorbing goal (:mod:`.path_length`);
- :class:`ArmReachCost`: the planar arm's reach with a collision penalty (:mod:`.arm_reach`);
- :class:`PandaReachCost`: the Panda's reach around spheres inside its joint limits (:mod:`.panda_reach`).
"""

from torchbr.costs.arm_reach import ArmReachCost
from torchbr.costs.panda_reach import PandaReachCost
from torchbr.costs.path_length import PathLengthCost
from torchbr.costs.quadratic import QuadraticCost

__all__ = ["ArmReachCost", "PandaReachCost", "PathLengthCost", "QuadraticCost"]
