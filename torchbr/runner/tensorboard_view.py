"""Look at a job's TensorBoard runs as a user would: a TensorBoard server on a loopback port, its
HTTP API, and the page rendered by headless Chromium (a screenshot, the rendered DOM). The tests
check the default view through this, and ``scripts/tensorboard_screenshot.py`` makes the README's
screenshot with it."""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import time
import urllib.request
from pathlib import Path

#: The view the README links: no smoothing across β, and each σ² with its references in one
#: colour (runs grouped by the σ² in their names).
VIEW_QUERY = "smoothing=0&runColorGroup=regex:σ²=([0-9.e-]{1,})"


def view_url(base: str, svg: bool = False) -> str:
    """The README's view of a TensorBoard at ``base`` (``http://localhost:6006``), as a person types
    it; ``svg`` draws the lines as SVG (``forceSVG``: what headless Chromium renders without a GPU)."""
    return f"{base}/?{VIEW_QUERY}" + ("&forceSVG=true" if svg else "")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextlib.contextmanager
def serve(logdir: Path, timeout: float = 60.0):
    """A TensorBoard server over ``logdir`` on a free loopback port, until the block ends; yields its
    base URL once ``/data/runs`` answers."""
    port = _free_port()
    exe = Path(sys.executable).with_name("tensorboard")
    command = [str(exe)] if exe.exists() else [sys.executable, "-m", "tensorboard.main"]
    proc = subprocess.Popen(
        [*command, "--logdir", str(logdir), "--port", str(port), "--host", "127.0.0.1", "--reload_interval", "1"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    base = f"http://127.0.0.1:{port}"
    try:
        deadline = time.time() + timeout
        while True:
            try:
                get(base, "/data/runs")
                break
            except OSError:
                if proc.poll() is not None or time.time() > deadline:
                    raise RuntimeError(f"tensorboard did not answer on {base} within {timeout:.0f} s") from None
                time.sleep(0.3)
        yield base
    finally:
        proc.terminate()
        proc.wait(timeout=30)


def get(base: str, path: str, body: dict | None = None):
    """The JSON of ``path`` on the server (a POST with ``body`` when given)."""
    data = None if body is None else json.dumps(body).encode()
    request = urllib.request.Request(base + path, data=data, headers={"Content-Type": "application/json"})
    with urllib.request.urlopen(request, timeout=30) as response:
        return json.loads(response.read())


def hparams_experiment(base: str) -> dict:
    """The HParams plugin's experiment (hyperparameter and metric infos) of the server's log root."""
    return get(base, "/data/plugin/hparams/experiment", {"experimentName": "", "includeMetrics": True})


def chromium() -> str | None:
    """The Chromium binary (Debian's ``chromium``), or None."""
    return next((shutil.which(n) for n in ("chromium", "chromium-browser", "google-chrome") if shutil.which(n)), None)


def _browse(url: str, *extra: str, budget_ms: int = 30000) -> subprocess.CompletedProcess:
    binary = chromium()
    if binary is None:
        raise RuntimeError("no Chromium: install Debian's chromium package")
    with tempfile.TemporaryDirectory() as profile:
        flags = [
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--disable-background-networking",
            "--disable-sync",
            "--disable-component-update",
            "--no-first-run",
            f"--user-data-dir={profile}",
            f"--virtual-time-budget={budget_ms}",
        ]
        env = dict(os.environ, HOME=profile)
        return subprocess.run([binary, *flags, *extra, url], capture_output=True, text=True, timeout=180, env=env)


def screenshot(url: str, path: Path, size: tuple[int, int] = (1400, 1000)) -> Path:
    """A PNG of the page at ``url``, rendered by headless Chromium."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    proc = _browse(url, f"--window-size={size[0]},{size[1]}", f"--screenshot={path}")
    if not path.exists():
        raise RuntimeError(f"chromium made no screenshot of {url}: {proc.stderr[-500:]}")
    return path


def rendered_dom(url: str) -> str:
    """The page's DOM after it has rendered (headless Chromium's ``--dump-dom``)."""
    return _browse(url, "--dump-dom").stdout
