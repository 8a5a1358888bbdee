"""A replay in pieces from the log's flight-state checkpoints (REQ TLM-CKP-001, RPL-008).

The reference log is a 60 s run of the offset+dither (flight-software dither) case with the roll
wheel crossing zero, written through a ``LogSink`` with its event log and a checkpoint every 40
records (7 checkpoints in 300 records), as ``rwdither sim`` writes one every 3000.

What is checked: every checkpoint is the state a replay from the start holds there; a replay in
pieces gives the replay from the start bit for bit (outputs, events, counters) however the log is
cut; a checkpoint that is stale, corrupt or unusable, a piece's process that fails or does not
answer, each costs a rerun of the rest here and never a wrong result; the checkpoint reader takes
any bytes without raising anything but ``CheckpointError``.
"""
from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from rwdither.fsw import config
from rwdither.fsw.app import output_columns, record_columns
from rwdither.fsw.telemetry.checkpoints import (
    CHECKPOINTS_MAGIC,
    CheckpointError,
    CheckpointWriter,
    checkpoints_path_for,
    read_checkpoints,
)
from rwdither.fsw.telemetry.events_log import EventLogWriter, event_rows, events_path_for, read_events
from rwdither.fsw.telemetry.log import TelemetryLogWriter, make_meta
from rwdither.fsw.telemetry.recorder import LogSink, output_row, record_row
from rwdither.ground.logs import read_log
from rwdither.ground.replay import piece_bounds
from rwdither.harness import simulation as runner
from rwdither.harness.replay import replay_log, replay_outputs
from rwdither.tools import cli

CASE = "offset_dither_fsw"
EVERY = 40
fork_only = pytest.mark.skipif(sys.platform != "linux", reason="pieces run in forked processes on Linux only")


def case_config():
    return config.load().with_case(CASE).with_overrides(
        {"scenario": {"duration_s": 60.0, "t0_s": 700.0, "wheel_speed_rpm": [200.0, 1.5, 0.0]}})


def write_log(path: Path, every: int = EVERY) -> Path:
    cfg = case_config()
    w = TelemetryLogWriter(path, make_meta(cfg, case=CASE, kind="sim"), record_columns(3), overwrite=True)
    sink = LogSink(w, 3, EventLogWriter(events_path_for(path), overwrite=True),
                   checkpoint_writer=CheckpointWriter(checkpoints_path_for(path), every, overwrite=True))
    try:
        res = runner.run(cfg, sinks=[[sink]])[0]
    finally:
        sink.close()
    assert res.metrics["crossed"]
    return path


@pytest.fixture(scope="module")
def ck_log(tmp_path_factory) -> Path:
    return write_log(tmp_path_factory.mktemp("pieces") / f"{CASE}.log.csv")


@pytest.fixture(scope="module")
def sequential(ck_log):
    """The replay from the start, in one piece: outputs as an array, events, counters."""
    ld = read_log(ck_log)
    run = replay_log(ld, case_config())
    cols = run.columns(output_columns(3))
    arr = np.column_stack([np.asarray(cols[c], dtype=np.float64) for c in output_columns(3)])
    return ld, arr, list(run.cycle_events), dict(run.counters)


def bits(a: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=np.float64).view(np.uint64)


def assert_same(run, sequential) -> None:
    _, arr, events, counters = sequential
    assert run.outputs.shape == arr.shape
    assert np.array_equal(bits(run.outputs), bits(arr)), "outputs differ from the replay in one piece"
    assert run.cycle_events == events
    assert run.counters == counters


# --- the checkpoints themselves ------------------------------------------------------------------

def test_CKP_001_the_log_sink_writes_the_state_before_every_EVERYth_record(ck_log):
    ck = read_checkpoints(checkpoints_path_for(ck_log))
    assert ck.warnings == []
    assert ck.records == list(range(EVERY, 300, EVERY)) + ([300] if 300 % EVERY == 0 else [])
    ld = read_log(ck_log)
    for r, state in ck.states.items():
        assert state["cycle"] == int(ld.data["cycle"][r - 1]) + 1           # before record r's cycle
        assert state["events_total"] == int(ld.data["events"][r - 1])


def test_CKP_002_each_checkpoint_is_the_state_a_replay_from_the_start_holds_there(ck_log, tmp_path):
    """A replay with a CheckpointSink writes the same file, byte for byte, as the sim did."""
    from rwdither.ground.replay import CheckpointSink
    sink = CheckpointSink(EVERY)
    replay_log(read_log(ck_log), case_config(), sinks=(sink,))
    p = sink.write(tmp_path / "again.checkpoints.jsonl")
    assert p.read_bytes() == checkpoints_path_for(ck_log).read_bytes()


def test_CKP_003_output_row_is_the_record_row_on_the_output_columns(ck_log):
    """The replay's flat outputs (``output_row``) are the values ``record_row`` logs in those columns."""
    from rwdither.fsw.telemetry.recorder import CycleSink
    ld = read_log(ck_log)
    run = replay_log(ld, case_config())
    sink: CycleSink = run.sink
    idx = [record_columns(3).index(c) for c in output_columns(3)]
    for rec in sink.cycles[::7]:
        row = record_row(rec.inputs, rec.outputs, 3, rec.slips, rec.lag_s)
        assert output_row(rec.outputs) == tuple(row[k] for k in idx)


# --- pieces give the replay from the start ---------------------------------------------------------

@fork_only
@pytest.mark.parametrize("jobs", [2, 3, 8])
def test_RPL_008_pieces_give_the_replay_from_the_start_bit_for_bit(ck_log, sequential, jobs):
    ld = sequential[0]
    cps = read_checkpoints(checkpoints_path_for(ck_log)).states
    run = replay_outputs(ld, case_config(), checkpoints=cps, jobs=jobs)
    assert len(run.pieces) == min(jobs, len(cps) + 1)
    assert all(pc.verified and not pc.rerun for pc in run.pieces)
    assert [pc.where for pc in run.pieces] == ["here"] + ["child"] * (len(run.pieces) - 1)
    assert_same(run, sequential)


def test_RPL_008_without_checkpoints_or_with_one_job_it_is_one_piece(ck_log, sequential):
    ld = sequential[0]
    cps = read_checkpoints(checkpoints_path_for(ck_log)).states
    for kw in ({"checkpoints": {}, "jobs": 4}, {"checkpoints": cps, "jobs": 1}):
        run = replay_outputs(ld, case_config(), **kw)
        assert [(pc.first, pc.end) for pc in run.pieces] == [(0, 300)]
        assert_same(run, sequential)


@fork_only
@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(cuts=st.lists(st.integers(1, 299), min_size=1, max_size=4, unique=True))
def test_RPL_008_any_cut_of_the_log_replays_the_same(sequential, tmp_path_factory, cuts):
    """States taken anywhere (not only every EVERY records) start pieces that join up exactly:
    the snapshot holds all the state the flight code carries."""
    from rwdither.ground.replay import CheckpointSink
    ld = sequential[0]
    d = tmp_path_factory.mktemp("cuts")
    sink = CheckpointSink(1)
    replay_log(ld, case_config(), sinks=(sink,))
    every = read_checkpoints(sink.write(d / "all.checkpoints.jsonl")).states
    cps = {r: every[r] for r in cuts}
    run = replay_outputs(ld, case_config(), checkpoints=cps, jobs=len(cuts) + 1)
    assert [pc.first for pc in run.pieces] == piece_bounds(300, cuts, len(cuts) + 1)
    assert len(run.pieces) >= 2
    assert all(pc.verified for pc in run.pieces)
    assert_same(run, sequential)


def test_RPL_008_piece_bounds_split_evenly_at_checkpoints():
    assert piece_bounds(1000, [], 4) == [0]
    assert piece_bounds(1000, [100, 200, 300, 400, 500, 600, 700, 800, 900], 2) == [0, 500]
    assert piece_bounds(1000, [100, 200, 300, 400, 500, 600, 700, 800, 900], 4) == [0, 200, 500, 700]
    assert piece_bounds(1000, [990, 0, 1000, -5], 3) == [0, 990]     # outside or at the ends: unused
    assert piece_bounds(10, [5], 1) == [0]


# --- a checkpoint is never trusted -------------------------------------------------------------------

@fork_only
def test_RPL_008_a_stale_checkpoint_is_caught_and_the_rest_replayed_from_the_verified_state(ck_log, sequential):
    ld = sequential[0]
    cps = read_checkpoints(checkpoints_path_for(ck_log)).states
    r = piece_bounds(300, cps, 2)[1]
    bad = json.loads(json.dumps(cps))                      # a deep copy, keys as strings
    bad = {int(k): v for k, v in bad.items()}
    bad[r]["comp"][1][4] = bad[r]["comp"][1][4] + 1e-9     # one float off in wheel 1's state
    run = replay_outputs(ld, case_config(), checkpoints=bad, jobs=2)
    assert [(pc.first, pc.end, pc.verified, pc.rerun, pc.where) for pc in run.pieces] == \
        [(0, r, True, False, "here"), (r, 300, False, True, "here")]
    assert "did not end in the checkpointed state" in run.pieces[1].why
    assert_same(run, sequential)


@fork_only
def test_RPL_008_a_checkpoint_that_does_not_restore_fails_its_piece_not_the_replay(ck_log, sequential):
    ld = sequential[0]
    cps = read_checkpoints(checkpoints_path_for(ck_log)).states
    firsts = piece_bounds(300, cps, 3)
    bad = dict(cps)
    bad[firsts[2]] = {"mode": "not a mode"}                # restore raises in the child
    run = replay_outputs(ld, case_config(), checkpoints=bad, jobs=3)
    assert [pc.rerun for pc in run.pieces] == [False, False, True]
    assert run.pieces[1].verified and not run.pieces[2].verified
    assert_same(run, sequential)


@fork_only
def test_RPL_008_a_piece_that_does_not_answer_in_time_is_replayed_here(ck_log, sequential):
    ld = sequential[0]
    cps = read_checkpoints(checkpoints_path_for(ck_log)).states
    run = replay_outputs(ld, case_config(), checkpoints=cps, jobs=2, piece_timeout_s=0.0)
    assert run.pieces[-1].rerun and run.pieces[-1].why == "timed out"
    assert_same(run, sequential)


# --- the command ------------------------------------------------------------------------------------

def run_cli(capsys, *argv) -> tuple[int, str, str]:
    rc = cli.main(["replay", *map(str, argv)])
    out = capsys.readouterr()
    return rc, out.out, out.err


@fork_only
def test_RPL_008_replay_diff_runs_in_pieces_and_finds_nothing(ck_log, capsys):
    rc, out, err = run_cli(capsys, ck_log, "--diff", "--json", "--jobs", "2")
    res = json.loads(out)
    assert rc == 0, err
    assert (res["differences"], res["event_differences"], res["cycles"]) == (0, 0, 300)
    assert len(res["pieces"]) == 2 and all(pc["verified"] for pc in res["pieces"])
    rc, out, _ = run_cli(capsys, ck_log, "--diff", "--jobs", "3")
    assert rc == 0
    assert "in 3 pieces from the log's checkpoints, 2 of them in another process" in out


@fork_only
def test_RPL_008_a_regression_is_found_in_every_piece(ck_log, tmp_path, capsys):
    """An edited output in the last piece is found: the pieces' outputs are compared, not trusted."""
    p = tmp_path / ck_log.name
    shutil.copy(ck_log, p)
    shutil.copy(checkpoints_path_for(ck_log), checkpoints_path_for(p))
    shutil.copy(events_path_for(ck_log), events_path_for(p))
    lines = p.read_text().split("\n")
    cols = lines[2].split(",")
    k = cols.index("cmd_torque_nm_1")
    row = lines[3 + 290].split(",")
    row[k] = repr(float(row[k]) + 1e-6)
    lines[3 + 290] = ",".join(row)
    p.write_text("\n".join(lines))
    rc, out, _ = run_cli(capsys, p, "--diff", "--json", "--jobs", "2")
    res = json.loads(out)
    assert rc == 1
    assert res["per_field"] == {"cmd_torque_nm_1": 1} and res["first"][0]["record"] == 290
    assert res["first"][0]["replayed"] == float(ck_log.read_text().split("\n")[3 + 290].split(",")[k])


def test_RPL_008_jobs_must_be_positive(ck_log, capsys):
    rc, _, err = run_cli(capsys, ck_log, "--diff", "--jobs", "0")
    assert rc == 2 and "--jobs" in err


def test_RPL_008_an_unreadable_checkpoint_file_is_a_warning_and_one_piece(ck_log, tmp_path, capsys):
    p = tmp_path / ck_log.name
    shutil.copy(ck_log, p)
    shutil.copy(events_path_for(ck_log), events_path_for(p))
    checkpoints_path_for(p).write_bytes(b"\xff\xfe not a checkpoint file")
    rc, out, _ = run_cli(capsys, p, "--diff", "--json", "--jobs", "2")
    res = json.loads(out)
    assert rc == 0 and res["differences"] == 0 and len(res["pieces"]) == 1
    assert any("not UTF-8" in w for w in res["warnings"])
    rc, out, err = run_cli(capsys, p, "--diff", "--jobs", "2")       # without --json: said on stderr
    assert rc == 0 and "0 differences" in out
    assert "warning:" in err and "not UTF-8" in err and "replayed in one piece" in err


def every_records(monkeypatch, every: int = EVERY) -> None:
    """The normal checkpoint interval, as ``rwdither replay`` writes one beside a log it writes."""
    from rwdither.fsw.telemetry import checkpoints
    monkeypatch.setattr(checkpoints, "CHECKPOINT_EVERY_CYCLES", every)


def test_RPL_008_update_reference_rewrites_the_checkpoints_with_the_log(ck_log, tmp_path, capsys, monkeypatch):
    every_records(monkeypatch)
    p = tmp_path / ck_log.name
    shutil.copy(ck_log, p)
    cp = checkpoints_path_for(p)
    cp.write_text(CHECKPOINTS_MAGIC + "\n" + '{"record": 40, "state": {"mode": 9}}\n')     # stale
    rc, _, err = run_cli(capsys, p, "--update-reference")
    assert rc == 0, err
    assert cp.read_bytes() == checkpoints_path_for(ck_log).read_bytes()
    assert not cp.with_name(cp.name + ".tmp").exists()


def test_RPL_008_events_of_the_pieces_are_the_logged_events(ck_log, sequential):
    ld = sequential[0]
    cps = read_checkpoints(checkpoints_path_for(ck_log)).states
    run = replay_outputs(ld, case_config(), checkpoints=cps, jobs=3)
    assert event_rows(run.cycle_events) == read_events(events_path_for(ck_log))


# --- the reader takes anything ---------------------------------------------------------------------

_line = st.one_of(
    st.text(max_size=60),
    st.builds(lambda r, s: json.dumps({"record": r, "state": s}),
              st.one_of(st.integers(-3, 10**6), st.floats(), st.text(max_size=3), st.none()),
              st.one_of(st.dictionaries(st.text(max_size=4), st.integers(), max_size=3), st.lists(st.integers()),
                        st.none())),
    st.just('{"record": 5, "state": {"mode": 1}}'),
    st.just("[" * 5000),
)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(lines=st.lists(_line, max_size=8), magic=st.booleans(), torn=st.booleans(), junk=st.binary(max_size=40))
def test_CKP_004_the_reader_takes_any_file(tmp_path, lines, magic, torn, junk):
    p = tmp_path / "x.checkpoints.jsonl"
    text = "\n".join(([CHECKPOINTS_MAGIC] if magic else []) + [x.replace("\n", " ") for x in lines])
    raw = text.encode() + (b"" if torn else b"\n") + (junk if not magic else b"")
    p.write_bytes(raw)
    try:
        ck = read_checkpoints(p)
    except CheckpointError as e:
        assert str(p) in str(e)
        return
    for r, s in ck.states.items():
        assert type(r) is int and r >= 1 and isinstance(s, dict) and s
    assert len(ck.states) + len(ck.warnings) <= len(lines) + 1


def test_CKP_004_a_checkpointed_record_given_twice_is_used_neither_time(tmp_path):
    p = tmp_path / "x.checkpoints.jsonl"
    p.write_text(CHECKPOINTS_MAGIC + "\n" + '{"record": 5, "state": {"a": 1}}\n' * 3
                 + '{"record": 6, "state": {"a": 2}}\n{"record": 7')
    ck = read_checkpoints(p)
    assert ck.states == {6: {"a": 2}}
    assert any("twice" in w for w in ck.warnings) and any("torn" in w for w in ck.warnings)


# --- logs written from a replay replay too ----------------------------------------------------------

def cut_log(src: Path, dst: Path, first: int) -> Path:
    """Records ``first ..`` of ``src`` with the checkpointed state there as the meta's
    ``initial_state`` (what a warm-started phase logs), and the later checkpoints beside it."""
    states = read_checkpoints(checkpoints_path_for(src)).states
    state = states[first]
    w = CheckpointWriter(checkpoints_path_for(dst), EVERY, overwrite=True)
    for r in sorted(states):
        if r > first:
            w.write(r - first, 0.0, states[r])
    w.close()
    lines = src.read_text().split("\n")
    meta = json.loads(lines[1][len("# meta: "):])
    meta["initial_state"] = state
    lines[1] = "# meta: " + json.dumps(meta, separators=(",", ":"))
    dst.write_text("\n".join(lines[:3] + lines[3 + first:]))
    return dst


def test_RPL_008_out_writes_a_log_that_replays_with_its_events_and_checkpoints(ck_log, tmp_path, capsys,
                                                                                monkeypatch):
    """``--out`` of a warm-started log: the replayed log keeps the hand-over state and has its
    event log and checkpoints beside it, so it replays (in pieces) with 0 differences."""
    every_records(monkeypatch)
    src = cut_log(ck_log, tmp_path / "warm.log.csv", 2 * EVERY)
    rc, out, err = run_cli(capsys, src, "--diff", "--json", "--jobs", "2")
    res = json.loads(out)
    assert rc == 0 and res["differences"] == 0, err
    assert all(pc["verified"] and not pc["rerun"] for pc in res["pieces"])
    rc, out, err = run_cli(capsys, src, "--out", tmp_path / "o", "--json")
    assert rc == 0, err
    rp = Path(json.loads(out)["replayed_log"])
    assert read_log(rp).meta["initial_state"] == read_log(src).meta["initial_state"]
    ck = read_checkpoints(checkpoints_path_for(rp))
    assert ck.records == list(range(EVERY, 300 - 2 * EVERY, EVERY)) and not ck.warnings
    assert events_path_for(rp).exists()
    rc, out, err = run_cli(capsys, rp, "--diff", "--json", "--jobs", "3")
    res = json.loads(out)
    assert rc == 0, err
    assert (res["differences"], res["event_differences"], res["cycles"]) == (0, 0, 300 - 2 * EVERY)
    if sys.platform == "linux":
        assert len(res["pieces"]) == 3 and all(pc["verified"] and not pc["rerun"] for pc in res["pieces"])


@pytest.mark.parametrize("every", [EVERY, 3000])
def test_RPL_008_out_and_update_reference_keep_the_normal_checkpoint_interval(ck_log, tmp_path, capsys,
                                                                              monkeypatch, every):
    """A checkpoint at record 1 beside the input is no interval: what ``--out`` and
    ``--update-reference`` write beside their log is one checkpoint every CHECKPOINT_EVERY_CYCLES."""
    from rwdither.ground.replay import CheckpointSink
    every_records(monkeypatch, every)
    p = tmp_path / ck_log.name
    shutil.copy(ck_log, p)
    sink = CheckpointSink(1)
    replay_log(read_log(ck_log), case_config(), sinks=(sink,))
    sink.points = [pt for pt in sink.points if pt[0] in (1, 2, 50)]     # correct states, odd records
    sink.write(checkpoints_path_for(p))
    rc, out, err = run_cli(capsys, p, "--out", tmp_path / "o", "--json")
    assert rc == 0, err
    want = list(range(every, 300 + 1, every))
    rp = Path(json.loads(out)["replayed_log"])
    assert read_checkpoints(checkpoints_path_for(rp)).records == want
    assert run_cli(capsys, p, "--update-reference")[0] == 0
    assert read_checkpoints(checkpoints_path_for(p)).records == want


def test_RPL_008_update_reference_rewrites_stale_events_and_keeps_current_ones(ck_log, tmp_path, capsys):
    p = tmp_path / ck_log.name
    shutil.copy(ck_log, p)
    ev = events_path_for(p)
    shutil.copy(events_path_for(ck_log), ev)
    before = ev.read_bytes()
    assert run_cli(capsys, p, "--update-reference")[0] == 0
    assert ev.read_bytes() == before                          # nothing changed: left as logged
    ev.write_text(before.decode() + '299,759.8,5,WINDOW_ENTER,0,"not from this flight code"\n')
    assert run_cli(capsys, p, "--diff")[0] == 1
    assert run_cli(capsys, p, "--update-reference")[0] == 0
    assert ev.read_bytes() == before
    assert run_cli(capsys, p, "--diff")[0] == 0


def test_CKP_005_a_checkpoint_the_disk_refuses_is_counted_not_raised(tmp_path, caplog):
    """A lost checkpoint costs a replay time, never the loop: the write error is counted and logged."""
    import os

    def state():                             # CycleRecord.state: the flight state's snapshot
        return {"cycle": 1}

    w = CheckpointWriter(tmp_path / "x.checkpoints.jsonl", every=2)
    w.on_record(state, 0.2)
    w.on_record(state, 0.4)
    assert (w.count, w.errors) == (1, 0)
    os.close(w._fd)                          # the file system goes away under the writer
    w.on_record(state, 0.6)
    w.on_record(state, 0.8)                  # record 4: not written
    assert (w.count, w.errors) == (1, 1)
    w.close()                                # fsync and close fail too: counted
    assert w.errors == 3
    assert "record 4 not written" in caplog.text
    assert read_checkpoints(w.path).records == [2]
