"""Physical parameters of the dynamics modules: tensors that a user can learn.

A value given as an ``nn.Parameter`` is registered as a parameter of the module (it appears in
``.parameters()`` and receives gradients); any other tensor or number becomes a buffer (float64
for plain numbers), so ``.to(...)`` and ``state_dict`` carry both. Validation reads detached
values and never cuts the graph.
"""

from __future__ import annotations

import torch
from torch import nn


def register(module: nn.Module, name: str, value, *, positive: bool = False) -> None:
    """Store ``value`` on ``module`` as ``name``: an ``nn.Parameter`` as a parameter, else a buffer.

    Args:
        module: the module to hold it.
        name: the attribute's name.
        value: an ``nn.Parameter``, a tensor or a real number.
        positive: require every entry to be positive.

    Raises:
        TypeError: ``value`` is neither a tensor nor a real number.
        ValueError: ``positive`` and an entry is not positive (or is NaN).
    """
    if not isinstance(value, torch.Tensor):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise TypeError(f"{name}: expected a number or a tensor, got {type(value).__name__}")
        value = torch.tensor(float(value), dtype=torch.float64)
    if positive and not bool((value.detach() > 0).all()):
        shown = value.detach().tolist() if value.numel() > 1 else value.detach().item()
        raise ValueError(f"{name}: expected a positive number, got {shown!r}")
    if isinstance(value, nn.Parameter):
        module.register_parameter(name, value)
    else:
        module.register_buffer(name, value)


def requires_grad(module) -> bool:
    """Whether any parameter or buffer of ``module`` (a module, or anything else: False) requires grad.

    Returns:
        True if a tensor of the module requires grad.
    """
    if not isinstance(module, nn.Module):
        return False
    return any(t.requires_grad for t in (*module.parameters(), *module.buffers()))
