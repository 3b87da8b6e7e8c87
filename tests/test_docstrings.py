"""The public API documents its arguments in Google style: every name of ``torchbr.__all__`` and
every public function of torchbr.bounds, torchbr.beta_star and torchbr.filters has an ``Args:``
section naming each parameter of its signature (a dataclass may name its fields under
``Attributes:``), and a function a ``Returns:`` section. ruff's D and DOC rules (pyproject.toml)
check the layout and the Returns and Raises sections; this checks the names against the
signatures, which ruff does not for classes or for a docstring without an Args section."""

import dataclasses
import inspect
import re

import pytest

import torchbr
import torchbr.beta_star
import torchbr.bounds
import torchbr.filters

#: A section header: a line of its own, not indented, such as "Args:".
HEADER = re.compile(r"^([A-Z]\w*(?: \w+)*):$")
#: An entry of a section, one level in: "name: ..." or "name (type): ...".
ENTRY = re.compile(r"^ {4}(\*{0,2}\w+)(?: \([^)]*\))?:")
#: Parameters that a docstring does not name.
UNNAMED = (inspect.Parameter.VAR_POSITIONAL, inspect.Parameter.VAR_KEYWORD)


def sections(doc: str | None) -> dict[str, list[str]]:
    """The docstring's sections, each header mapped to the names its entries document."""
    found: dict[str, list[str]] = {}
    current = None
    for line in inspect.cleandoc(doc or "").splitlines():
        if line and not line[0].isspace():
            match = HEADER.match(line)
            current = match.group(1) if match else None
            if current is not None:
                found[current] = []
        elif current is not None and (match := ENTRY.match(line)):
            found[current].append(match.group(1))
    return found


def parameters(obj) -> list[str]:
    """The names a docstring must document: the signature's, without self and *args/**kwargs."""
    params = inspect.signature(obj).parameters.values()
    return [p.name for p in params if p.kind not in UNNAMED and p.name not in ("self", "cls")]


def problems(obj) -> list[str]:
    """What the docstring of a function or class lacks (or names that its signature does not have)."""
    found = sections(obj.__doc__)
    if inspect.isclass(obj) and dataclasses.is_dataclass(obj) and "Args" not in found:
        documented = found.get("Attributes")
    else:
        documented = found.get("Args")
    params = parameters(obj)
    out = []
    if params and documented is None:
        out.append("no Args section")
    documented = documented or []
    out += [f"parameter {name} is not in Args" for name in params if name not in documented]
    out += [f"Args names {name}, which is not a parameter" for name in documented if name not in params]
    if not inspect.isclass(obj) and "Returns" not in found:
        out.append("no Returns section")
    return out


def public_api():
    """(name, object) for every name of ``torchbr.__all__`` and every public function of the
    bounds, β* and filters modules."""
    for name in torchbr.__all__:
        yield f"torchbr.{name}", getattr(torchbr, name)
    for module in (torchbr.bounds, torchbr.beta_star, torchbr.filters):
        for name in getattr(module, "__all__", None) or dir(module):
            obj = getattr(module, name)
            own = getattr(obj, "__module__", "").startswith(module.__name__)
            if not name.startswith("_") and inspect.isfunction(obj) and own:
                yield f"{module.__name__}.{name}", obj


API = dict(public_api())


def test_the_api_covers_the_exports_and_the_modules_functions():
    assert set(torchbr.__all__) <= {name.removeprefix("torchbr.") for name in API}
    for name in ("theorem_bound", "mean_upper_bound", "rho"):
        assert f"torchbr.bounds.{name}" in API
    for name in ("exact_beta_star", "monte_carlo_beta_star", "joseph_update"):
        assert any(key.endswith(f".{name}") for key in API)
    assert not any(key.endswith(".expected_cost") and "beta_star" in key for key in API)  # imported, not its own


@pytest.mark.parametrize("name", sorted(API))
def test_every_public_name_documents_its_arguments(name):
    assert problems(API[name]) == [], f"{name}: {problems(API[name])}"


def test_the_check_names_an_undocumented_parameter():
    def documented(x, y, *args, **kwargs):
        """Sum.

        Args:
            x: one.
            y (float): the other.

        Returns:
            x + y.
        """

    def undocumented(x, y):
        """Sum.

        Args:
            x: one.
            z: none.
        """

    class Undocumented:
        """A class whose constructor's arguments are not documented."""

        def __init__(self, a):
            self.a = a

    assert problems(documented) == []
    assert problems(undocumented) == [
        "parameter y is not in Args",
        "Args names z, which is not a parameter",
        "no Returns section",
    ]
    assert problems(Undocumented) == ["no Args section", "parameter a is not in Args"]
