"""The paper's own choices, one option away: the prior's floor, replayed errors, the paper code's SV-MPC."""

import math

import numpy as np
import pytest
import torch
from conftest import needs_compiler

import torchbr as br
from torchbr.distributions import standard_normal
from torchbr.experiments.paper_setups import paper_linear, paper_quadrotor
from torchbr.inference import clip, median_bandwidth, pairwise_sq_dists

F64 = torch.float64


def _lqr_input_moments(problem, x0):
    """K_t m_t and K_t C_t K_tᵀ of the LQR closed loop, by an independent numpy recursion."""
    A, B = (problem.dynamics.A.numpy(), problem.dynamics.B.numpy())
    Q, R, Qf = (getattr(problem.cost, k).numpy() for k in ("Q", "R", "Qf"))
    P, gains = Qf, []
    for _ in range(problem.horizon):
        K = -np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
        P = Q + A.T @ P @ A + A.T @ P @ B @ K
        gains.append(K)
    m, C = x0.mean.numpy(), x0.covariance_matrix.numpy()
    means, covs = [], []
    for K in reversed(gains):
        means.append(K @ m)
        covs.append(K @ C @ K.T)
        m, C = (A + B @ K) @ m, (A + B @ K) @ C @ (A + B @ K).T
    return np.stack(means), np.stack(covs)


def test_the_floor_prior_is_the_raw_lqr_input_covariance_plus_floor():
    setup = paper_linear(floor=None)
    mean, cov = _lqr_input_moments(setup.problem, setup.x0)
    eye = np.eye(2)
    for floor in (1e-11, 1e-14, 0.0):
        prior = br.lqr_input_prior(setup.problem, setup.x0, floor=floor)
        np.testing.assert_allclose(prior.mean.numpy(), mean, rtol=1e-9, atol=1e-15)
        np.testing.assert_allclose(prior.covariance_matrix.numpy(), cov + floor * eye, rtol=1e-8, atol=1e-20)
    per_step = torch.logspace(-12, -8, 12, dtype=F64)
    prior = br.lqr_input_prior(setup.problem, setup.x0, floor=per_step)
    np.testing.assert_allclose(
        prior.covariance_matrix.numpy(), cov + per_step.numpy()[:, None, None] * eye, rtol=1e-8, atol=1e-20
    )
    # The default of the paper's setup is the paper code's floor; the minimal prior adds almost nothing.
    assert torch.equal(
        paper_linear().prior.covariance_matrix,
        br.lqr_input_prior(setup.problem, setup.x0, floor=1e-11).covariance_matrix,
    )
    minimal = setup.prior.covariance_matrix.numpy()
    assert np.abs(minimal - cov).max() < 1e-18 and minimal[:, 1, 1].min() < 1e-15
    for bad, match in ((-1e-12, "non-negative"), (torch.ones(5), "broadcasting"), (math.nan, "finite")):
        with pytest.raises(ValueError, match=f"floor: .*{match}"):
            br.lqr_input_prior(setup.problem, setup.x0, floor=bad)
    with pytest.raises(ValueError, match="jitter"):
        br.lqr_input_prior(setup.problem, setup.x0, floor=1e-11, jitter=1e-9)


def test_replay_error_gives_every_trial_one_sequence_and_equals_gaussian_on_its_draws(paper):
    problem, N, T = paper.problem, 40, paper.problem.horizon
    x0 = paper.x0.sample((N,))
    policy = br.LQBR(problem, paper.prior, torch.tensor([30.0, 300.0], dtype=F64)[:, None])
    sequence = torch.randn(T, 6, dtype=F64, generator=torch.Generator().manual_seed(5))
    gain = torch.tensor([0.0, 1.0, 2.0], dtype=F64)
    sim = br.simulate(problem, policy, x0, br.ReplayError(sequence, gain), generator=torch.Generator().manual_seed(1))
    assert sim.total_cost.shape == (2, 3, N)
    seen = sim.estimates - sim.states[..., :-1, :]  # (2, 3, N, T, 6)
    torch.testing.assert_close(seen, (gain[:, None, None, None] * sequence).expand_as(seen), rtol=0, atol=1e-12)
    # sqrt(σ² v)·ξ with the ξ that GaussianError draws gives the same closed loops, bit for bit.
    error = br.GaussianError(4.0, paper.error_scale)
    gaussian = br.simulate(problem, policy, x0, error, generator=torch.Generator().manual_seed(3))
    gen = torch.Generator().manual_seed(3)
    xi = torch.randn(T, N, 6, dtype=F64, generator=gen)
    replay = br.simulate(problem, policy, x0, br.ReplayError((error.std * xi).transpose(0, 1)), generator=gen)
    assert torch.equal(replay.total_cost, gaussian.total_cost)
    with pytest.raises(ValueError, match="errors: expected 40 trial sequences"):
        br.simulate(problem, policy, x0, br.ReplayError(torch.zeros(7, T, 6, dtype=F64)))
    with pytest.raises(ValueError, match="errors: expected at least 12 steps"):
        br.simulate(problem, policy, x0, br.ReplayError(torch.zeros(5, 6, dtype=F64)))
    with pytest.raises(ValueError, match="gain"):
        br.ReplayError(sequence, -1.0)
    with pytest.raises(TypeError, match="GaussianError"):
        br.expected_cost(problem, policy, paper.x0, br.ReplayError(sequence))


def test_paper_clip_rescales_the_whole_direction_and_the_median_counts_the_zeros():
    g = torch.tensor([[2.0, 0.5, -1.0], [0.2, -0.3, 0.1]], dtype=F64)
    torch.testing.assert_close(
        clip(g, 1.0, "inf_rescale"), torch.tensor([[1.0, 0.25, -0.5], [0.2, -0.3, 0.1]], dtype=F64)
    )
    torch.testing.assert_close(clip(g, 1.0, "inf"), torch.tensor([[1.0, 0.5, -1.0], [0.2, -0.3, 0.1]], dtype=F64))
    x = torch.tensor([[0.0], [1.0], [3.0], [7.0]], dtype=F64)  # pair distances 1, 2, 3, 4, 6, 7
    d2 = pairwise_sq_dists(x)
    # all 16 distances: four zeros, each pair twice; numpy's median is the mean of the 8th and 9th (2 and 3).
    assert float(median_bandwidth(d2, all_pairs=True)) == pytest.approx(2.5**2 / math.log(4))
    assert float(median_bandwidth(d2, all_pairs=True)) == pytest.approx(
        np.median(np.abs(x.numpy() - x.numpy().T)) ** 2 / math.log(4)
    )
    assert float(median_bandwidth(d2)) == pytest.approx(9 / math.log(4))  # lower median of the squared pairs


def _paper_direction(problem, prior, x, U, t, beta, c, padding=True, all_pairs=True, rescale=True, inf_scale=True):
    """The paper code's SV-MPC direction for particles U (P, T, m) by numpy loops over particles;
    each flag switched off gives the standard choice instead, to show that it matters."""
    P, T, m = U.shape
    R = T - t
    mean = torch.cat((prior.mean[t:], torch.zeros(t, m, dtype=F64)))
    cov = prior.covariance_matrix[t:] + 1e-12 * torch.eye(m, dtype=F64)
    prec = torch.cat((torch.linalg.inv(cov), (1e12 * torch.eye(m, dtype=F64)).expand(t, m, m)))
    grads = []
    for p in range(P):
        u = U[p].clone().requires_grad_(True)
        total = problem.sequence_cost(x, u[:R])
        (grad_c,) = torch.autograd.grad(total, u)
        grad_prior = -torch.einsum("sij,sj->si", prec, U[p] - mean)
        if not padding:
            grad_prior[R:] = 0
        grads.append((grad_c.numpy().ravel(), grad_prior.numpy().ravel()))
    X = U.reshape(P, -1).numpy()
    gc = np.stack([a for a, _ in grads])
    if math.isinf(beta):
        phi = -gc / (P if inf_scale else 1)
    else:
        g = np.stack([b for _, b in grads]) - beta * gc
        dist = np.sqrt(((X[:, None] - X[None]) ** 2).sum(-1))
        if all_pairs:
            h = np.median(dist) ** 2 / math.log(P)
        else:
            pairs = np.sort(dist[np.triu_indices(P, 1)] ** 2)
            h = pairs[(len(pairs) - 1) // 2] / math.log(P)
        k = np.exp(-(dist**2) / h)
        phi = np.stack([(k[i][:, None] * (g + (2 / h) * (X[i] - X))).sum(0) / P for i in range(P)])
    if rescale:
        phi = phi * (c / np.maximum(np.abs(phi).max(-1, keepdims=True), c))
    else:
        phi = np.clip(phi, -c, c)
    return phi.reshape(P, T, m)[:, :R]


@pytest.mark.parametrize("beta", [1e4, math.inf])
def test_paper_variant_direction_has_each_of_the_paper_codes_details(beta):
    setup = paper_quadrotor()
    problem, prior, t, P, T = setup.problem, setup.prior, 9, 4, setup.problem.horizon
    x = setup.x0.mean + torch.tensor([0.05, -0.02, 0.01, 0.0, 0.1, 0.0], dtype=F64)
    c = 1e9 if math.isinf(beta) else 1.0  # β = ∞: no clip, so that the 1/P shows
    svmpc = br.SVMPC(
        problem, prior, beta, num_particles=P, iterations=1, lr=1.0, optimizer="sgd", clip=c, variant="paper"
    )
    svmpc(x, t, generator=torch.Generator().manual_seed(4))
    # The start: the step-t window of the padded prior, drawn like the controller draws it.
    xi = standard_normal((P, T, 2), torch.Generator().manual_seed(4), torch.zeros((), dtype=F64))
    scale = torch.cat(
        (
            torch.linalg.cholesky(prior.covariance_matrix[t:] + 1e-12 * torch.eye(2, dtype=F64)),
            (1e-6 * torch.eye(2, dtype=F64)).expand(t, 2, 2),
        )
    )
    U0 = torch.cat((prior.mean[t:], torch.zeros(t, 2, dtype=F64))) + (scale @ xi[..., None])[..., 0]
    moved = (svmpc.particles - U0[:, : T - t]).numpy()  # one SGD step at lr 1: the direction
    np.testing.assert_allclose(moved, _paper_direction(problem, prior, x, U0, t, beta, c), rtol=1e-7, atol=1e-12)
    details = ("inf_scale",) if math.isinf(beta) else ("padding", "all_pairs", "rescale")
    for flag in details:
        other = _paper_direction(problem, prior, x, U0, t, beta, c, **{flag: False})
        assert np.abs(other - moved).max() > 1e-3 * np.abs(moved).max(), flag


@pytest.mark.integration
@needs_compiler
@pytest.mark.parametrize(
    "backend, particles", [("native", 16), ("native", 5), pytest.param("compiled", 5, marks=pytest.mark.slow)]
)
def test_paper_variant_engines_equal_eager(backend, particles):
    setup = paper_quadrotor()
    beta = torch.tensor([0.0, 1e4, math.inf], dtype=F64)[:, None]
    x = setup.x0.mean + 0.05 * torch.randn(2, 1, 1, 6, generator=torch.Generator().manual_seed(1), dtype=F64)
    kw = dict(num_particles=particles, iterations=10, lr=0.1, clip=1.0, variant="paper")
    eager = br.SVMPC(setup.problem, setup.prior, beta, **kw)
    native = br.SVMPC(setup.problem, setup.prior, beta, backend=backend, **kw)
    for t in (0, 7, 11):
        u_e = eager(x, t, generator=torch.Generator().manual_seed(2))
        u_n = native(x, t, generator=torch.Generator().manual_seed(2))
        assert eager.particles.shape == (2, 3, 1, particles, 12 - t, 2)
        torch.testing.assert_close(native.particles, eager.particles, rtol=1e-7, atol=1e-7)
        torch.testing.assert_close(u_n, u_e, rtol=1e-7, atol=1e-7)
    # β = 0 moves (SVGD on the prior alone), unlike the standard variant.
    start = native.padded_prior.sample((2, 1, 1, particles), 11, torch.Generator().manual_seed(2), x, steps=12)
    assert not torch.equal(native.particles[:, 0], start[:, 0, ..., :1, :])


def test_paper_variant_rejects_what_it_does_not_run():
    setup = paper_quadrotor()
    with pytest.raises(ValueError, match="variant"):
        br.SVMPC(setup.problem, setup.prior, 1.0, num_particles=4, iterations=2, lr=0.1, variant="jax")
    with pytest.raises(ValueError, match="warm_start"):
        br.SVMPC(
            setup.problem, setup.prior, 1.0, num_particles=4, iterations=2, lr=0.1, warm_start=True, variant="paper"
        )


@pytest.mark.slow
@pytest.mark.integration
def test_the_floor_moves_beta_star_by_orders_of_magnitude_but_not_the_gain_over_lqr():
    from torchbr.experiments import prior_floor

    study = prior_floor.run(
        sigma2=(1.0,), floors=(None, 1e-13, 1e-11, 1e-9), beta=10.0 ** torch.linspace(-3.0, 9.0, 49, dtype=F64)
    )
    star = study.beta_star[:, 0]
    assert bool((star[1:] < star[:-1]).all()) and 10 <= float(star[2]) <= 10**2.7  # the paper's grid at 1e-11
    assert float(star[0]) > 1e5  # the minimal prior: far out
    gain = 1 - study.cost_star[:, 0] / study.cost_lqr[0]
    assert bool(((gain > 0.15) & (gain < 0.3)).all())
    # Where the floor dominates the moment input's variance, its gain reaches half of LQR's at β ≈ 1e-9 / floor.
    scaled = study.half_gain[1:, 1] * torch.tensor([1e-13, 1e-11, 1e-9], dtype=F64)
    assert bool(((scaled > 3e-10) & (scaled < 3e-9)).all())
    assert "beta*" in prior_floor.format_study(study)


def _runner(*args):
    import os
    import subprocess
    import sys

    env = dict(os.environ, HYDRA_FULL_ERROR="0")
    return subprocess.run(
        [
            sys.executable,
            "-m",
            "torchbr.runner.app",
            *args,
            "progress=false",
            "bounds=false",
            "tensorboard=false",
            "figures=false",
        ],
        capture_output=True,
        text=True,
        timeout=600,
        env=env,
    )


@pytest.mark.integration
@pytest.mark.slow  # the fast tier keeps a cheaper check of the same path
def test_runner_paper_linear_uses_the_paper_floor_and_the_minimal_prior_is_one_override_away(tmp_path):
    from torchbr.files import read_csv

    tiny = ["sweep.trials=20", "sweep.beta=[30.0,188.0]", "sweep.beta_logspace=null", "sweep.sigma2=[1.0,4.0]"]
    beta = torch.tensor([30.0, 188.0, math.inf], dtype=F64)[:, None]
    for floor, override in ((1e-11, []), (None, ["setup.floor=null"])):
        out = tmp_path / str(floor)
        proc = _runner(f"hydra.run.dir={out}", *tiny, *override)
        assert proc.returncode == 0, proc.stderr
        got = torch.tensor([float(r["cost_online_exact"]) for r in read_csv(out / "metrics.csv")], dtype=F64)
        setup = paper_linear(floor=floor)
        error = br.GaussianError(torch.tensor([1.0, 4.0], dtype=F64), setup.error_scale)
        want = br.expected_cost(setup.problem, br.LQBR(setup.problem, setup.prior, beta), setup.x0, error)
        torch.testing.assert_close(got, want.flatten(), rtol=1e-9, atol=0)
    bad = _runner(f"hydra.run.dir={tmp_path / 'bad'}", *tiny, "setup.floor=-1")
    assert bad.returncode != 0 and "setup.floor" in bad.stderr


@pytest.mark.integration
@pytest.mark.slow  # the fast tier keeps a cheaper check of the same path
def test_runner_replays_a_file_of_errors(tmp_path):
    from torchbr.files import read_csv

    errors = 0.05 * torch.randn(12, 6, dtype=F64, generator=torch.Generator().manual_seed(0))
    torch.save(errors, tmp_path / "errors.pt")
    np.save(tmp_path / "errors.npy", errors.numpy())
    rows = {}
    for name in ("errors.pt", "errors.npy"):
        out = tmp_path / name.replace(".", "_")
        proc = _runner(
            f"hydra.run.dir={out}",
            "error=replay",
            f"error.file={tmp_path / name}",
            "sweep.trials=10",
            "sweep.beta=[100.0]",
            "sweep.beta_logspace=null",
            "sweep.sigma2=[0.0,1.0]",
        )
        assert proc.returncode == 0, proc.stderr
        rows[name] = read_csv(out / "metrics.csv")
        assert "cost_online_exact" not in rows[name][0]  # the closed forms need Gaussian errors
    assert rows["errors.pt"] == rows["errors.npy"]
    zero = [r for r in rows["errors.pt"] if float(r["sigma2"]) == 0]
    assert all(abs(float(r["delta_j"])) < 1e-12 for r in zero if r["beta"] == "inf")  # σ² = 0 replays nothing
    missing = _runner(f"hydra.run.dir={tmp_path / 'missing'}", "error=replay", "sweep.trials=5")
    assert missing.returncode != 0 and "error.file" in missing.stderr
    wrong = torch.zeros(3, 12, 6, dtype=F64)
    torch.save(wrong, tmp_path / "wrong.pt")
    bad = _runner(
        f"hydra.run.dir={tmp_path / 'wrong'}", "error=replay", f"error.file={tmp_path / 'wrong.pt'}", "sweep.trials=5"
    )
    assert bad.returncode != 0 and "sweep.trials=5" in bad.stderr


@pytest.mark.integration
@pytest.mark.slow  # the fast tier keeps a cheaper check of the same path
def test_svmpc_variants_study_runs_quick_and_resumes(tmp_path, capsys):
    from torchbr.experiments import svmpc_variants

    svmpc_variants.main(["--quick", "--out", str(tmp_path)])
    first = capsys.readouterr().out
    assert "paper, shared noise" in first and "progress" in first
    for name in ("costs.csv", "gibbs.csv", "summary.txt", "svmpc_variants.png"):
        assert (tmp_path / name).exists(), name
    runs = sorted(p.name for p in (tmp_path / "runs").iterdir() if (p / "job.json").exists())
    assert runs == [
        "mpc_independent",
        "mpc_shared",
        "paper_independent",
        "paper_shared",
        "standard_independent",
        "standard_shared",
    ]
    stamp = (tmp_path / "runs" / "paper_shared" / "job.json").stat().st_mtime_ns
    svmpc_variants.main(["--quick", "--out", str(tmp_path)])
    assert "already holds this config's results" in capsys.readouterr().out
    assert (tmp_path / "runs" / "paper_shared" / "job.json").stat().st_mtime_ns == stamp  # read back, not rerun


@pytest.mark.integration
@pytest.mark.slow  # the fast tier keeps a cheaper check of the same path
def test_runner_quadrotor_preset_takes_the_paper_variant(tmp_path):
    from torchbr.files import read_csv

    out = tmp_path / "paper"
    proc = _runner(f"hydra.run.dir={out}", "experiment=paper_quadrotor_quick", "controller.variant=paper")
    assert proc.returncode == 0, proc.stderr
    assert "variant: paper" in (out / "config.yaml").read_text()
    rows = read_csv(out / "metrics.csv")
    assert len(rows) == 4 * 2 and all(math.isfinite(float(r["cost_online"])) for r in rows)
    bad = _runner(f"hydra.run.dir={tmp_path / 'bad'}", "experiment=paper_quadrotor_quick", "controller.variant=jax")
    assert bad.returncode != 0 and "controller.variant" in bad.stderr
