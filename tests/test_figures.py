"""The gallery script makes its figures (quick sizes) through each experiment's own command."""

import importlib.util
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.integration

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "figures.py"


def _module():
    spec = importlib.util.spec_from_file_location("figures", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up there
    spec.loader.exec_module(module)
    return module


@pytest.mark.slow
def test_gallery_quick_writes_pngs_and_lists_commands(tmp_path, capsys):
    figures = _module()
    names = ["fig2_linear", "bound_tightness", "fig1_double_slit"]
    figures.main(["--quick", "--only", *names, "--out", str(tmp_path)])
    for name in names:
        assert (tmp_path / f"{name}.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    figures.main(["--list"])
    listed = capsys.readouterr().out
    assert all(f"{name}: python scripts/" in listed for name in figures.GALLERY)
    assert all((SCRIPT.parent / fig.script).exists() for fig in figures.GALLERY.values())
