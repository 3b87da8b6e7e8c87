"""The nonlinear SV-MPC experiment: the quick script, shared vs independent noise, the hand adjoint."""

import json
import math
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import pytest
import torch

import torchbr as br
from torchbr.experiments import paper_quadrotor as exp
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


@pytest.mark.slow
@pytest.mark.integration
def test_quick_script_with_independent_and_shared_noise(tmp_path):
    for flag in ([], ["--shared-noise"]):
        out = tmp_path / ("shared" if flag else "independent")
        proc = subprocess.run(
            [sys.executable, str(ROOT / "scripts" / "paper_quadrotor.py"), "--quick", "--out", str(out), *flag],
            capture_output=True,
            text=True,
            timeout=600,
        )
        assert proc.returncode == 0, proc.stderr
        assert "gradient_mpc" in proc.stdout and "beta*" in proc.stdout
        assert ("ONE shared noise" in proc.stdout) == bool(flag)
        rows = (out / "costs.csv").read_text().splitlines()
        assert rows[0] == "controller,variant,shared_noise,beta,noise_std_scale,mean,std,median,se,n_trials"
        assert len(rows) == 1 + 4 * 2
        assert set(json.loads((out / "summary.json").read_text())["beta_star"]) == {"0.0", "2.0"}


def test_shared_noise_gives_every_trial_the_same_errors():
    config = exp.QuadrotorConfig.quick(trials=3, iterations=2, baseline_iterations=2, betas=[math.inf])
    tables = [exp.run(replace(config, shared_noise=shared)) for shared in (False, True)]
    # One replayed sequence: trials from one x₀ differ only by the controller's own randomness.
    setup = paper_quadrotor()
    x0 = setup.x0.mean.expand(5, 6).clone()
    policy = br.GradientMPC(setup.problem, iterations=2, lr=0.1)
    sequence = torch.randn(12, 6, dtype=torch.float64, generator=torch.Generator().manual_seed(0))
    for error, shared in (
        (br.GaussianError(4.0, setup.error_scale**2), False),
        (br.ReplayError(setup.error_scale * sequence, 2.0), True),
    ):
        sim = br.simulate(setup.problem, policy, x0, error, torch.Generator().manual_seed(0))
        e = sim.estimates - sim.states[..., :-1, :]
        assert torch.equal(e[0], e[1]) == shared
    assert all(t.mean.shape == (2, 2) for t in tables) and tables[1].shared_noise


def test_table_statistics_and_beta_star():
    config = exp.QuadrotorConfig.quick(trials=4, iterations=5, baseline_iterations=5)
    table = exp.run(config)
    assert table.mean.shape == (4, 2) and table.labels[-1] == "gradient_mpc"
    assert bool((table.se * math.sqrt(4) - table.std).abs().max() < 1e-4)
    for j, b in enumerate(table.beta_star):
        assert table.mean[config.betas.index(b), j] == table.mean[:-1, j].min()
