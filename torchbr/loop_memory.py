"""How much memory closed loops take.

The numbers per loop that :func:`torchbr.simulate` keeps and works with, and whether the states of a
batch fit a budget (the rule of ``keep=None``).
"""

from __future__ import annotations

from torchbr.problem import Problem


def states_numbers(problem: Problem, steps: int | None) -> int:
    """Numbers per closed loop in the states, estimates, inputs and costs of ``keep="states"``.

    Returns:
        (T + 1)(2n + m + 1), T the number of steps simulated.
    """
    T, n, m = steps or problem.horizon, problem.state_dim, problem.input_dim
    return (T + 1) * (2 * n + m + 1)


def states_fit(problem: Problem, loops: int, element_size: int, budget: int, steps: int | None = None) -> bool:
    """Whether what ``keep="states"`` returns for ``loops`` closed loops fits in ``budget`` bytes.

    The loops are trials × cells of ``element_size``-byte numbers: the rule of ``keep=None``.

    Args:
        problem: gives the horizon and the state and input sizes.
        loops: the number of closed loops (trials × cells).
        element_size: the bytes per number (8 for float64).
        budget: the memory budget in bytes.
        steps: the receding horizon's steps, or None (the problem's horizon).

    Returns:
        True when the states, estimates, inputs and costs fit in the budget.
    """
    return element_size * states_numbers(problem, steps) * loops <= budget


def per_loop(problem: Problem, keep: str, steps: int | None) -> int:
    """Working numbers per closed loop while simulating with ``keep``.

    The kept outputs, and about 8n live temporaries per step (x, x̂, u, the cost and their
    intermediates) beside them.

    Returns:
        The number of working numbers per closed loop.
    """
    T, n = steps or problem.horizon, problem.state_dim
    kept = {"states": states_numbers(problem, steps), "costs": T + 1, "totals": 2, "summary": 4}[keep]
    return kept if keep == "states" else kept + 8 * n
