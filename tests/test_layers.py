"""The core knows nothing of experiments: its modules import no experiment, runner, plotting,
Hydra or TensorBoard code, and hold no scene constant of the paper's experiments."""

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "torchbr"
UPPER = (
    "torchbr.experiments",
    "torchbr.runner",
    "torchbr.plots",
    "hydra",
    "omegaconf",
    "tensorboard",
    "torch.utils.tensorboard",
    "matplotlib",
)


def core_files():
    for path in sorted(PACKAGE.rglob("*.py")):
        rel = path.relative_to(PACKAGE)
        if rel.parts[0] not in ("experiments", "runner", "conf") and rel.name != "plots.py":
            yield rel, path


def imports(path: Path):
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            yield from (alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module:
            yield node.module


def test_core_modules_import_nothing_above_them():
    bad = {str(rel): name for rel, path in core_files() for name in imports(path) if name.startswith(UPPER)}
    assert not bad, bad
    assert len(list(core_files())) > 20


def test_core_modules_hold_no_scene_constants_of_the_experiments():
    names = ("DOUBLE_SLIT", "ARM_GOAL", "ARM_WALL", "WIDE_SLIT", "NARROW_SLIT", "X0_MEAN", "ERROR_SCALE")
    found = {str(rel): n for rel, path in core_files() for n in names if n in path.read_text()}
    assert not found, found


def test_no_function_is_longer_than_fifty_lines():
    long = {
        f"{path.relative_to(PACKAGE)}:{node.name}": node.end_lineno - node.lineno + 1
        for path in sorted(PACKAGE.rglob("*.py"))
        for node in ast.walk(ast.parse(path.read_text()))
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)) and node.end_lineno - node.lineno + 1 > 50
    }
    assert not long, long
