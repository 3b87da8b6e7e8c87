"""torchbr: robust control under state-estimation error through bounded rationality.

Batched, differentiable torch modules for dynamics, costs, bounded-rational policies whose
inverse temperature β is a tensor, closed-loop simulation with estimation error and exact
linear-Gaussian analytics.
"""

from torchbr.analytic import closed_loop_moments, expected_cost, expected_kl
from torchbr.costs import QuadraticCost
from torchbr.estimation import GaussianError, ReplayError
from torchbr.filters import ExtendedKalmanFilter, KalmanFilter
from torchbr.policies import (
    LQBR,
    LQR,
    SVMPC,
    GradientMPC,
    ImportanceSampling,
    LinearGaussianPolicy,
    gibbs_sequence,
    lqr_input_prior,
)
from torchbr.problem import Problem
from torchbr.simulate import Trajectories, simulate
from torchbr.summary import CostSummary
from torchbr.systems import LinearSystem, PlanarQuadrotor, linearize
from torchbr.tables import cost_table

__all__ = [
    "PlanarQuadrotor",
    "LinearSystem",
    "linearize",
    "QuadraticCost",
    "Problem",
    "LQR",
    "LQBR",
    "LinearGaussianPolicy",
    "lqr_input_prior",
    "GaussianError",
    "ReplayError",
    "KalmanFilter",
    "ExtendedKalmanFilter",
    "gibbs_sequence",
    "ImportanceSampling",
    "SVMPC",
    "GradientMPC",
    "expected_cost",
    "expected_kl",
    "closed_loop_moments",
    "cost_table",
    "simulate",
    "Trajectories",
    "CostSummary",
]
__version__ = "0.1.0"
