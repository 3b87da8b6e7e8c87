"""A compiled, component-wise cost-and-gradient sweep for the planar quadrotor with a quadratic cost.

``Problem.cost_and_grad`` works on (..., n) tensors and is what every sampler uses by default.
This module is the fast path for the paper's nonlinear experiment: the state is split into its
six coordinates (contiguous vectors over all particles), the remaining inputs are padded to the
full horizon with an *active* mask, so one ``torch.compile`` graph serves every step t, and the
forward rollout and adjoint sweep fuse into a few loops over the particles.
"""

from __future__ import annotations

import torch

from torchbr.costs import QuadraticCost
from torchbr.problem import Problem
from torchbr.systems.quadrotor import PlanarQuadrotor

#: torch.optim.Adam's defaults, which the fused Adam loop uses.
ADAM_BETAS, ADAM_EPS = (0.9, 0.999), 1e-8


def lr_gamma(iterations: int, lr_decay: float) -> float:
    """The per-iteration factor γ of a learning rate that falls geometrically by ``lr_decay`` over
    ``iterations`` steps: step k (from 0) runs at lr·γ^k, the last one at lr·lr_decay."""
    return lr_decay ** (1.0 / (iterations - 1)) if iterations > 1 else 1.0


def active_steps(horizon: int, remaining: int, device=None) -> torch.Tensor:
    """Mask (T,) of the last ``remaining`` steps: the padded layout of a remaining sequence."""
    return torch.arange(horizon, device=device) >= horizon - remaining


def _quad_grad(W: list[list[float]], d: list[torch.Tensor]) -> list[torch.Tensor]:
    """W d for a constant matrix W (nested lists) and components d, skipping zero entries."""
    out = []
    for row in W:
        terms = [w * di for w, di in zip(row, d) if w != 0.0]
        out.append(sum(terms[1:], terms[0]) if terms else torch.zeros_like(d[0]))
    return out


def _half_quad(W, d, Wd=None):
    Wd = _quad_grad(W, d) if Wd is None else Wd
    return 0.5 * sum((a * b for a, b in zip(d[1:], Wd[1:])), d[0] * Wd[0])


class QuadrotorCostAndGrad:
    """(C_t(x, U), ∇_U C) for U (..., S, 2) from x (..., 6), S ≤ T, like ``Problem.cost_and_grad``.

    Constants (dt, mass, gravity, inertia, Q, R, Qf, references) are read once. The sweep runs on
    U padded to the full horizon, so :class:`FusedSVGD` compiles one graph for every S. Results
    agree with the autograd path to rounding.
    """

    def __init__(self, problem: Problem):
        quad, cost = problem.dynamics, problem.cost
        if not isinstance(quad, PlanarQuadrotor) or not isinstance(cost, QuadraticCost):
            raise TypeError(
                f"problem: the fused sweep needs a PlanarQuadrotor with a QuadraticCost, got "
                f"{type(quad).__name__} with {type(cost).__name__}"
            )
        self.horizon = problem.horizon
        self.dt, self.mass, self.gravity, self.inertia = quad.dt, quad.mass, quad.gravity, quad.inertia
        self.Q, self.R, self.Qf = (getattr(cost, k).detach().cpu().double().tolist() for k in ("Q", "R", "Qf"))
        self.x_ref = cost.x_ref.detach().cpu().double().tolist()
        self.u_ref = cost.u_ref.detach().cpu().double().tolist()

    def __call__(self, x: torch.Tensor, U: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        S, T = U.shape[-2], self.horizon
        pad = U.new_zeros(U.shape[:-2] + (T - S, 2))
        total, grad = self.padded(x.detach(), torch.cat((pad, U.detach()), -2), active_steps(T, S, U.device))
        return total, grad[..., T - S :, :]

    def padded(self, x: torch.Tensor, U: torch.Tensor, active: torch.Tensor):
        """The sweep over a full-length U (..., T, 2) whose steps with ``active`` False are skipped."""
        total, g_thrust, g_moment = self.components(x, U[..., 0].movedim(-1, 0), U[..., 1].movedim(-1, 0), active)
        return total, torch.stack((g_thrust, g_moment), -1).movedim(0, -2)

    def components(self, x: torch.Tensor, thrust: torch.Tensor, moment: torch.Tensor, active: torch.Tensor):
        """Time-major sweep: thrust and moment (T, ...), x (..., 6); returns C (...) and the two
        gradient components (T, ...)."""
        dt, k, g, kw = self.dt, self.dt / self.mass, self.gravity, self.dt / self.inertia
        shape = torch.broadcast_shapes(x.shape[:-1], thrust.shape[1:])
        state = [c.expand(shape) for c in x.unbind(-1)]
        on = active.to(thrust.dtype)
        total = torch.zeros(shape, dtype=thrust.dtype, device=thrust.device)
        history = []
        for s in range(self.horizon):
            history.append(state)
            d = [a - r for a, r in zip(state, self.x_ref)]
            e = [thrust[s] - self.u_ref[0], moment[s] - self.u_ref[1]]
            total = total + on[s] * (_half_quad(self.Q, d) + _half_quad(self.R, e))
            y, z, th, vy, vz, w = state
            nxt = [
                y + dt * vy,
                z + dt * vz,
                th + dt * w,
                vy - k * thrust[s] * torch.sin(th),
                vz + k * thrust[s] * torch.cos(th) - dt * g,
                w + kw * moment[s],
            ]
            state = [torch.where(active[s], b, a) for a, b in zip(state, nxt)]
        d = [a - r for a, r in zip(state, self.x_ref)]
        adj = _quad_grad(self.Qf, d)
        total = total + _half_quad(self.Qf, d, adj)
        g_thrust, g_moment = [None] * self.horizon, [None] * self.horizon
        for s in reversed(range(self.horizon)):
            y, z, th, vy, vz, w = history[s]
            sin, cos = torch.sin(th), torch.cos(th)
            l_y, l_z, l_th, l_vy, l_vz, l_w = adj
            re = _quad_grad(self.R, [thrust[s] - self.u_ref[0], moment[s] - self.u_ref[1]])
            g_thrust[s] = on[s] * (re[0] + k * (cos * l_vz - sin * l_vy))
            g_moment[s] = on[s] * (re[1] + kw * l_w)
            qd = _quad_grad(self.Q, [a - r for a, r in zip(history[s], self.x_ref)])
            back = [
                l_y,
                l_z,
                l_th - k * thrust[s] * (cos * l_vy + sin * l_vz),
                dt * l_y + l_vy,
                dt * l_z + l_vz,
                dt * l_th + l_w,
            ]
            adj = [torch.where(active[s], q + b, a) for q, b, a in zip(qd, back, adj)]
        return total, torch.stack(g_thrust), torch.stack(g_moment)


class FusedSVGD:
    """One compiled SV-MPC iteration on padded, time-major particles (T, 2, ..., P) for the quadrotor.

    The direction is the same as the eager :class:`torchbr.SVMPC` computes (cost gradient by the
    component sweep, prior gradient, Stein direction, β = 0 / ∞ cases, clipping), with the
    inactive leading steps held at zero: they add nothing to kernel distances or costs.
    """

    def __init__(self, problem: Problem, prior_mean: torch.Tensor, prior_precision: torch.Tensor, step):
        self.sweep = QuadrotorCostAndGrad(problem)
        self.prior_mean, self.prior_precision, self.step = prior_mean, prior_precision, step
        self._direction = torch.compile(self._impl, dynamic=False)
        self._adam_step = torch.compile(self._adam_impl, dynamic=False)

    def _impl(self, V, x, active, beta, zero, infinite, bandwidth, max_norm, norm):
        _, g_thrust, g_moment = self.sweep.components(x, V[:, 0], V[:, 1], active)
        U = to_batch_major(V)
        grad_c = to_batch_major(torch.stack((g_thrust, g_moment), 1))
        dev = U - self.prior_mean.to(U)
        prec = self.prior_precision.to(U)
        grad_prior = -(dev[..., :, :, None] * prec).sum(-2) * active[:, None].to(U)
        return to_time_major(self.step(U, grad_c, grad_prior, beta, zero, infinite, bandwidth, max_norm, norm))

    def __call__(self, V, x, active, beta, zero, infinite, bandwidth, max_norm, norm):
        """The ascent direction for time-major particles V (T, 2, ..., P), same layout out."""
        return self._direction(V, x, active, beta, zero, infinite, bandwidth, max_norm, norm)

    def _adam_impl(self, V, m, v, step_size, bias2_sqrt, *args):
        g = -self._impl(V, *args)
        m = torch.lerp(m, g, 1.0 - ADAM_BETAS[0])
        v = v * ADAM_BETAS[1] + (1.0 - ADAM_BETAS[1]) * g * g
        return V - step_size * m / (v.sqrt() / bias2_sqrt + ADAM_EPS), m, v

    def adam(self, V, iterations: int, lr: float, *args, lr_decay: float = 1.0):
        """``iterations`` Adam steps (torch.optim.Adam's defaults and update) along the direction,
        each one compiled graph with the direction; ``args`` as for ``__call__`` after V."""
        m, v = torch.zeros_like(V), torch.zeros_like(V)
        gamma = lr_gamma(iterations, lr_decay)
        for k in range(1, iterations + 1):
            step_size = torch.tensor(lr * gamma ** (k - 1) / (1.0 - ADAM_BETAS[0] ** k), dtype=V.dtype, device=V.device)
            bias2_sqrt = torch.tensor((1.0 - ADAM_BETAS[1] ** k) ** 0.5, dtype=V.dtype, device=V.device)
            V, m, v = self._adam_step(V, m, v, step_size, bias2_sqrt, *args)
        return V


def to_time_major(U: torch.Tensor) -> torch.Tensor:
    """(..., P, T, m) → (T, m, ..., P), so each input coordinate at each step is contiguous."""
    return U.movedim(-2, 0).movedim(-1, 1)


def to_batch_major(V: torch.Tensor) -> torch.Tensor:
    """(T, m, ..., P) → (..., P, T, m), the inverse of :func:`to_time_major`."""
    return V.movedim(1, -1).movedim(0, -2)
