"""Test helper: ``rwdither emulate`` as its own process, started and waited for."""
from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def start_emulator(cfg_path: Path, *extra: str, duration_s: float = 60.0, timeout_s: float = 30.0):
    """Start ``rwdither emulate --write-config CFG [extra...]``; return (process, its start-up
    lines) once it prints ``emulating``, or fail the test with what it printed."""
    proc = subprocess.Popen([sys.executable, "-m", "rwdither.tools.cli", "emulate", "--duration", str(duration_s),
                             "--write-config", str(cfg_path), *extra],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=REPO)
    lines: list[str] = []
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        line = proc.stdout.readline()
        if not line:
            break
        lines.append(line)
        if line.startswith("emulating"):
            return proc, lines
    proc.kill()
    out, _ = proc.communicate(timeout=10)
    pytest.fail("emulator did not start:\n" + "".join(lines) + out)
