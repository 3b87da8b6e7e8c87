"""Every Python block of the README runs, in order, as one script (later blocks use earlier names)."""

import re
from pathlib import Path

import pytest

README = Path(__file__).resolve().parents[1] / "README.md"


@pytest.mark.integration
def test_readme_python_blocks_run():
    blocks = re.findall(r"```python\n(.*?)```", README.read_text(), re.S)
    assert len(blocks) >= 2
    namespace: dict = {}
    exec(compile("\n".join(blocks), str(README), "exec"), namespace)
    assert namespace["loops"].total_cost.shape == (3, 2, 16)
    assert namespace["J_on"].shape == (50, 4) and namespace["u"].shape == (3, 8, 2)


def test_readme_links_point_at_files_in_the_repository():
    text = README.read_text()
    for target in re.findall(r"\]\(([^)#]+)(?:#[^)]*)?\)", text):
        if not target.startswith("http"):
            assert (README.parent / target).exists(), target
