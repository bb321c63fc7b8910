"""Headless Chromium for checking pages and taking screenshots (used by the tests).

:func:`run_chromium` loads a URL in a fresh profile with the flags that work as root in a
container, lets its timers run for ``budget_ms`` of virtual time, and returns the DOM
(``--dump-dom``) and every console message the page printed (``--enable-logging=stderr``:
Chromium logs ``console.*`` calls and uncaught errors as ``INFO:CONSOLE`` lines).
"""

from __future__ import annotations

import re
import shutil
import subprocess
import tempfile
from dataclasses import dataclass
from pathlib import Path

FLAGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--enable-logging=stderr",
    "--v=0",
]
_CONSOLE = re.compile(r":CONSOLE(?:\(\d+\))?:?\d*\] (.*)$")


def find_chromium() -> str | None:
    """Path of a Chromium/Chrome executable, or None."""
    for name in ("chromium", "chromium-browser", "google-chrome", "chrome"):
        exe = shutil.which(name)
        if exe:
            return exe
    return None


@dataclass
class PageRun:
    """What one headless load gave."""

    dom: str
    console: list[str]
    stderr: str


def run_chromium(
    url: str,
    budget_ms: int = 2000,
    screenshot: Path | None = None,
    window: tuple[int, int] = (1000, 950),
    timeout: float = 60.0,
) -> PageRun:
    """Load ``url`` headless; the DOM (or a screenshot) and the console messages."""
    exe = find_chromium()
    if exe is None:
        raise FileNotFoundError("chromium is not installed (apt-get install chromium)")
    with tempfile.TemporaryDirectory(prefix="cobra-chromium-") as profile:
        cmd = [
            exe,
            *FLAGS,
            f"--user-data-dir={profile}",
            f"--window-size={window[0]},{window[1]}",
            f"--virtual-time-budget={budget_ms}",
            f"--screenshot={screenshot}" if screenshot else "--dump-dom",
            url,
        ]
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
    console = [m.group(1) for line in proc.stderr.splitlines() if (m := _CONSOLE.search(line))]
    return PageRun(dom=proc.stdout, console=console, stderr=proc.stderr)
