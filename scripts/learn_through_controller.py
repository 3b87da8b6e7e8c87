"""Learning through the controller, beside mpc.pytorch (:mod:`torchbr.experiments.learning`).

    python scripts/learn_through_controller.py [--quick] [--mpc-python PATH] [--out docs/learning]

- imitation of an expert's LQR inputs (learn A and B; n 6, m 2, horizon 12, batch 8, Adam lr 1e-2,
  200 steps, float64) through torchbr's LQR and, with ``--mpc-python``, through mpc.pytorch in that
  environment (``python -m venv .venv-mpc && .venv-mpc/bin/pip install -c constraints.txt mpc==0.0.6``),
  one thread, in one run: both loss curves and the ms per gradient step; the same through LQBR at β = 10;
- β by gradient on the paper's linear problem beside ``exact_beta_star``;
- the nonlinear quadrotor's mass from closed loops with estimation error, through importance sampling.

Writes ``learning.json`` and ``imitation.png`` to ``--out``; ``--quick`` runs 20 Adam steps.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

import torch

from torchbr.beta_star import exact_beta_star
from torchbr.experiments import learning
from torchbr.experiments.paper_setups import paper_linear
from torchbr.files import atomic_write_text
from torchbr.plots import pyplot, save_figure

MPC_SIDE = Path(__file__).resolve().parent / "mpc_pytorch_imitation.py"


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="20 Adam steps instead of 200")
    parser.add_argument("--mpc-python", help="the python of an environment with mpc.pytorch (pip install mpc)")
    parser.add_argument("--out", type=Path, default=Path("docs/learning"))
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    steps, lr = (20 if args.quick else 200), 1e-2
    data = torch.load(learning.IMITATION_DATA)
    lqr = learning.imitate(data, steps=steps, lr=lr)
    lqbr = learning.imitate(data, steps=steps, lr=lr, beta=10.0)
    report = {
        "steps": steps,
        "lr": lr,
        "torchbr_lqr": {"losses": lqr.losses, "ms_per_step": lqr.ms_per_step},
        "torchbr_lqbr_beta_10": {"losses": lqbr.losses, "ms_per_step": lqbr.ms_per_step},
    }
    for name, run in (("LQR", lqr), ("LQBR, beta = 10", lqbr)):
        loss = f"loss {run.losses[0]:.4g} -> {run.losses[-1]:.4g}"
        print(f"imitation through {name}: {loss}, {run.ms_per_step:.2f} ms per step")
    if not args.mpc_python:
        print("imitation: mpc.pytorch not run (give --mpc-python PATH, the python of an environment with mpc)")
    if args.mpc_python:
        side = subprocess.run(
            [args.mpc_python, str(MPC_SIDE), str(learning.IMITATION_DATA), str(steps), str(lr)],
            capture_output=True,
            text=True,
            check=True,
        )
        mpc = json.loads(side.stdout.splitlines()[-1])
        gap = max(abs(a - b) / abs(b) for a, b in zip(lqr.losses, mpc["losses"]))
        report["mpc_pytorch"] = mpc | {"max_relative_loss_gap": gap}
        print(
            f"imitation: max relative loss gap {gap:.2e}; ms per step torchbr {lqr.ms_per_step:.2f}, "
            f"mpc.pytorch {mpc['ms_per_step']:.2f}"
        )
    setup = paper_linear()
    sigma2 = torch.tensor([1.0, 4.0], dtype=torch.float64)
    found = learning.beta_by_gradient(setup.problem, setup.prior, setup.x0, sigma2, setup.error_scale, start=1.0)
    from torchbr.estimation import GaussianError

    exact = exact_beta_star(setup.problem, setup.prior, setup.x0, GaussianError(sigma2, setup.error_scale))
    report["beta_by_gradient"] = {
        "sigma2": sigma2.tolist(),
        "beta": (10.0**found.log10_beta).tolist(),
        "cost": found.cost.tolist(),
        "grad_log10_beta": found.grad.tolist(),
        "exact_beta_star": exact.beta.tolist(),
        "exact_cost": exact.cost.tolist(),
    }
    fit = learning.mass_from_closed_loops(trials=4 if args.quick else 8)
    report["mass_from_closed_loops"] = {
        "mass": fit.mass,
        "start": fit.start,
        "true_mass": fit.true_mass,
        "losses": list(fit.losses),
        **fit.sizes,
    }
    print(f"mass: {fit.start} -> {fit.mass:.6f} (true {fit.true_mass})")
    args.out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(args.out / "learning.json", json.dumps(report, indent=1))
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6, 4), dpi=110)
    ax.semilogy(lqr.losses, label=f"torchbr LQR ({lqr.ms_per_step:.1f} ms/step)")
    if "mpc_pytorch" in report:
        mpc = report["mpc_pytorch"]
        ax.semilogy(mpc["losses"], "--", label=f"mpc.pytorch ({mpc['ms_per_step']:.1f} ms/step)")
    ax.semilogy(lqbr.losses, label=f"torchbr LQBR, β = 10 ({lqbr.ms_per_step:.1f} ms/step)")
    ax.set(xlabel="Adam step", ylabel="imitation loss", title="learning A, B through the controller")
    ax.legend()
    save_figure(fig, args.out / "imitation.png")
    print(json.dumps(report["beta_by_gradient"]))
    return report


if __name__ == "__main__":
    sys.exit(main() and 0)
