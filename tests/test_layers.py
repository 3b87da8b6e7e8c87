"""The layers of the package: every module imports only modules of its own layer or below (the
README's and the design note's layout, checked for every pair), the core imports no experiment
library, holds no scene constant of the paper's experiments, no function is long, and the import
is light."""

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "torchbr"
LAYERS = {  # the first name under torchbr/ → its layer (1 lowest); a new module must be placed here
    **dict.fromkeys(
        ("protocols", "checks", "systems", "costs", "distributions", "threefry", "estimation", "filters"), 1
    ),
    **dict.fromkeys(("summary", "chunking", "files", "backends", "extensions", "recompute", "functions"), 1),
    "problem": 2,
    **dict.fromkeys(("policies", "inference", "optimize"), 3),
    **dict.fromkeys(
        ("linear_loops", "closed_loop", "loop_memory", "process_noise", "analytic", "tables", "bounds", "beta_star")
        + ("setup", "tune"),
        4,
    ),
    **dict.fromkeys(("experiments", "plots", "runner", "__init__"), 5),  # __init__: torchbr's own namespace
}
UPPER = ("hydra", "omegaconf", "tensorboard", "torch.utils.tensorboard", "matplotlib")  # layer 5's libraries


def module_name(path: Path, root: Path = PACKAGE.parent) -> list[str]:
    parts = list(path.relative_to(root).with_suffix("").parts)
    return parts[:-1] if parts[-1] == "__init__" else parts


def imports(path: Path, root: Path = PACKAGE.parent):
    """Every module ``path`` imports (at the top or inside a function), relative imports resolved
    and ``from torchbr import name`` read as the submodule ``name`` where there is one."""
    package = module_name(path, root) if path.name == "__init__.py" else module_name(path, root)[:-1]
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            yield from (alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = ".".join(package[: len(package) - node.level + 1]) if node.level else ""
            module = ".".join(filter(None, (base, node.module)))
            for alias in node.names:
                sub = root.joinpath(*module.split("."), alias.name)
                yield f"{module}.{alias.name}" if sub.with_suffix(".py").exists() or sub.is_dir() else module


def layer(module: str) -> int:
    parts = module.split(".")
    return LAYERS[parts[1] if len(parts) > 1 else "__init__"]


def package_files():
    return [p for p in sorted(PACKAGE.rglob("*.py")) if "conf" not in p.relative_to(PACKAGE).parts]


def test_every_module_has_a_layer():
    missing = {str(p.relative_to(PACKAGE)) for p in package_files() if ".".join(module_name(p)) != "torchbr"}
    missing = {m for m in missing if Path(m).parts[0].removesuffix(".py") not in LAYERS}
    assert not missing, f"place these in LAYERS: {sorted(missing)}"


def test_no_module_imports_a_higher_layer():
    """For every pair of layers (a, b) with a < b: no module of layer a imports one of layer b."""
    bad = {}
    for path in package_files():
        own = layer(".".join(module_name(path)))
        for name in imports(path):
            if name.startswith("torchbr") and layer(name) > own:
                bad[str(path.relative_to(PACKAGE))] = (own, name, layer(name))
            elif own < 5 and name.startswith(UPPER):
                bad[str(path.relative_to(PACKAGE))] = (own, name, 5)
    assert not bad, bad


def test_the_layer_check_sees_relative_and_function_level_imports(tmp_path):
    """The check is not blind: a relative import inside a function resolves to its module."""
    for name in ("torchbr/policies/probe.py", "torchbr/runner/api.py", "torchbr/plots.py"):
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / name).write_text("")
    probe = tmp_path / "torchbr/policies/probe.py"
    probe.write_text("def f():\n    from ..runner import api\n    from torchbr import plots\n")
    assert set(imports(probe, tmp_path)) == {"torchbr.runner.api", "torchbr.plots"}
    assert layer("torchbr.runner.api") == 5 > layer("torchbr.policies.probe") == 3


def core_files():
    for path in package_files():
        if layer(".".join(module_name(path))) < 5:
            yield path.relative_to(PACKAGE), path


def test_core_modules_hold_no_scene_constants_of_the_experiments():
    names = ("DOUBLE_SLIT", "ARM_GOAL", "ARM_WALL", "WIDE_SLIT", "NARROW_SLIT", "X0_MEAN", "ERROR_SCALE")
    found = {str(rel): n for rel, path in core_files() for n in names if n in path.read_text()}
    assert not found, found


def _code_lines(node) -> int:
    """A function's lines without its docstring (argument docs may be long; the code may not)."""
    lines = node.end_lineno - node.lineno + 1
    first = node.body[0]
    if isinstance(first, ast.Expr) and isinstance(first.value, ast.Constant) and isinstance(first.value.value, str):
        lines -= first.end_lineno - first.lineno + 1
    return lines


def test_no_function_is_longer_than_fifty_lines():
    long = {
        f"{path.relative_to(PACKAGE)}:{node.name}": _code_lines(node)
        for path in sorted(PACKAGE.rglob("*.py"))
        for node in ast.walk(ast.parse(path.read_text()))
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)) and _code_lines(node) > 50
    }
    assert not long, long


def test_import_torchbr_is_light():
    """``import torchbr`` loads neither the compiler stack (dynamo, inductor: imported when a compiled
    backend is chosen) nor the experiment layer's libraries."""
    import subprocess
    import sys

    heavy = (
        "torch._dynamo",
        "torch._inductor",
        "matplotlib",
        "hydra",
        "omegaconf",
        "tensorboard",
        "pytorch_kinematics",
    )
    code = f"import sys, torchbr; print(sorted(m for m in sys.modules if m.startswith({heavy!r})))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]", out.stdout
