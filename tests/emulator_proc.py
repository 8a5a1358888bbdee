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


def without_torque_sensor(cfg_path: Path) -> Path:
    """Drop the ``torque_sensor`` section from an emulator's written bench config: the bench then runs
    without a sensor, hence without the sensor's calibration phases (~5 s of real time), for tests
    in which the sensor plays no part (stop signals, a lost wheel, the CAN tap)."""
    import yaml
    doc = yaml.safe_load(cfg_path.read_text())
    doc.pop("torque_sensor", None)
    cfg_path.write_text(yaml.safe_dump(doc, sort_keys=False))
    return cfg_path
