"""Plain callables as the package's modules.

Dynamics f(x, u) and costs c(x, u), c_T(x) as MPPI code writes them
(:meth:`torchbr.Problem.from_functions`), optionally of one flat batch dim.
"""

from __future__ import annotations

import torch
from torch import nn


def on_a_flat_batch(fn):
    """``fn`` of one flat batch dim (arguments (K, k) → (K, …)) as a function that broadcasts.

    Its arguments' leading dims are broadcast and flattened to K for the call, the result's restored.

    Args:
        fn: the function of flat batches.

    Returns:
        The broadcasting function.
    """

    def broadcasting(*args):
        lead = torch.broadcast_shapes(*(a.shape[:-1] for a in args))
        out = fn(*(a.expand(lead + a.shape[-1:]).reshape(-1, a.shape[-1]) for a in args))
        return out.reshape(lead + out.shape[1:])

    return broadcasting


class FunctionDynamics(nn.Module):
    """A dynamics module around a callable ``f(x, u)`` with the given dimensions.

    Args:
        fn: f(x, u) → x', broadcasting x (..., n) against u (..., m).
        state_dim: n, the size of a state.
        input_dim: m, the size of an input.
        flat: ``fn`` takes one flat batch dim instead (:func:`on_a_flat_batch`).

    Raises:
        TypeError: ``fn`` is not callable.
    """

    def __init__(self, fn, state_dim: int, input_dim: int, flat: bool = False):
        super().__init__()
        if not callable(fn):
            raise TypeError(f"dynamics: expected a callable f(x, u), got {type(fn).__name__}")
        self.fn, self.state_dim, self.input_dim = on_a_flat_batch(fn) if flat else fn, int(state_dim), int(input_dim)

    def forward(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """f(x, u).

        Args:
            x: states (..., n).
            u: inputs (..., m).

        Returns:
            The next states, as ``fn`` returns them.
        """
        return self.fn(x, u)

    __call__ = forward  # the function itself: no module hooks to run


class FunctionCost(nn.Module):
    """A cost module around callables ``stage(x, u)`` and ``terminal(x)`` (None: a zero terminal cost).

    Args:
        stage: c(x, u) → (...).
        terminal: c_T(x) → (...), or None (zero).
        flat: the callables take one flat batch dim instead (:func:`on_a_flat_batch`).

    Raises:
        TypeError: ``stage`` or ``terminal`` (when given) is not callable.
    """

    def __init__(self, stage, terminal=None, flat: bool = False):
        super().__init__()
        for name, fn in (("stage_cost", stage), ("terminal_cost", terminal)):
            if fn is not None and not callable(fn):
                raise TypeError(f"{name}: expected a callable, got {type(fn).__name__}")
        wrap = on_a_flat_batch if flat else (lambda fn: fn)
        self.stage_fn, self.terminal_fn = wrap(stage), None if terminal is None else wrap(terminal)

    def stage(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """c(x, u).

        Args:
            x: states (..., n).
            u: inputs (..., m).

        Returns:
            The stage cost, as ``stage`` returns it.
        """
        return self.stage_fn(x, u)

    def terminal(self, x: torch.Tensor) -> torch.Tensor:
        """c_T(x), or zeros (...) without a terminal cost.

        Args:
            x: states (..., n).

        Returns:
            The terminal cost, shape (...).
        """
        return x.new_zeros(x.shape[:-1]) if self.terminal_fn is None else self.terminal_fn(x)
