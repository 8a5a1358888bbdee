"""Replay: logged inputs through a fresh flight code, bit for bit (REQ RPL-001..007).

The reference log is a 60 s run of the offset+dither (flight-software dither) case with the roll
wheel starting at 1.5 rpm and crossing zero within the run, written through ``record_sink``.
"""
from __future__ import annotations

import json
import shutil
import struct
import time
import uuid
from pathlib import Path

import can
import numpy as np
import pytest
import yaml
from flight import fsw_step  # noqa: I001
from rwdither.backends.replay import ReplayBackend, wheel_count
from rwdither.drivers import cia402 as C
from rwdither.drivers.canopen_wheel import can_params
from rwdither.fsw import config
from rwdither.fsw.app import FlightSoftware, FlightTables, output_columns, record_columns
from rwdither.fsw.interfaces import AttitudeSample, SampleStatus, TachSample, WheelCommand
from rwdither.fsw.telemetry.log import TelemetryLogWriter, make_meta
from rwdither.ground.can_logs import read_can_log, replay_can_log
from rwdither.ground.diff import diff_records
from rwdither.ground.logs import ReplayError, read_log
from rwdither.harness import simulation as runner
from rwdither.harness.replay import replay_can, replay_log
from rwdither.tools import cli

CASE = "offset_dither_fsw"


def case_config():
    return config.load().with_case(CASE).with_overrides(
        {"scenario": {"duration_s": 60.0, "t0_s": 700.0, "wheel_speed_rpm": [200.0, 1.5, 0.0]}})


@pytest.fixture(scope="module")
def sim_log(tmp_path_factory) -> Path:
    cfg = case_config()
    p = tmp_path_factory.mktemp("replay") / f"{CASE}.log.csv"
    with TelemetryLogWriter(p, make_meta(cfg, case=CASE, kind="sim"), record_columns(3)) as w:
        res = runner.run(cfg, record_sink=[w.write])[0]
    assert res.metrics["crossed"]
    return p


@pytest.fixture
def log_copy(sim_log, tmp_path) -> Path:
    p = tmp_path / sim_log.name
    shutil.copy(sim_log, p)
    return p


def run_cli(capsys, *argv) -> tuple[int, str, str]:
    rc = cli.main(["replay", *map(str, argv)])
    out = capsys.readouterr()
    return rc, out.out, out.err


def synthetic_log(path: Path, n_cycles: int, missing: set[int] = frozenset()) -> Path:
    """A log written by FlightSoftware fed directly, with tach/attitude/torque absences."""
    cfg = case_config()
    fsw = FlightSoftware(FlightTables.from_config(cfg), 3)
    fmt = cfg.tach_format()
    with TelemetryLogWriter(path, make_meta(cfg, case=CASE, kind="test"), record_columns(3)) as w:
        for k in range(n_cycles):
            t = 10.0 + 0.2 * k
            rate = 0.4 - 0.01 * k
            tachs = [None if (k in missing and j == 0) else TachSample(t, *fmt.encode(rate * (j - 1)), k)
                     for j in range(3)]
            att = None if k in missing else AttitudeSample(t, (1e-6 * k, -2e-6, 0.0, 1.0), (1e-5, 0.0, -1e-5), k)
            _, rec = fsw_step(fsw, t, tachs, att, None)
            w.write(rec)
    return path


# ------------------------------------------------------------------------------------------------
# round trip
# ------------------------------------------------------------------------------------------------

def test_RPL_002_replay_of_sim_log_has_zero_differences(sim_log, capsys):
    rc, out, _ = run_cli(capsys, sim_log, "--diff", "--json")
    assert rc == 0
    res = json.loads(out)
    assert res["cycles"] == 300 and res["wheels"] == 3
    assert res["differences"] == 0 and res["per_field"] == {} and res["first"] == []
    assert res["what_if"] is False
    assert res["config_hash_replay"] == res["config_hash_log"] == case_config().hash
    # the roll wheel really went through the window during the run
    assert read_log(sim_log)["in_window_1"].sum() > 10
    rc, out, _ = run_cli(capsys, sim_log, "--diff")
    assert rc == 0 and "0 differences" in out


def test_RPL_001_backend_serves_logged_inputs_on_a_simclock(sim_log):
    ld = read_log(sim_log)
    be = ReplayBackend(ld, wheel_count(ld), torque_limit_nm=0.5)
    assert be.n_cycles == ld.n_records == 300
    for k in range(be.n_cycles):
        inp = be.advance()
        assert be.clock.now_s() == ld["t_s"][k] == inp.t_s
        for i in range(3):
            s = inp.tachs[i]
            assert (s.t_s, s.counts, s.sign, s.seq, int(s.status)) == tuple(
                ld[f"tach_{f}_{i}"][k] for f in ("t_s", "counts", "sign", "seq", "status"))
        assert inp.att.q_bl == tuple(ld[c][k] for c in ("q_x", "q_y", "q_z", "q_w"))
        assert inp.torque is None          # the sim run has no torque sensor: logged TIMEOUT
        be.write([WheelCommand(inp.t_s, 0.1, k)] * 3)
    assert [len(w.commands) for w in be.wheels] == [300] * 3
    assert be.counters["torque_missing"] == 300 and be.counters["over_limit"] == 0
    with pytest.raises(IndexError):
        be.advance()


def test_RPL_002_replay_is_deterministic(sim_log):
    ld = read_log(sim_log)
    a = replay_log(ld, case_config()).records
    b = replay_log(ld, case_config()).records
    assert a == b


def test_RPL_003_logged_absences_are_served_as_none(tmp_path, capsys):
    missing = {3, 4, 9}
    p = synthetic_log(tmp_path / "syn.log.csv", 20, missing)
    ld = read_log(p)
    assert all(ld["tach_counts_0"][k] == -1 and ld["tach_status_0"][k] == SampleStatus.TIMEOUT for k in missing)
    run = replay_log(ld, case_config())
    assert run.backend.counters["tach_missing"] == len(missing)
    assert run.backend.counters["att_missing"] == len(missing)
    # served as a TIMEOUT *sample* the validator would say DEVICE_STATUS, not MISSING: the diff sees it
    assert diff_records(ld, run.records, output_columns(3)).differences == 0
    rc, out, _ = run_cli(capsys, p, "--diff", "--json")
    assert rc == 0 and json.loads(out)["differences"] == 0


def test_RPL_001_command_above_limit_is_counted(sim_log):
    be = ReplayBackend(read_log(sim_log), 3, torque_limit_nm=0.5)
    be.advance()
    be.wheels[1].write_command(WheelCommand(0.0, 0.6, 0))
    be.wheels[1].write_command(WheelCommand(0.0, -0.5, 1))
    assert be.counters["over_limit"] == 1 and len(be.wheels[1].commands) == 2


# ------------------------------------------------------------------------------------------------
# what-if
# ------------------------------------------------------------------------------------------------

def other_yaml(tmp_path: Path, offset_nm: float) -> Path:
    raw = case_config().raw
    raw["compensation"] = dict(raw["compensation"], offset_nm=offset_nm)
    p = tmp_path / "other.yaml"
    p.write_text(yaml.safe_dump(raw))
    return p


def test_RPL_004_explicit_other_config_is_a_what_if_without_force(sim_log, tmp_path, capsys):
    """--config / --set with another config is the user asking for a what-if: it runs (exit 0,
    no --force), reports what_if, and writes the table and the plot."""
    out_dir = tmp_path / "out"
    rc, out, err = run_cli(capsys, sim_log, "--diff", "--json", "--config", other_yaml(tmp_path, 0.02),
                           "--out", out_dir)
    assert rc == 0 and err == ""
    res = json.loads(out)
    assert res["what_if"] is True and res["differences"] > 0
    assert res["config_hash_log"] == case_config().hash != res["config_hash_replay"]
    assert [r["wheel"] for r in res["whatif"]] == [0, 1, 2]
    assert res["whatif"][1]["cycles_differing"] > 0
    png = Path(res["plot"])
    assert png.parent == out_dir and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    png.unlink()
    rc, out, err = run_cli(capsys, sim_log, "--set", "compensation.offset_nm=0.02", "--out", out_dir)
    assert rc == 0 and err == ""
    assert "what-if" in out and "offset on [s]" in out and f"plot: {png}" in out and png.exists()


def test_RPL_006_corrupt_meta_is_refused_for_a_what_if_too(log_copy, tmp_path, capsys):
    """--force stays what lets a log whose meta config does not hash to its config_hash through;
    an explicit --config does not bypass that check."""
    _edit(log_copy, BAD["hash_mismatch"][0])
    other = other_yaml(tmp_path, 0.02)
    for extra in (["--config", other], ["--set", "compensation.offset_nm=0.02"]):
        rc, out, err = run_cli(capsys, log_copy, "--json", *extra)
        assert rc == 2 and out == "" and ":2:" in err and "config_hash" in err and "--force" in err, extra
    rc, out, err = run_cli(capsys, log_copy, "--diff", "--json", "--force")
    res = json.loads(out)
    assert rc == 0 and res["what_if"] is False and res["differences"] == 0
    assert res["config_hash_log"] == "0123456789abcdef"
    rc, out, _ = run_cli(capsys, log_copy, "--json", "--force", "--config", other, "--out", tmp_path / "o")
    res = json.loads(out)
    assert rc == 0 and res["what_if"] is True and res["differences"] > 0 and Path(res["plot"]).exists()


def test_RPL_004_same_config_file_is_not_a_what_if(sim_log, tmp_path, capsys):
    rc, out, _ = run_cli(capsys, sim_log, "--diff", "--json", "--config", other_yaml(tmp_path, 0.014))
    res = json.loads(out)
    assert rc == 0 and res["what_if"] is False and res["differences"] == 0


def test_RPL_005_whatif_offset_differs_only_where_the_roll_tach_is_in_window(sim_log, tmp_path, capsys):
    ld = read_log(sim_log)
    out_dir = tmp_path / "out"
    rc, out, _ = run_cli(capsys, sim_log, "--diff", "--json", "--config",
                         other_yaml(tmp_path, 0.02), "--out", out_dir)
    assert rc == 0
    res = json.loads(out)
    assert res["what_if"] and res["differences"] > 0 and len(res["first"]) == 20
    assert set(res["per_field"]) <= {f"{c}_{i}" for c in ("offset_nm", "cmd_torque_nm") for i in (1, 2)}
    inw1 = (ld["in_window_1"] == 1) & (ld["comp_sign_1"] != 0)
    assert res["per_field"]["offset_nm_1"] == res["per_field"]["cmd_torque_nm_1"] == int(inw1.sum())
    # the exact cycles, through the API
    cfg = config.load(other_yaml(tmp_path, 0.02)).with_case(CASE)
    run = replay_log(ld, cfg)
    rec = np.array([r["cmd_torque_nm_1"] for r in run.records])
    changed = rec != ld["cmd_torque_nm_1"]
    assert np.array_equal(changed, inw1)
    # the change is the offset step times the compensation sign
    np.testing.assert_allclose((rec - ld["cmd_torque_nm_1"])[inw1], 0.006 * ld["comp_sign_1"][inw1], atol=1e-15)
    t0 = res["first"][0]
    assert {"cycle", "field", "logged", "replayed"} <= set(t0)
    roll = res["whatif"][1]
    assert roll["max_abs_diff_nm"] == pytest.approx(0.006, rel=1e-9)
    assert roll["offset_on_s_logged"] == pytest.approx(inw1.sum() * 0.2)
    assert res["whatif"][0]["cycles_differing"] == 0
    png = Path(res["plot"])
    assert png.exists() and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert Path(res["replayed_log"]).exists()
    rc, out, _ = run_cli(capsys, sim_log, "--set", "compensation.offset_nm=0.02", "--out", out_dir)
    assert rc == 0 and "offset on [s]" in out and "what-if" in out


def test_RPL_007_update_reference_then_replays_clean(log_copy, capsys):
    rc, _, _ = run_cli(capsys, log_copy, "--set", "compensation.offset_nm=0.02", "--update-reference")
    assert rc == 0
    ld = read_log(log_copy)
    assert ld.meta["config"]["compensation"]["offset_nm"] == 0.02 and ld.meta["reference_updated_from"]
    rc, out, _ = run_cli(capsys, log_copy, "--diff", "--json")
    assert rc == 0 and json.loads(out)["differences"] == 0


def test_RPL_004_regression_exits_1_with_cycle_field_and_values(log_copy, capsys):
    # an edited output value stands for a changed flight code: the diff must name it
    lines = log_copy.read_text().split("\n")
    cols = lines[2].split(",")
    j = cols.index("cmd_torque_nm_0")
    row = lines[3 + 17].split(",")
    logged = row[j]
    row[j] = repr(float(logged) + 1e-12)
    lines[3 + 17] = ",".join(row)
    log_copy.write_text("\n".join(lines))
    rc, out, _ = run_cli(capsys, log_copy, "--diff", "--json")
    res = json.loads(out)
    assert rc == 1 and res["differences"] == 1 and res["per_field"] == {"cmd_torque_nm_0": 1}
    assert res["first"][0]["cycle"] == 17 and res["first"][0]["replayed"] == float(logged)
    rc, out, _ = run_cli(capsys, log_copy, "--diff")
    assert rc == 1 and "cmd_torque_nm_0" in out and logged in out


def test_RPL_002_realtime_paces_at_logged_rate(tmp_path, capsys):
    p = synthetic_log(tmp_path / "rt.log.csv", 4)
    t0 = time.monotonic()
    rc, out, _ = run_cli(capsys, p, "--realtime", "--diff", "--json")
    wall = time.monotonic() - t0
    assert rc == 0 and json.loads(out)["differences"] == 0
    assert 0.6 - 0.01 <= wall < 3.0        # 3 periods of 0.2 s between the 4 cycles


# ------------------------------------------------------------------------------------------------
# bad input: one clear message naming the line or record, exit 2
# ------------------------------------------------------------------------------------------------

def _edit(p: Path, fn) -> None:
    lines = p.read_text().split("\n")
    p.write_text("\n".join(fn(lines)))


def _set_field(lines, rec, col, val):
    cols = lines[2].split(",")
    row = lines[3 + rec].split(",")
    row[cols.index(col)] = val
    lines[3 + rec] = ",".join(row)
    return lines


def _drop_column(lines, col):
    j = lines[2].split(",").index(col)
    return lines[:2] + [",".join(c for i, c in enumerate(ln.split(",")) if i != j) if ln else ln
                        for ln in lines[2:]]


def _meta(lines, fn):
    m = json.loads(lines[1][len("# meta: "):])
    fn(m)
    lines[1] = "# meta: " + json.dumps(m)
    return lines


def _state(**bad):
    """A fresh 3-wheel flight code's snapshot with ``bad`` fields put in (a meta ``initial_state``)."""
    st = FlightSoftware(FlightTables.from_config(case_config()), 3).snapshot()
    st.update(bad)
    return st


def _initial(**bad):
    # json.dumps writes NaN/Infinity, as a hand-edited meta line might hold them
    return lambda ls: _meta(ls, lambda m: m.update(initial_state=_state(**bad)))


BAD = {
    "truncated": (lambda ls: ls[:-2] + [ls[-2][:25]], ["truncated", ":303:"]),
    "corrupt_value": (lambda ls: _set_field(ls, 40, "q_x", "0.0x1"), [":44:", "q_x", "not a number"]),
    "nan": (lambda ls: _set_field(ls, 12, "tach_t_s_1", "nan"), [":16:", "tach_t_s_1", "non-finite"]),
    "reordered": (lambda ls: ls[:3] + [ls[4], ls[3]] + ls[5:], [":5:", "t_s not increasing"]),
    "missing_record": (lambda ls: ls[:50] + ls[51:], ["record 47 (line 51)", "cycle 48"]),
    "wrong_columns": (lambda ls: _drop_column(ls, "tach_seq_2"), [":3:", "tach_seq_2"]),
    "float_counts": (lambda ls: _set_field(ls, 7, "tach_counts_0", "1.5"), [":11:", "tach_counts_0", "not an integer"]),
    "huge_counts": (lambda ls: _set_field(ls, 7, "tach_counts_1", "1e300"),
                    [":11:", "tach_counts_1", "out of range", "-1..4095", "magnitude_bits"]),
    "huge_seq": (lambda ls: _set_field(ls, 8, "tach_seq_2", "1e19"), [":12:", "tach_seq_2", "out of range"]),
    "float_cycle": (lambda ls: _set_field(ls, 8, "cycle", "8.5"), [":12:", "'cycle'", "not an integer"]),
    "deep_meta": (lambda ls: [ls[0], "# meta: " + "[" * 100000 + "]" * 100000] + ls[2:], [":2:", "nested too deeply"]),
    "text_columns_of_lists": (lambda ls: _meta(ls, lambda m: m.update(text_columns=[["t_s"]])),
                              [":2:", "'text_columns'"]),
    "text_columns_not_a_list": (lambda ls: _meta(ls, lambda m: m.update(text_columns="cycle")),
                                [":2:", "'text_columns'"]),
    "text_columns_unknown": (lambda ls: _meta(ls, lambda m: m.update(text_columns=["no_such"])),
                             [":2:", "'text_columns'", "no_such"]),
    "bad_status": (lambda ls: _set_field(ls, 9, "tach_status_2", "7"), ["record 9 (line 13)", "sample status"]),
    "hash_mismatch": (lambda ls: _meta(ls, lambda m: m.update(config_hash="0123456789abcdef")),
                      [":2:", "config_hash", "0123456789abcdef"]),
    "no_config": (lambda ls: _meta(ls, lambda m: m.pop("config")), [":2:", "'config'"]),
    "bad_config": (lambda ls: _meta(ls, lambda m: m["config"]["controller"].update(rate_hz=50.0)),
                   [":2:", "rate_hz"]),
    "garbled_meta": (lambda ls: [ls[0], "# meta: {not json"] + ls[2:], [":2:", "JSON"]),
    "initial_cycle_inf": (_initial(cycle=float("inf")), [":2:", "non-finite number (inf) at initial_state.cycle"]),
    "initial_cycle_huge": (_initial(cycle=1e300), [":2:", "initial_state", "'cycle'"]),
    "initial_counts_list": (_initial(event_counts=[1, 2]), [":2:", "initial_state", "'event_counts'"]),
    "initial_comp_nan": (_initial(comp=[[0, 0, False, 0.0, float("nan"), 0.0, 0.0]] * 3),
                         [":2:", "non-finite number (nan) at initial_state.comp[0][4]"]),
    "initial_comp_text": (_initial(comp=[[0, 0, False, 0.0, "0.5", 0.0, 0.0]] * 3),
                          [":2:", "initial_state", "comp[0].last_rate_rad_s", "not a finite number"]),
    "initial_extra_nan": (_initial(extra=float("nan")), [":2:", "non-finite number (nan) at initial_state.extra"]),
    "initial_last_t_s_text": (_initial(last_t_s="soon"), [":2:", "initial_state", "'last_t_s'"]),
    "initial_not_an_object": (lambda ls: _meta(ls, lambda m: m.update(initial_state=[1])),
                              [":2:", "initial_state", "not an object"]),
    "empty": (lambda ls: [""], ["empty file"]),
    "header_only": (lambda ls: ls[:3] + [""], ["no records"]),
}


@pytest.mark.parametrize("case", list(BAD))
def test_RPL_006_bad_log_gives_one_clear_message(log_copy, capsys, case):
    fn, needles = BAD[case]
    _edit(log_copy, fn)
    rc, out, err = run_cli(capsys, log_copy, "--diff")
    assert rc == 2, (case, out, err)
    assert out == "" and err.count("\n") == 1 and err.startswith("rwdither replay: ")
    for n in needles:
        assert n in err, (case, err)


def test_RPL_006_truncated_log_replays_complete_records_with_force(log_copy, capsys):
    _edit(log_copy, BAD["truncated"][0])
    rc, out, err = run_cli(capsys, log_copy, "--diff", "--force", "--json")
    assert rc == 0 and "torn last line" in err
    assert err.count("torn last line") == 1, err          # once, not also from the log reader
    res = json.loads(out)
    assert res["cycles"] == 299 and res["differences"] == 0


def test_RPL_006_missing_file(tmp_path, capsys):
    rc, _, err = run_cli(capsys, tmp_path / "nope.log.csv")
    assert rc == 2 and "nope.log.csv" in err


def test_RPL_006_backend_refuses_logdata_with_missing_columns(sim_log):
    ld = read_log(sim_log)
    del ld.data["att_seq"]
    with pytest.raises(ReplayError, match="att_seq"):
        ReplayBackend(ld, 3)


# ------------------------------------------------------------------------------------------------
# plain tach CSV import
# ------------------------------------------------------------------------------------------------

def test_RPL_005_tach_csv_runs_one_wheel_compensation(tmp_path, capsys):
    fmt = config.load().tach_format()
    t = (5.0 + 0.2 * np.arange(40)).tolist()
    rate = np.linspace(0.6, -0.6, 40).tolist()
    rows = ["# exported from a bench recorder", "t_s,tach_counts,tach_sign,request_nm"]
    for k in range(40):
        c, s = fmt.encode(rate[k])
        rows.append(f"{t[k]!r},{c},{s},{0.001 * (k % 3)!r}")
    csv_p = tmp_path / "bench.csv"
    csv_p.write_text("\n".join(rows) + "\n")
    out_dir = tmp_path / "out"
    rc, out, _ = run_cli(capsys, csv_p, "--json", "--out", out_dir)
    assert rc == 0
    res = json.loads(out)
    assert res["cycles"] == 40 and res["tach_source"] == "tach_counts" and res["tach_rejects"] == 0
    ld = read_log(res["output_log"])
    assert ld.n_records == 40 and ld.meta["attitude"] is False and wheel_count(ld) == 1
    assert list(ld["request_nm_0"]) == [0.001 * (k % 3) for k in range(40)]
    inw = ld["in_window_0"] == 1
    # in the window exactly where the tach reads 0 counts (|w| < 1 LSB = window)
    assert np.array_equal(inw, ld["tach_counts_0"] == 0) and inw.sum() > 0
    assert res["in_window_cycles"] == int(inw.sum())
    assert np.all(np.abs(ld["offset_nm_0"][inw]) == 0.014) and np.all(ld["offset_nm_0"][~inw] == 0.0)
    assert np.all(np.abs(ld["cmd_torque_nm_0"]) <= 0.5)
    # the written log is itself replayable, bit for bit (request_nm served from the log)
    rc, out, _ = run_cli(capsys, res["output_log"], "--diff", "--json")
    assert rc == 0 and json.loads(out)["differences"] == 0


def test_RPL_005_tach_csv_with_rates_is_quantized(tmp_path, capsys):
    p = tmp_path / "rates.csv"
    p.write_text("t_s,rate_rad_s\n0.0,0.5\n0.2,0.1\n0.4,-0.1\n0.6,-0.5\n")
    rc, out, _ = run_cli(capsys, p, "--json", "--out", tmp_path)
    res = json.loads(out)
    assert rc == 0 and res["tach_source"] == "rate_rad_s"
    ld = read_log(res["output_log"])
    assert list(ld["tach_counts_0"]) == [3, 0, 0, 3] and list(ld["tach_sign_0"]) == [0, 0, 1, 1]
    assert list(ld["in_window_0"]) == [0, 1, 1, 0]


@pytest.mark.parametrize("body, needle", [
    ("t_s,tach_counts,tach_sign\n0.0,5,0\n0.2,-1,0\n", [":3:", "tach_counts"]),
    ("t_s,tach_counts,tach_sign\n0.0,5,0\n0.0,5,0\n", [":3:", "t_s not increasing"]),
    ("t_s,tach_counts\n0.0,5\n", [":1:", "tach_sign"]),
    ("t_s,rate_rad_s\n0.0,nan\n", [":2:", "non-finite"]),
])
def test_RPL_006_bad_tach_csv(tmp_path, capsys, body, needle):
    p = tmp_path / "bad.csv"
    p.write_text(body)
    rc, out, err = run_cli(capsys, p, "--out", tmp_path)
    assert rc == 2 and out == ""
    for n in needle:
        assert n in err


# ------------------------------------------------------------------------------------------------
# raw CAN logs
# ------------------------------------------------------------------------------------------------

VEL_SCALE = 100.0     # DEFAULT_CAN: rpm x 100


def write_can_log(path: Path, n: int = 30) -> list[can.Message]:
    msgs = []
    for k in range(n):
        t = 1000.0 + 0.01 * k
        vel = C.encode_velocity(0.5 - 0.035 * k, "rpm", VEL_SCALE)
        msgs += [can.Message(timestamp=t, arbitration_id=0x080, data=b"", is_extended_id=False),
                 can.Message(timestamp=t + 0.001, arbitration_id=0x185, is_extended_id=False,
                             data=struct.pack("<Hih", 0x0027, vel, 20)),
                 can.Message(timestamp=t + 0.002, arbitration_id=0x205, is_extended_id=False,
                             data=struct.pack("<Hh", 0x000F, -28))]
    msgs.append(can.Message(timestamp=1000.5, arbitration_id=0x185, data=b"\x01\x02", is_extended_id=False))
    with can.Logger(str(path)) as lg:
        for m in msgs:
            lg.on_message_received(m)
    return msgs


def expected_tach(k: int) -> tuple[int, int]:
    """Frame k's velocity through the drive's encoding and the tach re-quantization."""
    fmt = config.load().tach_format()
    return fmt.encode(C.decode_velocity(C.encode_velocity(0.5 - 0.035 * k, "rpm", VEL_SCALE), "rpm", VEL_SCALE))


@pytest.mark.parametrize("suffix", [".asc", ".blf", ".log"])
def test_RPL_006_can_log_decoded_by_the_listen_only_can_driver(tmp_path, suffix):
    """The frames go onto the virtual bus in order; the CAN driver (listen-only) decodes them and
    transmits nothing; the flight code steps every 0.2 s from the first SYNC with the sample of
    the drive cycle it falls in."""
    p = tmp_path / f"wheel{suffix}"
    sent = write_can_log(p)
    ch = f"rpl-{uuid.uuid4().hex}"
    mon = can.Bus(interface="virtual", channel=ch)
    try:
        run = replay_can(p, config.load(), can_params(), channel=ch)
        got = []
        while (m := mon.recv(0.0)) is not None:
            got.append(m)
    finally:
        mon.shutdown()
    # every frame on the bus is a logged one, in order: the driver sent nothing
    assert [(m.arbitration_id, bytes(m.data)) for m in got] == [(m.arbitration_id, bytes(m.data)) for m in sent]
    w = run.wheel
    assert run.complete and run.received == run.stats.messages == len(sent)
    assert run.stats.by_kind == {"SYNC": 30, "TPDO1 node 5": 31, "RPDO1 node 5": 30}
    assert w.counters["tpdo_rx"] == 30 and w.counters["malformed"] == 1 and w.counters["unexpected"] == 0
    assert w.listen_counters["sync"] == 30 and w.listen_counters["rpdo"] == 30
    assert not {"rpdo_tx", "sync_tx", "heartbeat_tx", "send_errors", "sdo_errors"} & set(w.counters)
    assert w.fault is None and w.last_target[1:] == (C.CW_ENABLE_OPERATION, pytest.approx(-0.014))
    # control cycles at t = 0.0 and 0.2 s of the 0.29 s of SYNCs: drive cycles 0 and 20
    assert run.control_period_s == 0.2 and [r["t_s"] for r in run.records] == [0.0, 0.2]
    for rec, k in zip(run.records, (0, 20), strict=False):
        assert (rec["tach_counts_0"], rec["tach_sign_0"]) == expected_tach(k)
        assert rec["tach_seq_0"] == k + 1 and rec["tach_status_0"] == 0 and rec["tach_verdict_0"] == 0
        assert rec["tach_t_s_0"] == pytest.approx(0.01 * k, abs=1e-6)      # the SYNC's time (us in ASC)
        assert rec["torque_sensor_nm"] == pytest.approx(0.01) and rec["drive_fault_0"] == 0
    assert len(run.commands) == 2 and run.commands[0].enable
    assert run.tach_samples == 30 and run.target_torque_max_abs_nm == pytest.approx(0.014)
    # deterministic: a second replay gives the same records
    assert replay_can(p, config.load(), can_params()).records == run.records


def test_RPL_006_can_log_cli_decodes(tmp_path, capsys):
    p = tmp_path / "wheel.asc"
    write_can_log(p)
    rc, out, _ = run_cli(capsys, p, "--json", "--channel", f"rpl-{uuid.uuid4().hex}")
    res = json.loads(out)
    assert rc == 0 and res["messages"] == res["received"] == 91 and res["complete"]
    assert res["tach_samples"] == 30 and res["decoded"]["malformed"] == 1
    lsb = config.load().tach_format().lsb_rad_s
    assert res["tach_rate_max_rad_s"] == pytest.approx(3 * lsb)
    assert res["tach_rate_min_rad_s"] == pytest.approx(-3 * lsb)
    assert res["target_torque_max_abs_nm"] == pytest.approx(0.014)
    assert res["cycles"] == 2 and res["decoded"]["tpdo1"] == 30 and res["decoded"]["other"] == 0
    assert res["drive_fault"] is None and res["safe_from_cycle"] is None


def test_RPL_006_can_log_cli_can_and_flight_settings(tmp_path, capsys):
    """--set can.* reaches the driver (another node id: no TPDO1 of that node, the driver's
    tpdo_timeout; the frames are foreign, counted, and their density is a further fault,
    unexpected_frames); other --set keys reach the flight code; an unknown can key is one message."""
    p = tmp_path / "wheel.asc"
    write_can_log(p)
    rc, out, _ = run_cli(capsys, p, "--json", "--set", "can.node_id=7", "--set", "compensation.offset_nm=0.02")
    res = json.loads(out)
    assert rc == 0 and res["node_id"] == 7 and res["decoded"]["tpdo1"] == 0
    assert res["decoded"]["unexpected"] == 61 and res["drive_fault"] == "tpdo_timeout"
    assert [f["fault"] for f in res["fault_history"]] == ["tpdo_timeout", "unexpected_frames"]
    assert res["config_hash"] == config.load().with_overrides({"compensation": {"offset_nm": 0.02}}).hash
    assert res["safe_from_cycle"] == 1        # the fault came after cycle 0's frames
    rc, out, err = run_cli(capsys, p, "--set", "can.bogus=1")
    assert rc == 2 and out == "" and "can.bogus" in err and err.count("\n") == 1


def test_RPL_006_can_log_realtime_keeps_spacing(tmp_path):
    p = tmp_path / "short.asc"
    with can.Logger(str(p)) as lg:
        for k in range(4):
            lg.on_message_received(can.Message(timestamp=50.0 + 0.1 * k, arbitration_id=0x080, data=b""))
    t0 = time.monotonic()
    st = replay_can_log(p, f"rpl-{uuid.uuid4().hex}", realtime=True)
    assert st.messages == 4 and 0.29 <= time.monotonic() - t0 < 2.0


def test_RPL_006_bad_can_logs(tmp_path, capsys):
    p = tmp_path / "rev.asc"
    with can.Logger(str(p)) as lg:
        for t in (1.0, 2.0, 1.5):
            lg.on_message_received(can.Message(timestamp=t, arbitration_id=0x080, data=b""))
    with pytest.raises(ReplayError, match="message 2"):
        read_can_log(p)
    rc, out, err = run_cli(capsys, p, "--channel", f"rpl-{uuid.uuid4().hex}")
    assert rc == 2 and "message 2" in err and "reordered" in err
    e = tmp_path / "empty.blf"
    e.write_bytes(b"LOGG garbage")
    rc, _, err = run_cli(capsys, e, "--channel", f"rpl-{uuid.uuid4().hex}")
    assert rc == 2 and "empty.blf" in err
    rc, _, err = run_cli(capsys, p, "--diff")
    assert rc == 2 and "telemetry logs" in err


def test_RPL_LATER_a_log_written_before_the_estimator_channels_replays_with_zero_differences(tmp_path, capsys):
    """tests/data/logs/v_before_adaptive.log.csv was written by the release before the adaptive
    estimator (its record has no adapt_* columns): it replays, the 15 columns taken as the flight code
    records them with the estimator off, with 0 differences; a partial set is not filled."""
    from rwdither.fsw import config as cfgmod
    from rwdither.ground.logs import fill_later_columns, read_log
    from rwdither.tools.cli import main
    src = Path(__file__).parent / "data" / "logs"
    for f in src.glob("v_before_adaptive.*"):
        shutil.copy(f, tmp_path / f.name)
    log = tmp_path / "v_before_adaptive.log.csv"
    assert not any(c.startswith("adapt_") for c in read_log(log).columns)
    assert main(["replay", str(log), "--diff"]) == 0
    err = capsys.readouterr().err
    assert "written before the adaptive estimator's channels" in err and "15 adapt_* columns" in err, err
    data = read_log(log)
    cfg = cfgmod.from_mapping(data.meta["config"])
    del data.data["tach_t_s_0"]                       # unrelated: untouched
    data.data["adapt_status_1"] = data.data["cycle"]   # one of them present: an edited log, not an old one
    assert fill_later_columns(data, cfg, 3) == []
