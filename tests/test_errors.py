"""One error root, one table of exit codes, and the command line's mapping of the one to the other."""
import subprocess
import sys

import pytest
from rwdither.analysis.identification import IdentError
from rwdither.drivers.base import DriverError
from rwdither.fsw.config import ConfigError
from rwdither.fsw.errors import BenchFault, ExitCode, RwditherError
from rwdither.fsw.telemetry.log import LogError
from rwdither.ground.logs import ReplayError
from rwdither.ground.replay import ReplayInputError
from rwdither.tools import cli

FAMILIES = {ConfigError: (ExitCode.BAD_INPUT, ValueError), LogError: (ExitCode.BAD_INPUT, ValueError),
            ReplayError: (ExitCode.BAD_INPUT, LogError), ReplayInputError: (ExitCode.BAD_INPUT, Exception),
            IdentError: (ExitCode.BAD_INPUT, ValueError), DriverError: (ExitCode.DEVICE_ERROR, RuntimeError),
            BenchFault: (ExitCode.FAULT, Exception)}


def test_ERR_001_exit_code_values():
    assert {c.name: int(c) for c in ExitCode} == {"SUCCESS": 0, "DIFF_FOUND": 1, "BAD_INPUT": 2,
                                                  "DEVICE_ERROR": 3, "FAULT": 4, "HANGUP": 129,
                                                  "INTERRUPTED": 130, "TERMINATED": 143}


@pytest.mark.parametrize("cls", list(FAMILIES), ids=lambda c: c.__name__)
def test_ERR_002_every_family_under_the_root_with_its_exit_code(cls):
    code, builtin = FAMILIES[cls]
    assert issubclass(cls, RwditherError) and issubclass(cls, builtin)
    assert cls.exit_code is code and cls("x").exit_code == code
    with pytest.raises(RwditherError):
        raise cls("x")


def test_ERR_003_every_error_class_of_the_project_is_under_the_root():
    """No exception class in any package of the project outside the hierarchy."""
    import importlib
    import inspect
    import pathlib
    root = pathlib.Path(cli.__file__).resolve().parents[1]
    found = []
    for pkg in ("fsw", "drivers", "sim", "backends", "analysis", "ground", "harness", "tools"):
        for f in sorted((root / pkg).rglob("*.py")):
            rel = f.relative_to(root).with_suffix("")
            name = "rwdither." + ".".join(p for p in rel.parts if p != "__init__")
            mod = importlib.import_module(name)
            for _, obj in inspect.getmembers(mod, inspect.isclass):
                if issubclass(obj, BaseException) and obj.__module__ == name:
                    found.append(obj)
    assert set(FAMILIES) <= set(found)
    assert [c.__qualname__ for c in found if not issubclass(c, RwditherError)] == []


def test_ERR_004_config_error_from_a_command_is_one_line_exit_2(capsys):
    rc = cli.main(["sim", "--case", "nope", "--no-plots", "--no-logs"])
    cap = capsys.readouterr()
    lines = cap.err.strip().splitlines()
    assert rc == ExitCode.BAD_INPUT == 2
    assert len(lines) == 1 and lines[0].startswith("rwdither sim: config error: ") and "nope" in lines[0]
    assert "Traceback" not in cap.err


@pytest.mark.parametrize("exc, code", [(DriverError("drive 5: no heartbeat\nfor 0.3 s"), 3),
                                       (BenchFault("wheel 0 went to SAFE: stuck"), 4),
                                       (LogError("run.log.csv:7: bad number"), 2),
                                       (KeyboardInterrupt(), 130)],
                         ids=["driver", "fault", "log", "interrupt"])
def test_ERR_005_errors_raised_by_a_command_map_to_their_exit_code(monkeypatch, capsys, exc, code):
    from rwdither.tools import coastdown

    def boom(args):
        raise exc
    monkeypatch.setattr(coastdown, "main", boom)
    rc = cli.main(["coastdown", "--json"])
    err = capsys.readouterr().err
    assert rc == code
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("rwdither coastdown: "), err
    if not isinstance(exc, KeyboardInterrupt):
        assert lines[0] == "rwdither coastdown: " + " ".join(str(exc).split("\n"))


def test_ERR_006_error_that_is_not_ours_still_raises(monkeypatch):
    """A bug (not an RwditherError) keeps its traceback: the mapping catches only the project's errors."""
    from rwdither.tools import coastdown

    def boom(args):
        raise ZeroDivisionError("bug")
    monkeypatch.setattr(coastdown, "main", boom)
    with pytest.raises(ZeroDivisionError):
        cli.main(["coastdown"])


def test_ERR_007_console_entry_exit_status_and_no_traceback(tmp_path):
    """The real process: a device that cannot be opened ends `rwdither bench` with 3, a bad config
    with 2, each with one line on stderr and no traceback."""
    cfg = tmp_path / "b.yaml"
    cfg.write_text(f"bench: {{wheel_bus: serial}}\n"
                   f"serial_wheel: {{port: '{tmp_path / 'no-such-tty'}', torque_limit_nm: 0.05}}\n")
    bad = tmp_path / "bad.yaml"
    bad.write_text("bench: {wheel_bus: usb}\n")
    for path, code, text in ((cfg, 3, "device error"), (bad, 2, "bench.wheel_bus")):
        p = subprocess.run([sys.executable, "-m", "rwdither.tools.cli", "bench", str(path),
                            "--out", str(tmp_path / "out")], capture_output=True, text=True, timeout=120)
        lines = p.stderr.strip().splitlines()
        assert p.returncode == code, p.stderr
        assert len(lines) == 1 and lines[0].startswith("rwdither bench: ") and text in lines[0], p.stderr
        assert "Traceback" not in p.stderr
