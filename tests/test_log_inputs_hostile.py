"""Hostile inputs around a telemetry log: its meta line, its integer columns, the files beside it
(checkpoints, event log) and the flight-software state a replay restores (REQ TLM-LOG-003,
TLM-CKP-001, RPL-006).

Each is one clear error (``LogError`` / ``StateError`` naming the line and the column or the key)
or a warning, never a traceback, a hang on a FIFO or a read without end.
"""
from __future__ import annotations

import copy
import json
import math
import os
import shutil
import signal
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from rwdither.fsw import config
from rwdither.fsw.app import FlightSoftware, FlightTables, StateError
from rwdither.fsw.errors import RwditherError
from rwdither.fsw.telemetry import log as tlog
from rwdither.fsw.telemetry.checkpoints import (
    CHECKPOINTS_MAGIC,
    CheckpointError,
    checkpoints_path_for,
    read_checkpoints,
)
from rwdither.fsw.telemetry.events_log import EventLogError, events_path_for, read_events
from rwdither.fsw.telemetry.log import LogError, TelemetryLogWriter, make_meta, read_sidecar_text
from rwdither.fsw.telemetry.recorder import LogSink
from rwdither.ground import logs as glogs
from rwdither.ground.logs import read_log
from rwdither.harness import simulation as runner
from rwdither.tools import cli

posix_only = pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="FIFOs are POSIX")


class _Hang(Exception):
    pass


@pytest.fixture
def no_hang():
    """Fail (instead of hanging the suite) when the code under test blocks for 20 s."""
    def on_alarm(signum, frame):
        raise _Hang("blocked for 20 s")
    old = signal.signal(signal.SIGALRM, on_alarm)
    signal.alarm(20)
    yield
    signal.alarm(0)
    signal.signal(signal.SIGALRM, old)


# --- the sidecar reader ------------------------------------------------------------------------------

@posix_only
def test_TLM_CKP_006_a_fifo_beside_the_log_is_refused_at_once(tmp_path, no_hang):
    f = tmp_path / "run.checkpoints.jsonl"
    os.mkfifo(f)
    with pytest.raises(CheckpointError, match=r"run.checkpoints.jsonl: cannot read checkpoints: not a regular "
                                              r"file \(a FIFO\)"):
        read_checkpoints(f)
    e = tmp_path / "run.events.csv"
    os.mkfifo(e)
    with pytest.raises(EventLogError, match=r"not a regular file \(a FIFO\)"):
        read_events(e)


@posix_only
def test_TLM_CKP_006_a_link_to_a_device_or_a_directory_is_refused(tmp_path, no_hang):
    z = tmp_path / "run.checkpoints.jsonl"
    z.symlink_to("/dev/zero")
    with pytest.raises(CheckpointError, match=r"not a regular file \(a character device\)"):
        read_checkpoints(z)
    d = tmp_path / "run.events.csv"
    d.mkdir()
    with pytest.raises(EventLogError, match=r"not a regular file \(a directory\)|Is a directory"):
        read_events(d)
    r = tmp_path / "real.checkpoints.jsonl"
    r.write_text(CHECKPOINTS_MAGIC + '\n{"record": 3, "state": {"a": 1}}\n')
    ln = tmp_path / "link.checkpoints.jsonl"
    ln.symlink_to(r)                               # a link to a regular file is read
    assert read_checkpoints(ln).states == {3: {"a": 1}}


@pytest.mark.parametrize("row,pattern", [
    ('3,0.6,5,WINDOW_ENTER,0,wheel\r1', r":4: malformed CSV \(new-line character seen in unquoted field"),
    ('3,0.6,5,WINDOW_ENTER,0', r":4: expected 6 fields, got 5"),
    ("3,0.6,5,WINDOW_ENTER,x,text", r":4: invalid literal for int"),
])
def test_TLM_EVT_002_a_malformed_event_row_is_one_error_naming_its_line(tmp_path, row, pattern):
    p = tmp_path / "run.events.csv"
    p.write_text("# rwdither-events v1\ncycle,t_s,id,name,severity,text\n2,0.4,5,WINDOW_EXIT,0,ok\n" + row + "\n")
    with pytest.raises(EventLogError, match=pattern):
        read_events(p)


def test_TLM_CKP_006_a_sidecar_beyond_the_cap_is_refused(tmp_path):
    p = tmp_path / "big.events.csv"
    p.write_bytes(b"x" * 1001)
    with pytest.raises(LogError, match=r"big.events.csv: cannot read event log: 1001 bytes, more than the 1000"):
        read_sidecar_text(p, "event log", max_bytes=1000)
    assert read_sidecar_text(p, "event log", max_bytes=1001) == "x" * 1001
    assert tlog.MAX_SIDECAR_BYTES >= 1 << 24


# --- the command, with hostile files beside the log ----------------------------------------------------

def _short_log(path: Path) -> Path:
    """A 20 s sim log (100 records) with its event log and checkpoints every 25 records."""
    from rwdither.fsw.app import record_columns
    from rwdither.fsw.telemetry.checkpoints import CheckpointWriter
    from rwdither.fsw.telemetry.events_log import EventLogWriter
    cfg = config.load().with_case("offset").with_overrides({"scenario": {"duration_s": 20.0}})
    w = TelemetryLogWriter(path, make_meta(cfg, case="offset", kind="sim"), record_columns(3), overwrite=True)
    sink = LogSink(w, 3, EventLogWriter(events_path_for(path), overwrite=True),
                   checkpoint_writer=CheckpointWriter(checkpoints_path_for(path), 25, overwrite=True))
    try:
        runner.run(cfg, sinks=[[sink]])
    finally:
        sink.close()
    return path


@pytest.fixture(scope="module")
def short_log(tmp_path_factory) -> Path:
    return _short_log(tmp_path_factory.mktemp("hostile") / "offset.log.csv")


@pytest.fixture
def log_here(short_log, tmp_path) -> Path:
    p = tmp_path / short_log.name
    shutil.copy(short_log, p)
    shutil.copy(events_path_for(short_log), events_path_for(p))
    return p


def run_cli(capsys, *argv) -> tuple[int, str, str]:
    rc = cli.main(["replay", *map(str, argv)])
    out = capsys.readouterr()
    return rc, out.out, out.err


@posix_only
@pytest.mark.parametrize("kind", ["fifo", "dev_zero", "directory"])
@pytest.mark.parametrize("argv", [("--diff", "--json", "--jobs", "2"), ("--out", "o", "--json")])
def test_RPL_008_hostile_checkpoints_beside_the_log_are_a_warning(log_here, capsys, no_hang, kind, argv):
    """``replay --jobs 2`` (and ``--out``) with a FIFO, a link to /dev/zero or a directory as the
    checkpoints: at once, one piece, 0 differences, the reason in the warnings."""
    cp = checkpoints_path_for(log_here)
    if kind == "fifo":
        os.mkfifo(cp)
    elif kind == "dev_zero":
        cp.symlink_to("/dev/zero")
    else:
        cp.mkdir()
    argv = tuple(str(log_here.parent / a) if a == "o" else a for a in argv)
    rc, out, err = run_cli(capsys, log_here, *argv)
    assert rc == 0, err
    res = json.loads(out)
    if "--jobs" in argv:
        assert len(res["pieces"]) == 1 and res["differences"] == 0
        assert any("not a regular file" in w for w in res["warnings"]), res["warnings"]
    else:                                          # the input's checkpoints are not read for --out
        assert read_checkpoints(checkpoints_path_for(res["replayed_log"])).records == []


@posix_only
@pytest.mark.parametrize("kind", ["fifo", "dev_zero"])
def test_RPL_006_a_hostile_event_log_is_one_message(log_here, capsys, no_hang, kind):
    ev = events_path_for(log_here)
    ev.unlink()
    if kind == "fifo":
        os.mkfifo(ev)
    else:
        ev.symlink_to("/dev/zero")
    rc, out, err = run_cli(capsys, log_here, "--diff")
    assert rc == 2 and out == "" and err.count("\n") == 1
    assert "offset.events.csv: cannot read event log: not a regular file" in err


@pytest.mark.parametrize("argv", [("--update-reference",), ("--out", "o"), ("--diff", "--json")])
def test_RPL_006_a_meta_nested_deep_in_one_key_is_one_message(log_here, capsys, argv):
    """500 levels under ``case`` parse as JSON, but copying or rewriting the meta would run out of
    stack: the reader refuses the meta line (it was a RecursionError in --update-reference)."""
    ls = log_here.read_text().split("\n")
    meta = json.loads(ls[1][len("# meta: "):])
    meta["case"] = "@"
    ls[1] = "# meta: " + json.dumps(meta).replace('"@"', "[" * 500 + "]" * 500)
    log_here.write_text("\n".join(ls))
    argv = tuple(str(log_here.parent / a) if a == "o" else a for a in argv)
    rc, out, err = run_cli(capsys, log_here, *argv)
    assert rc == 2 and out == "" and err.count("\n") == 1, err[-300:]
    assert ":2: meta line nested deeper than 64 levels (under key 'case')" in err


@pytest.mark.parametrize("argv", [("--update-reference",), ("--out", "o")])
def test_RPL_006_a_non_finite_number_in_the_meta_is_one_message(log_here, capsys, argv):
    """NaN as an unknown key of the hand-over state: a log the writer cannot have written (it
    refuses non-finite numbers), so neither can the replay that copies the meta (it was a
    ValueError from the writer in --out and --update-reference)."""
    ls = log_here.read_text().split("\n")
    meta = json.loads(ls[1][len("# meta: "):])
    meta["initial_state"] = dict(_fresh().snapshot(), extra=float("nan"))
    ls[1] = "# meta: " + json.dumps(meta)
    log_here.write_text("\n".join(ls))
    argv = tuple(str(log_here.parent / a) if a == "o" else a for a in argv)
    rc, out, err = run_cli(capsys, log_here, *argv)
    assert rc == 2 and out == "" and err.count("\n") == 1, err[-300:]
    assert ":2: meta line holds a non-finite number (nan) at initial_state.extra" in err


@pytest.mark.skipif(sys.platform != "linux", reason="pieces run in forked processes on Linux only")
def test_RPL_008_checkpoints_that_do_not_restore_cost_a_rerun_never_a_traceback(log_here, short_log, capsys):
    """Malformed checkpoint states (Infinity, a list for event_counts, a nesting too deep to
    compare) each fail their piece, which is replayed here: 0 differences."""
    good = read_checkpoints(checkpoints_path_for(short_log)).states
    cp = checkpoints_path_for(log_here)
    deep: object = 1
    for _ in range(600):
        deep = {"a": deep}
    bad = {25: dict(good[25], cycle=float("inf")), 50: dict(good[50], event_counts=[1, 2]),
           75: dict(good[75], comp=deep)}
    lines = [CHECKPOINTS_MAGIC] + [json.dumps({"record": r, "state": s}) for r, s in bad.items()]
    cp.write_text("\n".join(lines) + "\n")
    rc, out, err = run_cli(capsys, log_here, "--diff", "--json", "--jobs", "4")
    assert rc == 0, err
    res = json.loads(out)
    assert res["differences"] == 0 and res["event_differences"] == 0
    assert res["pieces"][-1]["rerun"] and len(res["pieces"]) == 2
    assert "does not restore" in res["pieces"][-1]["why"] or "did not end" in res["pieces"][-1]["why"]


# --- restore: a malformed state is one error naming the key --------------------------------------------

def _fresh(n: int = 3) -> FlightSoftware:
    return FlightSoftware(FlightTables.from_config(config.load()), n)


@pytest.fixture(scope="module")
def flown_state(tmp_path_factory) -> dict:
    """The state of a flight code 150 cycles into a sim run (events, window, dither all used),
    as a checkpoint holds it (through JSON)."""
    from rwdither.fsw.app import record_columns
    from rwdither.ground.replay import CheckpointSink
    from rwdither.harness.replay import replay_log
    cfg = config.load().with_case("offset_dither_fsw").with_overrides(
        {"scenario": {"duration_s": 40.0, "t0_s": 700.0, "wheel_speed_rpm": [200.0, 1.5, 0.0]}})
    p = tmp_path_factory.mktemp("state") / "x.log.csv"
    with TelemetryLogWriter(p, make_meta(cfg, case="offset_dither_fsw", kind="sim"), record_columns(3)) as w:
        runner.run(cfg, record_sink=[w.write])
    sink = CheckpointSink(150)
    replay_log(read_log(p), cfg, sinks=(sink,))
    state = json.loads(json.dumps(sink.points[0][2]))
    assert state["event_counts"] and state["cycle"] == 150
    return state


def test_RPL_006_restore_round_trips_a_flown_state(flown_state):
    f = _fresh()
    f.restore(copy.deepcopy(flown_state))
    assert f.snapshot() == flown_state


@pytest.mark.parametrize("key,value,pattern", [
    ("cycle", float("inf"), r"'cycle': inf is not an integer in 0..9223372036854775807"),
    ("cycle", 1e300, r"'cycle': 1e\+300 is not an integer"),
    ("cycle", 3.0, r"'cycle': 3.0 is not an integer"),
    ("cycle", True, r"'cycle': True is not an integer"),
    ("cycle", -1, r"'cycle': -1 is not an integer in 0.."),
    ("cycle", 2 ** 63, r"'cycle': 9223372036854775808 is not an integer"),
    ("tach_rejects", "5", r"'tach_rejects': '5' is not an integer"),
    ("clamps", None, r"'clamps': None is not an integer"),
    ("events_total", -5, r"'events_total': -5"),
    ("mode", 99, r"'mode': 99 is not a Mode"),
    ("mode", "CONTROL", r"'mode': 'CONTROL' is not a Mode"),
    ("last_att_seq", "abc", r"'last_att_seq': 'abc' is not an integer in 0..9223372036854775807 or null"),
    ("last_att_seq", -3, r"'last_att_seq': -3"),
    ("att_integral_rad_s", [0.0, float("nan"), 0.0], r"'att_integral_rad_s\[1\]': nan is not a finite number"),
    ("att_integral_rad_s", [0.0, 0.0], r"'att_integral_rad_s': the state has 2 component\(s\), this flight code 3"),
    ("att_integral_rad_s", 0.0, r"'att_integral_rad_s': not a list"),
    ("att_integral_rad_s", [0.0, True, 0.0], r"'att_integral_rad_s\[1\]': True is not a finite number"),
    ("comp", [[0, 0, False, 0.0, 0.0, 0.0, 0.0]] * 2, r"'comp': the state has 2 wheel\(s\), this flight code 3"),
    ("comp", [[0, 0, False, 0.0, 0.0, 0.0]] * 3, r"'comp\[0\]': not a list of 7 values"),
    ("comp", [[2, 0, False, 0.0, 0.0, 0.0, 0.0]] * 3, r"'comp\[0\].last_tach_sign': 2 is not an integer in -1..1"),
    ("comp", [[0, 0, "yes", 0.0, 0.0, 0.0, 0.0]] * 3, r"'comp\[0\].in_window': 'yes' is not true/false"),
    ("comp", [[0, 0, False, 0.0, 0.0, float("-inf"), 0.0]] * 3, r"'comp\[0\].edge_t_s': -inf is not a finite"),
    ("comp", [[0, 0, False, "0.5", 0.0, 0.0, 0.0]] * 3, r"'comp\[0\].dither_t0_s': '0.5' is not a finite"),
    ("val_last_seq", [None, 1e300, None], r"'val_last_seq\[1\]': 1e\+300 is not an integer"),
    ("val_last_seq", {"0": 1}, r"'val_last_seq': not a list"),
    ("last_verdict", [0, 99, 0], r"'last_verdict\[1\]': 99 is not a Verdict"),
    ("event_counts", [1, 2], r"'event_counts': not an object of event id -> count"),
    ("event_counts", {"x": 1}, r"'event_counts': key 'x' is not an event id"),
    ("event_counts", {"-4": 1}, r"'event_counts': key '-4' is not an event id"),
    ("event_counts", {"\u0665": 1}, r"'event_counts': key '\u0665' is not an event id"),
    ("event_counts", {"5": 1e300}, r"'event_counts\[5\]': 1e\+300 is not an integer"),
    ("last_t_s", "soon", r"'last_t_s': 'soon' is not a finite number"),
    ("last_t_s", float("nan"), r"'last_t_s': nan is not a finite number"),
])
def test_RPL_006_restore_refuses_a_malformed_field_naming_its_key(flown_state, key, value, pattern):
    state = copy.deepcopy(flown_state)
    state[key] = value
    f = _fresh()
    before = f.snapshot()
    with pytest.raises(StateError, match=r"^flight-software state does not restore: " + pattern) as e:
        f.restore(state)
    assert isinstance(e.value, RwditherError) and isinstance(e.value, ValueError)
    assert "\n" not in str(e.value) and len(str(e.value)) < 300
    assert f.snapshot() == before                  # nothing taken over


@pytest.mark.parametrize("key", ["mode", "cycle", "tach_rejects", "clamps", "last_att_seq", "att_integral_rad_s",
                                 "comp", "val_last_seq", "last_verdict", "event_counts", "events_total"])
def test_RPL_006_restore_refuses_a_missing_key_naming_it(flown_state, key):
    state = copy.deepcopy(flown_state)
    del state[key]
    with pytest.raises(StateError, match=rf"missing key '{key}'"):
        _fresh().restore(state)


def test_RPL_006_restore_takes_an_older_state_without_last_t_s(flown_state):
    state = copy.deepcopy(flown_state)
    del state["last_t_s"]
    f = _fresh()
    f.restore(state)
    assert f.last_t_s == 0.0 and f.cycle == flown_state["cycle"]


_json = st.recursive(st.none() | st.booleans() | st.integers(-2 ** 70, 2 ** 70)
                     | st.floats(allow_nan=True, allow_infinity=True) | st.text(max_size=5),
                     lambda kids: st.lists(kids, max_size=4) | st.dictionaries(st.text(max_size=4), kids, max_size=4),
                     max_leaves=12)


@settings(max_examples=300, deadline=None)
@given(data=st.data())
def test_RPL_006_restore_takes_any_state_or_refuses_it_in_one_line(flown_state, data):
    """Any JSON value in any field (or as the whole state): restored (and then every field as a
    snapshot gives it: finite, in range) or one ``StateError``; nothing else escapes."""
    state = copy.deepcopy(flown_state)
    how = data.draw(st.sampled_from(["field", "item", "whole"]))
    if how == "whole":
        state = data.draw(_json)
    else:
        key = data.draw(st.sampled_from(sorted(flown_state)))
        if how == "item" and isinstance(state[key], list) and state[key]:
            i = data.draw(st.integers(0, len(state[key]) - 1))
            item = state[key][i]
            if isinstance(item, list) and item and data.draw(st.booleans()):
                item[data.draw(st.integers(0, len(item) - 1))] = data.draw(_json)
            else:
                state[key][i] = data.draw(_json)
        else:
            state[key] = data.draw(_json)
    f = _fresh()
    try:
        f.restore(state)
    except StateError as e:
        assert str(e).startswith("flight-software state does not restore: ") and "\n" not in str(e)
        return
    snap = f.snapshot()
    json.dumps(snap, allow_nan=False)              # every float finite
    assert 0 <= snap["cycle"] < 2 ** 63 and 0 <= snap["events_total"] < 2 ** 63
    assert all(type(v) is int and 0 <= v < 2 ** 63 for v in snap["event_counts"].values())
    assert all(len(c) == 7 and c[0] in (-1, 0, 1) and c[1] in (-1, 0, 1) and type(c[2]) is bool
               for c in snap["comp"])


# --- the reader: any meta line, any integer-column value -------------------------------------------------

_meta_value = st.one_of(_json, st.just("[" * 3000 + "]" * 3000), st.lists(st.lists(st.text(max_size=3))))


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(tc=_meta_value, cfg=_meta_value, extra=st.dictionaries(st.text(max_size=4), _meta_value, max_size=3),
       counts=st.lists(st.one_of(st.integers(-2 ** 66, 2 ** 66).map(str), st.floats(allow_nan=False).map(repr),
                                 st.sampled_from(["1e300", "-1e300", "4095", "4096", "-1", "3.0", "1.5e3"])),
                       min_size=1, max_size=4),
       bulk=st.booleans())
def test_TLM_LOG_003_the_reader_takes_any_meta_and_any_integer_value(tmp_path, monkeypatch, tc, cfg, extra,
                                                                     counts, bulk):
    monkeypatch.setattr(glogs, "_BULK", bulk)
    p = tmp_path / "h.log.csv"
    cols = ["t_s", "cycle", "tach_counts_0", "x"]
    meta = {**extra, "text_columns": tc, "config": cfg}
    body = "".join(f"{0.1 * k!r},{k},{c},1.5\n" for k, c in enumerate(counts))
    p.write_text("# rwdither-log v1\n# meta: " + json.dumps(meta) + "\n" + ",".join(cols) + "\n" + body)
    try:
        d = read_log(p)
    except LogError as e:
        msg = str(e)
        assert msg.startswith(f"{p}:") and "\n" not in msg
        return
    assert d.n_records == len(counts)
    a = d["tach_counts_0"]
    if "tach_counts_0" not in d.meta.get("text_columns", []):
        assert a.dtype == np.int64
        for c, v in zip(counts, a.tolist(), strict=True):
            assert float(c) == v or int(float(c)) == v or int(c) == v
            assert math.isfinite(float(c))
