"""Learning through the controller: the imitation loss's gradient in (A, B) through LQR and LQBR
against central differences, its Adam curve against mpc.pytorch's where an environment with it is
named (``TORCHBR_MPC_PYTHON``), β by gradient against ``exact_beta_star``, the quadrotor's mass
through importance sampling, and the script's quick run."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from torchbr.beta_star import exact_beta_star
from torchbr.estimation import GaussianError
from torchbr.experiments import learning
from torchbr.experiments.paper_setups import paper_linear

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def data():
    return torch.load(learning.IMITATION_DATA)


def test_the_data_file_is_the_seeded_problem(data):
    for key, value in learning.make_imitation_data().items():
        assert torch.equal(data[key], value), key


@pytest.mark.parametrize("beta", [None, 10.0])
def test_the_imitation_loss_differentiates_in_a_and_b(data, beta):
    """The exact gradient of the loss through the Riccati recursion and the roll-out, against central
    differences in a few entries of A and B (the loss is a smooth function of both)."""
    expert = learning.inputs(learning.imitation_problem(data["A"], data["B"]), data["x0"], beta)
    loss = lambda A, B: (learning.inputs(learning.imitation_problem(A, B), data["x0"], beta) - expert).pow(2).mean()  # noqa: E731
    A, B = (data[k].clone().requires_grad_(True) for k in ("A0", "B0"))
    grad_A, grad_B = torch.autograd.grad(loss(A, B), (A, B))
    h = 1e-6
    with torch.no_grad():
        for grad, which, index in ((grad_A, "A", (1, 2)), (grad_A, "A", (5, 0)), (grad_B, "B", (3, 1))):
            e = torch.zeros_like(data[f"{which}0"])
            e[index] = h
            at = lambda d: loss(data["A0"] + d, data["B0"]) if which == "A" else loss(data["A0"], data["B0"] + d)  # noqa: E731
            fd = (at(e) - at(-e)) / (2 * h)
            torch.testing.assert_close(grad[index], fd, rtol=1e-6, atol=1e-12)
    assert float(loss(data["A"], data["B"])) == 0.0  # the expert imitates itself


def test_adam_learns_the_expert_inputs(data):
    run = learning.imitate(data, steps=60)
    assert run.losses[-1] < 0.05 * run.losses[0]
    assert all(b <= a * (1 + 1e-9) for a, b in zip(run.losses[:20], run.losses[1:20]))  # a steady descent


@pytest.mark.skipif(
    not os.environ.get("TORCHBR_MPC_PYTHON"),
    reason="TORCHBR_MPC_PYTHON names no environment with mpc.pytorch (pip install mpc)",
)
def test_the_loss_curve_equals_mpc_pytorchs(data):
    side = subprocess.run(
        [
            os.environ["TORCHBR_MPC_PYTHON"],
            str(ROOT / "scripts" / "mpc_pytorch_imitation.py"),
            str(learning.IMITATION_DATA),
            "30",
            "0.01",
        ],
        capture_output=True,
        text=True,
        check=True,
    )
    theirs = json.loads(side.stdout.splitlines()[-1])["losses"]
    ours = learning.imitate(data, steps=30).losses
    for a, b in zip(ours, theirs):
        assert a == pytest.approx(b, rel=1e-6)


def test_beta_by_gradient_finds_the_exact_beta_star():
    """On the paper's linear problem (σ² = 1, 4): the gradient vanishes to rounding there, and the cost
    equals the cost at exact_beta_star's β to 1e-9 relative."""
    setup = paper_linear()
    sigma2 = torch.tensor([1.0, 4.0], dtype=torch.float64)
    found = learning.beta_by_gradient(setup.problem, setup.prior, setup.x0, sigma2, setup.error_scale, start=1.0)
    exact = exact_beta_star(setup.problem, setup.prior, setup.x0, GaussianError(sigma2, setup.error_scale))
    assert (found.grad.abs() <= 1e-10 * found.cost).all(), found.grad
    torch.testing.assert_close(found.cost, exact.cost, rtol=1e-9, atol=0.0)
    torch.testing.assert_close(10.0**found.log10_beta, exact.beta, rtol=1e-6, atol=0.0)


@pytest.mark.integration  # a study: closed loops and an L-BFGS fit through the sampler
def test_the_quadrotors_mass_is_recovered_through_importance_sampling():
    """From closed loops with estimation error (σ² = 1), through the commands of importance sampling
    planning with a model quadrotor: 1% of the true mass from a guess 30% off."""
    fit = learning.mass_from_closed_loops(trials=4, samples=256, start=1.3)
    assert abs(fit.start - fit.true_mass) >= 0.3 * fit.true_mass
    assert abs(fit.mass - fit.true_mass) <= 0.01 * fit.true_mass, fit
    assert fit.losses[1] < 1e-3 * fit.losses[0]


@pytest.mark.integration
def test_the_script_runs_quick(tmp_path):
    proc = subprocess.run(
        [sys.executable, str(ROOT / "scripts" / "learn_through_controller.py"), "--quick", "--out", str(tmp_path)],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    report = json.loads((tmp_path / "learning.json").read_text())
    assert len(report["torchbr_lqr"]["losses"]) == 20 and report["beta_by_gradient"]["sigma2"] == [1.0, 4.0]
    assert (tmp_path / "imitation.png").stat().st_size > 10_000
