"""One idiom for the package's interchangeable engines (SV-MPC's, importance sampling's, the cost
table's): a table of :class:`Engine` classes, each saying what it serves and why it cannot serve a
request, ``backend="auto"`` everywhere, and a fallback to the next engine with one warning when a
compiled graph or a C++ kernel fails to build.

A request is whatever the table's engines need to decide (a small dataclass per table). An
engine that serves a request may still not be ``auto``'s pick (:meth:`Engine.preferred`: compiling
pays only on long runs, say); an explicit ``backend=NAME`` that cannot serve is a ``ValueError``
that names what the engine serves, why not, and which engine would.
"""

from __future__ import annotations

import abc
import warnings
from typing import ClassVar

AUTO = "auto"


class Engine(abc.ABC):
    """An interchangeable way to run one computation. Subclasses set ``name`` and ``serves`` (what
    they can run, in words) and implement :meth:`unsupported`."""

    name: ClassVar[str]
    serves: ClassVar[str]

    @classmethod
    @abc.abstractmethod
    def unsupported(cls, request) -> str | None:
        """Why this engine cannot serve ``request`` (in words), or None if it can."""

    @classmethod
    def preferred(cls, request) -> bool:
        """Whether ``backend="auto"`` picks this engine for ``request`` when it serves it."""
        return True


def names(table: dict[str, type[Engine]]) -> tuple[str, ...]:
    """The values ``backend`` takes for ``table``: "auto" and each engine's name."""
    return (AUTO, *table)


def serving(table: dict[str, type[Engine]], request) -> list[str]:
    """The engines of ``table`` (in its order, fastest first) that serve ``request``."""
    return [name for name, engine in table.items() if engine.unsupported(request) is None]


def choose(table: dict[str, type[Engine]], backend: str, request, key: str = "backend") -> str:
    """The engine for ``backend``: "auto" resolves to the first engine of ``table`` that serves the
    request and is preferred for it (else the first that serves it); a name is checked against the
    request. Raises a ``ValueError`` naming ``key``, what would work and why not."""
    if backend not in names(table):
        raise ValueError(f"{key}: expected one of {', '.join(map(repr, names(table)))}, got {backend!r}")
    able = serving(table, request)
    if not able:
        reasons = "; ".join(f"{n}: {table[n].unsupported(request)}" for n in table)
        raise ValueError(f"{key}: no engine serves this request ({reasons})")
    if backend == AUTO:
        return next((n for n in able if table[n].preferred(request)), able[0])
    reason = table[backend].unsupported(request)
    if reason is not None:
        best = able[0]
        last = list(table)[-1]
        rest = "" if best == last else f", and {key}={last!r} {table[last].serves}"
        raise ValueError(
            f"{key}: {backend!r} serves {table[backend].serves}, but {reason}; {key}={best!r} serves "
            f"{table[best].serves}{rest}"
        )
    return backend


class CompileError(ValueError):
    """A module failed under torch.compile; the message says why and which backend runs it."""


def compile_error(exc: BaseException, modules: str, who: str = "backend='compiled'") -> CompileError:
    """A :class:`CompileError` for ``modules`` (their names, in words) from what torch.compile
    raised: its deepest cause's first line, and what to do."""
    root = exc
    while root.__cause__ is not None:  # the deepest cause says what went wrong
        root = root.__cause__
    lines = [line for line in str(root).splitlines() if line.strip()]
    hint = (
        "dynamics and costs must compute new tensors, not update tensors in place; "
        if any(w in str(root) for w in ("in-place", "inplace", "mutate"))
        else ""
    )
    return CompileError(
        f"{who}: {modules} failed under torch.compile ({type(root).__name__}: {lines[0] if lines else ''}); "
        f"{hint}backend='eager' runs the module under plain autograd"
    )


def compile_method(method, **options):
    """``torch.compile(method, dynamic=False, options=options)`` with a graph cache of its own.

    Dynamo keeps compiled graphs, and counts them against its recompile limit (8), per code
    object: every engine of a class would share one cache, and the ninth engine built in a process
    would run eagerly after a warning. The bound method's function is copied with a fresh code
    object first, so each engine's graphs (one per batch shape) are its own.

    Args:
        method: a bound method.
        **options: inductor's options.

    Returns:
        The compiled callable.
    """
    import types

    import torch

    func = method.__func__
    fresh = types.FunctionType(
        func.__code__.replace(), func.__globals__, func.__name__, func.__defaults__, func.__closure__
    )
    return torch.compile(types.MethodType(fresh, method.__self__), dynamic=False, options=options)


def run_compiled(fn, modules: str, *args):
    """``fn(*args)`` for a torch.compile'd ``fn`` over a user's ``modules`` (their names, in words):
    inductor's deprecation notice (printed at every compile) silenced, and a failure under
    torch.compile raised as a :class:`CompileError` that says what runs instead."""
    import torch

    try:
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message=r"`torch\._prims_common\.check` is deprecated")
            return fn(*args)
    except torch.OutOfMemoryError:
        raise
    except (RuntimeError, TypeError, NotImplementedError) as exc:
        raise compile_error(exc, modules) from exc


def compile_failure(exc: BaseException) -> bool:
    """Whether torch.compile raised ``exc`` (tracing, lowering or C++ compilation: its own
    exception types, which wrap a module's errors too)."""
    return type(exc).__module__.startswith(("torch._dynamo", "torch._inductor"))


def build_failure(exc: BaseException) -> bool:
    """Whether ``exc`` says that an engine could not be built: a C++ kernel's build, or a compiled
    graph's (:func:`compile_failure`, :class:`CompileError`)."""
    from torchbr.extensions import KernelBuildError

    return isinstance(exc, (KernelBuildError, CompileError)) or compile_failure(exc)


def fallback_warning(who: str, engine: str, instead: str, exc: BaseException) -> None:
    """The one warning of an ``auto`` choice that falls back."""
    root = exc
    while root.__cause__ is not None:
        root = root.__cause__
    first = next((line for line in str(root).splitlines() if line.strip()), type(root).__name__)
    warnings.warn(
        f"{who}: backend='auto' chose {engine!r}, which failed to build ({type(root).__name__}: {first[:200]}); "
        f"running {instead!r} instead",
        RuntimeWarning,
        stacklevel=3,
    )


class EngineChoice:
    """Mixin for an object that runs one engine of a table: :meth:`_choose_engine` picks it (see
    :func:`choose`) and :meth:`_run_engine` runs it, falling back with one warning to the next
    engine that serves the request when ``"auto"``'s pick fails to build. ``backend`` holds the
    engine in use, ``engine`` the engine object."""

    def _choose_engine(self, table: dict, backend: str, request, make) -> None:
        """Pick the engine for ``backend`` and ``request``; ``make(name)`` builds its object."""
        self._engine_table, self._engine_request, self._make_engine = table, request, make
        self._auto = backend == AUTO
        self.backend = choose(table, backend, request)
        self.engine = make(self.backend)

    def _run_engine(self, who: str, run):
        """``run(engine)``, retried on the next engine after an ``auto`` pick that fails to build."""
        while True:
            try:
                return run(self.engine)
            except Exception as exc:
                able = serving(self._engine_table, self._engine_request)
                rest = able[able.index(self.backend) + 1 :] if self.backend in able else []
                if not (self._auto and rest and build_failure(exc)):
                    raise
                table, request = self._engine_table, self._engine_request
                nxt = next((n for n in rest if table[n].preferred(request)), rest[0])
                fallback_warning(who, self.backend, nxt, exc)
                self.backend = nxt
                self.engine = self._make_engine(self.backend)
