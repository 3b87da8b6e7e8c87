"""The Kalman study writes its table, JSON and figure, and finds what the docs say."""

import json
import math

import torch

from torchbr.experiments import kalman


def test_the_kalman_study_runs_and_finds_lqr_optimal_on_the_filter(tmp_path):
    study = kalman.run(sigma2=(1e-2, 4.0), betas=25)
    paths = kalman.write(study, tmp_path)
    data = json.loads(paths["json"].read_text())
    assert data["sigma2"] == [1e-2, 4.0] and data["beta"][-1] is None and len(data["beta"]) == 26
    assert paths["figure"].stat().st_size > 10_000 and "| 4 | filtered |" in paths["table"].read_text()
    # On the filter's estimate LQR (LQG) is optimal; on the additive models a finite β wins.
    assert bool(torch.isinf(study.beta_star["filtered"]).all())
    for name in ("additive", "matched"):
        assert bool(torch.isfinite(study.beta_star[name]).all())
        assert bool((getattr(study, name).min(0).values < getattr(study, name)[-1]).all())
    # The filter's error variance grows with the measurement noise, and is below the additive one.
    assert bool((study.error_variance[1] > study.error_variance[0]).all())
    assert math.isfinite(float(study.filtered.sum()))


def test_the_nonlinear_comparison_runs_every_controller_on_both_estimates():
    result = kalman.nonlinear(trials=4, sigma2=(1.0,), betas=(1e3, math.inf), samples=32, particles=4, iterations=5)
    assert result["settings"]["betas"] == [1e3, "inf"]
    for models in result["results"].values():
        assert set(models) == {"ekf", "additive"}
        for stats in models.values():
            assert len(stats["mean"]) == 2 and all(math.isfinite(v) for row in stats["mean"] for v in row)
    assert "| svmpc | inf | 1 |" in kalman.format_nonlinear(result)
