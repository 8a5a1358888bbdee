"""tools.plots.render: the sim's figures drawn on two processes give what a serial run gives."""
from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest
from rwdither.tools import plots


def _write(path: Path, text: str) -> Path:
    path.write_text(f"{text} from {os.getpid()}")
    return path


def _fail(path: Path) -> Path:
    raise ValueError(f"cannot draw {path.name}")


def test_PLT_001_render_returns_every_task_result_in_order_from_both_processes(tmp_path):
    tasks = [(float(k % 3 + 1), _write, (tmp_path / f"f{k}.txt", f"task {k}")) for k in range(7)]
    out = plots.render(tasks, workers=2)
    assert out == [tmp_path / f"f{k}.txt" for k in range(7)]
    pids = {p.read_text().rsplit(" ", 1)[1] for p in out}
    for k, p in enumerate(out):
        assert p.read_text().startswith(f"task {k} from")
    if sys.platform.startswith("linux"):
        assert len(pids) == 2 and str(os.getpid()) in pids     # the work was shared


def test_PLT_002_a_task_that_fails_in_the_child_fails_here_with_its_own_error(tmp_path):
    # whichever side draws it, the error reaches the caller as in a serial run
    tasks = [(1.0, _write, (tmp_path / "a.txt", "a")), (1.0, _fail, (tmp_path / "b.png",)),
             (1.0, _write, (tmp_path / "c.txt", "c")), (1.0, _fail, (tmp_path / "d.png",))]
    with pytest.raises(ValueError, match=r"cannot draw (b|d)\.png"):
        plots.render(tasks, workers=2)


def test_PLT_003_one_worker_is_a_serial_run_in_this_process(tmp_path):
    tasks = [(1.0, _write, (tmp_path / f"s{k}.txt", "s")) for k in range(3)]
    out = plots.render(tasks, workers=1)
    assert {p.read_text().rsplit(" ", 1)[1] for p in out} == {str(os.getpid())}


def _hang(path: Path) -> Path:
    import time
    if os.getpid() != _PARENT:
        time.sleep(60)                   # a child that never answers
    return _write(path, "drawn")


_PARENT = os.getpid()


def test_PLT_004_a_child_that_hangs_is_given_up_on_and_its_share_drawn_here(tmp_path, monkeypatch):
    monkeypatch.setattr(plots, "_CHILD_TIMEOUT_S", 1.0)
    tasks = [(1.0, _hang, (tmp_path / f"h{k}.txt",)) for k in range(2)]
    out = plots.render(tasks, workers=2)
    assert [p.read_text().rsplit(" ", 1)[1] for p in out] == [str(os.getpid())] * 2


def _hang_forever(path: Path) -> Path:
    import time
    while os.getpid() != _PARENT:
        time.sleep(1)                    # a child that never answers and never ends by itself
    return _write(path, "drawn")


def test_PLT_005_a_hung_child_is_given_up_on_whatever_stop_handler_it_inherited(tmp_path, monkeypatch):
    """A command that renders inside its stop-signal handlers (a SIGTERM that only sets a flag) forks
    a child with those handlers: the child is still ended, and its share drawn here."""
    import signal

    from guards import no_hang
    monkeypatch.setattr(plots, "_CHILD_TIMEOUT_S", 1.0)
    old = signal.signal(signal.SIGTERM, lambda *_a: None)
    try:
        with no_hang(30.0):
            out = plots.render([(1.0, _hang_forever, (tmp_path / f"f{k}.txt",)) for k in range(2)], workers=2)
    finally:
        signal.signal(signal.SIGTERM, old)
        import multiprocessing
        for c in multiprocessing.active_children():     # a child left alive would hang the exit
            c.kill()
    assert [p.read_text().rsplit(" ", 1)[1] for p in out] == [str(os.getpid())] * 2
