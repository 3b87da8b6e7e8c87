"""Where does the theorem's bound say more than a trivial one? Closed forms on LQ problems.

``python scripts/vacuity.py [--quick] [--out docs/vacuity]``. The trivial bound is ΔJ ≤ 10·J_off
(the online cost at most eleven times the offline one). The theorem says something at (β, σ²)
only where γ < 1 and its bound is below that; the study reports, per horizon T of the paper's
linear quadrotor and for a single-step double integrator, ``excess`` = log10 bound − log10 trivial
(orders of magnitude above the trivial bound; negative is useful) and the two terms of the log
bound, the KL and the error term log E[exp(Σ 2βl_tρ_t)], with l_t the largest sampled constant
(``l_quantile=1``, the smallest γ the samples allow). The cost scale needs no grid: scaling
Q, R and Q_f by c scales J, ΔJ and the bound by c at β/c (the policy at (cQ, β) is the one at
(Q, cβ)), so the region at scale c is the region at scale 1 with log10 β shifted by −log10 c.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch

from torchbr.analytic import expected_cost
from torchbr.bounds import LN10, theorem_bound
from torchbr.estimation import GaussianError
from torchbr.experiments.paper_setups import paper_linear
from torchbr.experiments.tightness import single_step_case
from torchbr.files import atomic_write_csv, atomic_write_text
from torchbr.plots import pyplot, save_figure
from torchbr.policies.lq import LQBR

F64 = torch.float64
#: The trivial bound's factor: ΔJ ≤ TRIVIAL_FACTOR · J_off.
TRIVIAL_FACTOR = 10.0


def cases(horizons) -> dict:
    """name → (problem, prior, x0, error scale): the paper's linear quadrotor at each horizon and
    the single-step double integrator."""
    out = {}
    for T in horizons:
        st = paper_linear(horizon=T)
        out[f"quadrotor T={T}"] = (st.problem, st.prior, st.x0, st.error_scale)
    out["double integrator T=1"] = single_step_case()
    return out


def case_rows(name, problem, prior, x0, *, scale, beta, sigma2, num_trials, seed) -> list[dict]:
    """One row per (β, σ²): the bound, the trivial bound, γ, the KL and error terms, in log10."""
    policy = LQBR(problem, prior, beta[:, None])
    error = GaussianError(torch.tensor(sigma2, dtype=F64), scale)
    gen = torch.Generator().manual_seed(seed)
    rec = theorem_bound(problem, policy, prior, x0, error, l_quantile=1.0, num_trials=num_trials, generator=gen)
    trivial = (TRIVIAL_FACTOR * expected_cost(problem, policy, x0)).reshape(-1, 1).log10()
    kl10 = rec.kl / LN10
    error10 = rec.log10_bound - kl10 + beta[:, None].log10()  # log10 E[exp(Σ 2βlρ)]
    rows = []
    for i, b in enumerate(beta.tolist()):
        for j, s in enumerate(sigma2):
            excess = float(rec.log10_bound[i, j] - trivial[i, 0])
            useful = bool(rec.gamma[i, j] < 1) and excess < 0
            terms = {"log10_kl_term": float(kl10[i, j]), "log10_error_term": float(error10[i, j])}
            bound = {"log10_bound": float(rec.log10_bound[i, j]), "log10_trivial": float(trivial[i, 0])}
            rows.append(
                {
                    "case": name,
                    "beta": b,
                    "sigma2": s,
                    **bound,
                    "excess": excess,
                    "gamma": float(rec.gamma[i, j]),
                    **terms,
                    "useful": useful,
                }
            )
    return rows


def study(horizons=(1, 2, 4, 8, 12), sigma2=(1e-4, 1e-2, 1.0, 4.0), beta=None, num_trials=2048, seed=0):
    """Rows of every case over ``beta`` (default 10^-2 … 10^8, 21 values) × ``sigma2``."""
    beta = 10.0 ** torch.linspace(-2.0, 8.0, 21, dtype=F64) if beta is None else beta
    rows = []
    for name, (problem, prior, x0, scale) in cases(horizons).items():
        rows += case_rows(
            name, problem, prior, x0, scale=scale, beta=beta, sigma2=list(sigma2), num_trials=num_trials, seed=seed
        )
    return rows


def summary(rows: list[dict]) -> str:
    """Per case: how many points are useful, and at the point nearest to useful (γ < 1 if any), by
    how many orders of magnitude the bound exceeds the trivial one and its two terms (log10)."""
    head = ("case", "useful", "best excess", "at beta", "sigma2", "KL term", "error term", "gamma")
    lines = ["{:24s} {:>8s} {:>12s} {:>9s} {:>7s} {:>9s} {:>11s} {:>7s}".format(*head)]
    for name in dict.fromkeys(r["case"] for r in rows):
        sub = [r for r in rows if r["case"] == name]
        best = min(sub, key=lambda r: (r["gamma"] >= 1, r["excess"]))  # γ < 1 first, then the lowest bound
        useful = sum(r["useful"] for r in sub)
        lines.append(
            f"{name:24s} {useful:4d}/{len(sub):<3d} {best['excess']:12.3g} {best['beta']:9.3g} {best['sigma2']:7.3g} "
            f"{best['log10_kl_term']:9.3g} {best['log10_error_term']:11.3g} {best['gamma']:7.3f}"
        )
    return "\n".join(lines)


def vacuity_figure(rows: list[dict], path: Path) -> Path:
    """Per case, log10 bound − log10 trivial against β for each σ² (×: γ ≥ 1); below 0 is useful."""
    plt = pyplot()
    names = list(dict.fromkeys(r["case"] for r in rows))
    fig, axes = plt.subplots(1, len(names), figsize=(3.2 * len(names), 3.6), dpi=110, sharey=True, squeeze=False)
    for ax, name in zip(axes[0], names):
        sub = [r for r in rows if r["case"] == name]
        for s in sorted({r["sigma2"] for r in sub}):
            pts = [r for r in sub if r["sigma2"] == s]
            (line,) = ax.semilogx([r["beta"] for r in pts], [r["excess"] for r in pts], label=f"σ² = {s:g}")
            vac = [r for r in pts if r["gamma"] >= 1]
            ax.semilogx([r["beta"] for r in vac], [r["excess"] for r in vac], "x", ms=4, color=line.get_color())
        ax.axhline(0.0, color="k", lw=0.8)
        ax.set_yscale("symlog", linthresh=1.0)
        ax.set_title(name, fontsize=9)
        ax.set_xlabel("β")
    axes[0][0].set_ylabel("log10 bound − log10 (10·J_off)\n(below 0: better than trivial; ×: γ ≥ 1)")
    axes[0][0].legend(fontsize=6)
    return save_figure(fig, path)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="horizons 1 and 12, 7 β values, 256 trials")
    parser.add_argument("--trials", type=int, default=2048)
    parser.add_argument("--out", type=Path, default=Path("outputs/vacuity"))
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    if args.quick:
        rows = study((1, 12), beta=10.0 ** torch.linspace(-2.0, 8.0, 7, dtype=F64), num_trials=256)
    else:
        rows = study(num_trials=args.trials)
    text = summary(rows)
    print(text)
    atomic_write_csv(args.out / "vacuity.csv", rows)
    atomic_write_text(args.out / "vacuity.txt", text + "\n")
    print(f"wrote {args.out / 'vacuity.csv'} and {vacuity_figure(rows, args.out / 'vacuity.png')}")
