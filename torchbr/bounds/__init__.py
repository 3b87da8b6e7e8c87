"""The paper's theorem: its terms, their sampled estimates, the bound and a certificate on mean costs.

β* is in :mod:`torchbr.beta_star`.

Theorem 2 (multi-step; Theorem 1 is its single-step case): with probability ≥ 1 − γ,

    ΔJ = J_on − J_off ≤ (1/β) E[exp(Σ_t 2β l_t ρ(X_t, X̂_t) + KL(T^β ‖ T̄))],
    γ = Σ_t γ_t,  γ_t = 1 − E[1{l_t(U_t) < l_t} exp(−2β l_t ρ(X_t, X̂_t))],

with every expectation over the *offline* closed loop (the policy sees X_t; X̂_t only measures
the estimation error). The bound is computed in log space and reported as log10; it is usually
astronomically loose, and γ ≥ 1 makes it vacuous, which the record says. Everything is batched
over the policy's β batch and the error's σ² batch.

- :mod:`.terms`: ρ, the closed-form Lipschitz constants and KL, γ;
- :mod:`.sampled`: the estimates for any problem and sampling controller (free-energy Lipschitz
  constants, the importance-sampling KL, the offline closed loops and their estimates);
- :mod:`.theorem`: the bound itself (:func:`theorem_bound`);
- :mod:`.certificate`: the bootstrap-t upper confidence bound on a mean (:func:`mean_upper_bound`).
"""

from torchbr.bounds.certificate import MIN_CERTIFICATE_TRIALS, mean_upper_bound
from torchbr.bounds.sampled import (
    estimation_samples,
    filtered_estimates,
    free_energy_lipschitz,
    offline_error_samples,
    sampled_trajectory_kl,
)
from torchbr.bounds.terms import Estimate, gamma_terms, lipschitz, local_lipschitz, rho, trajectory_kl
from torchbr.bounds.theorem import LN10, BoundRecord, theorem_bound

__all__ = [
    "BoundRecord",
    "LN10",
    "Estimate",
    "MIN_CERTIFICATE_TRIALS",
    "estimation_samples",
    "filtered_estimates",
    "free_energy_lipschitz",
    "gamma_terms",
    "lipschitz",
    "local_lipschitz",
    "mean_upper_bound",
    "offline_error_samples",
    "rho",
    "sampled_trajectory_kl",
    "theorem_bound",
    "trajectory_kl",
]
