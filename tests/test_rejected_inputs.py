"""Rejected inputs (REQ HLT-001..004, APP-004): a non-finite, huge, non-integer or out-of-order input is
rejected with a verdict, logged with finite placeholders, and never reaches a command or raises."""
import math

import cobs.cobs as cobs
import pytest
from flight import fsw_step  # noqa: I001
from rwdither.drivers.torque_protocol import encode_packet
from rwdither.fsw import config
from rwdither.fsw.app import FlightSoftware, FlightTables
from rwdither.fsw.health.validator import ValidatorState, Verdict, validate_tach
from rwdither.fsw.interfaces import AttitudeSample, CycleInputs, SampleStatus, TachSample, TorqueSample
from rwdither.fsw.telemetry.channels import record_columns
from rwdither.fsw.telemetry.log import TelemetryLogWriter
from rwdither.fsw.telemetry.recorder import record_row
from rwdither.ground.logs import read_log

CFG = config.load()
FMT = CFG.tach_format()
TIMEOUT_S = CFG.controller.tach_timeout_s
NAN, INF = float("nan"), float("inf")
SEQ_WRAP = 1 << 32             # the validator's default wrap (fsw.health.validator.SEQ_WRAP)
Q0 = (0.0, 0.0, 0.0, 1.0)
W0 = (0.0, 0.0, 0.0)


def bench_fsw(case=None):
    c = CFG.with_case(case) if case else CFG
    return FlightSoftware(FlightTables.from_config(c, attitude=False), 1)


def vehicle_fsw(case="offset_dither"):
    return FlightSoftware(FlightTables.from_config(CFG.with_case(case)), 3)


def tach(t, counts=5, sign=0, seq=1, status=SampleStatus.OK):
    return TachSample(t, counts, sign, seq, status)


def _write_and_read(tmp_path, fs, inp, out, name="x.log.csv", lag=0.0):
    """The record through the project's writer and reader; -> the row as a dict of read values."""
    w = TelemetryLogWriter(tmp_path / name, {"kind": "test"}, record_columns(fs.n))
    w.write_row(record_row(inp, out, fs.n, 0, lag))
    w.close()
    ld = read_log(tmp_path / name)
    return {c: ld.data[c][0].item() for c in ld.columns}


def _assert_commands_finite(cmds, limit):
    for c in cmds:
        for v in (c.t_s, c.torque_nm, c.dither_amplitude_nm, c.dither_freq_rad_s, c.dither_t0_s):
            assert math.isfinite(v), c
        assert abs(c.torque_nm) + c.dither_amplitude_nm <= limit + 1e-12


# --- item 1: a rejected input is logged as rejected, with finite placeholders ------------------------
@pytest.mark.parametrize("bad", [NAN, INF, -INF])
def test_nonfinite_torque_sample_is_logged_as_rejected(tmp_path, bad):
    fs = bench_fsw()
    inp = CycleInputs(1.0, [tach(1.0)], None, TorqueSample(1.0, bad, 3, SampleStatus.OK), [0.001], [None])
    out = fs.step(inp)
    r = _write_and_read(tmp_path, fs, inp, out)
    assert r["torque_sensor_nm"] == 0.0 and r["torque_sensor_status"] == int(SampleStatus.ERROR)
    assert r["torque_sensor_seq"] == 3 and r["torque_sensor_t_s"] == 1.0


@pytest.mark.parametrize("field,value", [("t_s", NAN), ("t_s", INF), ("counts", NAN), ("counts", INF),
                                         ("sign", NAN), ("seq", NAN), ("seq", -INF), ("counts", 10 ** 30),
                                         ("seq", 2 ** 70)])
def test_unloggable_tach_field_is_rejected_and_logged_with_placeholder(tmp_path, field, value):
    fs = bench_fsw()
    s = tach(1.0)._replace(**{field: value})
    inp = CycleInputs(1.0, [s], None, None, [0.001], [None])
    cmds, _ = fsw_step(fs, 1.0, [tach(0.9, seq=0)], request_nm=[0.001])      # an accepted sample first
    out = fs.step(inp)
    assert out.wheels[0].tach_verdict != Verdict.OK
    assert not out.commands[0].enable and out.commands[0].torque_nm == 0.0
    r = _write_and_read(tmp_path, fs, inp, out)
    col = {"t_s": "tach_t_s_0", "counts": "tach_counts_0", "sign": "tach_sign_0", "seq": "tach_seq_0"}[field]
    assert r[col] == -1
    assert r["tach_verdict_0"] == int(out.wheels[0].tach_verdict)


@pytest.mark.parametrize("q,w,unloggable", [((NAN, 0.0, 0.0, 1.0), W0, True), (Q0, (0.0, INF, 0.0), True),
                                            ((1e300, 0.0, 0.0, 1e300), W0, False),
                                            (Q0, (1e200, -1e200, 1e200), False),
                                            ((0.0, 0.0, 0.0, 10 ** 400), W0, True)])
def test_bad_attitude_is_rejected_and_the_request_stays_finite(tmp_path, q, w, unloggable):
    fs = vehicle_fsw()
    att = AttitudeSample(1.0, q, w, 1, SampleStatus.OK)
    tachs = [tach(1.0, seq=1)] * 3
    inp = CycleInputs(1.0, tachs, att, None, None, [None] * 3)
    out = fs.step(inp)
    for ws in out.wheels:
        assert ws.request_nm == 0.0          # rejected: no attitude control this cycle
    _assert_commands_finite(out.commands, CFG.controller.torque_limit_nm)
    r = _write_and_read(tmp_path, fs, inp, out)
    assert r["att_status"] == (int(SampleStatus.ERROR) if unloggable else int(SampleStatus.OK))
    for c in ("q_x", "q_y", "q_z", "q_w", "rate_x_rad_s", "rate_y_rad_s", "rate_z_rad_s"):
        assert math.isfinite(r[c])


@pytest.mark.parametrize("req", [NAN, INF, -INF, "x"])
def test_nonfinite_request_is_taken_as_zero_and_reported(tmp_path, req):
    fs = bench_fsw()
    inp = CycleInputs(1.0, [tach(1.0)], None, None, [req], [None])
    out = fs.step(inp)
    assert out.wheels[0].request_nm == 0.0
    assert out.commands[0].torque_nm == out.wheels[0].viscous_nm + out.wheels[0].coulomb_nm
    names = [e[2] for e in fs.events.drain()]
    assert "INPUT_REJECTED" in names
    _write_and_read(tmp_path, fs, inp, out)


@pytest.mark.parametrize("lag", [NAN, INF])
def test_nonfinite_lag_is_logged_as_zero(tmp_path, lag):
    fs = bench_fsw()
    inp = CycleInputs(1.0, [tach(1.0)], None, None, [0.0], [None])
    out = fs.step(inp)
    assert _write_and_read(tmp_path, fs, inp, out, lag=lag)["lag_s"] == 0.0


def test_bench_survives_a_crc_valid_nan_torque_frame(tmp_path):
    """CRC-valid frames carrying NaN from the torque sensor (as the protocol sends over range) is
    logged as rejected; the phase goes on and its logs parse."""
    from rwdither.harness import bench
    rig = bench.EmulatedRig(CFG, "serial")
    rig.log_files_for = bench.default_log_paths(tmp_path, "t")
    dev = rig.sensor_device
    orig = dev.emit_once
    sent = []

    def emit(t_s):
        if 0.5 < t_s < 1.5:                 # over range for a second: every frame carries NaN
            seq = dev.seq
            dev.seq = (seq + 1) % 65536
            frame = cobs.encode(encode_packet(seq, int(t_s * 1e6), NAN, 0)) + b"\x00"
            dev._send(frame)
            sent.append(frame)
            return frame
        return orig(t_s)
    dev.emit_once = emit
    rig.start()
    try:
        loop = bench.BenchPhase(rig, CFG, phase="nan")
        loop.run(2.0, lambda t, w: 0.0)
        loop.close_logs()
    finally:
        rig.close()
    assert sent
    ld = read_log(loop.log_paths[0])
    st = ld.data["torque_sensor_status"]
    assert (st == int(SampleStatus.ERROR)).sum() >= 1
    assert (ld.data["torque_sensor_nm"][st == int(SampleStatus.ERROR)] == 0.0).all()
    read_log(loop.log_paths[1])


# --- item 3: the flight code's state never takes a NaN; step never raises ------------------------------
def test_nan_cycle_time_at_window_entry_does_not_latch_nan_t0():
    fs = bench_fsw("offset_dither")       # electronics dither: t0 goes to the drive
    fsw_step(fs, 0.0, [tach(0.0, counts=5, seq=1)], request_nm=[0.001])
    fsw_step(fs, NAN, [tach(0.5, counts=0, seq=2)], request_nm=[0.001])      # enters the window
    for k in range(3, 8):
        cmds, rec = fsw_step(fs, 0.5 * (k - 1), [tach(0.5 * (k - 1), counts=0, seq=k)], request_nm=[0.001])
        _assert_commands_finite(cmds, CFG.controller.torque_limit_nm)
        assert cmds[0].dither_enabled and math.isfinite(rec["dither_t0_s_0"])
        assert math.isfinite(fs.comp_state[0].dither_t0_s)


@pytest.mark.parametrize("t", [INF, -INF, NAN, 1e308])
def test_nonfinite_cycle_time_with_fsw_dither_does_not_raise(t):
    fs = bench_fsw("offset_dither_fsw")
    fsw_step(fs, -1e308, [tach(-1e308, counts=0, seq=1)], request_nm=[0.001])
    cmds, _ = fsw_step(fs, t, [tach(t, counts=0, seq=2)], request_nm=[0.001])
    _assert_commands_finite(cmds, CFG.controller.torque_limit_nm)
    assert math.isfinite(fs.last_t_s)


@pytest.mark.parametrize("req", [[], (), [0.001, 0.002]])
def test_wrong_length_request_list(req):
    fs = vehicle_fsw()
    cmds, rec = fsw_step(fs, 1.0, [tach(1.0)] * 3, request_nm=req)
    assert len(cmds) == 3
    _assert_commands_finite(cmds, CFG.controller.torque_limit_nm)
    assert rec["request_nm_2"] == 0.0


# --- item 4: the validator: order, freshness, integers, wrap -----------------------------------------
def _v(st, s, t_now=1.0):
    return validate_tach(st, s, t_now, TIMEOUT_S, FMT)


def test_out_of_order_tach_seq_is_stale():
    st = ValidatorState()
    st, v, _ = _v(st, tach(1.0, seq=5))
    assert v is Verdict.OK
    st, v, _ = _v(st, tach(1.0, seq=6))
    assert v is Verdict.OK
    st, v, _ = _v(st, tach(1.0, seq=5))
    assert v is Verdict.STALE_SEQ and st.last_seq == 6
    st, v, _ = _v(st, tach(1.0, seq=7))
    assert v is Verdict.OK


def test_tach_seq_advances_modulo_the_wrap():
    st = ValidatorState(SEQ_WRAP - 1)
    st, v, _ = _v(st, tach(1.0, seq=0))
    assert v is Verdict.OK and st.last_seq == 0
    st, v, _ = _v(ValidatorState(0), tach(1.0, seq=SEQ_WRAP - 1))     # one behind, wrapped
    assert v is Verdict.STALE_SEQ
    st, v, _ = validate_tach(ValidatorState(255), tach(1.0, seq=0), 1.0, TIMEOUT_S, FMT, seq_wrap=256)
    assert v is Verdict.OK
    st, v, _ = validate_tach(ValidatorState(3), tach(1.0, seq=250), 1.0, TIMEOUT_S, FMT, seq_wrap=256)
    assert v is Verdict.STALE_SEQ


@pytest.mark.parametrize("t", [NAN, INF, -INF])
def test_nonfinite_sample_time_is_never_fresh(t):
    assert _v(ValidatorState(), tach(t))[1] is Verdict.TIMEOUT
    assert validate_tach(ValidatorState(), tach(1.0), t, TIMEOUT_S, FMT)[1] is Verdict.TIMEOUT


@pytest.mark.parametrize("seq", [NAN, INF, 1.0, 2.5, True, -3, "7", None])
def test_non_integer_seq_is_rejected(seq):
    st, v, _ = _v(ValidatorState(4), tach(1.0, seq=seq))
    assert v is not Verdict.OK and st.last_seq == 4
    # and it is never "new" twice: the next real sample still advances from 4
    assert _v(st, tach(1.0, seq=5))[1] is Verdict.OK


@pytest.mark.parametrize("counts", [1.5, 1.0, True, NAN, -1, FMT.max_counts + 1, None])
def test_non_integer_counts_are_out_of_range(counts):
    assert _v(ValidatorState(), tach(1.0, counts=counts))[1] is Verdict.RANGE


@pytest.mark.parametrize("sign", [True, 1.0, NAN, 2, -1])
def test_non_integer_sign_is_out_of_range(sign):
    assert _v(ValidatorState(), tach(1.0, sign=sign))[1] is Verdict.RANGE


def test_out_of_order_attitude_seq_is_rejected():
    fs = vehicle_fsw()
    tachs = [tach(0.0, counts=0, seq=0)] * 3
    seen = []
    for k, seq in enumerate((5, 6, 5, 7)):
        t = 0.5 * k
        att = AttitudeSample(t, (0.001, 0.0, 0.0, 1.0), W0, seq, SampleStatus.OK)
        fs.step(CycleInputs(t, [x._replace(t_s=t, seq=k) for x in tachs], att, None, None, [None] * 3))
        seen.append([e[2] for e in fs.events.drain()].count("ATT_REJECTED"))
    assert seen == [0, 0, 1, 0]
    assert fs.last_att_seq == 7
