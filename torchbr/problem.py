"""A finite-horizon optimal control problem: dynamics, cost and horizon."""

from __future__ import annotations

import math

import torch
from torch import nn

from torchbr.checks import as_tensor, broadcast_batch, check_shape
from torchbr.distributions import broadcast_stack
from torchbr.functions import FunctionCost, FunctionDynamics
from torchbr.protocols import check_system, is_linear, is_quadratic

#: Sequences per step (the batch of x0 broadcast with the inputs') up to which
#: :meth:`Problem.sequence_cost` stacks the states and costs all steps in one call.
STACKED_COST_MAX = 2048

#: Steps per pass of :meth:`Problem.looped_cost`'s loop: a compiled graph holds this many steps
#: (and one more), and one command pays the loop's overhead ⌈T/chunk⌉ times; horizons up to twice
#: this are unrolled instead.
LOOP_CHUNK = 8


class Problem(nn.Module):
    """Minimise Σ_{t<T} c_t(x_t, u_t) + c_T(x_T) subject to x_{t+1} = f(x_t, u_t).

    ``dynamics`` maps (x (..., n), u (..., m)) to (..., n), broadcasting, with integer
    ``state_dim`` and ``input_dim`` (:class:`torchbr.protocols.Dynamics`); ``cost`` has
    ``stage(x, u)`` and ``terminal(x)`` (:class:`torchbr.protocols.Cost`); ``horizon`` T is the
    number of inputs. ``u_min``/``u_max`` (numbers or (m,) tensors; either may be None) bound the
    inputs: the plant saturates there, and every roll-out, controller and ``simulate`` applies it.
    Both modules are probed once here on a small batch, so a module that does not fit fails now,
    saying what is missing, not later inside a controller.

    Args:
        dynamics: f, a module (x (..., n), u (..., m)) → (..., n) with integer ``state_dim`` n and
            ``input_dim`` m.
        cost: a module with ``stage(x, u)`` → (...) and ``terminal(x)`` → (...).
        horizon: T, the number of inputs, a positive integer.
        u_min: the lower input bound, a number or an (m,) tensor, or None (unbounded below).
        u_max: the upper input bound, a number or an (m,) tensor, or None (unbounded above).

    Raises:
        TypeError: ``dynamics`` lacks integer ``state_dim``/``input_dim`` or is not callable, ``cost``
            lacks ``stage`` or ``terminal``, or a bound is neither a tensor nor convertible to one.
        ValueError: ``horizon`` is not a positive integer; the cost's sizes differ from the dynamics'
            or a module fails, updates its input in place or returns the wrong shape on the probe
            batch; a bound is neither a number nor of shape (m,); or u_min ≥ u_max in some coordinate.
    """

    def __init__(self, dynamics: nn.Module, cost: nn.Module, horizon: int, u_min=None, u_max=None):
        super().__init__()
        if isinstance(horizon, bool) or not isinstance(horizon, int) or horizon < 1:
            raise ValueError(f"horizon: expected a positive integer, got {horizon!r}")
        check_system(dynamics, cost)
        self.dynamics = dynamics
        self.cost = cost
        self.horizon = horizon
        for name, bound in (("u_min", u_min), ("u_max", u_max)):
            value = None if bound is None else as_tensor(bound, name)
            if value is not None and value.shape not in ((), (dynamics.input_dim,)):
                raise ValueError(
                    f"{name}: expected a number or shape ({dynamics.input_dim},), got {tuple(value.shape)}"
                )
            self.register_buffer(name, None if value is None else value.expand(dynamics.input_dim).clone())
        if self.u_min is not None and self.u_max is not None and not bool((self.u_min < self.u_max).all()):
            raise ValueError(
                f"u_min, u_max: expected u_min < u_max, got {self.u_min.tolist()} and {self.u_max.tolist()}"
            )

    @classmethod
    def from_functions(
        cls,
        dynamics,
        stage_cost,
        terminal_cost=None,
        *,
        state_dim: int,
        input_dim: int,
        horizon: int,
        flat: bool = False,
        u_min=None,
        u_max=None,
    ) -> "Problem":
        """A problem from plain callables, as MPPI code writes them (also :meth:`from_callables`).

        ``dynamics(x, u)`` → x', ``stage_cost(x, u)`` → (...) and optionally ``terminal_cost(x)`` →
        (...) (default 0), each broadcasting x (..., n) against u (..., m) like torch ops; input bounds
        as for ``Problem``. ``flat=True`` takes functions of one flat batch, as pytorch_mppi's are
        written (x (K, n), u (K, m) → (K, n) or (K,), with ``x[:, 0].view(-1, 1)`` and
        ``torch.cat(..., dim=1)``): each call's arguments are broadcast, their leading dims flattened
        to K and restored on the result, on every engine.

        Args:
            dynamics: f(x, u) → x' (..., n).
            stage_cost: c(x, u) → (...).
            terminal_cost: c_T(x) → (...), or None (a zero terminal cost).
            state_dim: n, the size of a state.
            input_dim: m, the size of an input.
            horizon: T, the number of inputs.
            flat: the functions take one flat batch dim (pytorch_mppi's form).
            u_min: the lower input bound, a number or an (m,) tensor, or None.
            u_max: the upper input bound, a number or an (m,) tensor, or None.

        Returns:
            The :class:`Problem` around the callables.

        Raises:
            TypeError: a function is not callable, or a bound is neither a tensor nor convertible to one.
            ValueError: as for ``Problem``: a bad horizon or bound, or a function that fails or returns
                the wrong shape on the probe batch.
        """
        dynamics = FunctionDynamics(dynamics, state_dim, input_dim, flat)
        return cls(dynamics, FunctionCost(stage_cost, terminal_cost, flat), horizon, u_min, u_max)

    from_callables = from_functions

    @property
    def state_dim(self) -> int:
        """n, the size of a state (the dynamics')."""
        return self.dynamics.state_dim

    @property
    def input_dim(self) -> int:
        """m, the size of an input (the dynamics')."""
        return self.dynamics.input_dim

    @property
    def is_linear_quadratic(self) -> bool:
        """Whether the dynamics declare the linear form (A, B) and the cost the quadratic one.

        The quadratic form is Q, R, Qf, x_ref, u_ref; see :mod:`torchbr.protocols`.
        """
        n, m = self.state_dim, self.input_dim
        return is_linear(self.dynamics, n, m) and is_quadratic(self.cost, n, m)

    @property
    def gradient_method(self) -> str:
        """How :meth:`cost_and_grad` differentiates: "adjoint" or "autograd".

        "adjoint": the dynamics' ``vjp`` and the cost's gradients, a hand-fused sweep (unbounded inputs
        only); "autograd" otherwise.
        """
        fused = all(
            callable(getattr(obj, name, None))
            for obj, name in ((self.dynamics, "vjp"), (self.cost, "stage_grad"), (self.cost, "terminal_grad"))
        )
        return "adjoint" if fused and not self.bounded else "autograd"

    @property
    def bounded(self) -> bool:
        """Whether the inputs have bounds (``u_min`` or ``u_max``)."""
        return self.u_min is not None or self.u_max is not None

    def saturate(self, u: torch.Tensor) -> torch.Tensor:
        """The inputs u clamped to [u_min, u_max] coordinatewise (unchanged without bounds), any shape (..., m).

        Args:
            u: inputs (..., m).

        Returns:
            The clamped inputs, shape of u.
        """
        if not self.bounded:
            return u
        lo = None if self.u_min is None else self.u_min.to(u)
        hi = None if self.u_max is None else self.u_max.to(u)
        return torch.clamp(u, lo, hi)

    def require_linear_quadratic(self, who: str) -> None:
        """Check that the problem is linear-quadratic without input bounds, for an exact method.

        Args:
            who: the method's name, for the messages.

        Raises:
            ValueError: the inputs have bounds (the closed form would ignore them).
            TypeError: the dynamics are not linear (A, B) or the cost not quadratic.
        """
        if self.bounded:
            raise ValueError(
                f"problem: {who} is exact only without input bounds; u_min/u_max make its closed form "
                f"inexact (it would ignore them), so use a sampling controller on a bounded problem"
            )
        if not self.is_linear_quadratic:
            raise TypeError(
                f"problem: {who} needs linear dynamics (tensors A, B) with a quadratic cost (Q, R, Qf, x_ref, u_ref), "
                f"got {type(self.dynamics).__name__} with {type(self.cost).__name__}"
            )

    def rollout(self, x0: torch.Tensor, inputs: torch.Tensor, t0: int = 0) -> torch.Tensor:
        """States (..., S+1, n) from x0 (..., n) under inputs (..., S, m) applied from step t0.

        The inputs are saturated first.

        Args:
            x0: initial states (..., n).
            inputs: input sequences (..., S, m), whose leading dims broadcast with x0's.
            t0: the step of the first input (the dynamics are time-invariant: the states do not depend
                on it).

        Returns:
            The states x_0 … x_S, shape (..., S+1, n).

        Raises:
            ValueError: ``x0`` does not end in n entries or ``inputs`` in (S, m).
        """
        check_shape(x0, "x0", (self.state_dim,), batch=True)
        check_shape(inputs, "inputs", (None, self.input_dim), batch=True)
        return self._stacked_states(x0, self.saturate(inputs))

    def _stacked_states(self, x0: torch.Tensor, inputs: torch.Tensor) -> torch.Tensor:
        states = [x0]
        for u in inputs.unbind(-2):
            states.append(self.dynamics(states[-1], u))
        return broadcast_stack(states, -2)

    def sequence_cost(self, x0: torch.Tensor, inputs: torch.Tensor) -> torch.Tensor:
        """Open-loop cost C_t(x, U) of the remaining inputs (..., T−t, m) from x (..., n), shape (...).

        Σ_s c_s(x_s, u_s) + c_T(x_T): stage costs of the given inputs, then the terminal cost.
        Above :data:`STACKED_COST_MAX` sequences the cost accumulates during the roll-out (no state
        is kept: memory traffic dominates there); up to it the states are stacked and each cost
        term is one call over all steps (per-call overhead dominates there). A cost with a
        ``sequence_cost(x, U)`` method evaluates whole sequences itself.

        Args:
            x0: states x (..., n).
            inputs: the remaining inputs U (..., T−t, m), saturated first; leading dims broadcast with x's.

        Returns:
            C_t(x, U), shape the broadcast of the leading dims (...).

        Raises:
            ValueError: ``x0`` does not end in n entries, ``inputs`` not in (S, m), or the batch shapes
                do not broadcast.
        """
        if callable(getattr(self.cost, "sequence_cost", None)):
            return self.cost.sequence_cost(x0, self.saturate(inputs))
        check_shape(x0, "x0", (self.state_dim,), batch=True)
        check_shape(inputs, "inputs", (None, self.input_dim), batch=True)
        inputs = self.saturate(inputs)
        if math.prod(broadcast_batch(x0=x0.shape[:-1], inputs=inputs.shape[:-2])) <= STACKED_COST_MAX:
            states = self._stacked_states(x0, inputs)
            return self.cost.stage(states[..., :-1, :], inputs).sum(-1) + self.cost.terminal(states[..., -1, :])
        x, total = x0, 0.0
        for u in inputs.unbind(-2):
            total = total + self.cost.stage(x, u)
            x = self.dynamics(x, u)
        return total + self.cost.terminal(x)

    def masked_cost(self, x0: torch.Tensor, inputs, on: torch.Tensor) -> torch.Tensor:
        """Σ_s c(x_s, u_s) + c_T(x_S) over the steps s with ``on[s]`` True, in order, the state held through the others.

        The cost of the active inputs alone, for roll-outs of a fixed length (one compiled graph for
        every step t, the steps already taken padded and masked out). The stage cost runs once per
        step, or once over all steps stacked (..., L, ·) where the cost sets ``stack_steps = True``
        (a costly stage such as forward kinematics: one call in the graph whatever the length).

        Args:
            x0: states (..., n).
            inputs: a sequence of the steps' inputs (..., m), saturated first.
            on: a bool tensor of the sequence's length: which steps are active.

        Returns:
            The cost, shape the broadcast of the leading dims (...).
        """
        if not getattr(self.cost, "stack_steps", False):
            x, total = self._masked_steps(x0, 0.0, inputs, on)
            return total + self.cost.terminal(x)
        xs, us, x = [], [], x0
        for s, u in enumerate(inputs):
            u = self.saturate(u)
            xs.append(x)
            us.append(u)
            x = torch.where(on[s], self.dynamics(x, u), x)
        stage = self.cost.stage(*(torch.stack(torch.broadcast_tensors(*v), -2) for v in (xs, us)))
        return torch.where(on, stage, torch.zeros_like(stage)).sum(-1) + self.cost.terminal(x)

    def _masked_steps(self, x, total, inputs, on):
        """The steps of a sequence of inputs from x, those with ``on[s]`` False holding the state.

        Returns:
            (x_S, total + Σ_{s: on[s]} c(x_s, u_s)).
        """
        for s, u in enumerate(inputs):
            u = self.saturate(u)
            stage = self.cost.stage(x, u)
            total = total + torch.where(on[s], stage, torch.zeros_like(stage))
            x = torch.where(on[s], self.dynamics(x, u), x)
        return x, total

    def looped_cost(
        self, x0: torch.Tensor, inputs: torch.Tensor, start: torch.Tensor, chunk: int = LOOP_CHUNK
    ) -> torch.Tensor:
        """Σ_{s ≥ start} c(x_s, u_s) + c_T(x_T) of padded inputs (..., T, m), the steps as a loop.

        The same cost as :meth:`sequence_cost` of ``inputs[..., start:, :]``, written as a
        ``torch._higher_order_ops.while_loop`` over chunks of ``chunk`` steps (those before
        ``start`` or past T masked as in :meth:`masked_cost`), after the step ``start`` itself,
        so that a compiled graph of it holds ``chunk`` + 1 steps whatever the horizon and serves
        every start; a horizon of at most 2·``chunk`` steps is :meth:`masked_cost`, unrolled. The
        loop carries no gradient: call it where nothing requires grad.

        Args:
            x0: states (..., n).
            inputs: the inputs (..., T, m) of every step (those before ``start`` unused), saturated first.
            start: the first active step, a 0-d int64 tensor in [0, T).
            chunk: the steps per pass of the loop, a positive integer.

        Returns:
            The cost, shape the broadcast of the leading dims (...).
        """
        from torch._higher_order_ops.while_loop import while_loop

        T = inputs.shape[-2]
        if T <= 2 * chunk:  # two passes at most: the steps unrolled instead, without the loop's overhead
            return self.masked_cost(x0, inputs.unbind(-2), torch.arange(T, device=inputs.device) >= start)
        # the first step fixes the carried shapes; the loop's steps saturate their own inputs
        u = self.saturate(inputs.index_select(-2, start.reshape(1)).squeeze(-2))
        x, total = self.dynamics(x0, u), self.cost.stage(x0, u)
        # Step-major, coordinate-first copies (the loop's memory traffic then runs along the batch,
        # contiguous and vectorised); the modules see views of the usual (..., n) and (..., m) shape.
        steps_first = inputs.movedim(-2, 0).movedim(-1, 1)  # (T, m, ...)
        pad = steps_first.new_zeros((-T % chunk,) + steps_first.shape[1:])
        chunks = torch.cat((steps_first, pad)).unflatten(0, (-1, chunk)).contiguous()  # (⌈T/chunk⌉, chunk, m, ...)
        offsets = torch.arange(chunk, device=inputs.device)

        def passes(c, planes, total):
            steps = c * chunk + offsets
            on = (steps > start) & (steps < T)
            U = chunks.index_select(0, c.reshape(1)).squeeze(0)
            x, total = self._masked_steps(planes.movedim(0, -1), total, [u.movedim(0, -1) for u in U.unbind(0)], on)
            return c + 1, x.movedim(-1, 0).contiguous(), total

        carry = ((start + 1) // chunk, x.movedim(-1, 0).contiguous(), total)
        _, planes, total = while_loop(lambda c, planes, total: c * chunk < T, passes, carry)
        return total + self.cost.terminal(planes.movedim(0, -1))

    def cost_and_grad(self, x0: torch.Tensor, inputs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """C_t(x, U) (...) and ∇_U C (..., S, m), without building an autograd graph.

        With ``dynamics.vjp`` and ``cost.stage_grad``/``terminal_grad`` (the built-in systems and
        the quadratic cost) this is a hand-fused adjoint sweep: λ_S = ∇c_T(x_S),
        ∇_{u_s}C = ∇_u c(x_s, u_s) + (∂f/∂u)ᵀλ_{s+1}, λ_s = ∇_x c(x_s, u_s) + (∂f/∂x)ᵀλ_{s+1}.
        Otherwise it uses autograd; :attr:`gradient_method` says which.

        Args:
            x0: states x (..., n).
            inputs: input sequences U (..., S, m).

        Returns:
            (C_t(x, U) (...), ∇_U C (..., S, m)), both detached.

        Raises:
            ValueError: ``x0`` does not end in n entries or ``inputs`` in (S, m).
        """
        if self.gradient_method == "autograd":
            with torch.enable_grad():
                U = inputs.detach().requires_grad_(True)
                total = self.sequence_cost(x0.detach(), U)
                (grad,) = torch.autograd.grad(total.sum(), U)
            return total.detach(), grad
        check_shape(x0, "x0", (self.state_dim,), batch=True)
        check_shape(inputs, "inputs", (None, self.input_dim), batch=True)
        states = self.rollout(x0.detach(), inputs.detach())
        xs, us = states[..., :-1, :], inputs.detach().expand(states.shape[:-2] + inputs.shape[-2:])
        total = self.cost.stage(xs, us).sum(-1) + self.cost.terminal(states[..., -1, :])
        grad_x, grad_u = self.cost.stage_grad(xs, us)
        adjoint = self.cost.terminal_grad(states[..., -1, :])
        grads = [None] * inputs.shape[-2]
        for s in reversed(range(inputs.shape[-2])):
            back_x, back_u = self.dynamics.vjp(xs[..., s, :], us[..., s, :], adjoint)
            grads[s] = grad_u[..., s, :] + back_u
            adjoint = grad_x[..., s, :] + back_x
        return total, torch.stack(grads, dim=-2)
