"""torchbr's warm-started importance sampling beside pytorch_mppi on the Panda's reach.

    python scripts/compare_mppi_panda.py [--seeds 16] [--steps 120] [--samples 500] [--beta 100]
                                         [--sigma2 0] [--json FILE] [--quick]

The task of ``experiment=panda_reach``: the same Panda dynamics module (q' = q + dt·u, dt 0.03,
velocities clamped to their limits), the same reaching cost (:class:`torchbr.costs.PandaReachCost`,
its forward kinematics by pytorch-kinematics on both sides), K samples of N(0, 0.15² I) joint
velocities, horizon 30, λ = 1/β, from the ready pose with the preset's joint-velocity process
noise and encoder error x̂ = q + N(0, σ² I). pytorch_mppi charges its running cost at the state
after each input, c(q_{t+1}, u_t): torchbr's stage cost at q_t plus its terminal cost, the same
sequence cost up to the constant c(q_0). torchbr runs all seeds as one batch through
``simulate(..., steps=N)``; pytorch_mppi runs one ``MPPI.command`` per seed and step, on noise
drawn from the same laws. Printed and written: the closed-loop cost (mean ± s.e. over seeds), the
success rate (flange within 2 cm of the goal at the end) and collision rate with their standard
errors, and ms per command (one seed alone on both, the median of three runs after a warm-up).
pytorch_mppi is an optional extra (``pip install pytorch-mppi``); without it only torchbr runs.
"""

from __future__ import annotations

import argparse
import math

import torch

import torchbr as br
from torchbr.experiments import panda_reach as pr
from torchbr.experiments.benchmarking import machine, report, timed_runs


def task(horizon: int = pr.HORIZON):
    """The preset's set-up (problem, prior, process noise), built once per call."""
    return pr.panda_setup(horizon=horizon)


_POLICIES: dict = {}


def policy_for(setup, samples, beta):
    """One warm-started importance sampler per setting, reused (``simulate`` resets its warm start),
    so that its compiled graph is built once."""
    key = (id(setup), samples, float(beta))
    if key not in _POLICIES:
        _POLICIES[key] = br.ImportanceSampling(
            setup.problem, setup.prior, beta, num_samples=samples, mode="mean", warm_start=True
        )
    return _POLICIES[key]


def torchbr_run(setup, x0, steps, samples, beta, sigma2, seed=1):
    """Closed loops of every start state in one batch: the states (seeds, steps+1, 7)."""
    policy = policy_for(setup, samples, beta)
    error = br.GaussianError(sigma2, setup.error_scale)
    sim = br.simulate(
        setup.problem,
        policy,
        x0,
        error,
        torch.Generator().manual_seed(seed),
        steps=steps,
        process_noise=setup.process_noise,
    )
    return sim.states


def mppi_run(setup, x0, steps, samples, beta, sigma2, seed=1):
    """One pytorch_mppi controller per start state, one command per step: the states (seeds, steps+1, 7)."""
    from pytorch_mppi import MPPI

    problem, noise = setup.problem, setup.prior.covariance_matrix[0]
    arm, cost = problem.dynamics, problem.cost
    draws = torch.Generator().manual_seed(seed)
    w_std = setup.process_noise.diagonal().sqrt() if setup.process_noise is not None else torch.zeros(7)
    e_std = math.sqrt(sigma2) * setup.error_scale.sqrt()
    states = []
    for i, q in enumerate(x0):
        torch.manual_seed(100 + i)
        ctrl = MPPI(
            lambda s, a: arm(s, problem.saturate(a)),
            lambda s, a: cost.stage(s, a),
            7,
            noise,
            num_samples=samples,
            horizon=problem.horizon,
            lambda_=1.0 / beta,
            u_min=problem.u_min,
            u_max=problem.u_max,
        )
        qs = [q]
        for _ in range(steps):
            q_hat = qs[-1] + e_std * torch.randn(7, dtype=q.dtype, generator=draws)
            u = problem.saturate(ctrl.command(q_hat))
            qs.append(arm(qs[-1], u) + w_std * torch.randn(7, dtype=q.dtype, generator=draws))
        states.append(torch.stack(qs))
    return torch.stack(states)


def summarise(setup, states) -> dict:
    """Closed-loop cost (the torchbr convention: stage costs of the applied inputs plus the
    terminal cost), success and collision rates, each with its standard error."""
    problem = setup.problem
    inputs = (states[:, 1:] - states[:, :-1]) / problem.dynamics.dt  # the velocities applied, noise included
    cost = problem.cost.stage(states[:, :-1], inputs).sum(-1) + problem.cost.terminal(states[:, -1])
    flags = pr.trial_metrics(problem, states)
    row = {}
    for name, values in (("cost", cost), ("success", flags["success"]), ("collision", flags["collision"])):
        row[name] = float(values.mean())
        row[f"{name}_se"] = float(values.std() / math.sqrt(len(values)))
    return row


def ms_per_command(run, setup, x0, steps, samples, beta, sigma2, repeats: int = 3) -> float:
    """Median over ``repeats`` timed runs of one seed, after one short untimed warm-up run."""
    run(setup, x0[:1], 3, samples, beta, sigma2)
    timed = timed_runs(lambda: run(setup, x0[:1], steps, samples, beta, sigma2), repeats, warmup=0)
    return 1e3 * timed["median_s"] / steps


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=16)
    parser.add_argument("--steps", type=int, default=120)
    parser.add_argument("--samples", type=int, default=500)
    parser.add_argument("--beta", type=float, default=100.0)
    parser.add_argument("--sigma2", type=float, default=0.0)
    parser.add_argument("--quick", action="store_true", help="2 seeds, 5 steps, 32 samples: a smoke test")
    parser.add_argument("--json", default=None)
    args = parser.parse_args(argv)
    if args.quick:
        args.seeds, args.steps, args.samples = 2, 5, 32
    torch.set_num_threads(1)
    setup = task()
    x0 = setup.x0.mean.expand(args.seeds, 7)
    runs = {"torchbr": torchbr_run}
    try:
        import pytorch_mppi  # noqa: F401

        runs["pytorch_mppi"] = mppi_run
    except ImportError:
        print("pytorch_mppi is not installed (pip install pytorch-mppi): torchbr alone")
    results = {"machine": machine("cpu"), "settings": vars(args), "panda_reach": {}}
    settings = (args.samples, args.beta, args.sigma2)
    for name, run in runs.items():
        row = summarise(setup, run(setup, x0, args.steps, *settings))
        row["ms_per_command"] = ms_per_command(run, setup, x0, min(args.steps, 20), *settings)
        results["panda_reach"][name] = row
        print(
            f"{name:13s} cost {row['cost']:8.2f} ± {row['cost_se']:5.2f}  success {row['success']:4.0%} ± "
            f"{row['success_se']:4.0%}  collision {row['collision']:4.0%}  {row['ms_per_command']:7.2f} ms/command"
        )
    report(results, args.json)
    return results


if __name__ == "__main__":
    main()
