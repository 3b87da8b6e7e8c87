"""SV-MPC's engines on systems a user writes: iterations per second, compile time apart, to JSON.

    python scripts/bench_engines.py [--trials 320] [--particles 16] [--iterations 100]
                                    [--repeats 9] [--json docs/bench/engines.json] [--quick]
                                    [--only quadrotor pendulum cart-pole]

Each system is a plain ``nn.Module`` written the way a user of the package would write one (the
state split with ``unbind``, the next state built with ``stack``; no hand-written adjoint, no
linear form): the pendulum and the cart-pole of notebook 06's kind and the planar quadrotor
rewritten so. Each engine runs one SV-MPC step (t = 0, β = 1e4 for every trial, Adam at lr 0.1,
∞-clip 1) on ``--trials`` × ``--particles`` particles in float32 on one thread; the first call
(compilation, or the C++ kernel's build or load) is reported apart as ``first_call_s``. Then
the engines of a system are timed in ``--repeats`` interleaved rounds (each round calls every
engine once), so that drift in the machine's speed hits them alike: ``ms_per_iteration`` is an
engine's median, and the ratios between engines are medians of the per-round ratios. The C++
kernel runs the package's own quadrotor (same dynamics, hand adjoint), the yardstick for the
compiled engine.
"""

from __future__ import annotations

import argparse
import statistics

import torch
from torch import nn

import torchbr as br
from torchbr.experiments.benchmarking import interleaved_runs, machine, report
from torchbr.experiments.paper_setups import paper_quadrotor


class Pendulum(nn.Module):
    """θ'' = −(g/l) sin θ − c θ' + u, explicit Euler; state (θ, θ'), input (torque,)."""

    state_dim, input_dim = 2, 1

    def __init__(self, dt=0.05, g=9.81, length=1.0, damping=0.1):
        super().__init__()
        self.dt, self.g, self.length, self.damping = dt, g, length, damping

    def forward(self, x, u):
        shape = torch.broadcast_shapes(x.shape[:-1], u.shape[:-1])
        th, w = x.expand(shape + (2,)).unbind(-1)
        acc = -(self.g / self.length) * torch.sin(th) - self.damping * w + u.expand(shape + (1,))[..., 0]
        return torch.stack((th + self.dt * w, w + self.dt * acc), -1)


class CartPole(nn.Module):
    """The cart-pole (cart mass M, pole mass m, half-length l), explicit Euler; state (p, θ, p', θ'),
    input (force,)."""

    state_dim, input_dim = 4, 1

    def __init__(self, dt=0.05, cart=1.0, pole=0.1, length=0.5, g=9.81):
        super().__init__()
        self.dt, self.M, self.m, self.l, self.g = dt, cart, pole, length, g

    def forward(self, x, u):
        shape = torch.broadcast_shapes(x.shape[:-1], u.shape[:-1])
        p, th, v, w = x.expand(shape + (4,)).unbind(-1)
        f = u.expand(shape + (1,))[..., 0]
        sin, cos = torch.sin(th), torch.cos(th)
        total = self.M + self.m
        tmp = (f + self.m * self.l * w * w * sin) / total
        alpha = (self.g * sin - cos * tmp) / (self.l * (4.0 / 3.0 - self.m * cos * cos / total))
        acc = tmp - self.m * self.l * alpha * cos / total
        dt = self.dt
        return torch.stack((p + dt * v, th + dt * w, v + dt * acc, w + dt * alpha), -1)


class PlainQuadrotor(nn.Module):
    """The planar quadrotor (y, z, θ, y', z', θ'; thrust, moment), explicit Euler, as a user writes it."""

    state_dim, input_dim = 6, 2

    def __init__(self, dt=0.3, mass=1.0, gravity=9.82, inertia=1.0):
        super().__init__()
        self.dt, self.mass, self.gravity, self.inertia = dt, mass, gravity, inertia

    def forward(self, x, u):
        shape = torch.broadcast_shapes(x.shape[:-1], u.shape[:-1])
        y, z, th, vy, vz, w = x.expand(shape + (6,)).unbind(-1)
        thrust, moment = u.expand(shape + (2,)).unbind(-1)
        dt, k = self.dt, self.dt / self.mass
        return torch.stack(
            (
                y + dt * vy,
                z + dt * vz,
                th + dt * w,
                vy - k * thrust * torch.sin(th),
                vz + k * thrust * torch.cos(th) - dt * self.gravity,
                w + dt / self.inertia * moment,
            ),
            -1,
        )


def systems(dtype) -> dict:
    """name → (prior, x0 mean, engines): the three plain modules, each with a quadratic cost and a
    per-step Gaussian prior; ``engines`` maps each engine to the problem it runs (for the
    quadrotor the C++ kernel runs the package's own module, the same dynamics with a hand adjoint)."""
    eye = lambda k: torch.eye(k, dtype=dtype)  # noqa: E731
    quad = paper_quadrotor(dtype)
    q = quad.problem.dynamics
    plain = br.Problem(PlainQuadrotor(q.dt, q.mass, q.gravity, q.inertia), quad.problem.cost, quad.problem.horizon)
    out = {"quadrotor": (quad.prior, quad.x0.mean, {"eager": plain, "compiled": plain, "native": quad.problem})}
    for name, module, n, T in (("pendulum", Pendulum(), 2, 20), ("cart-pole", CartPole(), 4, 20)):
        cost = br.QuadraticCost(eye(n), 0.1 * eye(1), 10 * eye(n))
        prior = torch.distributions.MultivariateNormal(torch.zeros(T, 1, dtype=dtype), 0.5 * eye(1).expand(T, 1, 1))
        x0 = torch.zeros(n, dtype=dtype)
        x0[min(1, n - 1) if name == "cart-pole" else 0] = 0.5
        problem = br.Problem(module, cost, T)
        out[name] = (prior, x0, {"eager": problem, "compiled": problem})
    return out


def measure(prior, x0, engines, trials, particles, iterations, repeats) -> dict:
    """One SV-MPC step on (trials,) estimates through each engine of ``engines`` (name → problem;
    eager runs a tenth of the iterations), timed in interleaved rounds: first call and median
    timings per engine, and per-round ratios of time per iteration (medians over the rounds)."""
    counts = {e: max(1, iterations // 10) if e == "eager" else iterations for e in engines}
    calls = {}
    for engine, problem in engines.items():
        policy = br.SVMPC(
            problem,
            prior,
            torch.tensor(1e4),
            num_particles=particles,
            iterations=counts[engine],
            lr=0.1,
            clip=1.0,
            backend=engine,
        )
        x = x0.expand(trials, x0.shape[-1]).contiguous()
        calls[engine] = lambda policy=policy, x=x: policy(x, 0, torch.Generator().manual_seed(0))
    timing = interleaved_runs(calls, repeats, 1)
    per_iteration = {e: [t / counts[e] for t in timing[e]["times_s"]] for e in engines}
    runs = {}
    for engine in engines:
        ms = 1e3 * timing[engine]["median_s"] / counts[engine]
        runs[engine] = dict(timing[engine], iterations=counts[engine], ms_per_iteration=ms, iterations_per_s=1e3 / ms)
    ratio = lambda a, b: statistics.median(x / y for x, y in zip(per_iteration[a], per_iteration[b]))  # noqa: E731
    runs["compiled_speedup_over_eager"] = ratio("eager", "compiled")
    if "native" in engines:
        runs["compiled_time_over_native"] = ratio("compiled", "native")
    return runs


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=320)
    parser.add_argument("--particles", type=int, default=16)
    parser.add_argument("--iterations", type=int, default=100)
    parser.add_argument("--repeats", type=int, default=9)
    parser.add_argument("--quick", action="store_true", help="8 trials, 4 particles, 3 iterations, 1 repeat")
    parser.add_argument("--only", nargs="+", default=None, help="systems to run (default all)")
    parser.add_argument("--json", default=None)
    args = parser.parse_args(argv)
    if args.quick:
        args.trials, args.particles, args.iterations, args.repeats = 8, 4, 3, 1
    torch.set_num_threads(1)
    results = {
        "machine": machine("cpu"),
        "settings": f"{args.trials} trials x {args.particles} particles, float32, one SV-MPC step at t = 0; "
        "engines timed in interleaved rounds",
        "runs": {},
    }
    for name, (prior, x0, engines) in systems(torch.float32).items():
        if args.only and name not in args.only:
            continue
        native = engines.get("native")
        if native is not None and br.policies.svgd.NativeEngine.unsupported(
            br.policies.svgd.Request(native, device=x0.device)
        ):
            del engines["native"]
        runs = measure(prior, x0, engines, args.trials, args.particles, args.iterations, args.repeats)
        for engine in engines:
            print(f"{name:10s} {engine:8s} {runs[engine]['ms_per_iteration']:9.3f} ms/iteration", flush=True)
        print(f"{name:10s} compiled over eager {runs['compiled_speedup_over_eager']:.2f}x", flush=True)
        results["runs"][name] = runs
    report(results, args.json)
    return results


if __name__ == "__main__":
    main()
