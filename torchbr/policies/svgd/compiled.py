"""The compiled engine: SV-MPC for any system that follows the package's protocols, each iteration
one ``torch.compile`` graph (roll-out, its gradient, prior score, Stein step, clip and Adam)."""

from __future__ import annotations

import torch

from torchbr import backends
from torchbr.extensions import has_compiler
from torchbr.inference import stein_direction
from torchbr.policies.descent import adam_schedule, adam_update, descend, is_adam
from torchbr.policies.svgd.engine import Engine
from torchbr.policies.svgd.step import beta_masks

#: ``backend="auto"`` picks the compiled engine from this many iterations per call on (its first call compiles).
AUTO_COMPILED_ITERATIONS = 200


def compile_unsupported(problem, device) -> str | None:
    """Why torch.compile cannot run ``problem``'s stage-by-stage roll-outs on ``device``, or None."""
    if callable(getattr(problem.cost, "sequence_cost", None)):
        return f"the cost {type(problem.cost).__name__} evaluates whole sequences (sequence_cost), not stages"
    if torch.device(device).type == "cpu" and not has_compiler(ninja=False):
        return "torch.compile needs a C++ compiler on the CPU and none was found"
    return None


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
        from torchbr.policies.svgd.scalarize import SplitStackedStates  # imports inductor: only when chosen

        # A cost that stacks its steps (Problem.masked_cost) is one call over (…, L, n): the pass that
        # splits stacked per-step states into planes has nothing to serve there, and at long horizons
        # it keeps inductor compiling for many minutes.
        stacked = getattr(problem.cost, "stack_steps", False)
        options = {} if stacked else {"post_grad_custom_pre_pass": SplitStackedStates()}
        self._direction = backends.compile_method(self._direction_impl, **options)
        self._adam = backends.compile_method(self._adam_impl, **options)

    @classmethod
    def unsupported(cls, request) -> str | None:
        return compile_unsupported(request.problem, request.device)

    @classmethod
    def preferred(cls, request) -> bool:
        """Compiling pays from ``AUTO_COMPILED_ITERATIONS`` iterations per call on."""
        return request.iterations is None or request.iterations >= AUTO_COMPILED_ITERATIONS

    def _direction_impl(self, F, x, b, zero, infinite, mean, precision, cost_on, prior_on):
        # F holds the particles coordinate-first, (L, m, N, P): each step's inputs and states are
        # then contiguous over the trials and particles, so the roll-out's loops vectorise. The
        # recipe sees them as (N, P, L, m) views.
        swap = lambda A: A.permute(2, 3, 0, 1)  # noqa: E731  (L, m, N, P) <-> (N, P, L, m), its own inverse
        # u_s stacked from its coordinates' planes: the post-grad pass then hands the module's
        # selections (and their gradients) the planes themselves, so ∂C/∂F is written plane by plane
        planes = lambda G: (torch.stack(step.unbind(0), -1) for step in G.unbind(0))  # noqa: E731
        grad_c = torch.func.grad(lambda G: self.problem.masked_cost(x, planes(G), cost_on).sum())(F)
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
        from torchbr.policies.svgd import stein_op  # registers the operator with torch.library on first use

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
        modules = f"{type(self.problem.dynamics).__name__} with {type(self.problem.cost).__name__}"
        F = backends.run_compiled(self._iterate, modules, F, args)
        return F.permute(2, 3, 0, 1).reshape(full + (P, L, m))[..., pad:, :]

    def _iterate(self, V, args):
        if not is_adam(self.optimizer):
            return descend(
                V, lambda W: self._direction(W, *args), self.iterations, self.optimizer, self.lr, self.lr_decay
            )
        m, v = torch.zeros_like(V), torch.zeros_like(V)
        for row in adam_schedule(self.iterations, self.lr, self.lr_decay, V):
            V, m, v = self._adam(V, m, v, row, *args)
        return V
