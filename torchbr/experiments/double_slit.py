"""The paper's double slit (Fig. 1), offline: prior roll-outs, then weights exp(−β·path length).

``python scripts/double_slit.py [--quick] [--successes N] [--out DIR]``. Prior roll-outs of the
single integrator (u_t ~ N(0, 0.0008 I), 100 steps from (0.15, 0.4)) are drawn in batches until
N reach the goal; every other roll-out crashes or never arrives and has infinite cost, so its
weight is zero for every β. For each β the successes are weighted by exp(−β·cost), self-normalised:
P(wide slit), the weighted mean path length and the effective sample size.
"""

from __future__ import annotations

import argparse
import math
import time
from dataclasses import dataclass
from pathlib import Path

import torch
from torch.distributions import MultivariateNormal

from torchbr.files import atomic_write_csv
from torchbr.inference import effective_sample_size, log_weights
from torchbr.plots import pyplot, save_figure
from torchbr.problem import Problem
from torchbr.systems.workspace import GOAL, GOAL_RULES, MOVING, BoxWorkspace, PathLengthCost
from torchbr.threefry import key_from, normal_pair

#: The paper's double slit: a wall at x ∈ [0.475, 0.525] with pieces y ∈ [0, 0.1], [0.13, 0.53],
#: [0.9, 1]; the narrow slit is y ∈ [0.10, 0.13], the wide slit y ∈ [0.53, 0.90].
DOUBLE_SLIT_OBSTACLES = ((0.475, 0.0, 0.525, 0.1), (0.475, 0.13, 0.525, 0.53), (0.475, 0.9, 0.525, 1.0))
DOUBLE_SLIT_GOAL = (0.7625, 0.0, 1.0, 0.2)
DOUBLE_SLIT_START = (0.15, 0.4)
WIDE_SLIT = (0.53, 0.90)
NARROW_SLIT = (0.10, 0.13)
WALL_X = 0.5
#: Prior roll-outs drop their absorbed (crashed or arrived) members every this many steps: the
#: compaction costs more than stepping a few absorbed roll-outs, whose inputs come from their
#: counters, so the interval changes no result.
COMPACT_EVERY = 4


@dataclass
class DoubleSlit:
    problem: Problem
    prior: MultivariateNormal
    start: torch.Tensor


def double_slit(
    dtype=torch.float32,
    device=None,
    horizon: int = 100,
    prior_var: float = 0.0008,
    compile: bool = False,
    goal_rule: str = "endpoint",
) -> DoubleSlit:
    """The paper's geometry, goal, start, prior N(0, 0.0008 I) per step and horizon 100.

    ``goal_rule`` as for :class:`~torchbr.systems.workspace.BoxWorkspace`: the paper code's
    "endpoint" by default, or "segment". ``compile=True`` compiles the workspace step used to
    evaluate sequences (for the samplers).
    """
    workspace = BoxWorkspace(
        torch.tensor(DOUBLE_SLIT_OBSTACLES, dtype=dtype, device=device),
        torch.tensor(DOUBLE_SLIT_GOAL, dtype=dtype, device=device),
        goal_rule=goal_rule,
    )
    problem = Problem(workspace, PathLengthCost(workspace, compile=compile), horizon)
    prior = MultivariateNormal(
        torch.zeros(horizon, 2, dtype=dtype, device=device),
        prior_var * torch.eye(2, dtype=dtype, device=device).expand(horizon, 2, 2),
    )
    start = torch.tensor(DOUBLE_SLIT_START + (0.0,), dtype=dtype, device=device)
    return DoubleSlit(problem, prior, start)


@dataclass
class Rollouts:
    """Successful prior roll-outs: ``inputs`` (S, T, 2) their input sequences, ``paths`` (S, T+1, 2),
    ``cost`` (S,) path lengths, ``crossing_y`` (S,) the height at which each first crossed x = 0.5;
    ``n_rollouts`` drawn in ``seconds``."""

    inputs: torch.Tensor
    paths: torch.Tensor
    cost: torch.Tensor
    crossing_y: torch.Tensor
    n_rollouts: int
    seconds: float

    @property
    def wide(self) -> torch.Tensor:
        return (self.crossing_y >= WIDE_SLIT[0]) & (self.crossing_y <= WIDE_SLIT[1])

    @property
    def narrow(self) -> torch.Tensor:
        return (self.crossing_y >= NARROW_SLIT[0]) & (self.crossing_y <= NARROW_SLIT[1])

    @property
    def rollouts_per_second(self) -> float:
        return self.n_rollouts / self.seconds


def crossing_height(paths: torch.Tensor, x: float = WALL_X) -> torch.Tensor:
    """y where each path (..., T+1, 2) first crosses the vertical line at x (linear interpolation)."""
    px, py = paths[..., 0], paths[..., 1]
    crosses = (px[..., :-1] < x) & (px[..., 1:] >= x)
    first = torch.where(crosses.any(-1), crosses.float().argmax(-1), torch.full(px.shape[:-1], -1, device=px.device))
    i = first.clamp_min(0)[..., None]
    x0, x1 = px.gather(-1, i)[..., 0], px.gather(-1, i + 1)[..., 0]
    y0, y1 = py.gather(-1, i)[..., 0], py.gather(-1, i + 1)[..., 0]
    y = y0 + (x - x0) / (x1 - x0).clamp_min(1e-12) * (y1 - y0)
    return torch.where(first >= 0, y, torch.full_like(y, math.nan))


def _prior_input(key: tuple, ids: torch.Tensor, counters: torch.Tensor, std: torch.Tensor):
    """The prior input (u_x, u_y) = std · (z_x, z_y) that roll-out ``ids`` draws at ``counters``
    under ``key``; ids, counters and std (..., 2) broadcast."""
    zx, zy = normal_pair(key, ids, counters, std.dtype)
    return zx * std[..., 0], zy * std[..., 1]


def _advance(workspace: BoxWorkspace, state: torch.Tensor, key: tuple, counter: torch.Tensor, std: torch.Tensor):
    """One step of roll-outs stored as rows (p_x, p_y, status, id) of ``state`` (4, n), each with
    its input from the counter (id, ``counter``); std (2,) this step's."""
    ux, uy = _prior_input(key, state[3].long(), counter, std)
    px, py, status, _ = workspace.step_components(state[0], state[1], state[2], ux, uy)
    return torch.stack((px, py, status, state[3]))


def _inputs_of(key: tuple, ids: torch.Tensor, first: torch.Tensor, std: torch.Tensor) -> torch.Tensor:
    """The (len(ids), T, 2) inputs that roll-outs ``ids`` of a batch drew, made again from their
    counters (id, first + t) by the rule :func:`_advance` uses; std (T, 2)."""
    counters = first + torch.arange(std.shape[0], dtype=torch.int64, device=ids.device)
    return torch.stack(_prior_input(key, ids[:, None], counters[None, :], std), -1)


def _successes(advance, workspace, start, chunk: int, key: tuple, first: torch.Tensor, std) -> torch.Tensor:
    """The sorted ids of one batch's roll-outs that reach the goal; counters from ``first``."""
    ids = torch.arange(chunk, dtype=std.dtype, device=std.device)
    state = torch.cat((start[:, None].expand(3, chunk), ids[None]))
    arrived, T = [], std.shape[0]
    for t in range(T):
        state = advance(workspace, state, key, first + t, std[t])
        if (t + 1) % COMPACT_EVERY == 0 or t + 1 == T:  # absorbed roll-outs stay put until then
            arrived.append(state[3][state[2] == GOAL])
            state = state.index_select(1, torch.nonzero(state[2] == MOVING)[:, 0])
            if state.shape[1] == 0:
                break
    return torch.cat(arrived).sort().values


def prior_rollouts(
    setup: DoubleSlit,
    num_success: int,
    generator: torch.Generator | None = None,
    chunk: int = 1 << 18,
    max_rollouts: int = 10**9,
    compile: bool = True,
) -> Rollouts:
    """Batches of ``chunk`` prior roll-outs until ``num_success`` reach the goal (the first ones found).

    A batch is one (4, chunk) tensor of rows p_x, p_y, status and roll-out id, advanced by one
    vectorised elementwise step, and every ``COMPACT_EVERY`` steps only the roll-outs still
    moving are kept: a crashed or arrived roll-out is absorbed (about half are gone by step 50).
    The inputs are counter-based (:mod:`torchbr.threefry`, under a key drawn from ``generator``):
    roll-out i of batch j draws its step-t input from the counter (i, jT + t) inside the step,
    so no input is stored; the successes' sequences are made again from their counters and
    replayed through the problem (``rollout`` for the paths, ``sequence_cost`` for the lengths,
    finite only at the goal: a check that they arrive). Memory is a few rows of ``chunk`` numbers, whatever the count.
    ``compile=True`` runs the step through ``torch.compile`` (several times faster once compiled,
    which takes seconds; ``seconds`` includes it); the eager step gives the same roll-outs up to
    float rounding.
    """
    workspace, T = setup.problem.dynamics, setup.problem.horizon
    if not 0 < chunk <= 2**24 or (max_rollouts // chunk + 1) * T >= 2**32:
        raise ValueError(f"chunk: expected 1 … 2**24 roll-outs per batch and fewer than 2**32 counters, got {chunk}")
    advance, inputs_of = (torch.compile(f, dynamic=True) if compile else f for f in (_advance, _inputs_of))
    std, start = setup.prior.stddev, setup.start
    key = key_from(generator, std.device)
    kept, n, found, start_time = [], 0, 0, time.perf_counter()
    while found < num_success and n < max_rollouts:
        first = torch.tensor((n // chunk) * T, dtype=torch.int64, device=std.device)
        succeeded = _successes(advance, workspace, start, chunk, key, first, std)
        if succeeded.numel():
            kept.append(inputs_of(key, succeeded.long(), first, std))
            found += succeeded.numel()
        n += chunk
    inputs = torch.cat(kept)[:num_success] if kept else torch.zeros(0, T, 2, dtype=std.dtype, device=std.device)
    paths = setup.problem.rollout(start, inputs)[..., :2]
    cost = setup.problem.sequence_cost(start, inputs)
    if not bool(torch.isfinite(cost).all()):
        raise RuntimeError("prior_rollouts: a replayed success did not reach the goal")
    return Rollouts(inputs, paths, cost, crossing_height(paths), n, time.perf_counter() - start_time)


@dataclass
class RouteTable:
    """Per β (B,): ``p_wide`` and its Monte-Carlo s.e., ``cost_mean``, ``ess``."""

    beta: torch.Tensor
    p_wide: torch.Tensor
    p_wide_se: torch.Tensor
    cost_mean: torch.Tensor
    ess: torch.Tensor


def route_rows(rollouts: Rollouts, table: RouteTable) -> list[dict]:
    """metrics.csv rows: beta, p_wide_slit, p_wide_slit_se, cost_mean, ess, n_success, n_rollouts."""
    return [
        {
            "beta": b,
            "p_wide_slit": float(table.p_wide[i]),
            "p_wide_slit_se": float(table.p_wide_se[i]),
            "cost_mean": float(table.cost_mean[i]),
            "ess": float(table.ess[i]),
            "n_success": len(rollouts.cost),
            "n_rollouts": rollouts.n_rollouts,
        }
        for i, b in enumerate(table.beta.tolist())
    ]


def route_statistics(rollouts: Rollouts, beta: torch.Tensor) -> RouteTable:
    """Self-normalised weights exp(−β·cost) over the successes, for every β at once."""
    beta = beta.to(rollouts.cost)
    lw = log_weights(rollouts.cost.expand(beta.shape + rollouts.cost.shape), beta, dim=-1)
    w = lw.exp()
    wide = rollouts.wide.to(w)
    p = (w * wide).sum(-1)
    ess = effective_sample_size(lw)
    return RouteTable(beta, p, (p * (1 - p) / ess).sqrt(), (w * rollouts.cost).sum(-1), ess)


def goal_drift_proposal(setup: DoubleSlit, scale: float = 2.0) -> MultivariateNormal:
    """A proposal for importance sampling in closed loop: per-step drift from the start to the
    goal's centre over the horizon, ``scale`` × the prior's covariance. Weights correct it back
    to the prior, so it changes the variance of the estimate, not its target."""
    T = setup.problem.horizon
    g = torch.tensor(DOUBLE_SLIT_GOAL, dtype=setup.start.dtype, device=setup.start.device)
    drift = ((g[:2] + g[2:]) / 2 - setup.start[:2]) / T
    return MultivariateNormal(drift.expand(T, 2), scale * setup.prior.covariance_matrix)


@dataclass
class ClosedLoopTable:
    """Per (β, σ²): success, collision (crash) and timeout rates, mean path length of the
    successes, and the fractions of trials through the wide and the narrow slit."""

    beta: torch.Tensor
    sigma2: torch.Tensor
    success: torch.Tensor
    crash: torch.Tensor
    timeout: torch.Tensor
    length: torch.Tensor
    wide: torch.Tensor
    narrow: torch.Tensor
    trials: int
    seconds: float

    def rows(self) -> list[dict]:
        """One row per (β, σ²): the rates, the path length and the route fractions."""
        keys = ("success", "crash", "timeout", "length", "wide", "narrow")
        return [
            {"beta": b, "sigma2": s, **{k: float(getattr(self, k)[i, j]) for k in keys}, "n_trials": self.trials}
            for i, b in enumerate(self.beta.tolist())
            for j, s in enumerate(self.sigma2.tolist())
        ]


def closed_loop_study(
    setup: DoubleSlit,
    beta: torch.Tensor,
    sigma2: torch.Tensor,
    trials: int,
    num_samples: int,
    seed: int = 0,
    proposal: MultivariateNormal | None = None,
) -> ClosedLoopTable:
    """Receding-horizon importance sampling (mode "sample") with position-estimation error
    x̂ = x + N(0, σ² I) on (p_x, p_y); the whole (β, σ², trial) grid in one simulation."""
    from torchbr.closed_loop import simulate
    from torchbr.estimation import GaussianError
    from torchbr.policies.importance_sampling import ImportanceSampling

    dtype = setup.start.dtype
    beta, sigma2 = beta.to(dtype), sigma2.to(dtype)
    error = GaussianError(sigma2, torch.tensor([1.0, 1.0, 0.0], dtype=dtype))
    policy = ImportanceSampling(
        setup.problem,
        setup.prior,
        beta[:, None],
        num_samples=num_samples,
        proposal=goal_drift_proposal(setup) if proposal is None else proposal,
    )
    start = time.perf_counter()
    sim = simulate(
        setup.problem, policy, setup.start.expand(trials, 3).clone(), error, torch.Generator().manual_seed(seed)
    )
    seconds = time.perf_counter() - start
    status = sim.states[..., -1, 2]
    y = crossing_height(sim.states[..., :2])
    ok = status == GOAL
    length = torch.where(ok, sim.total_cost, torch.full_like(sim.total_cost, math.nan)).nanmean(-1)
    rate = lambda m: m.to(dtype).mean(-1)  # noqa: E731
    return ClosedLoopTable(
        beta,
        sigma2,
        rate(ok),
        rate(status == 2),
        rate(status == 0),
        length,
        rate((y >= WIDE_SLIT[0]) & (y <= WIDE_SLIT[1])),
        rate((y >= NARROW_SLIT[0]) & (y <= NARROW_SLIT[1])),
        trials,
        seconds,
    )


def format_closed_loop(table: ClosedLoopTable) -> str:
    lines = [
        f"{'beta':>6} {'sigma2':>8} {'success':>8} {'crash':>7} {'timeout':>8} {'length':>7} {'wide':>6} {'narrow':>7}"
    ]
    for i, b in enumerate(table.beta.tolist()):
        for j, s in enumerate(table.sigma2.tolist()):
            lines.append(
                f"{b:6g} {s:8.2g} {table.success[i, j]:8.2f} {table.crash[i, j]:7.2f} "
                f"{table.timeout[i, j]:8.2f} {table.length[i, j]:7.3f} {table.wide[i, j]:6.2f} "
                f"{table.narrow[i, j]:7.2f}"
            )
    lines.append(f"{table.trials} trials per cell, {table.seconds:.1f} s")
    return "\n".join(lines)


def double_slit_figure(rollouts, betas: tuple[float, float], path: Path, generator=None, paths: int = 25) -> Path:
    """Weighted trajectory densities for two β values with resampled paths (the paper's Fig. 1)."""
    plt = pyplot()
    from matplotlib.patches import Rectangle

    fig, axes = plt.subplots(1, 2, figsize=(9, 4.3), dpi=110)
    pts = rollouts.paths.reshape(-1, 2).cpu()
    # Count each path's points only until it is absorbed at the goal (it stays put afterwards).
    moved = torch.cat(
        (
            torch.ones_like(rollouts.paths[:, :1, 0], dtype=torch.bool),
            (rollouts.paths[:, 1:] != rollouts.paths[:, :-1]).any(-1),
        ),
        1,
    )
    for ax, b in zip(axes, betas):
        lw = log_weights(rollouts.cost, torch.tensor(b, dtype=rollouts.cost.dtype))
        w = lw.exp()
        per_point = (w[:, None] * moved.to(w)).reshape(-1).cpu()
        ax.hist2d(
            pts[:, 0].numpy(),
            pts[:, 1].numpy(),
            bins=60,
            range=[[0, 1], [0, 1]],
            weights=per_point.numpy(),
            cmap="Blues",
        )
        idx = torch.multinomial(w, paths, replacement=True, generator=generator)
        for k in idx.tolist():
            ax.plot(rollouts.paths[k, :, 0].cpu(), rollouts.paths[k, :, 1].cpu(), lw=0.6, color="k", alpha=0.5)
        for box in DOUBLE_SLIT_OBSTACLES:
            ax.add_patch(Rectangle(box[:2], box[2] - box[0], box[3] - box[1], color="0.3"))
        g = DOUBLE_SLIT_GOAL
        ax.add_patch(Rectangle(g[:2], g[2] - g[0], g[3] - g[1], color="tab:green", alpha=0.4))
        ax.plot(*DOUBLE_SLIT_START, "o", color="tab:red")
        p_wide = float((w * rollouts.wide.to(w)).sum())
        ax.set_title(f"β = {b:g}: P(wide slit) = {p_wide:.2f}", fontsize=10)
        ax.set_xlim(0, 1)
        ax.set_ylim(0, 1)
        ax.set_aspect("equal")
    fig.suptitle(f"{len(rollouts.cost)} successful prior roll-outs of {rollouts.n_rollouts:,}", fontsize=10)
    return save_figure(fig, path)


def runner_task(
    out_dir: Path,
    successes: int = 2000,
    betas: list[float] = (0.0, 1.0, 2.0, 4.0, 8.0, 16.0),
    closed_loop: bool = False,
    sigma2: list[float] = (0.0, 1e-4, 1e-3),
    trials: int = 50,
    samples: int = 1024,
    compile: bool = True,
    goal_rule: str = "endpoint",
    seed: int = 0,
) -> dict:
    """The runner's double-slit task (``task.*`` are these arguments): the offline roll-outs until
    ``successes`` reach the goal, weighted for each of ``betas`` and, with ``closed_loop``, the
    importance-sampling closed loop over ``sigma2`` (``trials`` each, ``samples`` per step),
    written to ``closed_loop.csv``. ``goal_rule`` is the paper code's "endpoint" or "segment" (a
    segment entering the goal counts). Returns the ``metrics.csv`` rows, a summary, TensorBoard
    series, the figure and a text."""
    if successes < 1:
        raise ValueError(f"successes: expected a positive integer, got {successes}")
    if any(not b >= 0 for b in betas):
        raise ValueError(f"betas: expected non-negative values, got {list(betas)}")
    if goal_rule not in GOAL_RULES:
        raise ValueError(f"goal_rule: expected one of {', '.join(GOAL_RULES)}, got {goal_rule!r}")
    betas, sigma2 = list(betas), list(sigma2)
    gen = torch.Generator().manual_seed(seed)
    roll = prior_rollouts(double_slit(goal_rule=goal_rule), successes, gen, compile=compile)
    table = route_statistics(roll, torch.tensor(list(betas)))
    rows = route_rows(roll, table)
    figure = double_slit_figure(roll, (float(betas[0]), float(betas[-1])), out_dir / "figure1.png", gen)
    summary = {"goal_rule": goal_rule, "rollouts_per_s": roll.n_rollouts / roll.seconds, "seconds": roll.seconds}
    series = {
        "double_slit/p_wide_slit": [r["p_wide_slit"] for r in rows],
        "double_slit/ess": [r["ess"] for r in rows],
        "double_slit/beta": list(betas),
    }
    text = [
        f"{len(roll.cost)} successes of {roll.n_rollouts:,} roll-outs ({summary['rollouts_per_s']:,.0f}/s), "
        f"goal rule {goal_rule}"
    ]
    if closed_loop:
        setup = double_slit(compile=compile, goal_rule=goal_rule)
        loop = closed_loop_study(setup, torch.tensor(list(betas)), torch.tensor(list(sigma2)), trials, samples, seed)
        atomic_write_csv(out_dir / "closed_loop.csv", loop.rows())
        for j, s in enumerate(sigma2):
            series[f"closed_loop/success/sigma2={s:g}"] = loop.success[:, j].tolist()
            series[f"closed_loop/wide/sigma2={s:g}"] = loop.wide[:, j].tolist()
        text.insert(0, format_closed_loop(loop))
    return {"rows": rows, "summary": summary, "series": series, "figure": figure, "text": "\n".join(text)}


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--successes", type=int, default=2000)
    parser.add_argument("--quick", action="store_true", help="100 successes, for a first look")
    parser.add_argument("--betas", type=float, nargs="+", default=[0.0, 1.0, 2.0, 4.0, 8.0, 16.0, 32.0])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=Path("outputs/double_slit"))
    parser.add_argument("--eager", action="store_true", help="do not torch.compile the workspace step")
    parser.add_argument(
        "--goal-rule",
        choices=GOAL_RULES,
        default="endpoint",
        help="endpoint (the default, the paper code's: a step arrives when its end point is in the "
        "goal and costs nothing) or segment (a segment entering the goal, charged up to its "
        "boundary)",
    )
    parser.add_argument(
        "--closed-loop",
        action="store_true",
        help="also run receding-horizon importance sampling under position-estimation error",
    )
    parser.add_argument("--sigma2", type=float, nargs="+", default=[0.0, 1e-4, 1e-3])
    parser.add_argument("--trials", type=int, default=50, help="closed-loop trials per (beta, sigma2)")
    parser.add_argument("--samples", type=int, default=1024, help="closed-loop importance samples per step")
    return parser


def main(argv: list[str] | None = None) -> None:
    args = _parser().parse_args(argv)
    torch.set_num_threads(1)
    setup = double_slit(goal_rule=args.goal_rule)
    gen = torch.Generator().manual_seed(args.seed)
    roll = prior_rollouts(setup, 100 if args.quick else args.successes, gen, compile=not args.eager)
    table = route_statistics(roll, torch.tensor(args.betas))
    print(
        f"goal rule: {args.goal_rule}; {len(roll.cost)} successes of {roll.n_rollouts:,} prior roll-outs "
        f"({len(roll.cost) / roll.n_rollouts:.2e}) in {roll.seconds:.1f} s: "
        f"{roll.n_rollouts / roll.seconds:,.0f} roll-outs/s"
    )
    print(f"{'beta':>6} {'P(wide)':>8} {'± se':>6} {'mean length':>12} {'ESS':>8}")
    for i, b in enumerate(args.betas):
        print(f"{b:6g} {table.p_wide[i]:8.3f} {table.p_wide_se[i]:6.3f} {table.cost_mean[i]:12.4f} {table.ess[i]:8.1f}")
    atomic_write_csv(args.out / "metrics.csv", route_rows(roll, table))
    fig = double_slit_figure(
        roll, (args.betas[0], args.betas[-1] if len(args.betas) > 1 else 8.0), args.out / "figure1.png", gen
    )
    print(f"wrote {args.out / 'metrics.csv'} and {fig}")
    if args.closed_loop:
        loop = closed_loop_study(
            double_slit(compile=not args.eager, goal_rule=args.goal_rule),
            torch.tensor(args.betas),
            torch.tensor(args.sigma2),
            4 if args.quick else args.trials,
            128 if args.quick else args.samples,
            args.seed,
        )
        print(format_closed_loop(loop))
        atomic_write_csv(args.out / "closed_loop.csv", loop.rows())
        print(f"wrote {args.out / 'closed_loop.csv'}")


if __name__ == "__main__":
    main()
