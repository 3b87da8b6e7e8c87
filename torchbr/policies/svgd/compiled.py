"""The compiled engine: SV-MPC for any system that follows the package's protocols, each iteration
one ``torch.compile`` graph (roll-out, its gradient, prior score, Stein step, clip and Adam)."""

from __future__ import annotations

import warnings

import torch

from torchbr.extensions import has_compiler
from torchbr.inference import stein_direction
from torchbr.policies.descent import adam_schedule, adam_update, descend, is_adam
from torchbr.policies.svgd import stein_op
from torchbr.policies.svgd.engine import Engine
from torchbr.policies.svgd.scalarize import SplitStackedStates
from torchbr.policies.svgd.step import beta_masks


def masked_cost(problem, x: torch.Tensor, F: torch.Tensor, on: torch.Tensor) -> torch.Tensor:
    """Σ_s c(x_s, u_s) + c_T(x_S) over the steps s with ``on[s]`` (L,) True, in order; the state is
    held through the other steps, so C is the cost of the active inputs alone. x (N, 1, n) and
    the inputs F (L, m, N, P) stored coordinate-first (u_s = F[s] seen as (N, P, m)); returns (N, P)."""
    dynamics, cost = problem.dynamics, problem.cost
    total = 0.0
    for s, step in enumerate(F.unbind(0)):
        # u_s stacked from its coordinates' planes: the post-grad pass then hands the module's
        # selections (and their gradients) the planes themselves, so ∂C/∂F is written plane by plane
        u = problem.saturate(torch.stack(step.unbind(0), -1))
        stage = cost.stage(x, u)
        total = total + torch.where(on[s], stage, torch.zeros_like(stage))
        x = torch.where(on[s], dynamics(x, u), x)
    return total + cost.terminal(x)


class CompiledEngine(Engine):
    """One compiled graph per iteration for any dynamics and stage/terminal cost modules.

    Particles are padded to the full horizon L = T (zeros in front for the steps already taken,
    masked out of cost and prior), so one graph serves every step t, and stored coordinate-first,
    (L, m, N, P) for N problems, for the whole run. The gradient of the masked roll-out comes from
    ``torch.func.grad``; a post-grad pass (:mod:`.scalarize`) keeps stacked states and inputs as
    per-coordinate planes so inductor vectorises over the batch. On the CPU the Stein direction
    is the C++ operator of :mod:`.stein_op`. With Adam the update is in the graph; another
    optimiser steps outside it on the compiled direction. The first call compiles; a new batch
    shape compiles again.
    """

    name = "compiled"
    serves = "any system whose cost has stage and terminal terms, any optimiser, any device, where torch.compile runs"

    def __init__(self, problem, prior, step, iterations, optimizer="adam", lr=0.1, lr_decay=1.0):
        super().__init__(problem, prior, step, iterations, optimizer, lr, lr_decay)
        options = {"post_grad_custom_pre_pass": SplitStackedStates()}
        self._direction = torch.compile(self._direction_impl, dynamic=False, options=options)
        self._adam = torch.compile(self._adam_impl, dynamic=False, options=options)

    @classmethod
    def unsupported(cls, problem, optimizer, device, variant) -> str | None:
        if callable(getattr(problem.cost, "sequence_cost", None)):
            return f"the cost {type(problem.cost).__name__} evaluates whole sequences (sequence_cost), not stages"
        if device.type == "cpu" and not has_compiler(ninja=False):
            return "torch.compile needs a C++ compiler on the CPU and none was found"
        return None

    def _direction_impl(self, F, x, b, zero, infinite, mean, precision, cost_on, prior_on):
        # F holds the particles coordinate-first, (L, m, N, P): each step's inputs and states are
        # then contiguous over the trials and particles, so the roll-out's loops vectorise. The
        # recipe sees them as (N, P, L, m) views.
        swap = lambda A: A.permute(2, 3, 0, 1)  # noqa: E731  (L, m, N, P) <-> (N, P, L, m), its own inverse
        grad_c = torch.func.grad(lambda G: masked_cost(self.problem, x, G, cost_on).sum())(F)
        # −S_s⁻¹(u_s − μ_s) per step, computed coordinate-first so that the Stein operator reads
        # the log-target gradient in place too
        dev = F - mean[..., None, None]
        score = -(dev[:, :, None] * precision[..., None, None]).sum(1) * prior_on[:, None, None, None].to(F)
        return swap(self.step(swap(F), swap(grad_c), swap(score), b, zero, infinite, self._stein))

    def _adam_impl(self, F, m, v, schedule_k, *args):
        return adam_update(F, m, v, -self._direction_impl(F, *args), schedule_k)

    def run(self, U, x, beta, t, remaining=None):
        T, H = self.problem.horizon, U.shape[-2]
        remaining = H if remaining is None else remaining
        pad = max(T - H, 0)  # the standard variant's steps already taken; the paper's U is full length
        L = pad + H
        steps = torch.arange(L, device=U.device)
        cost_on, prior_on = (steps >= pad) & (steps < pad + remaining), steps >= pad
        window = slice(t - pad, t + H)
        native = stein_op.serves(U.device, self.step.bandwidth)
        self._stein = stein_op.native_stein_direction if native else stein_direction
        mean, precision = self.prior.mean[window].to(U), self.prior.precision[window].to(U)
        V = torch.cat((U.new_zeros(U.shape[:-2] + (pad, U.shape[-1])), U), -2) if pad else U
        full, P, m = U.shape[:-3], U.shape[-3], U.shape[-1]
        F = V.reshape((-1, P, L, m)).permute(2, 3, 0, 1).contiguous()  # (L, m, N, P), a copy
        # x and β at the particles' full batch shape, flattened: one graph serves every step of a loop
        xs = x.detach()[..., None, :].to(U).expand(full + (1, x.shape[-1])).reshape(-1, 1, x.shape[-1])
        masks = [a.expand(full + (1, 1, 1)).reshape(-1, 1, 1, 1) for a in beta_masks(beta.to(U))]
        args = (xs, *masks, mean, precision, cost_on, prior_on)
        try:
            with warnings.catch_warnings():  # inductor's own deprecation notice, printed at every compile
                warnings.filterwarnings("ignore", message=r"`torch\._prims_common\.check` is deprecated")
                F = self._iterate(F, args)
            return F.permute(2, 3, 0, 1).reshape(full + (P, L, m))[..., pad:, :]
        except torch.OutOfMemoryError:
            raise
        except (RuntimeError, TypeError, NotImplementedError, torch._dynamo.exc.TorchDynamoException) as exc:
            modules = f"{type(self.problem.dynamics).__name__} with {type(self.problem.cost).__name__}"
            root = exc
            while root.__cause__ is not None:  # the deepest cause says what went wrong
                root = root.__cause__
            lines = [line for line in str(root).splitlines() if line.strip()]
            hint = (
                "dynamics and costs must compute new tensors, not update tensors in place; "
                if any(w in str(root) for w in ("in-place", "inplace", "mutate"))
                else ""
            )
            raise ValueError(
                f"backend='compiled': {modules} failed under torch.compile and torch.func.grad "
                f"({type(root).__name__}: {lines[0] if lines else ''}); {hint}backend='eager' runs the "
                f"module under plain autograd"
            ) from exc

    def _iterate(self, V, args):
        if not is_adam(self.optimizer):
            return descend(
                V, lambda W: self._direction(W, *args), self.iterations, self.optimizer, self.lr, self.lr_decay
            )
        m, v = torch.zeros_like(V), torch.zeros_like(V)
        for row in adam_schedule(self.iterations, self.lr, self.lr_decay, V):
            V, m, v = self._adam(V, m, v, row, *args)
        return V
