"""Where the theorem's bound beats the trivial bound ΔJ ≤ 10·J_off: the study, and the cost-scale
identity that lets it skip a grid over the cost scale."""

import math

import torch

from torchbr.costs import QuadraticCost
from torchbr.experiments import vacuity
from torchbr.experiments.tightness import single_step_case
from torchbr.problem import Problem

F64 = torch.float64


def test_scaling_the_cost_by_c_is_the_bound_at_c_beta_times_c():
    problem, prior, x0, scale = single_step_case()
    c = 10.0
    cost = problem.cost
    scaled = Problem(problem.dynamics, QuadraticCost(c * cost.Q, c * cost.R, c * cost.Qf), 1)
    beta = torch.tensor([0.3, 3.0, 30.0], dtype=F64)
    kw = dict(scale=scale, sigma2=[0.01, 1.0], num_trials=512, seed=0)
    base = vacuity.case_rows("base", problem, prior, x0, **kw, beta=c * beta)
    big = vacuity.case_rows("scaled", scaled, prior, x0, **kw, beta=beta)
    for a, b in zip(base, big):
        assert math.isclose(b["log10_bound"], a["log10_bound"] + math.log10(c), rel_tol=1e-9, abs_tol=1e-9)
        assert math.isclose(b["excess"], a["excess"], rel_tol=1e-9, abs_tol=1e-9) and b["useful"] == a["useful"]
        assert math.isclose(b["gamma"], a["gamma"], rel_tol=1e-9, abs_tol=1e-12)


def test_the_study_finds_the_useful_region_and_the_term_that_closes_it(tmp_path):
    vacuity.main(["--quick", "--out", str(tmp_path)])
    text = (tmp_path / "vacuity.txt").read_text()
    rows = vacuity.study((1, 12), beta=10.0 ** torch.linspace(-2.0, 8.0, 7, dtype=F64), num_trials=256)
    useful = {
        name: sum(r["useful"] for r in rows if r["case"] == name) for name in dict.fromkeys(r["case"] for r in rows)
    }
    assert useful["double integrator T=1"] > 0 and useful["quadrotor T=12"] == 0
    for r in rows:  # the terms add up to the bound: log10 bound = error term + KL term − log10 β
        total = r["log10_error_term"] + r["log10_kl_term"] - math.log10(r["beta"])
        assert math.isclose(r["log10_bound"], total, rel_tol=1e-9, abs_tol=1e-9)
        assert r["useful"] == (r["gamma"] < 1 and r["excess"] < 0)
    twelve = [r for r in rows if r["case"] == "quadrotor T=12"]
    assert min(r["log10_error_term"] for r in twelve) > 10 * max(r["log10_kl_term"] for r in twelve if r["beta"] < 1)
    assert "quadrotor T=12" in text and (tmp_path / "vacuity.png").stat().st_size > 10_000
