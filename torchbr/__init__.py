"""torchbr: robust control under state-estimation error through bounded rationality.

Batched, differentiable torch modules for dynamics, costs, bounded-rational policies whose
inverse temperature β is a tensor, closed-loop simulation with estimation error and exact
linear-Gaussian analytics.
"""

from __future__ import annotations

import importlib

#: Each public name and the module that defines it: imported on first use, so that ``import torchbr``
#: (and the ``torchbr`` command's help and errors) do not wait for torch and the package to load.
_EXPORTS = {
    "PlanarQuadrotor": "torchbr.systems",
    "LinearSystem": "torchbr.systems",
    "linearize": "torchbr.systems",
    "QuadraticCost": "torchbr.costs",
    "Problem": "torchbr.problem",
    "Setup": "torchbr.setup",
    "LQR": "torchbr.policies",
    "LQBR": "torchbr.policies",
    "lq_trajectory": "torchbr.policies",
    "LinearGaussianPolicy": "torchbr.policies",
    "lqr_input_prior": "torchbr.policies",
    "GaussianError": "torchbr.estimation",
    "ReplayError": "torchbr.estimation",
    "KalmanFilter": "torchbr.filters",
    "ExtendedKalmanFilter": "torchbr.filters",
    "gibbs_sequence": "torchbr.policies",
    "ImportanceSampling": "torchbr.policies",
    "SVMPC": "torchbr.policies",
    "GradientMPC": "torchbr.policies",
    "expected_cost": "torchbr.analytic",
    "expected_kl": "torchbr.analytic",
    "closed_loop_moments": "torchbr.analytic",
    "cost_table": "torchbr.tables",
    "simulate": "torchbr.closed_loop",
    "Trajectories": "torchbr.closed_loop",
    "CostSummary": "torchbr.summary",
    "tune_beta": "torchbr.tune",
    "Tuning": "torchbr.tune",
}
__all__ = list(_EXPORTS)


def __getattr__(name: str):
    """A public name (imported from its module on first use) or a submodule (``torchbr.bounds``)."""
    if name in _EXPORTS:
        value = getattr(importlib.import_module(_EXPORTS[name]), name)
    elif not name.startswith("__"):
        try:
            value = importlib.import_module(f"torchbr.{name}")
        except ModuleNotFoundError as exc:
            if exc.name != f"torchbr.{name}":
                raise
            raise AttributeError(f"module 'torchbr' has no attribute {name!r}") from None
    else:
        raise AttributeError(f"module 'torchbr' has no attribute {name!r}")
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))


__version__ = "0.1.0"
