"""``rwdither sim`` writes its logs while the figure child draws (the rows held meanwhile,
``backends.population_log.held_rows``): the same bytes as rows written as they are flown, complete
and closed when the command returns; a log error then fails the command with its one line and exit
status; a stop then still writes every row held before the logs are closed."""
from __future__ import annotations

import errno
import multiprocessing as mp
import signal

import numpy as np
import pytest
from rwdither.backends import population_log as plog
from rwdither.fsw import cycle as cy
from rwdither.fsw.errors import ExitCode
from rwdither.fsw.telemetry.log import TelemetryLogWriter
from rwdither.ground.logs import read_log
from rwdither.tools import cli

SHORT = ["sim", "--case", "offset", "--set", "scenario.duration_s=60"]
ROWS = 300                              # 60 s at 5 Hz


def _writes(monkeypatch, action=None) -> list:
    """Record each block write as (writer, figure children alive); ``action(writer)`` runs first
    for a write made while the figure child is alive."""
    seen: list = []
    orig = TelemetryLogWriter.write_encoded

    def write_encoded(self, data, n_rows):
        drawing = bool(mp.active_children())
        seen.append((self, drawing))
        if drawing and action is not None:
            action(self)
        return orig(self, data, n_rows)
    monkeypatch.setattr(TelemetryLogWriter, "write_encoded", write_encoded)
    return seen


def test_sim_writes_its_logs_while_drawing_the_same_bytes_complete_on_return(tmp_path, monkeypatch):
    assert cli.main([*SHORT, "--no-plots", "--out", str(tmp_path / "flown")]) == 0
    seen = _writes(monkeypatch)
    assert cli.main([*SHORT, "--out", str(tmp_path / "drawn")]) == 0
    assert seen and all(drawing for _, drawing in seen), "rows written before the figure child started"
    assert all(w.closed for w, _ in seen)
    ld = read_log(tmp_path / "drawn" / "offset.log.csv", allow_truncated=False)
    assert ld.n_records == ROWS and not ld.truncated
    for f in ("offset.log.csv", "offset.events.csv", "offset.checkpoints.jsonl"):
        assert (tmp_path / "drawn" / f).read_bytes() == (tmp_path / "flown" / f).read_bytes(), f
    assert (tmp_path / "drawn" / "offset_zoom.png").exists()
    assert not mp.active_children()


def test_sim_log_error_while_drawing_is_one_line_and_its_exit_status(tmp_path, monkeypatch, capsys):
    def full(w):
        raise OSError(errno.ENOSPC, "No space left on device", str(w.path))
    seen = _writes(monkeypatch, full)
    out = tmp_path / "out"
    assert cli.main([*SHORT, "--out", str(out)]) == ExitCode.BAD_INPUT
    err = capsys.readouterr().err
    assert seen and all(drawing for _, drawing in seen)
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert lines == [f"rwdither sim: {out / 'offset.log.csv'}: No space left on device"], err
    assert all(w.closed for w, _ in seen)
    assert not mp.active_children()                     # the figure child ended and reaped
    assert read_log(out / "offset.log.csv", allow_truncated=False).n_records == 0


def test_sim_stop_while_writing_the_held_rows_writes_them_all_then_stops(tmp_path, monkeypatch, capsys):
    sent: list = []

    def stop(_w):
        if not sent:
            sent.append(1)
            signal.raise_signal(signal.SIGTERM)
    _writes(monkeypatch, stop)
    out = tmp_path / "out"
    assert cli.main([*SHORT, "--out", str(out)]) == ExitCode.TERMINATED
    err = capsys.readouterr().err
    assert sent
    (line,) = [ln for ln in err.splitlines() if ln.startswith("rwdither sim: stopped (")]
    assert "(SIGTERM) while drawing the figures; logs closed" in line, err
    assert "Traceback" not in err
    ld = read_log(out / "offset.log.csv", allow_truncated=False)
    assert ld.n_records == ROWS and not ld.truncated    # every row flown, none lost to the stop
    assert not mp.active_children()


class _Writer:
    def __init__(self, fail: bool = False) -> None:
        self.blocks: list = []
        self.fail = fail

    def write_encoded(self, data: bytes, n_rows: int) -> None:
        if self.fail:
            raise OSError(errno.EIO, "Input/output error")
        self.blocks.append(n_rows)


class _Sink:
    def __init__(self, fail: bool = False) -> None:
        self.writer = _Writer(fail)


def _block(n: int) -> tuple:
    rin = np.zeros((n, cy.input_len(3)))
    rin[:, cy.I_T] = np.arange(n) * 0.2
    return rin, np.zeros((n, cy.output_len(3))), np.zeros(n, np.int64), np.zeros(n)


def test_held_rows_a_failing_log_leaves_the_others_whole_and_raises_once():
    good, bad = _Sink(), _Sink(fail=True)
    with plog.held_rows() as held:
        for n in (3, 5, 2):
            plog.hand_rows(good, *_block(n))
            plog.hand_rows(bad, *_block(n))
    assert held.rows == 20 and not good.writer.blocks      # held, none written yet
    plog.hand_rows(good, *_block(4))                       # outside the block: written at once
    assert good.writer.blocks == [4]
    with pytest.raises(OSError, match="Input/output error"):
        held.write()
    assert good.writer.blocks == [4, 3, 5, 2]
    assert held.rows == 0
    held.write()                                           # nothing left; the failed log is not retried


def test_import_while_flying_waits_for_the_kernel_then_imports(tmp_path, monkeypatch):
    import sys

    from rwdither.tools.sim import ImportWhileFlying
    (tmp_path / "figlib_ok.py").write_text("import threading\nTHREAD = threading.current_thread().name\n")
    (tmp_path / "figlib_bad.py").write_text("raise ImportError('no figures library here')\n")
    monkeypatch.syspath_prepend(str(tmp_path))

    class Kernel:                      # a numba dispatcher: no signature until it is loaded
        signatures: list = []
    kernel = Kernel()
    pre = ImportWhileFlying("figlib_ok", kernel)
    pre.thread.join(0.1)
    assert pre.thread.is_alive() and "figlib_ok" not in sys.modules      # still waiting for the kernel
    kernel.signatures = ["(float64, ...)"]
    pre.join()
    assert sys.modules["figlib_ok"].THREAD == "import figlib_ok"         # imported in the thread
    bad = ImportWhileFlying("figlib_bad", kernel)
    bad.join()                                                            # its error is not raised here
    with pytest.raises(ImportError, match="no figures library here"):
        __import__("figlib_bad")                                          # but where it is needed
    idle = ImportWhileFlying("figlib_never", Kernel())
    idle.join()                                                           # a kernel never loaded: no import
    assert "figlib_never" not in sys.modules
