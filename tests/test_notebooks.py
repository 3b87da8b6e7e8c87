"""Every notebook runs top to bottom at its quick size: the first code cell's ``QUICK = False``
(the default, a few minutes) is switched to ``QUICK = True`` before running."""

from pathlib import Path

import nbformat
import pytest
from jupyter_client.manager import KernelManager
from nbclient import NotebookClient

pytestmark = pytest.mark.integration

NOTEBOOKS = sorted((Path(__file__).resolve().parents[1] / "notebooks").glob("*.ipynb"))


def test_every_notebook_is_listed_in_the_readme():
    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    assert NOTEBOOKS and all(f"`{p.stem}`" in readme for p in NOTEBOOKS)


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_notebook_executes(path, tmp_path):
    book = nbformat.read(path, as_version=4)
    params = book.cells[1]
    assert params.cell_type == "code" and params.source.startswith("QUICK = False\n"), "parameters come first"
    params.source = params.source.replace("QUICK = False", "QUICK = True", 1)
    assert all(not c.get("outputs") for c in book.cells if c.cell_type == "code"), "commit notebooks without outputs"
    # The kernel talks over Unix sockets in the test's own folder: TCP ports picked by two test processes
    # starting kernels at once can collide ("Address already in use").
    kernel = KernelManager(kernel_name="python3", transport="ipc", ip=str(tmp_path / "kernel"))
    NotebookClient(book, km=kernel, timeout=600, resources={"metadata": {"path": str(tmp_path)}}).execute()
    errors = [o for c in book.cells if c.cell_type == "code" for o in c.get("outputs", []) if o.output_type == "error"]
    assert not errors
