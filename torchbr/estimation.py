"""State-estimation error models: the controller sees x̂ ~ X̂(x) instead of x.

Both models follow one protocol, which :func:`torchbr.closed_loop` uses: ``draw(steps, trials,
batch_dims, like, generator)`` gives the whole run's error draws up front, shape
(steps, trials or 1, *1s, n), and ``perturb(x, draw[t])`` turns a state (..., n) into x̂_t
(:class:`torchbr.protocols.ErrorModel`). They are the memoryless estimators
(:class:`torchbr.protocols.Estimator`); the Kalman filters of :mod:`torchbr.filters` remember.
``batch_shape`` is the model's own grid (σ² or gains), broadcast against the policy's.
"""

from __future__ import annotations

import torch
from torch import nn

from torchbr.checks import as_tensor, check_finite, check_shape
from torchbr.distributions import step_draws


def check_state_dim(error, n: int) -> None:
    """Check that ``error`` serves states of the problem's size n.

    Raises a ``ValueError`` when ``error`` (an error model or estimator, or None) serves states of
    another size than the problem's n, naming the argument that set its size (the model's
    ``size_argument``, e.g. ``scale`` of :class:`GaussianError`).

    Args:
        error: an error model or estimator with an integer ``state_dim``, or None (nothing to check).
        n: the problem's state dimension.

    Raises:
        ValueError: ``error.state_dim`` differs from ``n``.
    """
    size = getattr(error, "state_dim", None)
    if error is not None and isinstance(size, int) and size != n:
        name = getattr(error, "size_argument", "error")
        raise ValueError(
            f"{name}: {type(error).__name__} is set up for states of {size} coordinates, but the problem's "
            f"state has {n}"
        )


class MemorylessError(nn.Module):
    """An error model as an estimator (:class:`torchbr.protocols.Estimator`) without memory.

    x̂_t = perturb(x_t, draw_t) at every step, whatever came before.
    """

    def start(self, x: torch.Tensor, draws: torch.Tensor) -> tuple[torch.Tensor, None]:
        """The first estimate x̂_0 = perturb(x_0, draws); there is no belief.

        Args:
            x: the initial states (..., n).
            draws: the error's draws for step 0 (one step of ``draw``'s output).

        Returns:
            (x̂_0 (..., n), None).
        """
        return self.perturb(x, draws), None

    def step(self, belief, u: torch.Tensor, x: torch.Tensor, draws: torch.Tensor) -> tuple[torch.Tensor, None]:
        """The next estimate x̂_{t+1} = perturb(x_{t+1}, draws), whatever came before.

        Args:
            belief: the previous step's belief (None; unused).
            u: the applied inputs u_t (..., m) (unused).
            x: the new states x_{t+1} (..., n).
            draws: the error's draws for step t + 1.

        Returns:
            (x̂_{t+1} (..., n), None).
        """
        return self.perturb(x, draws), None


class _Perturbing(MemorylessError):
    """A model with only ``draw`` and ``perturb`` as a memoryless estimator.

    The model follows the :class:`~torchbr.protocols.ErrorModel` rules.
    """

    def __init__(self, model):
        super().__init__()
        self.model = model

    def perturb(self, x: torch.Tensor, draws: torch.Tensor) -> torch.Tensor:
        return self.model.perturb(x, draws)


def as_estimator(error):
    """``error`` with ``start``/``step``, for the closed loop.

    Itself if it has them (an estimator, or one of the error models here), else a perturb-only model
    wrapped as a memoryless estimator; None stays None.

    Args:
        error: an estimator, an error model with ``draw`` and ``perturb``, or None.

    Returns:
        An estimator (:class:`torchbr.protocols.Estimator`), or None.
    """
    return error if error is None or callable(getattr(error, "step", None)) else _Perturbing(error)


class GaussianError(MemorylessError):
    """x̂ = x + e, e ~ N(0, σ²·diag(v)).

    ``sigma2`` σ² is a non-negative float or a tensor whose shape is the batch shape (a σ² grid);
    ``scale`` v (n,) holds non-negative per-coordinate variances. Batch shapes broadcast with the
    state's leading dimensions like torch tensors (right-aligned).

    Args:
        sigma2: σ², a non-negative float or a tensor of them (the batch shape, e.g. (S,)).
        scale: v (n,), the non-negative per-coordinate variance scale.

    Raises:
        TypeError: ``sigma2`` or ``scale`` is neither a tensor nor convertible to one.
        ValueError: ``scale`` is not one-dimensional, or either has negative or non-finite entries.
    """

    size_argument = "scale"  # what sets the state size, for the errors of check_state_dim

    def __init__(self, sigma2, scale):
        super().__init__()
        sigma2 = as_tensor(sigma2, "sigma2")
        scale = as_tensor(scale, "scale")
        check_shape(scale, "scale", (None,))
        for name, t in (("sigma2", sigma2), ("scale", scale)):
            check_finite(t, name)
            if bool((t < 0).any()):
                raise ValueError(f"{name}: expected non-negative variances, got {t.detach().cpu().tolist()}")
        self.register_buffer("sigma2", sigma2)
        self.register_buffer("scale", scale.to(dtype=sigma2.dtype, device=sigma2.device))

    @property
    def batch_shape(self) -> torch.Size:
        """The shape of the σ² grid."""
        return self.sigma2.shape

    @property
    def state_dim(self) -> int:
        """n, the size of the states it perturbs (``scale``'s length)."""
        return self.scale.shape[0]

    @property
    def std(self) -> torch.Tensor:
        """Per-coordinate standard deviations sqrt(σ² v), shape (*batch_shape, n)."""
        return (self.sigma2[..., None] * self.scale).sqrt()

    @property
    def cov(self) -> torch.Tensor:
        """Σ_e = σ²·diag(v), shape (*batch_shape, n, n)."""
        return torch.diag_embed(self.sigma2[..., None] * self.scale)

    def perturb(self, x: torch.Tensor, noise: torch.Tensor) -> torch.Tensor:
        """x̂ = x + sqrt(σ² v)·ξ from standard-normal draws ξ; x, ξ broadcast to (..., n).

        Args:
            x: states (..., n).
            noise: standard-normal ξ broadcasting with x, e.g. one step of :meth:`draw`.

        Returns:
            The estimates x̂, shape the broadcast of x, ξ and the σ² grid (right-aligned) + (n,).

        Raises:
            ValueError: ``x`` does not end in n entries.
        """
        check_shape(x, "x", (self.state_dim,), batch=True)
        return x + self.std.to(x.dtype) * noise

    def draw(
        self, steps: int, trials: int, batch_dims: int, like: torch.Tensor, generator: torch.Generator | None = None
    ) -> torch.Tensor:
        """Standard-normal ξ of shape (steps, trials, *(1,)·batch_dims, n), in like's dtype and device.

        Args:
            steps: the number of steps T to draw for.
            trials: the number of closed loops N.
            batch_dims: the number of batch dims between the trials and the state, each drawn as 1.
            like: a tensor whose dtype and device the draws take.
            generator: the ``torch.Generator`` of the draws, or None (torch's default).

        Returns:
            ξ (steps, trials, *(1,)·batch_dims, n).
        """
        return step_draws(steps, trials, batch_dims, self.state_dim, like, generator)

    def forward(self, x: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
        """A draw of x̂ for states x (..., n); one ξ of x's shape is shared across the σ² grid.

        Args:
            x: states (..., n).
            generator: the ``torch.Generator`` of ξ, or None.

        Returns:
            x̂, shape the broadcast of x and the σ² grid (right-aligned) + (n,).

        Raises:
            ValueError: ``x`` does not end in n entries.
        """
        noise = torch.randn(x.shape, dtype=x.dtype, device=x.device, generator=generator)
        return self.perturb(x, noise)


class ReplayError(MemorylessError):
    """x̂_t = x_t + g·e_t for given errors e: logged sensor errors, or one sequence for every trial.

    ``errors`` (T, n) is one sequence that every trial meets; (N, T, n) gives trial i the
    sequence ``errors[i]``. A longer sequence (T' > T steps) is replayed from its start.
    ``gain`` g (a non-negative float, or a tensor whose shape is the batch shape, e.g. a grid of
    noise levels s) scales them; it broadcasts like ``GaussianError``'s σ².
    Replaying sqrt(σ² v)·ξ with the ξ that ``GaussianError`` would draw gives its closed loops.

    Args:
        errors: e, (T, n) shared by every trial or (N, T, n) one per trial, finite.
        gain: g, a non-negative float or a tensor of them (the batch shape).

    Raises:
        TypeError: ``errors`` or ``gain`` is neither a tensor nor convertible to one.
        ValueError: ``errors`` is not (T, n) or (N, T, n), either has non-finite entries, or ``gain``
            has negative ones.
    """

    size_argument = "errors"

    def __init__(self, errors, gain=1.0):
        super().__init__()
        errors = as_tensor(errors, "errors")
        gain = as_tensor(gain, "gain", dtype=errors.dtype, device=errors.device)
        if errors.dim() not in (2, 3):
            raise ValueError(f"errors: expected shape (T, n) or (N, T, n), got {tuple(errors.shape)}")
        check_finite(errors, "errors")
        check_finite(gain, "gain")
        if bool((gain < 0).any()):
            raise ValueError(f"gain: expected non-negative values, got {gain.detach().cpu().tolist()}")
        self.register_buffer("errors", errors)
        self.register_buffer("gain", gain)

    @classmethod
    def from_file(cls, file: str, sigma2=1.0) -> "ReplayError":
        """The errors of a ``.pt`` file (one tensor) or a ``.npy`` array, (T, n) or (N, T, n), replayed.

        The gain is σ = √σ² (``sigma2`` a float or a grid), so σ² = 1 replays them as they are.

        Args:
            file: the path of a ``.npy`` array or a ``.pt`` file holding one tensor.
            sigma2: σ², a non-negative float or a tensor of them (the batch shape).

        Returns:
            The :class:`ReplayError` of the file's errors (as float64) with gain √σ².

        Raises:
            ValueError: ``file`` does not exist, cannot be read, holds no tensor, or holds errors of the
                wrong shape or with non-finite entries; or ``sigma2`` has negative or non-finite entries.
            TypeError: ``sigma2`` is neither a number nor a tensor.
        """
        from pathlib import Path

        if file is None or not Path(file).is_file():
            raise ValueError(f"file: no such file {file!r} (a .pt or .npy array of errors (T, n) or (N, T, n))")
        path = Path(file)
        try:
            if path.suffix == ".npy":
                import numpy as np

                value = torch.from_numpy(np.load(path))
            else:
                value = torch.load(path, map_location="cpu", weights_only=True) if path.suffix == ".pt" else None
        except Exception as exc:  # a corrupt file: numpy and torch raise many kinds
            raise ValueError(f"file: cannot read {file!r} ({type(exc).__name__})") from exc
        if not isinstance(value, torch.Tensor):
            raise ValueError(f"file: expected a .npy array or a .pt file holding one tensor, got {file!r}")
        try:
            return cls(value.to(torch.float64), as_tensor(sigma2, "sigma2").sqrt())
        except ValueError as exc:
            raise ValueError(f"file: {exc} in {file}") from exc

    @classmethod
    def one_draw(cls, sigma2, scale, problem, *, steps: int | None = None, seed: int = 0) -> "ReplayError":
        """One standard-normal sequence ξ (T, n), drawn from ``seed``, that every trial meets.

        x̂_t = x_t + √σ²·√v·ξ_t, each step with the variance of ``GaussianError(σ², v)`` but the
        same for every trial (the paper code's noise).

        Args:
            sigma2: σ², a float or a grid (its shape is the batch shape).
            scale: v (n,), the per-coordinate variance scale.
            problem: gives T (its horizon) and n (its state dimension).
            steps: the sequence's length where it differs from the horizon (a receding horizon).
            seed: of the sequence.

        Returns:
            A :class:`ReplayError` of errors √v·ξ (T, n) and gain √σ².

        Raises:
            TypeError: ``sigma2`` or ``scale`` is neither a tensor nor convertible to one.
            ValueError: ``scale`` is not of shape (n,), or ``sigma2`` or ``scale`` has negative or
                non-finite entries.
        """
        scale = as_tensor(scale, "scale")
        check_shape(scale, "scale", (problem.state_dim,))
        T = problem.horizon if steps is None else steps
        gen = torch.Generator().manual_seed(seed)
        xi = torch.randn(T, problem.state_dim, dtype=scale.dtype, generator=gen).to(scale.device)
        return cls(scale.sqrt() * xi, as_tensor(sigma2, "sigma2", dtype=scale.dtype, device=scale.device).sqrt())

    @property
    def batch_shape(self) -> torch.Size:
        """The shape of the gain grid."""
        return self.gain.shape

    @property
    def state_dim(self) -> int:
        """n, the size of the states it perturbs (the errors' last dim)."""
        return self.errors.shape[-1]

    @property
    def shared(self) -> bool:
        """True when one sequence (T, n) serves every trial."""
        return self.errors.dim() == 2

    def trial_slice(self, index: slice) -> "ReplayError":
        """The replay of the trials ``index`` (a slice): their sequences, or the shared one, and the gain.

        Args:
            index: a slice of the trials.

        Returns:
            A :class:`ReplayError` with ``errors[index]`` (or the shared (T, n)) and this gain.
        """
        return self if self.shared else ReplayError(self.errors[index], self.gain)

    def draw(
        self, steps: int, trials: int, batch_dims: int, like: torch.Tensor, generator: torch.Generator | None = None
    ) -> torch.Tensor:
        """The errors laid out as (steps, trials or 1, *(1,)·batch_dims, n); nothing is random.

        Args:
            steps: the number of steps T to draw for.
            trials: the number of closed loops N.
            batch_dims: the number of batch dims between the trials and the state, each drawn as 1.
            like: a tensor whose dtype and device the draws take.
            generator: unused (the errors are given).

        Returns:
            The first ``steps`` errors, (steps, N or 1, *(1,)·batch_dims, n): N for per-trial sequences,
            1 for a shared one.

        Raises:
            ValueError: the errors do not serve ``trials`` loops of ``steps`` steps of states of like's
                size (its last dim); see :meth:`check_draws`.
        """
        self.check_draws(steps, trials, like.shape[-1])
        n = self.errors.shape[-1]
        e = self.errors[..., :steps, :].to(like)
        e = e[:, None] if self.shared else e.transpose(0, 1)  # (steps, N or 1, n)
        return e.reshape(e.shape[:2] + (1,) * batch_dims + (n,))

    def check_draws(self, steps: int, trials: int, state_dim: int) -> None:
        """Check that the errors serve ``trials`` closed loops of ``steps`` steps of ``state_dim`` coordinates.

        That is what :meth:`draw` will be asked for.

        Args:
            steps: the number of steps T.
            trials: the number of closed loops N.
            state_dim: the states' size n.

        Raises:
            ValueError: the errors have another size per step, fewer than ``steps`` steps, or (per-trial
                errors (N, T, n)) another number of sequences than ``trials``.
        """
        T, n = self.errors.shape[-2:]
        shape = tuple(self.errors.shape)
        if state_dim != n:
            raise ValueError(f"errors: expected {state_dim} entries per step (the state's), got shape {shape}")
        if T < steps:
            raise ValueError(f"errors: expected at least {steps} steps, got {T} (shape {shape})")
        if not self.shared and self.errors.shape[0] != trials:
            raise ValueError(f"errors: expected {trials} trial sequences (N, T, n) or one (T, n), got shape {shape}")

    def perturb(self, x: torch.Tensor, errors: torch.Tensor) -> torch.Tensor:
        """x̂ = x + g·e for states x and errors e broadcasting to (..., n).

        Args:
            x: states (..., n).
            errors: errors e broadcasting with x, e.g. one step of :meth:`draw`.

        Returns:
            The estimates x̂, shape the broadcast of x, e and the gain grid (right-aligned) + (n,).

        Raises:
            ValueError: ``x`` does not end in n entries.
        """
        check_shape(x, "x", (self.state_dim,), batch=True)
        return x + self.gain.to(x)[..., None] * errors
