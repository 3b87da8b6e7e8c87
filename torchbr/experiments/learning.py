"""Learning through the controller: gradients of what a torchbr controller does, in the system's
parameters and in β.

``python scripts/learn_through_controller.py [--quick] [--mpc-python PATH]``:

- **imitation** (:func:`imitate`), mpc.pytorch's LQR set-up: learn A and B of a linear system
  (n 6, m 2, horizon 12, batch 8, cost ½(xᵀx + uᵀu) per step and no terminal cost, float64) from an
  expert's LQR inputs by Adam (lr 1e-2, 200 steps) through torchbr's LQR, or through LQBR at a
  finite β; the expert, the initial guess and the start states are one small file
  (:data:`IMITATION_DATA`) that mpc.pytorch's side (``scripts/mpc_pytorch_imitation.py``) loads too;
- **β by gradient** (:func:`beta_by_gradient`): the exact online cost of LQBR on the paper's linear
  problem minimised over log10 β by autograd and L-BFGS, beside :func:`~torchbr.beta_star.exact_beta_star`;
- **a mass through importance sampling** (:func:`mass_from_closed_loops`): the nonlinear quadrotor's
  mass recovered from closed loops with estimation error through the controller's commands.
"""

from __future__ import annotations

import functools
import time
from dataclasses import dataclass
from pathlib import Path

import torch

from torchbr.analytic import expected_cost
from torchbr.closed_loop import simulate
from torchbr.costs import QuadraticCost
from torchbr.estimation import GaussianError
from torchbr.policies.lq import LQBR
from torchbr.policies.lq_trajectory import lq_trajectory
from torchbr.problem import Problem
from torchbr.systems import LinearSystem

#: The imitation problem's expert (A, B), initial guess (A0, B0) and start states x0 (8, 6), float64.
IMITATION_DATA = Path(__file__).resolve().parent / "data" / "imitation_lqr.pt"
#: Its sizes: state, input, horizon, batch.
N_STATE, N_INPUT, HORIZON, BATCH = 6, 2, 12, 8


def make_imitation_data(seed: int = 0) -> dict[str, torch.Tensor]:
    """The expert A = I + 0.1·N(0, 1), B = 0.5·N(0, 1), a guess 0.1·N(0, 1) away from each, and
    x0 ~ N(0, I) (8, 6): what :data:`IMITATION_DATA` holds (written once by the script).

    Args:
        seed: the generator's seed.

    Returns:
        {"A", "B", "A0", "B0", "x0"}, float64.
    """
    gen = torch.Generator().manual_seed(seed)
    randn = lambda *shape: torch.randn(*shape, generator=gen, dtype=torch.float64)  # noqa: E731
    A = torch.eye(N_STATE, dtype=torch.float64) + 0.1 * randn(N_STATE, N_STATE)
    B = 0.5 * randn(N_STATE, N_INPUT)
    return {
        "A": A,
        "B": B,
        "A0": A + 0.1 * randn(N_STATE, N_STATE),
        "B0": B + 0.1 * randn(N_STATE, N_INPUT),
        "x0": randn(BATCH, N_STATE),
    }


@functools.cache
def imitation_cost() -> QuadraticCost:
    """½(xᵀx + uᵀu) per step, no terminal cost (mpc.pytorch's C = I on τ = (x, u), c = 0), built
    (and checked) once: every gradient step reuses it.

    Returns:
        The cost.
    """
    f64 = dict(dtype=torch.float64)
    return QuadraticCost(torch.eye(N_STATE, **f64), torch.eye(N_INPUT, **f64), torch.zeros(N_STATE, N_STATE, **f64))


@functools.cache
def _imitation_prior() -> torch.distributions.MultivariateNormal:
    """LQBR's prior in the imitation, N(0, I) at every step (built once).

    Returns:
        The prior, batch shape (T,), event shape (m,).
    """
    f64 = dict(dtype=torch.float64)
    eye = torch.eye(N_INPUT, **f64)
    return torch.distributions.MultivariateNormal(
        torch.zeros(HORIZON, N_INPUT, **f64), eye.expand(HORIZON, N_INPUT, N_INPUT)
    )


def imitation_problem(A: torch.Tensor, B: torch.Tensor) -> Problem:
    """x' = Ax + Bu with the imitation's cost and horizon; the problem holds A and B themselves,
    so an optimiser's in-place steps on them reach it.

    Args:
        A: the state matrix (n, n).
        B: the input matrix (n, m).

    Returns:
        The problem.
    """
    return Problem(LinearSystem(A, B), imitation_cost(), HORIZON)


def inputs(problem: Problem, x0: torch.Tensor, beta=None) -> torch.Tensor:
    """The inputs (N, T, m) of LQR (``beta`` None), or the mean inputs of LQBR at ``beta`` (its
    prior N(0, I)), from each start state x0 (N, n): differentiable in the problem's A and B
    (:func:`~torchbr.policies.lq_trajectory.lq_trajectory`, its gradient from the KKT conditions).

    Args:
        problem: :func:`imitation_problem`'s problem.
        x0: start states (N, n).
        beta: None (LQR) or LQBR's β.

    Returns:
        The inputs (N, T, m).
    """
    if beta is None:
        return lq_trajectory(problem, x0)[1]
    return lq_trajectory(problem, x0, prior=_imitation_prior(), beta=beta)[1]


@dataclass
class Imitation:
    """The loss (mean squared input error) before each Adam step (steps,), the learned A and B, and
    the median ms per gradient step (forward, backward and update)."""

    losses: list[float]
    A: torch.Tensor
    B: torch.Tensor
    ms_per_step: float


def imitate(data: dict, *, steps: int = 200, lr: float = 1e-2, beta=None) -> Imitation:
    """Adam on (A, B) from the guess (A0, B0) to the expert's inputs: the loss is the mean over the
    batch, steps and inputs of (u(A, B) − u(A*, B*))², through LQR (``beta`` None) or LQBR.

    Args:
        data: :func:`make_imitation_data`'s tensors.
        steps: the Adam steps.
        lr: Adam's learning rate.
        beta: None (LQR) or LQBR's β.

    Returns:
        The :class:`Imitation`.
    """
    with torch.no_grad():
        expert = inputs(imitation_problem(data["A"], data["B"]), data["x0"], beta)
    A, B = (data[k].clone().requires_grad_(True) for k in ("A0", "B0"))
    problem = imitation_problem(A, B)
    opt = torch.optim.Adam([A, B], lr=lr)
    losses, times = [], []
    for _ in range(steps):
        start = time.perf_counter()
        opt.zero_grad()
        loss = (inputs(problem, data["x0"], beta) - expert).pow(2).mean()
        loss.backward()
        opt.step()
        times.append(time.perf_counter() - start)
        losses.append(loss.item())
    return Imitation(losses, A.detach(), B.detach(), 1e3 * sorted(times)[len(times) // 2])


def _lbfgs(param: torch.Tensor, objective, **tolerances) -> None:
    """Minimise ``objective()`` over ``param`` in place: L-BFGS with a strong Wolfe line search.

    Args:
        param: the tensor searched (requires grad).
        objective: () → the scalar to minimise.
        **tolerances: ``max_iter``, ``tolerance_grad``, ``tolerance_change`` of ``torch.optim.LBFGS``.
    """
    opt = torch.optim.LBFGS([param], lr=1.0, line_search_fn="strong_wolfe", **tolerances)

    def closure():
        opt.zero_grad()
        value = objective()
        value.backward()
        return value

    opt.step(closure)


@dataclass
class GradientBetaStar:
    """Per σ² (S,): log10 β at the L-BFGS answer, the exact online cost there, and its gradient."""

    log10_beta: torch.Tensor
    cost: torch.Tensor
    grad: torch.Tensor


def beta_by_gradient(
    problem, prior, x0, sigma2: torch.Tensor, scale: torch.Tensor, *, start: float = 1.0, newton: int = 3
):
    """argmin over log10 β of LQBR's exact online cost per σ², by autograd: L-BFGS (strong Wolfe
    line search) from log10 β = ``start``, then ``newton`` Newton steps on the gradient (its
    derivative by double back-propagation), which is not flat where the cost is.

    Args:
        problem: an unbounded linear-quadratic problem.
        prior: LQBR's prior.
        x0: the initial-state law.
        sigma2: the error levels (S,).
        scale: the error's per-coordinate scale (n,).
        start: log10 β where every search starts.
        newton: the Newton steps after L-BFGS.

    Returns:
        The :class:`GradientBetaStar`.
    """
    error = GaussianError(sigma2, scale)
    z = torch.full(sigma2.shape, float(start), dtype=sigma2.dtype, requires_grad=True)
    cost = lambda z: expected_cost(problem, LQBR(problem, prior, 10.0**z), x0, error)  # noqa: E731
    # the σ² terms are independent: one search each
    _lbfgs(
        z, lambda: cost(z).sum(), max_iter=200, tolerance_grad=1e-14, tolerance_change=1e-16
    )  # stops where the flat minimum's cost no longer changes; then Newton on the gradient
    z = z.detach()
    for _ in range(newton):
        z.requires_grad_(True)
        (g,) = torch.autograd.grad(cost(z).sum(), z, create_graph=True)
        (h,) = torch.autograd.grad(g.sum(), z)
        z = (z - g / h).detach()
    z.requires_grad_(True)
    value = cost(z)
    (grad,) = torch.autograd.grad(value.sum(), z)
    return GradientBetaStar(z.detach(), value.detach(), grad)


@dataclass
class MassFit:
    """The mass learned from closed loops (and its start and the true mass), the loss at the start
    and at the answer, and the sizes: σ², β, samples, trials and steps."""

    mass: float
    start: float
    true_mass: float
    losses: tuple[float, float]
    sizes: dict


def mass_from_closed_loops(
    *, sigma2: float = 1.0, beta: float = 0.1, samples: int = 256, trials: int = 8, start: float = 1.3
) -> MassFit:
    """Recover the nonlinear quadrotor's mass through importance sampling's commands.

    The data: ``trials`` closed loops of the paper's nonlinear quadrotor (mass 1) under importance
    sampling (mode "mean", β, ``samples``) with estimation error x̂ = x + N(0, σ² diag(v)), and at
    each step t the commands of that controller at the recorded estimates, each step's draws from
    a generator seeded with t. The loss: the mean squared difference between those commands and
    the commands of the same controller planning with a model quadrotor of mass m (the same
    draws), minimised over log m by L-BFGS from m = ``start``.

    Args:
        sigma2: the estimation error's level σ².
        beta: importance sampling's β (0.1 keeps about 40 of 256 samples effective here: a larger β
            puts the weight on one sample, whose first input does not move with m).
        samples: its number of samples K.
        trials: the closed loops of the data.
        start: the model mass where the search starts (the true mass is 1).

    Returns:
        The :class:`MassFit`.
    """
    from torchbr.distributions import sample_mvn
    from torchbr.experiments.paper_setups import paper_quadrotor
    from torchbr.policies.importance_sampling import ImportanceSampling
    from torchbr.systems import PlanarQuadrotor

    setup = paper_quadrotor()
    T = setup.problem.horizon
    error = GaussianError(torch.tensor([sigma2], dtype=torch.float64), setup.error_scale)
    gen = torch.Generator().manual_seed(0)
    truth = ImportanceSampling(setup.problem, setup.prior, beta, num_samples=samples, mode="mean")
    loops = simulate(setup.problem, truth, sample_mvn(setup.x0, trials, gen), error, gen, keep="states")
    estimates = loops.estimates[:, 0]  # (trials, T, n)

    def commands(policy):
        return torch.stack([policy(estimates[:, t], t, torch.Generator().manual_seed(t)) for t in range(T)], 1)

    with torch.no_grad():
        expert = commands(truth)
    log_mass = torch.tensor(float(start), dtype=torch.float64).log().requires_grad_(True)

    def loss():
        model = PlanarQuadrotor(dt=0.3, mass=log_mass.exp(), gravity=9.82, inertia=1.0)
        problem = Problem(model, setup.problem.cost, T)
        policy = ImportanceSampling(problem, setup.prior, beta, num_samples=samples, mode="mean")
        return (commands(policy) - expert).pow(2).mean()

    with torch.no_grad():
        first = loss().item()
    # the loss relative to the start, so that the tolerances mean the same at any scale
    _lbfgs(log_mass, lambda: loss() / first, max_iter=50, tolerance_grad=1e-12, tolerance_change=1e-14)
    sizes = {"sigma2": sigma2, "beta": beta, "samples": samples, "trials": trials, "steps": T}
    with torch.no_grad():
        last = loss().item()
    return MassFit(log_mass.exp().item(), start, 1.0, (first, last), sizes)
