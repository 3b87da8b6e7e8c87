"""The rules a module follows to plug into torchbr, written as ``typing.Protocol`` classes.

Nothing has to inherit from these: torchbr checks structure, not ancestry (the ``is_*`` functions
below and ``isinstance`` with the runtime-checkable protocols). ``Problem`` probes a
dynamics module and a cost once, at construction, with a small batch (:func:`check_system`), and
says in plain words what is missing. Capabilities are declared by structure too: a dynamics
module with tensors ``A`` (n, n) and ``B`` (n, m) declares the linear form x' = Ax + Bu, a cost
with ``Q``, ``R``, ``Qf``, ``x_ref`` and ``u_ref`` the quadratic form; together they make a
problem linear-quadratic, which the exact methods (LQR, LQBR, the analytics) need.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import torch


@runtime_checkable
class Dynamics(Protocol):
    """x' = f(x, u): states x (..., n), inputs u (..., m) → (..., n), broadcasting the leading
    dims of x and u like torch tensors (a β × trial sweep passes x (N, 1, n) with u (N, B, m))."""

    state_dim: int
    input_dim: int

    def __call__(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor: ...


class LinearDynamics(Dynamics, Protocol):
    """Declares x' = Ax + Bu with tensors A (n, n) and B (n, m)."""

    A: torch.Tensor
    B: torch.Tensor


class AdjointDynamics(Dynamics, Protocol):
    """Optional: ``vjp(x, u, λ)`` = ((∂f/∂x)ᵀλ, (∂f/∂u)ᵀλ), which ``Problem.cost_and_grad`` uses for a
    hand-fused adjoint sweep instead of autograd (together with the cost's gradients)."""

    def vjp(self, x: torch.Tensor, u: torch.Tensor, adjoint: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]: ...


@runtime_checkable
class Cost(Protocol):
    """Stage cost c(x (..., n), u (..., m)) → (...) and terminal cost c_T(x (..., n)) → (...).

    Optional: ``stage_grad(x, u)`` → (∇ₓc, ∇ᵤc) and ``terminal_grad(x)`` → ∇c_T for the adjoint
    sweep, and ``sequence_cost(x, U)`` to evaluate whole open-loop sequences itself."""

    def stage(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor: ...

    def terminal(self, x: torch.Tensor) -> torch.Tensor: ...


class QuadraticForm(Cost, Protocol):
    """Declares c = ½(x−x_r)ᵀQ(x−x_r) + ½(u−u_r)ᵀR(u−u_r), c_T = ½(x−x_r)ᵀQ_f(x−x_r)."""

    Q: torch.Tensor
    R: torch.Tensor
    Qf: torch.Tensor
    x_ref: torch.Tensor
    u_ref: torch.Tensor


@runtime_checkable
class Policy(Protocol):
    """u_t = π(x̂_t, t): estimates (..., n) → inputs (..., m). ``batch_shape`` (β's shape)
    broadcasts against the leading dims of x̂, right-aligned; randomness only from ``generator``."""

    batch_shape: torch.Size

    def __call__(self, x_hat: torch.Tensor, t: int, generator: torch.Generator | None = None) -> torch.Tensor: ...


@runtime_checkable
class Sliceable(Protocol):
    """Optional capability of a policy: ``batch_slice(index)`` → the policy restricted to ``index``
    (a slice) of its leading batch dim, sharing its settings. :func:`torchbr.simulate` slices a
    sweep over β with it to stay within its memory budget (a policy without it runs unsliced)."""

    def batch_slice(self, index: slice): ...


@runtime_checkable
class TrialSliceable(Protocol):
    """Optional capability of an error model or estimator that holds something per trial (logged
    errors): ``trial_slice(index)`` → the model of the trials ``index`` (a slice). :func:`torchbr.simulate`
    runs more than :data:`torchbr.closed_loop.TRIAL_CHUNK` trials in chunks, and gives each chunk
    its trials' model; a model without it is used as it is, its ``draw`` asked for the chunk's trials."""

    def trial_slice(self, index: slice): ...


@runtime_checkable
class Resettable(Protocol):
    """Optional capability of a policy: ``reset()`` forgets what it keeps between calls (a warm
    start's plan); :func:`torchbr.simulate` calls it before every simulation."""

    def reset(self) -> None: ...


class LinearGaussian(Policy, Protocol):
    """Declares u_t = K_t x̂ + η_t, η_t ~ N(η̄_t, Σ_t): tensors ``K`` (..., T, m, n), ``eta_mean``
    (..., T, m), ``eta_cov`` and ``eta_scale_tril`` (..., T, m, m), and ``moments(A, B, x0_mean,
    x0_cov, error_cov, process_cov)``, the exact closed-loop moments: what the exact analytics and
    the closed-form bound need (LQR, LQBR and :class:`~torchbr.LinearGaussianPolicy` have it)."""

    K: torch.Tensor
    eta_mean: torch.Tensor
    eta_cov: torch.Tensor
    eta_scale_tril: torch.Tensor

    def moments(self, A, B, x0_mean, x0_cov, error_cov=None, process_cov=None): ...


@runtime_checkable
class ErrorModel(Protocol):
    """The controller sees x̂ = perturb(x, draw_t): ``draw`` makes every step's draws up front,
    shape (steps, trials or 1, *(1,)·batch_dims, n); ``batch_shape`` is the model's own grid."""

    batch_shape: torch.Size
    state_dim: int

    def draw(
        self, steps: int, trials: int, batch_dims: int, like: torch.Tensor, generator: torch.Generator | None = None
    ) -> torch.Tensor: ...

    def perturb(self, x: torch.Tensor, draws: torch.Tensor) -> torch.Tensor: ...


@runtime_checkable
class Estimator(Protocol):
    """A stateful state estimate: ``draw`` makes every step's measurement noise up front (shape
    (steps, trials or 1, *(1,)·batch_dims, p)); ``start(x_0, draw_0)`` → (x̂_0, belief) and
    ``step(belief, u_t, x_{t+1}, draw_{t+1})`` → (x̂_{t+1}, belief). The Kalman filters of
    :mod:`torchbr.filters` are estimators; an :class:`ErrorModel` is the memoryless case
    x̂_t = perturb(x_t, draw_t) (``GaussianError`` and ``ReplayError`` have both interfaces)."""

    batch_shape: torch.Size
    state_dim: int

    def draw(
        self, steps: int, trials: int, batch_dims: int, like: torch.Tensor, generator: torch.Generator | None = None
    ) -> torch.Tensor: ...

    def start(self, x: torch.Tensor, draws: torch.Tensor) -> tuple[torch.Tensor, object]: ...

    def step(self, belief, u: torch.Tensor, x: torch.Tensor, draws: torch.Tensor) -> tuple[torch.Tensor, object]: ...


class AdditiveGaussian(Protocol):
    """Declares x̂ = x + e with independent Gaussian coordinates, e ~ N(0, diag(std²)): tensors
    ``std`` (*batch, n) and ``cov`` (*batch, n, n) = Σ_e beside the :class:`ErrorModel` methods;
    what the exact analytics and the theorem's terms need of an error model (``GaussianError``)."""

    std: torch.Tensor
    cov: torch.Tensor


class LinearFilter(Protocol):
    """Declares a Kalman filter of a linear-Gaussian model beside the :class:`Estimator` methods:
    tensors ``A``, ``B`` (its model), ``C``, ``V`` (its measurement), ``m0``, ``P0`` (its prior)
    and ``gains(steps, dtype)`` → (L_t, P_{t|t}), which do not depend on the data; what the exact
    analytics need of an estimator (``KalmanFilter``)."""

    A: torch.Tensor
    B: torch.Tensor
    C: torch.Tensor
    V: torch.Tensor
    m0: torch.Tensor

    def gains(self, steps: int, dtype=None): ...


def is_linear_gaussian(policy) -> bool:
    """Whether ``policy`` declares :class:`LinearGaussian`: the tensors and ``moments``."""
    tensors = all(isinstance(getattr(policy, k, None), torch.Tensor) for k in ("K", "eta_mean", "eta_cov"))
    return tensors and getattr(policy, "K").dim() >= 3 and callable(getattr(policy, "moments", None))


def is_additive_gaussian(error) -> bool:
    """Whether ``error`` declares :class:`AdditiveGaussian`: ``std``, a square ``cov`` and ``perturb``."""
    cov, std = getattr(error, "cov", None), getattr(error, "std", None)
    tensors = isinstance(cov, torch.Tensor) and isinstance(std, torch.Tensor) and cov.dim() >= 2
    return tensors and callable(getattr(error, "perturb", None))


def is_linear_filter(error) -> bool:
    """Whether ``error`` declares :class:`LinearFilter`: its model's tensors and ``gains``."""
    tensors = all(isinstance(getattr(error, k, None), torch.Tensor) for k in ("A", "B", "C", "V", "m0"))
    return tensors and callable(getattr(error, "gains", None)) and callable(getattr(error, "step", None))


def is_gibbs_sampler(policy) -> bool:
    """Whether ``policy`` declares that it samples the sequence-level Gibbs measure of its problem,
    prior and β (``targets_gibbs = True`` and a tensor ``beta``): the theorem's terms are then
    estimated from its own samples (importance sampling, SV-MPC)."""
    return bool(getattr(policy, "targets_gibbs", False)) and isinstance(getattr(policy, "beta", None), torch.Tensor)


def _tensor(obj, name: str, shape: tuple[int, ...]) -> bool:
    value = getattr(obj, name, None)
    return isinstance(value, torch.Tensor) and tuple(value.shape) == shape


def is_linear(dynamics, n: int, m: int) -> bool:
    """Whether ``dynamics`` declares the linear form: tensors A (n, n) and B (n, m)."""
    return _tensor(dynamics, "A", (n, n)) and _tensor(dynamics, "B", (n, m))


def is_quadratic(cost, n: int, m: int) -> bool:
    """Whether ``cost`` declares the quadratic form: Q, Qf (n, n), R (m, m), x_ref (n,), u_ref (m,)."""
    return (
        _tensor(cost, "Q", (n, n))
        and _tensor(cost, "Qf", (n, n))
        and _tensor(cost, "R", (m, m))
        and _tensor(cost, "x_ref", (n,))
        and _tensor(cost, "u_ref", (m,))
    )


def _probe_dtype(*modules) -> torch.dtype:
    for module in modules:
        tensors = list(module.parameters()) + list(module.buffers()) if hasattr(module, "buffers") else []
        for t in tensors:
            if t.is_floating_point():
                return t.dtype
    return torch.float64


def check_system(dynamics, cost) -> tuple[int, int]:
    """Check ``dynamics`` and ``cost`` against :class:`Dynamics` and :class:`Cost` on a probe batch
    x (2, 1, n), u (1, 3, m) of zeros; return (n, m). Raises a ``TypeError`` or ``ValueError``
    that names what is missing or what came back."""
    kind = type(dynamics).__name__
    dims = [a for a in ("state_dim", "input_dim") if not isinstance(getattr(dynamics, a, None), int)]
    if dims:
        raise TypeError(
            f"dynamics: {kind} needs integer attributes {' and '.join(dims)} (the sizes n of a state "
            f"and m of an input); see torchbr.protocols.Dynamics"
        )
    if not callable(dynamics):
        raise TypeError(f"dynamics: {kind} is not callable; expected forward(x, u) -> next state")
    missing = [a for a in ("stage", "terminal") if not callable(getattr(cost, a, None))]
    if missing:
        raise TypeError(f"cost: {type(cost).__name__} needs {' and '.join(missing)}; see torchbr.protocols.Cost")
    n, m = dynamics.state_dim, dynamics.input_dim
    for attr, d in (("state_dim", n), ("input_dim", m)):
        c = getattr(cost, attr, None)
        if c is not None and c != d:
            raise ValueError(f"cost: expected {attr} {d} to match the dynamics, got {c}")
    dtype = _probe_dtype(dynamics, cost)
    x, u = torch.zeros(2, 1, n, dtype=dtype), torch.zeros(1, 3, m, dtype=dtype)
    checks = (
        ("dynamics", f"{kind}(x, u)", lambda: dynamics(x, u), (2, 3, n)),
        ("cost", "stage(x, u)", lambda: cost.stage(x, u), (2, 3)),
        ("cost", "terminal(x)", lambda: cost.terminal(x), (2, 1)),
    )
    for name, call, fn, want in checks:
        try:
            with torch.no_grad():
                got = fn()
        except Exception as exc:  # a user's module may raise anything: report it in our words
            raise ValueError(
                f"{name}: {call} failed on a probe batch x (2, 1, {n}), u (1, 3, {m}): {type(exc).__name__}: {exc}"
            ) from exc
        if x._version or u._version:  # the version counters count in-place updates
            raise ValueError(
                f"{name}: {call} updated its input {'x' if x._version else 'u'} in place; return new tensors "
                f"instead (a caller's states and samples would change under it)"
            )
        if not isinstance(got, torch.Tensor) or tuple(got.shape) != want:
            shape = tuple(got.shape) if isinstance(got, torch.Tensor) else type(got).__name__
            raise ValueError(
                f"{name}: {call} must broadcast x (2, 1, {n}) with u (1, 3, {m}) and return shape {want}, got {shape}"
            )
    return n, m
