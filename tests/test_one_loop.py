"""The one loop behind every backend (REQ LOOP-001): every bench phase replays bit for bit, events included."""
import json

import pytest
from rwdither.fsw import config
from rwdither.fsw.app import FlightSoftware, FlightTables
from rwdither.fsw.interfaces import CycleInputs, TachSample
from rwdither.fsw.telemetry.events_log import EventLogWriter, events_path_for, read_events
from rwdither.tools.cli import main


def test_LOOP_001_every_zero_crossing_phase_replays_with_zero_differences(tmp_path, capsys):
    """A HIL zero-crossing (warm-started from the simulation) and its spin-up: each phase's log and
    event log replay with 0 differences."""
    out = tmp_path / "z"
    rc = main(["bench", "--emulated", "can", "--experiment", "zero-crossing", "--case", "uncompensated",
               "--duration", "30", "--start", "720", "--out", str(out), "--json"])
    res = json.loads(capsys.readouterr().out)
    assert rc == 0 and res["faults"] == 0
    phases = res["phases"]
    assert [p["phase"] for p in phases] == ["spin-up", "hil uncompensated"]
    for p in phases:
        ev = events_path_for(p["log"])
        assert str(ev) in res["event_logs"]
        assert ev.exists()
        assert main(["replay", p["log"], "--diff", "--json"]) == 0, p
        r = json.loads(capsys.readouterr().out)
        assert r["differences"] == 0 and r["cycles"] > 0
        assert r["event_differences"] == 0 and r["events_logged"] == len(read_events(ev))


def test_LOOP_002_replay_without_the_hand_over_state_differs(tmp_path, capsys):
    """The hand-over state is what makes the HIL phase replay: without it the replay starts from
    reset and differs (a regression found, exit 1)."""
    from rwdither.fsw.telemetry.channels import output_columns
    from rwdither.ground.diff import diff_records
    from rwdither.ground.logs import read_log
    from rwdither.harness.replay import replay_log
    out = tmp_path / "z"
    assert main(["bench", "--emulated", "can", "--experiment", "zero-crossing", "--case", "offset_dither",
                 "--duration", "20", "--start", "720", "--out", str(out), "--json"]) == 0
    phases = json.loads(capsys.readouterr().out)["phases"]
    ld = read_log(phases[1]["log"])
    assert "initial_state" in ld.meta and ld.meta["initial_state"]["cycle"] == 3600
    cfg = config.from_mapping(ld.meta["config"])
    warm = replay_log(ld, cfg)
    cold = replay_log(ld, cfg, initial_state=FlightSoftware(FlightTables.from_config(cfg), 3).snapshot())
    assert diff_records(ld, warm.records, output_columns(3)).differences == 0
    assert diff_records(ld, cold.records, output_columns(3)).differences > 0


def test_LOOP_003_snapshot_restore_round_trips_the_state_exactly():
    cfg = config.load()
    fmt = cfg.tach_format()
    a = FlightSoftware(FlightTables.from_config(cfg, attitude=False), 2)
    for k in range(30):
        t = 0.2 * k
        tachs = [TachSample(t, *fmt.encode(0.3 - 0.02 * k), k), None if k % 7 == 3 else TachSample(t, 1, 1, k)]
        a.step(CycleInputs(t, tachs, None, None, [0.001, -0.002]))
    snap = json.loads(json.dumps(a.snapshot()))        # through JSON, as in a log's meta
    b = FlightSoftware(FlightTables.from_config(cfg, attitude=False), 2)
    b.restore(snap)
    assert b.snapshot() == a.snapshot()
    for k in range(30, 60):
        t = 0.2 * k
        inp = CycleInputs(t, [TachSample(t, *fmt.encode(0.3 - 0.02 * k), k), TachSample(t, 0, 0, k)], None, None,
                          [0.001, -0.002])
        assert a.step(inp) == b.step(inp)
    with pytest.raises(ValueError, match="wheel"):
        FlightSoftware(FlightTables.from_config(cfg, attitude=False), 3).restore(snap)


def test_LOOP_004_event_log_round_trips(tmp_path):
    p = tmp_path / "x.events.csv"
    w = EventLogWriter(p)
    w.write_events(3, [(0.6000000000000001, 5, "WINDOW_ENTER", 0, "wheel 1: entered, sign -1"),
                       (0.6000000000000001, 4, "MODE_CHANGE", 1, 'mode "A"\nnext')])
    w.close()
    rows = read_events(p)
    assert rows == [(3, 0.6000000000000001, 5, "WINDOW_ENTER", 0, "wheel 1: entered, sign -1"),
                    (3, 0.6000000000000001, 4, "MODE_CHANGE", 1, 'mode "A" next')]
    assert events_path_for(tmp_path / "run.log.csv").name == "run.events.csv"


def test_LOOP_005_a_bench_run_that_ends_in_safe_exits_with_the_fault_code(monkeypatch, capsys, tmp_path):
    """A phase whose flight code ends in SAFE (here a drive-fault verdict in its last cycles) makes
    the whole bench run exit 4, after printing its metrics."""
    from rwdither.fsw.errors import ExitCode
    from rwdither.harness import bench as hb
    monkeypatch.setattr(hb, "experiment_dither_sweep", _faulting_sweep("injected"))
    rc = main(["bench", "--emulated", "serial", "--experiment", "dither-sweep", "--json", "--out", str(tmp_path)])
    out = json.loads(capsys.readouterr().out)
    assert rc == ExitCode.FAULT == 4
    assert out["faults"] > 0 and out["ended_in_safe"] == ["coast"]


def test_LOOP_006_bench_takes_a_flight_config_as_its_flight_tables():
    """identify -> design -> bench: the config `rwdither design --write-config` writes (a flight
    config) is accepted by `rwdither bench` as its flight tables, with the bench's defaults."""
    from pathlib import Path

    from rwdither.harness.bench import load_bench
    robust = Path(__file__).resolve().parents[1] / "configs" / "robust.yaml"
    b = load_bench(str(robust))
    assert b["flight"].hash == config.load(str(robust)).hash != config.load().hash
    assert b["bench"].wheel_bus == "can" and b["raw"] == {}


def test_LOOP_007_a_faulted_bench_phase_replays_events_included(tmp_path, capsys, monkeypatch):
    """A phase whose drive faulted (SAFE mid-phase): the log and its events replay with 0
    differences (the record keeps that a fault was reported; its name is not compared)."""
    from rwdither.harness import bench as hb
    monkeypatch.setattr(hb, "experiment_dither_sweep", _faulting_sweep("emcy:0x2310"))
    assert main(["bench", "--emulated", "serial", "--experiment", "dither-sweep", "--json",
                 "--out", str(tmp_path)]) == 4
    log = json.loads(capsys.readouterr().out)["phases"][0]["log"]
    ev = read_events(events_path_for(log))
    assert any(e[3] == "DRIVE_FAULT" and "emcy:0x2310" in e[5] for e in ev)
    assert main(["replay", log, "--diff", "--json"]) == 0
    r = json.loads(capsys.readouterr().out)
    assert r["differences"] == 0 and r["event_differences"] == 0


def _faulting_sweep(fault: str):
    """An experiment standing in for the dither sweep: one phase whose drive reports ``fault`` from
    drive tick 100 on (the flight code goes SAFE), then its metrics."""
    from rwdither.harness import bench as hb

    def experiment(rig, flight, args, prog):
        loop = hb.BenchPhase(rig, hb._phase_config(flight, comp=hb.OFF), progress=prog, phase="coast")
        be = rig.backend
        real = type(be).fault

        class Faulted(type(be)):
            fault = property(lambda self: fault_name if loop.k > 100 else real.fget(self))
        be.__class__ = Faulted
        loop.run(3.0, lambda t, w: 0.0)
        return {"loop": [loop], "metrics": {"sweep": [{"gamma_rad_s": 1.0}], "cycles": len(loop.records),
                                             "faults": loop.faults}}
    fault_name = fault
    return experiment
