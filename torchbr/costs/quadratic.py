"""Quadratic (LQR) costs with the ½ convention."""

from __future__ import annotations

import torch
from torch import nn

from torchbr.checks import as_tensor, check_finite, check_shape, check_spd, common_dtype


class QuadraticCost(nn.Module):
    """c_t(x, u) = ½(x−x_r)ᵀQ(x−x_r) + ½(u−u_r)ᵀR(u−u_r), c_T(x) = ½(x−x_r)ᵀQ_f(x−x_r).

    Q, Qf (n, n) symmetric positive semi-definite (a zero terminal weight is allowed), R (m, m)
    symmetric positive definite; x_ref (n,) and u_ref (m,) default to 0.
    Plain numbers and lists become float64; all tensors are promoted to one dtype and kept as
    buffers (a tensor that requires grad keeps its graph, so costs are differentiable in Q and R),
    except ``nn.Parameter`` weights, which stay parameters of the cost (learnable Q, R).

    Args:
        Q: the stage state weight (n, n), symmetric positive semi-definite.
        R: the stage input weight (m, m), symmetric positive definite.
        Qf: the terminal state weight (n, n), symmetric positive semi-definite.
        x_ref: the reference state x_r (n,), finite; None: 0.
        u_ref: the reference input u_r (m,), finite; None: 0.

    Raises:
        TypeError: an argument is neither a tensor nor convertible to one.
        ValueError: a weight has the wrong shape or is not symmetric positive semi-definite (Q, Qf)
            or definite (R), a reference
            has the wrong shape or non-finite entries, or an ``nn.Parameter`` argument has another
            dtype or device than the cost's.
    """

    def __init__(self, Q, R, Qf, x_ref=None, u_ref=None):
        super().__init__()
        Q, R, Qf = as_tensor(Q, "Q"), as_tensor(R, "R"), as_tensor(Qf, "Qf")
        check_shape(Q, "Q", (None, None))
        n = Q.shape[0]
        check_shape(Q, "Q", (n, n))
        check_shape(Qf, "Qf", (n, n))
        check_shape(R, "R", (None, None))
        m = R.shape[0]
        check_shape(R, "R", (m, m))
        for name, mat in (("Q", Q), ("R", R), ("Qf", Qf)):
            check_spd(mat, name, semi=name != "R")
        x_ref = torch.zeros(n, dtype=Q.dtype, device=Q.device) if x_ref is None else as_tensor(x_ref, "x_ref")
        u_ref = torch.zeros(m, dtype=R.dtype, device=Q.device) if u_ref is None else as_tensor(u_ref, "u_ref")
        check_shape(x_ref, "x_ref", (n,))
        check_shape(u_ref, "u_ref", (m,))
        check_finite(x_ref, "x_ref")
        check_finite(u_ref, "u_ref")
        dtype = common_dtype(Q, R, Qf, x_ref, u_ref)
        for name, t in (("Q", Q), ("R", R), ("Qf", Qf), ("x_ref", x_ref), ("u_ref", u_ref)):
            if isinstance(t, nn.Parameter):  # a learnable weight stays a parameter of the cost
                if t.dtype != dtype or t.device != Q.device:
                    raise ValueError(
                        f"{name}: a parameter must have the cost's dtype {dtype} and device {Q.device}, "
                        f"got {t.dtype} on {t.device}"
                    )
                self.register_parameter(name, t)
            else:
                self.register_buffer(name, t.to(dtype=dtype, device=Q.device))
        # Diagonal weights take a cheaper path (a matrix-vector product of squares) unless they need grad.
        self._diagonal = {
            name: bool((W == torch.diag_embed(W.diagonal())).all()) for name, W in (("Q", Q), ("R", R), ("Qf", Qf))
        }

    @property
    def state_dim(self) -> int:
        """n, the size of a state."""
        return self.Q.shape[0]

    @property
    def input_dim(self) -> int:
        """m, the size of an input."""
        return self.R.shape[0]

    def _half_quad(self, d: torch.Tensor, name: str) -> torch.Tensor:
        """½ dᵀWd for the weight ``name`` (Q, R or Qf), d (..., k) → (...).

        Returns:
            ½ dᵀWd, shape (...).
        """
        W = getattr(self, name).to(dtype=d.dtype, device=d.device)
        if self._diagonal[name] and not W.requires_grad:
            return 0.5 * (d.square() @ W.diagonal())
        return 0.5 * ((d @ W) * d).sum(-1)

    def stage(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """c_t(x, u), shape broadcast(x, u)[:-1].

        Args:
            x: states (..., n).
            u: inputs (..., m), broadcasting with x's leading dims.

        Returns:
            The stage cost, shape broadcast(x, u)[:-1].

        Raises:
            ValueError: ``x`` does not end in n entries or ``u`` in m.
        """
        check_shape(x, "x", (self.state_dim,), batch=True)
        check_shape(u, "u", (self.input_dim,), batch=True)
        return self._half_quad(x - self.x_ref.to(x), "Q") + self._half_quad(u - self.u_ref.to(u), "R")

    def terminal(self, x: torch.Tensor) -> torch.Tensor:
        """c_T(x), shape x.shape[:-1].

        Args:
            x: states (..., n).

        Returns:
            The terminal cost, shape x.shape[:-1].

        Raises:
            ValueError: ``x`` does not end in n entries.
        """
        check_shape(x, "x", (self.state_dim,), batch=True)
        return self._half_quad(x - self.x_ref.to(x), "Qf")

    def stage_grad(self, x: torch.Tensor, u: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(∂c/∂x, ∂c/∂u) = (Q(x−x_r), R(u−u_r)), shapes of x and u.

        Args:
            x: states (..., n).
            u: inputs (..., m).

        Returns:
            (∂c/∂x (..., n), ∂c/∂u (..., m)).
        """
        return (x - self.x_ref.to(x)) @ self.Q.to(x), (u - self.u_ref.to(u)) @ self.R.to(u)

    def terminal_grad(self, x: torch.Tensor) -> torch.Tensor:
        """∂c_T/∂x = Q_f(x−x_r).

        Args:
            x: states (..., n).

        Returns:
            ∂c_T/∂x, shape of x.
        """
        return (x - self.x_ref.to(x)) @ self.Qf.to(x)
