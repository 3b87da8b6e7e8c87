"""Every Python block of the README, and of the API guide, runs in order as one script (later
blocks use earlier names); their links point at files of the repository; the README stays a
front page (at most 200 lines)."""

import re
from pathlib import Path

import pytest
import torch

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
API = ROOT / "docs" / "api.md"


def run_blocks(path: Path) -> dict:
    blocks = re.findall(r"```python\n(.*?)```", path.read_text(), re.S)
    assert len(blocks) >= 2
    namespace: dict = {}
    exec(compile("\n".join(blocks), str(path), "exec"), namespace)
    return namespace


@pytest.mark.integration
def test_readme_python_blocks_run():
    namespace = run_blocks(README)
    assert namespace["loops"].total_cost.shape == (3, 1, 16)  # β × the estimator's grid × trials
    assert namespace["J_on"].shape == (50, 4) and namespace["u"].shape == (3, 8, 2)
    assert namespace["sim"].total_cost.shape == (50, 4, 1000)
    assert namespace["command"].shape == (3, 1, 1) and namespace["mppi"].backend == "looped"


@pytest.mark.integration
def test_the_api_guide_runs():
    namespace = run_blocks(API)
    assert namespace["loops"].total_cost.shape == (3, 2, 16)
    assert namespace["J_on"].shape == (50, 4) and namespace["u"].shape == (3, 8, 2)
    assert namespace["swung"].total_cost.shape == (3, 1, 4)
    assert namespace["mass"].grad is not None and torch.isfinite(namespace["mass"].grad)
    tuned = namespace["tuned"]
    assert tuned.beta.shape == (4,) and torch.isinf(tuned.beta[0]) and tuned.closed_loops <= 20_000  # σ² = 0: LQR


def test_the_readme_is_a_front_page():
    assert len(README.read_text().splitlines()) <= 200


@pytest.mark.parametrize("path", [README, *sorted((ROOT / "docs").glob("*.md"))], ids=lambda p: p.name)
def test_links_point_at_files_in_the_repository(path):
    for target in re.findall(r"\]\(([^)#]+)(?:#[^)]*)?\)", path.read_text()):
        if not target.startswith("http"):
            assert (path.parent / target).exists(), target
