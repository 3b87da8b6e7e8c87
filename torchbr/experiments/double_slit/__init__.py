"""The paper's double slit (Fig. 1), offline and in closed loop: ``torchbr experiment=double_slit``
(``double_slit_closed_loop`` adds the closed loop; ``task.*`` are the arguments of
:func:`runner_task`).

Prior roll-outs of the single integrator (u_t ~ N(0, 0.0008 I), 100 steps from (0.15, 0.4)) are
drawn in batches until N reach the goal; every other roll-out crashes or never arrives and has
infinite cost, so its weight is zero for every β. For each β the successes are weighted by
exp(−β·cost), self-normalised: P(wide slit), the weighted mean path length and the effective
sample size.

- :mod:`.scene`: the geometry, the problem and its prior, the route of a path;
- :mod:`.rollouts`: the prior roll-outs at scale (:func:`prior_rollouts`);
- :mod:`.study`: the routes' weights, the closed loop, the figure and the runner's task.
"""

from torchbr.experiments.double_slit.rollouts import Rollouts, prior_rollouts
from torchbr.experiments.double_slit.scene import (
    DOUBLE_SLIT_GOAL,
    DOUBLE_SLIT_OBSTACLES,
    DOUBLE_SLIT_START,
    NARROW_SLIT,
    WALL_X,
    WIDE_SLIT,
    DoubleSlit,
    crossing_height,
    double_slit,
    goal_drift_proposal,
    through,
)
from torchbr.experiments.double_slit.study import (
    ClosedLoopTable,
    RouteTable,
    closed_loop_study,
    double_slit_figure,
    format_closed_loop,
    route_rows,
    route_statistics,
    runner_task,
)

__all__ = [
    "ClosedLoopTable",
    "DOUBLE_SLIT_GOAL",
    "DOUBLE_SLIT_OBSTACLES",
    "DOUBLE_SLIT_START",
    "DoubleSlit",
    "NARROW_SLIT",
    "RouteTable",
    "Rollouts",
    "WALL_X",
    "WIDE_SLIT",
    "closed_loop_study",
    "crossing_height",
    "double_slit",
    "double_slit_figure",
    "format_closed_loop",
    "goal_drift_proposal",
    "prior_rollouts",
    "route_rows",
    "route_statistics",
    "runner_task",
    "through",
]
