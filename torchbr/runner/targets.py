"""Config nodes that name what to build: ``{_target_: module.callable, key: value, …}``.

The runner builds a job's set-up, controller, error model and task from such nodes. A node's keys
are the target's keyword arguments, checked against its signature before any work: its schema is
a dataclass derived from the signature (types from the annotations, defaults from the defaults),
so it is closed (a key the target does not take is an error naming the key and the target) and
typed. The runner adds what the target's signature names out of the arguments it provides for
that group (:data:`RUNNER_ARGUMENTS`), unless the node sets them itself.
"""

from __future__ import annotations

import collections.abc
import dataclasses
import hashlib
import importlib
import inspect
import types
import typing
from pathlib import Path
from typing import Any

from omegaconf import MISSING, DictConfig, OmegaConf
from omegaconf.errors import OmegaConfBaseException

from torchbr.runner.errors import ConfigError, omegaconf_message

#: What the runner hands each group's target, where its signature names them.
RUNNER_ARGUMENTS = {
    "setup": ("dtype", "device"),
    "controller": ("problem", "prior", "beta", "x0", "setup"),
    "error": ("sigma2", "scale", "problem", "x0", "setup"),
    "task": ("out_dir", "dtype", "device"),
}
TARGET = "_target_"
_PACKAGE = Path(__file__).resolve().parents[1]


def target_name(node) -> str:
    """The dotted name a node's ``_target_`` gives."""
    return str(node[TARGET])


def locate(node, group: str):
    """The object a node's ``_target_`` names (``module.attribute``, attributes nested)."""
    if not isinstance(node, (dict, DictConfig)) or TARGET not in node:
        raise ConfigError(f"{group}._target_: missing; {group} needs a node naming what to build ({{_target_: ...}})")
    name = target_name(node)
    parts = name.split(".")
    for cut in range(len(parts) - 1, 0, -1):
        module_name = ".".join(parts[:cut])
        try:
            obj = importlib.import_module(module_name)
        except ModuleNotFoundError as exc:
            if exc.name is not None and not module_name.startswith(exc.name):
                raise ConfigError(f"{group}._target_: importing {module_name} failed: {exc}") from exc
            continue
        try:
            for attr in parts[cut:]:
                obj = getattr(obj, attr)
        except AttributeError:
            raise ConfigError(f"{group}._target_: {module_name} has no {'.'.join(parts[cut:])!r}") from None
        if not callable(obj):
            raise ConfigError(f"{group}._target_: {name} is not callable")
        return obj
    raise ConfigError(
        f"{group}._target_: cannot import {name!r}; its module must be importable (run from its folder, or "
        f"add the folder to PYTHONPATH)"
    )


def parameters(fn) -> dict[str, inspect.Parameter]:
    """The keyword-capable parameters of a callable (a class: its constructor's, without self)."""
    params = inspect.signature(fn).parameters
    kinds = (inspect.Parameter.POSITIONAL_OR_KEYWORD, inspect.Parameter.KEYWORD_ONLY)
    return {name: p for name, p in params.items() if p.kind in kinds}


def _hints(fn) -> dict:
    try:
        return typing.get_type_hints(fn.__init__ if inspect.isclass(fn) else fn)
    except Exception:  # annotations that do not resolve (forward references, optional imports): untyped
        return {}


_PRIMITIVES = (int, float, bool, str)


def _config_type(hint):
    """The annotation as a type OmegaConf checks (primitives, lists of them, Optional), else Any."""
    if hint in _PRIMITIVES:
        return hint
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin in (typing.Union, types.UnionType):
        rest = [a for a in args if a is not type(None)]
        inner = _config_type(rest[0]) if len(rest) == 1 and len(args) == 2 else Any
        return Any if inner is Any else typing.Optional[inner]
    sequence = origin in (list, collections.abc.Sequence) or (origin is tuple and args[-1:] == (Ellipsis,))
    if sequence and args and args[0] in _PRIMITIVES:
        return list[args[0]]
    return Any


def schema(fn, group: str) -> type:
    """A dataclass of the target's configurable arguments: every keyword-capable parameter but those
    the runner provides (:data:`RUNNER_ARGUMENTS`), typed by its annotation, defaulting to its default."""
    hints, specs = _hints(fn), []
    for name, p in parameters(fn).items():
        kind = _config_type(hints.get(name, Any))
        if p.default is inspect.Parameter.empty:
            default = dataclasses.field(default=MISSING)
        elif isinstance(p.default, (list, tuple, dict)):
            value = list(p.default) if isinstance(p.default, tuple) else p.default
            default = dataclasses.field(default_factory=lambda v=value: v)
        elif p.default is None or isinstance(p.default, _PRIMITIVES):
            default = dataclasses.field(default=p.default)
        else:  # a tensor, a dtype, a module…: not settable from a config, left to the target
            kind, default = Any, dataclasses.field(default=None)
        specs.append((name, kind, default))
    return dataclasses.make_dataclass(f"{group}_arguments", specs)


def _option_keys(group: str, option: str, sources) -> set[str]:
    """The keys that the option file ``group/option.yaml`` sets itself (with the options of the same
    group it extends through its defaults list), from the first config source that holds it."""
    for source in sources:  # in Hydra's search order
        if getattr(source, "schema", None) != "file":
            continue
        file = Path(str(source.path)) / group / f"{option}.yaml"
        if file.is_file():
            node = OmegaConf.load(file)
            keys = {str(k) for k in node.keys() if k != "defaults"}
            for parent in node.get("defaults") or ():
                if isinstance(parent, str) and parent != "_self_" and not parent.startswith("base_"):
                    keys |= _option_keys(group, parent, sources)
            return keys
    return set()


def preset_only(group: str):
    """The test for keys of ``group`` that a job may leave out, or None (none may): where the command
    line picked the group's option (``controller=svmpc``), a key that neither the command line nor
    that option's own file sets came from the preset, for the option it replaced."""
    from hydra.core.hydra_config import HydraConfig

    if not HydraConfig.initialized():
        return None
    hc = HydraConfig.get()
    split = [str(o).lstrip("+~").split("=", 1) for o in hc.overrides.task]
    picked = [value for key, *value in split if key == group and value]
    if not picked:
        return None
    given = {key.split(".", 1)[1] for key, *_ in split if key.startswith(f"{group}.")}
    own = _option_keys(group, picked[-1][0], hc.runtime.config_sources)
    return lambda key: key not in given and key not in own


def arguments(node, group: str, provided: dict) -> tuple[Any, dict]:
    """(the target, its keyword arguments): the node's keys checked and typed against the target's
    signature (:func:`schema`), then what ``provided`` (the runner's arguments for ``group``) holds
    for parameters that the signature names and the node does not set; other parameters keep
    their defaults. A key the target does not take is an error, unless it came from the preset for
    an option the command line replaced (:func:`preset_only`): that one is left out, with a note."""
    fn = locate(node, group)
    params = parameters(fn)
    keys = {str(k): v for k, v in node.items() if k != TARGET}
    takes_any = any(p.kind is inspect.Parameter.VAR_KEYWORD for p in inspect.signature(fn).parameters.values())
    unknown = [k for k in keys if k not in params] if not takes_any else []
    droppable = preset_only(group) if unknown else None
    for key in [k for k in unknown if droppable is not None and droppable(k)]:
        note = f"{group}.{key} (set by the preset for another option) is not an argument of {target_name(node)}"
        print(f"torchbr: note: {note}; left out")
        del keys[key]
        unknown.remove(key)
    if unknown:
        offered = [n for n in params if n not in RUNNER_ARGUMENTS[group]]
        raise ConfigError(
            f"{group}.{unknown[0]}: unknown argument of {target_name(node)} (it takes "
            f"{', '.join(offered) if offered else 'no configurable arguments'})"
        )
    try:
        typed = OmegaConf.merge(OmegaConf.structured(schema(fn, group)), {k: v for k, v in keys.items() if k in params})
    except OmegaConfBaseException as exc:
        raise ConfigError(f"{group}.{omegaconf_message(exc)}") from exc
    values = OmegaConf.to_container(typed, resolve=True)
    kwargs = {k: v for k, v in keys.items() if k not in params}  # for a target that takes **kwargs
    for name, p in params.items():
        if name in keys:
            kwargs[name] = values[name]
        elif name in provided:
            kwargs[name] = provided[name]
        elif p.default is inspect.Parameter.empty:
            raise ConfigError(f"{group}.{name}: missing value ({target_name(node)} needs it)")
    return fn, kwargs


def build(node, group: str, provided: dict):
    """The target called with :func:`arguments`; a ``ValueError`` or ``TypeError`` whose message
    starts with one of its parameters' names is reported as ``group.parameter: …``."""
    fn, kwargs = arguments(node, group, provided)
    try:
        return fn(**kwargs)
    except (ValueError, TypeError) as exc:
        text = str(exc)
        first = text.split(":", 1)[0].strip()
        if first in kwargs and first in parameters(fn):
            raise ConfigError(f"{group}.{text}") from exc
        raise


def takes(node, group: str, name: str) -> bool:
    """Whether the node's target takes an argument ``name``."""
    return name in parameters(locate(node, group))


def sources(cfg, groups=tuple(RUNNER_ARGUMENTS)) -> dict[str, str]:
    """SHA-256 of the source file of every target outside this package (a user's module), by path:
    what a job's hash covers besides its config, so that an edited module reruns its jobs."""
    out = {}
    for group in groups:
        node = cfg.get(group) if hasattr(cfg, "get") else None
        if not isinstance(node, (dict, DictConfig)) or TARGET not in node:
            continue
        try:
            file = inspect.getsourcefile(inspect.unwrap(locate(node, group)))
        except (TypeError, ConfigError):
            continue
        if file and not Path(file).resolve().is_relative_to(_PACKAGE):
            out[str(Path(file).resolve())] = hashlib.sha256(Path(file).read_bytes()).hexdigest()
    return out
