"""State estimators in the loop: the Kalman filter and the extended Kalman filter.

A filter follows :class:`torchbr.protocols.Estimator`, which :func:`torchbr.closed_loop` uses:
``draw`` makes every step's measurement noise up front (standard normal ξ, shape (steps, trials,
*(1,)·batch_dims, p): common random numbers across β and noise grids), ``start(x_0, ξ_0)``
measures the initial state and returns (x̂_0, belief), and ``step(belief, u_t, x_{t+1}, ξ_{t+1})``
predicts with the applied input, measures the new state and returns (x̂_{t+1}, belief). The
estimate handed to the controller is the filtered mean x̂_t = E[x_t | y_0, …, y_t].

Model: x_{t+1} = f(x_t, u_t) + w_t, w_t ~ N(0, W); y_t = h(x_t) + v_t, v_t ~ N(0, V); the
filter's prior x_0 ~ N(m_0, P_0). Batched over every leading dim; ``batch_shape`` is the filter's
own grid (the broadcast of V's, W's and the prior's batch shapes, e.g. a measurement-noise grid).
"""

from __future__ import annotations

from typing import NamedTuple

import torch
from torch import nn
from torch.distributions import MultivariateNormal

from torchbr.checks import as_covariance, as_tensor, broadcast_batch, check_shape, check_spd
from torchbr.distributions import broadcast_stack, step_draws, symmetrize
from torchbr.protocols import is_linear


class Belief(NamedTuple):
    """A Gaussian belief N(mean, cov): ``mean`` (..., n), ``cov`` (..., n, n)."""

    mean: torch.Tensor
    cov: torch.Tensor


def batch_jacobian(fn, x: torch.Tensor, k: int) -> tuple[torch.Tensor, torch.Tensor]:
    """(fn(x), ∂fn/∂x) for a function that maps x (..., n) to (..., k) row by row, broadcasting.

    One reverse pass on k copies of each row: copy i's gradient of output i is row i of the
    Jacobian (..., k, n). ``fn`` must not broadcast x's batch any wider (the gradient would sum
    over the new dims): expand x first. Gradients do not flow back into x.

    Args:
        fn: a function of x (..., n) → (..., k), row by row.
        x: the points (..., n).
        k: the size of fn's output.

    Returns:
        (fn(x) (..., k), the Jacobian (..., k, n)), both detached.
    """
    with torch.enable_grad():
        copies = x.detach()[..., None, :].expand(x.shape[:-1] + (k, x.shape[-1])).clone().requires_grad_(True)
        out = fn(copies)
        eye = torch.eye(k, dtype=out.dtype, device=out.device)
        (jac,) = torch.autograd.grad((out * eye).sum(), copies)
    return out.detach()[..., 0, :], jac


def joseph_update(
    prior: Belief, innovation: torch.Tensor, H: torch.Tensor, V: torch.Tensor
) -> tuple[Belief, torch.Tensor]:
    """The measurement update of N(m⁻, P⁻) by an innovation y − h(m⁻) with Jacobian H (..., p, n).

    S = HP⁻Hᵀ + V (Cholesky), gain L = P⁻HᵀS⁻¹, m = m⁻ + L(y − h(m⁻)), and the Joseph form
    P = (I − LH)P⁻(I − LH)ᵀ + LVLᵀ, which stays symmetric positive semi-definite.

    Args:
        prior: the predicted belief N(m⁻, P⁻): mean (..., n), covariance (..., n, n).
        innovation: y − h(m⁻) (..., p).
        H: the measurement Jacobian (..., p, n) (C for a linear measurement).
        V: the measurement-noise covariance (..., p, p), positive definite.

    Returns:
        (the posterior :class:`Belief` N(m, P), the gain L (..., n, p)).
    """
    P = prior.cov
    PHt = P @ H.mT
    factor = torch.linalg.cholesky(symmetrize(H @ PHt + V))
    gain = torch.cholesky_solve(PHt.mT, factor).mT  # P⁻Hᵀ S⁻¹ (S symmetric)
    mean = prior.mean + (gain @ innovation[..., None])[..., 0]
    eye = torch.eye(P.shape[-1], dtype=P.dtype, device=P.device)
    I_LH = eye - gain @ H
    cov = I_LH @ P @ I_LH.mT + gain @ V @ gain.mT
    return Belief(mean, symmetrize(cov)), gain


class GaussianFilter(nn.Module):
    """What the Kalman filters share: noise covariances, the prior, the noise draws and the loop.

    The loop's ``start``/``step`` run over a subclass's ``_predict(belief, u)`` and
    ``_update(prior, x, ξ)``.

    Args:
        state_dim: n, the size of a state.
        V: the measurement-noise covariance (*batch, p, p), positive definite.
        W: the process-noise covariance of the filter's model (*batch, n, n), positive semi-definite,
            or None (zero).
        x0: the filter's prior N(m_0, P_0) on the initial state, a ``MultivariateNormal`` of event
            shape (n,).

    Raises:
        TypeError: ``x0`` is not a ``MultivariateNormal``, or ``V`` or ``W`` is neither a tensor nor
            convertible to one.
        ValueError: ``x0``'s event shape is not (n,), ``V`` is not a symmetric positive-definite
            (..., p, p) matrix, ``W`` not a positive semi-definite (..., n, n) one, or the batch shapes
            of V, W and x0 do not broadcast.
    """

    size_argument = "x0"  # the filter's prior sets the state size

    def __init__(self, state_dim: int, V, W, x0: MultivariateNormal):
        super().__init__()
        if not isinstance(x0, MultivariateNormal):
            raise TypeError(f"x0: expected the filter's prior as a MultivariateNormal, got {type(x0).__name__}")
        n = int(state_dim)
        if tuple(x0.event_shape) != (n,):
            raise ValueError(f"x0: expected event shape ({n},) (the state's), got {tuple(x0.event_shape)}")
        V = as_tensor(V, "V", dtype=x0.mean.dtype)
        check_spd(V, "V")
        W = torch.zeros(n, n, dtype=V.dtype) if W is None else as_covariance(W, "W", n, V.dtype)
        for name, value in (("V", V), ("W", W), ("V_tril", torch.linalg.cholesky(V)), ("m0", x0.mean)):
            self.register_buffer(name, value)
        self.register_buffer("P0", x0.covariance_matrix)
        self.batch_shape = broadcast_batch(V=V.shape[:-2], W=W.shape[:-2], x0=x0.batch_shape)

    @property
    def state_dim(self) -> int:
        """n, the size of a state (the prior's event size)."""
        return self.m0.shape[-1]

    @property
    def measurement_dim(self) -> int:
        """p, the size of a measurement (V's size)."""
        return self.V.shape[-1]

    def measurement_noise(self, noise: torch.Tensor) -> torch.Tensor:
        """The measurement noise v = chol(V)ξ for standard-normal ξ (..., p).

        Args:
            noise: standard-normal ξ (..., p).

        Returns:
            v, shape the broadcast of ξ's and V's batch + (p,).
        """
        return (self.V_tril.to(noise) @ noise[..., None])[..., 0]

    def draw(self, steps: int, trials: int, batch_dims: int, like: torch.Tensor, generator=None) -> torch.Tensor:
        """Standard-normal measurement noise ξ (steps, trials, *(1,)·batch_dims, p).

        Args:
            steps: the number of steps T to draw for.
            trials: the number of closed loops N.
            batch_dims: the number of batch dims between the trials and the measurement, each drawn as 1.
            like: a tensor whose dtype and device the draws take.
            generator: the ``torch.Generator`` of the draws, or None (torch's default).

        Returns:
            ξ (steps, trials, *(1,)·batch_dims, p).
        """
        return step_draws(steps, trials, batch_dims, self.measurement_dim, like, generator)

    def start(self, x: torch.Tensor, noise: torch.Tensor) -> tuple[torch.Tensor, Belief]:
        """Measure x_0 (..., n) and update the prior: (x̂_0, belief).

        Args:
            x: the initial states x_0 (..., n).
            noise: the standard-normal measurement noise ξ_0 (..., p) (step 0 of :meth:`draw`).

        Returns:
            (x̂_0 (..., n), the filtered :class:`Belief` N(x̂_0, P_0|0)).

        Raises:
            ValueError: ``x`` does not end in n entries.
        """
        check_shape(x, "x", (self.state_dim,), batch=True)
        belief = self._update(Belief(self.m0.to(x), self.P0.to(x)), x, noise)
        return belief.mean, belief

    def step(self, belief: Belief, u: torch.Tensor, x: torch.Tensor, noise: torch.Tensor):
        """Predict with the applied input u_t, measure x_{t+1} and update: (x̂_{t+1}, belief).

        Args:
            belief: the previous step's :class:`Belief`.
            u: the applied inputs u_t (..., m).
            x: the new states x_{t+1} (..., n).
            noise: the standard-normal measurement noise ξ_{t+1} (..., p).

        Returns:
            (x̂_{t+1} (..., n), the filtered :class:`Belief`).
        """
        belief = self._update(self._predict(belief, u), x, noise)
        return belief.mean, belief


class ExtendedKalmanFilter(GaussianFilter):
    """The extended Kalman filter for x' = f(x, u) + w, y = h(x) + v.

    ``dynamics`` f: a module (…, n) × (…, m) → (…, n) with ``state_dim`` and ``input_dim`` (the
    problem's); ``measurement`` h: a callable (…, n) → (…, p) that broadcasts; ``V`` (*batch, p, p)
    positive definite; ``W`` (*batch, n, n) positive semi-definite, or None for no process noise
    in the filter's model; ``x0`` the filter's prior N(m_0, P_0) on the initial state (event (n,)).
    Prediction m⁻ = f(m, u), P⁻ = FPFᵀ + W with F = ∂f/∂x at (m, u); update as in
    :func:`joseph_update` with H = ∂h/∂x at m⁻. Jacobians come from autograd (:func:`batch_jacobian`).

    Args:
        dynamics: f, a module (…, n) × (…, m) → (…, n) with ``state_dim`` and ``input_dim``.
        measurement: h, a callable (…, n) → (…, p) that broadcasts.
        V: the measurement-noise covariance (*batch, p, p), positive definite.
        W: the process-noise covariance of the filter's model (*batch, n, n), positive semi-definite,
            or None (none).
        x0: the filter's prior N(m_0, P_0) on the initial state, a ``MultivariateNormal`` of event
            shape (n,).

    Raises:
        TypeError: ``measurement`` is not callable, ``x0`` is not a ``MultivariateNormal``, or ``V`` or
            ``W`` is neither a tensor nor convertible to one.
        ValueError: ``x0``'s event shape is not (n,), ``V`` is not a symmetric positive-definite
            (..., p, p) matrix, ``W`` not a positive semi-definite (..., n, n) one, the batch shapes of
            V, W and x0 do not broadcast, or h(m_0) does not end in p entries.
    """

    def __init__(self, dynamics, measurement, V, W=None, *, x0: MultivariateNormal):
        super().__init__(dynamics.state_dim, V, W, x0)
        if not callable(measurement):
            raise TypeError(f"measurement: expected a callable h(x) -> y, got {type(measurement).__name__}")
        self.dynamics, self.measurement = dynamics, measurement
        probe = measurement(self.m0.detach())
        if not isinstance(probe, torch.Tensor) or probe.shape[-1:] != (self.measurement_dim,):
            got = tuple(probe.shape) if isinstance(probe, torch.Tensor) else type(probe).__name__
            raise ValueError(
                f"measurement: h(x) must return (..., {self.measurement_dim}) (V's size), got {got} for x of "
                f"shape {tuple(self.m0.shape)}"
            )

    def _predict(self, belief: Belief, u: torch.Tensor) -> Belief:
        # At the batch of mean and input together: a Jacobian must not sum over a dim u adds.
        batch = torch.broadcast_shapes(belief.mean.shape[:-1], u.shape[:-1])
        at = belief.mean.expand(batch + belief.mean.shape[-1:])
        mean, F = batch_jacobian(lambda x: self.dynamics(x, u[..., None, :]), at, self.state_dim)
        return Belief(mean, F @ belief.cov @ F.mT + self.W.to(belief.cov))

    def _update(self, prior: Belief, x: torch.Tensor, noise: torch.Tensor) -> Belief:
        y = self.measurement(x) + self.measurement_noise(noise.to(x))
        h, H = batch_jacobian(self.measurement, prior.mean, self.measurement_dim)
        return joseph_update(prior, y - h, H, self.V.to(x))[0]


class KalmanFilter(GaussianFilter):
    """The Kalman filter for x' = Ax + Bu + w, y = Cx + v (exact for a linear-Gaussian model).

    ``system`` declares A (n, n) and B (n, m) (a :class:`~torchbr.LinearSystem`, or a problem's
    linear dynamics); ``C`` (p, n); ``V``, ``W`` and ``x0`` as in :class:`ExtendedKalmanFilter`.
    Its covariances and gains do not depend on the data: :meth:`gains` gives them for a horizon,
    which the exact analytics use.

    Args:
        system: linear dynamics with ``state_dim`` n, ``input_dim`` m and tensors A (n, n), B (n, m).
        C: the measurement matrix (p, n).
        V: the measurement-noise covariance (*batch, p, p), positive definite.
        W: the process-noise covariance of the filter's model (*batch, n, n), positive semi-definite,
            or None (none).
        x0: the filter's prior N(m_0, P_0) on the initial state, a ``MultivariateNormal`` of event
            shape (n,).

    Raises:
        TypeError: ``system`` does not declare A and B, ``x0`` is not a ``MultivariateNormal``, or
            ``C``, ``V`` or ``W`` is neither a tensor nor convertible to one.
        ValueError: ``C`` is not (p, n), ``x0``'s event shape is not (n,), ``V`` is not a symmetric
            positive-definite (..., p, p) matrix, ``W`` not a positive semi-definite (..., n, n) one,
            or the batch shapes of V, W and x0 do not broadcast.
    """

    def __init__(self, system, C, V, W=None, *, x0: MultivariateNormal):
        n, m = int(system.state_dim), int(system.input_dim)
        if not is_linear(system, n, m):
            raise TypeError(f"system: expected linear dynamics with tensors A ({n}, {n}) and B ({n}, {m})")
        super().__init__(n, V, W, x0)
        C = as_tensor(C, "C", dtype=self.V.dtype)
        if C.dim() != 2 or tuple(C.shape) != (self.measurement_dim, n):
            raise ValueError(
                f"C: expected shape ({self.measurement_dim}, {n}) (one row per measurement, as V is "
                f"{self.measurement_dim} × {self.measurement_dim}, and one column per state), got {tuple(C.shape)}"
            )
        self.register_buffer("C", C)
        self.register_buffer("A", system.A.to(C))
        self.register_buffer("B", system.B.to(C))

    def _predict(self, belief: Belief, u: torch.Tensor) -> Belief:
        A, B = self.A.to(belief.mean), self.B.to(belief.mean)
        return Belief(belief.mean @ A.mT + u @ B.mT, A @ belief.cov @ A.mT + self.W.to(belief.cov))

    def _update(self, prior: Belief, x: torch.Tensor, noise: torch.Tensor) -> Belief:
        C = self.C.to(x)
        y = x @ C.mT + self.measurement_noise(noise.to(x))
        return joseph_update(prior, y - prior.mean @ C.mT, C, self.V.to(x))[0]

    def gains(self, steps: int, dtype: torch.dtype | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """Kalman gains L_t and filtered covariances P_{t|t} for t = 0 … steps − 1.

        The first is from the prior's update at y_0; neither depends on the data.

        Args:
            steps: the number of steps.
            dtype: the dtype to compute in; None: C's.

        Returns:
            (L (steps, *batch, n, p), P_{t|t} (steps, *batch, n, n)).
        """
        dtype = dtype or self.C.dtype
        C, V = self.C.to(dtype), self.V.to(dtype)
        belief = Belief(self.m0.to(dtype), self.P0.to(dtype))
        no_input = torch.zeros(self.B.shape[-1], dtype=dtype, device=C.device)  # the means are not needed
        no_innovation = torch.zeros(self.measurement_dim, dtype=dtype, device=C.device)
        gains, covs = [], []
        for t in range(steps):
            if t:
                belief = self._predict(belief, no_input)
            belief, gain = joseph_update(belief, no_innovation, C, V)
            gains.append(gain)
            covs.append(belief.cov)
        return broadcast_stack(gains, 0), broadcast_stack(covs, 0)
