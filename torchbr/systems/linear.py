"""Linear systems x_{t+1} = A x_t + B u_t and linearisation by autograd."""

from __future__ import annotations

import torch
from torch import nn

from torchbr.checks import as_tensor, check_finite, check_shape, common_dtype
from torchbr.systems.parameters import register, requires_grad


class LinearSystem(nn.Module):
    """x_{t+1} = A x_t + B u_t with A (n, n) and B (n, m); states (..., n), inputs (..., m).

    Plain numbers, lists and arrays become float64; tensors keep their (promoted) dtype. ``A`` and
    ``B`` are buffers, so ``.to(device, dtype)`` moves them; a tensor that requires grad stays in
    its graph (the system is then differentiable in it, as a function of whatever made it), and one
    given as an ``nn.Parameter`` is a parameter instead (learned by autograd through every
    differentiable path).

    Args:
        A: the state matrix (n, n), finite.
        B: the input matrix (n, m), finite.

    Raises:
        TypeError: ``A`` or ``B`` is neither a tensor nor convertible to one.
        ValueError: ``A`` is not square, ``B`` does not have n rows, or either has non-finite entries.
    """

    def __init__(self, A, B):
        super().__init__()
        A = as_tensor(A, "A")
        B = as_tensor(B, "B")
        check_shape(A, "A", (None, None))
        if A.shape[0] != A.shape[1]:
            raise ValueError(f"A: expected a square (n, n) matrix, got shape {tuple(A.shape)}")
        check_shape(B, "B", (A.shape[0], None))
        check_finite(A, "A")
        check_finite(B, "B")
        dtype = common_dtype(A, B)
        for name, value in (("A", A), ("B", B)):
            if not isinstance(value, nn.Parameter):
                value = value.to(dtype=dtype, device=A.device)
            register(self, name, value)

    @property
    def state_dim(self) -> int:
        """n, the size of a state."""
        return self.A.shape[0]

    @property
    def input_dim(self) -> int:
        """m, the size of an input."""
        return self.B.shape[1]

    def forward(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """A x + B u, shape broadcast(x, u)[:-1] + (n,).

        Args:
            x: states (..., n).
            u: inputs (..., m), broadcasting with x's leading dims.

        Returns:
            The next states, shape broadcast(x, u)[:-1] + (n,), in the promoted dtype of x and u.

        Raises:
            ValueError: ``x`` or ``u`` does not end in n or m entries.
        """
        check_shape(x, "x", (self.state_dim,), batch=True)
        check_shape(u, "u", (self.input_dim,), batch=True)
        dtype = torch.promote_types(x.dtype, u.dtype)
        return (
            x.to(dtype) @ self.A.to(dtype=dtype, device=x.device).mT
            + u.to(dtype) @ self.B.to(dtype=dtype, device=x.device).mT
        )

    def vjp(self, x: torch.Tensor, u: torch.Tensor, adjoint: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(Aᵀλ, Bᵀλ) for λ = ``adjoint`` (..., n).

        Args:
            x: the states (..., n) of the linearisation point (unused: the Jacobians are constant).
            u: the inputs (..., m) (unused, as ``x``).
            adjoint: λ (..., n).

        Returns:
            (Aᵀλ (..., n), Bᵀλ (..., m)), the vector-Jacobian products with ∂f/∂x and ∂f/∂u.
        """
        return adjoint @ self.A.to(adjoint), adjoint @ self.B.to(adjoint)


def linearize(dynamics: nn.Module, x, u) -> LinearSystem:
    """Jacobians A = ∂f/∂x, B = ∂f/∂u at (x, u) by autograd, as a ``LinearSystem``.

    The result acts on deviations: δx_{t+1} ≈ A δx_t + B δu_t with δx = x − x*, δu = u − u*,
    exact to first order when (x*, u*) is an equilibrium (f(x*, u*) = x*), such as hover.
    ``x`` (n,) and ``u`` (m,) are single points; their dtype (float64 for non-tensors) is used.
    When the module's parameters, ``x`` or ``u`` require grad, A and B keep the graph
    (``create_graph``): the linearisation is differentiable with respect to all three.

    Args:
        dynamics: f(x, u) → x', a module or callable on states (n,) and inputs (m,).
        x: the state x* (n,) to linearise at.
        u: the input u* (m,) to linearise at.

    Returns:
        The :class:`LinearSystem` with A (n, n) and B (n, m).

    Raises:
        TypeError: ``x`` or ``u`` is neither a tensor nor convertible to one.
        ValueError: ``x`` or ``u`` is not one-dimensional, or a Jacobian has non-finite entries.
    """
    x = as_tensor(x, "x")
    u = as_tensor(u, "u")
    check_shape(x, "x", (None,))
    check_shape(u, "u", (None,))
    dtype = common_dtype(x, u)
    graph = x.requires_grad or u.requires_grad or requires_grad(dynamics)
    point = (x.to(dtype), u.to(dtype)) if graph else (x.detach().to(dtype), u.detach().to(dtype))
    A, B = torch.autograd.functional.jacobian(lambda a, b: dynamics(a, b), point, create_graph=graph)
    return LinearSystem(A, B)
