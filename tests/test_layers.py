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
