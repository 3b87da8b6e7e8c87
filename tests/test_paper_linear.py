"""The paper's linear experiment: β* by bounded optimisation, the runner's table, and the script."""

import math
import subprocess
import sys
from pathlib import Path

import pytest
import torch

import torchbr as br
from torchbr.beta_star import exact_beta_star
from torchbr.optimize import golden_section, grid_then_golden

ROOT = Path(__file__).resolve().parents[1]


def test_golden_section_is_batched_and_exact_on_known_functions():
    centres = torch.tensor([0.3, -1.7, 2.5], dtype=torch.float64)
    x, fx = golden_section(
        lambda z: (z - centres) ** 2 + 1.0,
        torch.full((3,), -3.0, dtype=torch.float64),
        torch.full((3,), 3.0, dtype=torch.float64),
    )
    torch.testing.assert_close(x, centres, rtol=0, atol=1e-6)  # sqrt(eps) limit
    torch.testing.assert_close(fx, torch.ones(3, dtype=torch.float64))
    # A grid first finds the global minimum of a function with a worse local minimum.
    f = lambda z: torch.minimum((z + 2) ** 2 + 0.5, 3 * (z - 1.234) ** 2)  # noqa: E731
    x, fx = grid_then_golden(f, -4.0, 4.0, torch.Size([2]))
    torch.testing.assert_close(x, torch.full((2,), 1.234, dtype=torch.float64), rtol=0, atol=1e-6)


def test_beta_star_beats_a_dense_grid_and_respects_bounds(paper):
    error = br.GaussianError(torch.tensor([0.0, 1.0, 4.0], dtype=torch.float64), paper.error_scale)
    star = exact_beta_star(paper.problem, paper.prior, paper.x0, error, log10_range=(1.0, 2.7))
    dense = 10 ** torch.linspace(1.0, 2.7, 2001, dtype=torch.float64)
    J = br.expected_cost(paper.problem, br.LQBR(paper.problem, paper.prior, dense[:, None]), paper.x0, error)
    lqr = br.expected_cost(paper.problem, br.LQR(paper.problem), paper.x0, error)
    zero = br.expected_cost(paper.problem, br.LQBR(paper.problem, paper.prior, 0.0), paper.x0, error)
    best = torch.minimum(torch.minimum(J.min(0).values, lqr), zero)
    assert bool((star.cost <= best + 1e-12 * best.abs()).all())
    wide = exact_beta_star(paper.problem, paper.prior, paper.x0, error)
    assert bool((wide.cost <= star.cost * (1 + 1e-12)).all())
    # With the paper's prior and σ² = 1 the online cost has an interior minimum well below LQR's (β* ≈ 190).
    assert math.isfinite(float(wide.beta[1])) and float(wide.cost[1]) < 0.9 * float(lqr[1])
    around = wide.beta[1] * torch.tensor([0.99, 1.01], dtype=torch.float64)
    near = br.expected_cost(
        paper.problem, br.LQBR(paper.problem, paper.prior, around), paper.x0, br.GaussianError(1.0, paper.error_scale)
    )
    assert bool((near >= wide.cost[1]).all())
    assert float(wide.beta[0]) == math.inf  # without error LQR is best


def test_the_runner_table_has_an_lqr_row_mc_within_4_se_and_the_exact_curve(paper, tmp_path):
    from torchbr.runner import run

    args = ("sweep.trials=400", "sweep.beta_logspace.num=6", "sweep.seed=1", "progress=false", "tensorboard=false")
    result = run("paper_linear", *args, "bounds=false", out_dir=tmp_path / "job")
    assert len(result.rows) == 7 * 4 and math.isinf(result.rows[-1]["beta"])
    from lq_random import numpy_lqr_expected_cost

    lqr_offline = [r for r in result.rows if math.isinf(r["beta"]) and r["sigma2"] == 0.0][0]
    assert lqr_offline["cost_online_exact"] == pytest.approx(
        numpy_lqr_expected_cost(paper.problem, paper.x0), rel=1e-10
    )
    z = (result.column("cost_online") - result.column("cost_online_exact")) / result.column("cost_online_se")
    assert bool((z[result.column("cost_online_se") > 0].abs() < 4).all())
    wide = result.tensors
    assert wide["wide_cost"].shape == (361, 4) and wide["wide_lqr_cost"].shape == (4,)
    torch.testing.assert_close(wide["wide_lqr_cost"], wide["cost_online_exact"][-1], rtol=1e-12, atol=0)
    assert (tmp_path / "job" / "exact_cost_vs_beta.png").stat().st_size > 10_000
    assert run("paper_linear", *args, "bounds=false", out_dir=tmp_path / "job").skipped


@pytest.mark.integration
def test_the_script_is_the_runner_preset(tmp_path):
    """``python scripts/paper_linear.py ARGS`` is ``torchbr experiment=paper_linear ARGS``."""
    args = ["sweep.trials=20", "sweep.beta_logspace.num=3", "bounds=false", "tensorboard=false", "progress=false"]
    proc = subprocess.run(
        [sys.executable, str(ROOT / "scripts" / "paper_linear.py"), *args, f"hydra.run.dir={tmp_path / 'job'}"],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr
    assert "sigma2=9: beta*=" in proc.stdout
    rows = (tmp_path / "job" / "metrics.csv").read_text().splitlines()
    assert rows[0].startswith("controller,setup,beta,sigma2,cost_online,") and len(rows) == 1 + 4 * 4
