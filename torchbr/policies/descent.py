"""Gradient descent on input sequences: ``torch.optim`` optimisers by name, a geometric learning
rate schedule, and Adam's update written out for the engines that run it themselves."""

from __future__ import annotations

from typing import Callable

import torch

#: torch.optim.Adam's defaults, which the compiled and native SV-MPC engines use too.
ADAM_BETAS, ADAM_EPS = (0.9, 0.999), 1e-8

_OPTIMIZERS = {
    "adam": torch.optim.Adam,
    "adamw": torch.optim.AdamW,
    "sgd": torch.optim.SGD,
    "rmsprop": torch.optim.RMSprop,
    "adagrad": torch.optim.Adagrad,
}


def make_optimizer(spec, params: list[torch.Tensor], lr: float) -> torch.optim.Optimizer:
    """A ``torch.optim`` optimiser from a name (adam, adamw, sgd, rmsprop, adagrad), a class, or a
    callable ``(params, lr) -> Optimizer``."""
    if isinstance(spec, str):
        if spec.lower() not in _OPTIMIZERS:
            raise ValueError(f"optimizer: expected one of {sorted(_OPTIMIZERS)} or a torch.optim class, got {spec!r}")
        return _OPTIMIZERS[spec.lower()](params, lr=lr)
    if callable(spec):
        return spec(params, lr=lr)
    raise TypeError(f"optimizer: expected a name, a torch.optim class or a callable, got {type(spec).__name__}")


def check_optimizer(optimizer, lr: float) -> None:
    """``optimizer`` and ``lr`` as :func:`make_optimizer` takes them, checked once up front."""
    if not lr > 0:
        raise ValueError(f"lr: expected a positive learning rate, got {lr!r}")
    make_optimizer(optimizer, [torch.zeros(1, requires_grad=True)], lr)


def is_adam(optimizer) -> bool:
    """Whether ``optimizer`` names or is ``torch.optim.Adam`` (which the fast engines run themselves)."""
    return optimizer is torch.optim.Adam or (isinstance(optimizer, str) and optimizer.lower() == "adam")


def unrolls(optimizer) -> bool:
    """Whether :func:`descend_unrolled` runs ``optimizer`` (Adam or SGD, by name or class)."""
    return (
        is_adam(optimizer)
        or optimizer is torch.optim.SGD
        or (isinstance(optimizer, str) and optimizer.lower() == "sgd")
    )


def lr_gamma(iterations: int, lr_decay: float) -> float:
    """The per-iteration factor γ of a learning rate that falls geometrically by ``lr_decay`` over
    ``iterations`` steps: step k (from 0) runs at lr·γ^k, the last one at lr·lr_decay."""
    return lr_decay ** (1.0 / (iterations - 1)) if iterations > 1 else 1.0


def descend(
    U: torch.Tensor,
    direction: Callable[[torch.Tensor], torch.Tensor],
    iterations: int,
    optimizer,
    lr: float,
    lr_decay: float = 1.0,
) -> torch.Tensor:
    """Run ``iterations`` optimiser steps on a copy of U along ``direction(U)`` (an ascent direction),
    the learning rate falling geometrically by ``lr_decay`` over the run."""
    U = U.detach().clone().requires_grad_(True)
    opt = make_optimizer(optimizer, [U], lr)
    schedule = torch.optim.lr_scheduler.ExponentialLR(opt, lr_gamma(iterations, lr_decay)) if lr_decay != 1 else None
    for _ in range(iterations):
        U.grad = -direction(U.detach())
        opt.step()
        if schedule is not None:
            schedule.step()
    return U.detach()


def descend_unrolled(
    U: torch.Tensor,
    direction: Callable[[torch.Tensor, bool], torch.Tensor],
    iterations: int,
    optimizer,
    lr: float,
    lr_decay: float = 1.0,
    last: int | None = None,
) -> torch.Tensor:
    """``iterations`` steps of Adam (or SGD) on U along ``direction(U, graph)`` (an ascent
    direction), written in torch ops so that the result is differentiable through every step: the
    same numbers as :func:`descend` to rounding, with a graph to whatever the direction and U0
    depend on (second derivatives of a cost included, :func:`cost_gradient`).

    Args:
        U: the initial sequences (..., S, m).
        direction: (U, graph) → the ascent direction, U's shape; with ``graph`` False it may drop
            its graph (a truncated step).
        iterations: the number of steps.
        optimizer: ``"adam"`` (or ``torch.optim.Adam``) or ``"sgd"`` (or ``torch.optim.SGD``).
        lr: the learning rate of the first step.
        lr_decay: the last step's learning rate over the first's (a geometric schedule).
        last: keep the graph of the last ``last`` steps only (truncated back-propagation: the
            earlier steps, and U0's dependence, are detached); None: every step.

    Returns:
        The descended sequences (..., S, m), with their graph.

    Raises:
        ValueError: ``optimizer`` is neither Adam nor SGD.
    """
    sgd = not is_adam(optimizer)
    if not unrolls(optimizer):
        raise ValueError(f"optimizer: a differentiable descent runs Adam or SGD, got {optimizer!r}")
    schedule, gamma = adam_schedule(iterations, lr, lr_decay, U), lr_gamma(iterations, lr_decay)
    first = 0 if last is None else max(iterations - last, 0)
    m, v = torch.zeros_like(U), torch.zeros_like(U)
    U = U.detach() if first else U
    for k in range(iterations):
        graph = k >= first
        grad = -direction(U, graph)
        if sgd:
            U = U - lr * gamma**k * grad
        else:
            U, m, v = adam_update(U, m, v, grad, schedule[k])
        if not graph:
            U, m, v = U.detach(), m.detach(), v.detach()
    return U


def cost_gradient(cost: Callable[[torch.Tensor], torch.Tensor], U: torch.Tensor, graph: bool) -> torch.Tensor:
    """∇_U Σ cost(U) (U's shape) by autograd, with its own graph (``create_graph``) when ``graph``
    (then differentiable in U and in whatever the cost depends on), else detached.

    Args:
        cost: U (..., S, m) → the costs (...).
        U: the sequences (..., S, m).
        graph: whether the gradient keeps a graph.

    Returns:
        The gradient, U's shape.
    """
    with torch.enable_grad():
        V = U if graph and U.requires_grad else U.detach().requires_grad_(True)
        (grad,) = torch.autograd.grad(cost(V).sum(), V, create_graph=graph)
    return grad


def adam_schedule(iterations: int, lr: float, lr_decay: float, like: torch.Tensor) -> torch.Tensor:
    """Per iteration k = 1 … K, Adam's step size lr_k/(1 − β₁ᵏ) and √(1 − β₂ᵏ): (K, 2), dtype and
    device of ``like``, so that :func:`adam_update` reproduces ``torch.optim.Adam``."""
    k = torch.arange(1, iterations + 1, dtype=torch.float64)
    lr_k = lr * lr_gamma(iterations, lr_decay) ** (k - 1)
    rows = torch.stack((lr_k / (1.0 - ADAM_BETAS[0] ** k), (1.0 - ADAM_BETAS[1] ** k).sqrt()), -1)
    return rows.to(dtype=like.dtype, device=like.device)


def adam_update(U, m, v, grad, schedule_k):
    """One Adam step on U with moments (m, v) for the descent gradient ``grad``; ``schedule_k`` a
    row of :func:`adam_schedule`. Returns (U, m, v) as ``torch.optim.Adam`` leaves them."""
    m = torch.lerp(m, grad, 1.0 - ADAM_BETAS[0])
    v = v * ADAM_BETAS[1] + (1.0 - ADAM_BETAS[1]) * grad * grad
    return U - schedule_k[0] * m / (v.sqrt() / schedule_k[1] + ADAM_EPS), m, v
