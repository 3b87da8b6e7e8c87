"""The experiment runner: the ``torchbr`` command (:mod:`torchbr.runner.app`) and the same jobs
from Python (:func:`run`, :func:`load`, :class:`Result`; imported on first use)."""

__all__ = ["Result", "load", "run"]


def __getattr__(name: str):
    if name in __all__:
        from torchbr.runner import api

        return getattr(api, name)
    raise AttributeError(f"module 'torchbr.runner' has no attribute {name!r}")
