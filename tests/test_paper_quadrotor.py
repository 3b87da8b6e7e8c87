"""The nonlinear SV-MPC experiment: the quick script, shared vs independent noise, the hand adjoint."""

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest
import torch

import torchbr as br
from torchbr.experiments.paper_setups import paper_quadrotor

ROOT = Path(__file__).resolve().parents[1]


def test_setup_matches_the_paper_code():
    setup = paper_quadrotor()
    quad = setup.problem.dynamics
    assert (quad.mass, quad.inertia, quad.gravity, quad.dt) == (1.0, 1.0, 9.82, 0.3)
    torch.testing.assert_close(setup.problem.cost.u_ref, torch.tensor([9.82, 0.0], dtype=torch.float64))
    cov = setup.prior.covariance_matrix
    assert torch.equal(cov, torch.diag_embed(cov.diagonal(dim1=-2, dim2=-1)))  # per-step diagonal
    lin = br.lqr_input_prior(setup.linear_problem, setup.x0)
    torch.testing.assert_close(setup.prior.mean, lin.mean + torch.tensor([9.82, 0.0], dtype=torch.float64))


def test_the_quadrotors_hand_adjoint_matches_autograd():
    setup = paper_quadrotor()
    assert setup.problem.gradient_method == "adjoint"
    gen = torch.Generator().manual_seed(0)
    x = torch.randn(3, 1, 6, generator=gen, dtype=torch.float64)
    for S in (12, 4, 1):
        U = setup.problem.cost.u_ref + torch.randn(3, 5, S, 2, generator=gen, dtype=torch.float64)
        with torch.enable_grad():
            Ur = U.clone().requires_grad_(True)
            C = setup.problem.sequence_cost(x, Ur)
            (G,) = torch.autograd.grad(C.sum(), Ur)
        total, grad = setup.problem.cost_and_grad(x, U)
        torch.testing.assert_close(total, C.detach(), rtol=1e-12, atol=0)
        torch.testing.assert_close(grad, G, rtol=1e-10, atol=1e-10)


@pytest.mark.integration
@pytest.mark.slow  # the fast tier keeps a cheaper check of the same path
def test_compiled_svmpc_equals_the_eager_path():
    setup = paper_quadrotor()
    beta = torch.tensor([0.0, 1e4, math.inf], dtype=torch.float64)
    x = setup.x0.mean + 0.05 * torch.randn(3, 1, 6, generator=torch.Generator().manual_seed(1), dtype=torch.float64)
    outs = []
    for backend in ("eager", "compiled"):
        policy = br.SVMPC(
            setup.problem, setup.prior, beta, num_particles=4, iterations=15, lr=0.1, clip=1.0, backend=backend
        )
        outs.append([policy(x, t, generator=torch.Generator().manual_seed(2)) for t in (0, 7)])
    for eager, compiled in zip(*outs):
        torch.testing.assert_close(compiled, eager, rtol=1e-7, atol=1e-9)


@pytest.mark.integration
def test_the_script_is_the_runner_preset_and_error_shared_replays_one_sequence(tmp_path):
    """``python scripts/paper_quadrotor.py ARGS`` is ``torchbr experiment=paper_quadrotor ARGS``;
    with ``error=shared`` every trial meets the same errors."""
    tiny = [
        "sweep.beta=[1e4]",
        "sweep.beta_logspace=null",
        "sweep.include_zero=false",
        "sweep.sigma2=[4.0]",
        "sweep.trials=3",
        "controller.num_particles=2",
        "controller.iterations=2",
        "bounds=false",
        "tensorboard=false",
        "progress=false",
    ]
    out = tmp_path / "job"
    proc = subprocess.run(
        [sys.executable, str(ROOT / "scripts" / "paper_quadrotor.py"), *tiny, "error=shared", f"hydra.run.dir={out}"],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr
    assert "_target_: torchbr.ReplayError.one_draw" in (out / "config.yaml").read_text()
    assert set(json.loads((out / "summary.json").read_text())["beta_star"]) == {"4"}
    states = torch.load(out / "results.pt")["states_sample"]  # (B, S, N, T+1, n)
    assert states.shape[:3] == (2, 1, 3)


def test_one_draw_gives_every_trial_the_same_errors_with_the_gaussian_variance():
    setup = paper_quadrotor()
    x0 = setup.x0.mean.expand(5, 6).clone()
    policy = br.GradientMPC(setup.problem, iterations=2, lr=0.1)
    scale = setup.error_scale**2
    shared = br.ReplayError.one_draw(torch.tensor([1.0, 4.0], dtype=torch.float64), scale, setup.problem, seed=3)
    assert shared.errors.shape == (12, 6) and shared.batch_shape == (2,)
    again = br.ReplayError.one_draw(4.0, scale, setup.problem, seed=3)
    torch.testing.assert_close(again.gain * again.errors, shared.gain[1] * shared.errors)
    for error, same in ((br.GaussianError(4.0, scale), False), (again, True)):
        sim = br.simulate(setup.problem, policy, x0, error, torch.Generator().manual_seed(0))
        e = sim.estimates - sim.states[..., :-1, :]
        assert torch.equal(e[0], e[1]) == same
    # Over seeds, the replayed errors have the variance σ²·v of GaussianError(σ², v) per coordinate.
    draws = torch.stack([br.ReplayError.one_draw(4.0, scale, setup.problem, seed=k).errors * 2.0 for k in range(400)])
    ratio = draws.flatten(0, 1).var(0) / (4.0 * scale)
    assert bool(((ratio - 1).abs() < 0.1).all()), ratio
