"""Property-based tests (hypothesis): the flight step and the byte/frame decoders on arbitrary input.

- ``FlightSoftware.step`` (REQ APP-004): any floats (NaN, infinities, huge), any ints, ``None``
  samples, lists of the wrong length, any statuses: no exception, no command field non-finite, no
  command beyond the torque limit, and every record goes through the project's writer
  (``record_row`` + ``TelemetryLogWriter.write_row``) and back through ``read_log``;
- the NSP decoder, the torque-sensor frame decoder and the CAN frame decoder: any bytes, split
  anywhere, never raise and never reach their internal-error paths; the NSP and torque decoders
  give the same frames and counters however the stream is chunked.

The example counts are kept small (the whole file runs in well under 30 s on one core).
"""
from __future__ import annotations

import logging
import math

import can
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from rwdither.drivers.can_decoder import CanFrameDecoder
from rwdither.drivers.canopen_wheel import can_params
from rwdither.drivers.nsp import NspDecoder
from rwdither.drivers.nsp import encode_packet as nsp_packet
from rwdither.drivers.torque_protocol import FrameDecoder, encode_sample
from rwdither.fsw import config
from rwdither.fsw.app import FlightSoftware, FlightTables
from rwdither.fsw.interfaces import AttitudeSample, CycleInputs, SampleStatus, TachSample, TorqueSample
from rwdither.fsw.telemetry.channels import record_columns
from rwdither.fsw.telemetry.log import TelemetryLogWriter
from rwdither.fsw.telemetry.recorder import record_row
from rwdither.ground.logs import read_log

CFG = config.load()
LIMIT = CFG.controller.torque_limit_nm
SETTINGS = settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture,
                                                                           HealthCheck.too_slow])

# --- strategies ----------------------------------------------------------------------------------
any_float = st.floats(allow_nan=True, allow_infinity=True)
near = st.floats(-2.0, 2.0, allow_nan=False)
number = st.one_of(any_float, near, st.integers(), st.integers(-5, 5), st.booleans())
small_int = st.integers(-3, 5000)
int_like = st.one_of(st.integers(), small_int, any_float, st.booleans())
status = st.one_of(st.sampled_from(list(SampleStatus)), st.integers(-3, 9), st.integers())

tach = st.builds(TachSample, number, st.one_of(st.integers(0, 4095), int_like), st.one_of(st.integers(0, 1), int_like),
                 st.one_of(small_int, int_like), st.one_of(st.just(SampleStatus.OK), status))
att = st.builds(AttitudeSample, number, st.tuples(number, number, number, number).map(tuple),
                st.tuples(number, number, number), st.one_of(small_int, int_like),
                st.one_of(st.just(SampleStatus.OK), status))
torque = st.builds(TorqueSample, number, number, st.one_of(small_int, int_like), status)
maybe_list = lambda el, hi: st.one_of(st.none(), st.lists(el, max_size=hi))  # noqa: E731


@st.composite
def cycles(draw, n_wheels: int):
    """A few cycles of arbitrary inputs; cycle times mostly increasing (so the log parses as one),
    sometimes anything at all."""
    out = []
    t = draw(st.floats(-10.0, 1e3))
    for _ in range(draw(st.integers(1, 6))):
        t += draw(st.floats(0.0, 1.0))
        ts = draw(st.one_of(st.just(t), number))
        tachs = draw(st.lists(st.one_of(st.none(), tach, tach.map(lambda s, ts=ts: s._replace(t_s=ts))),
                              max_size=n_wheels + 2))
        inp = CycleInputs(ts, tachs, draw(st.one_of(st.none(), att)), draw(st.one_of(st.none(), torque)),
                          draw(maybe_list(number, n_wheels + 2)),
                          draw(maybe_list(st.one_of(st.none(), st.sampled_from(["", "fault", "x y"])),
                                          n_wheels + 2)))
        # the rate group's timing of the cycle (CycleRecord.slips, lag_s): any the recorder is given
        out.append((inp, draw(st.one_of(st.integers(0, 10), st.integers())), draw(number)))
    return out


def _check_outputs(out, n):
    assert len(out.commands) == n and len(out.wheels) == n
    for c in out.commands:
        for v in (c.t_s, c.torque_nm, c.dither_amplitude_nm, c.dither_freq_rad_s, c.dither_t0_s):
            assert type(v) is float and math.isfinite(v), c
        assert abs(c.torque_nm) + c.dither_amplitude_nm <= LIMIT * (1 + 1e-12), c
        assert not c.torque_nm or c.enable
    for w in out.wheels:
        for v in w:
            assert math.isfinite(v), w
    for e in out.att_err_rad:
        assert math.isfinite(e)


def _write_and_read(path, n, rows):
    """Rows through the writer; each run of strictly increasing t_s is one log, read back whole."""
    cols = record_columns(n)
    runs, cur = [], []
    for r in rows:
        if cur and not r[1] > cur[-1][1]:
            runs.append(cur)
            cur = []
        cur.append(r)
    runs.append(cur)
    for k, run in enumerate(runs):
        p = path / f"r{k}.log.csv"
        w = TelemetryLogWriter(p, {"kind": "property"}, cols, fsync_every=10_000, overwrite=True)
        for r in run:
            w.write_row(r)
        w.close()
        ld = read_log(p, allow_truncated=False)
        assert len(ld.data["cycle"]) == len(run)
        assert list(ld.data["cycle"]) == [r[0] for r in run]


FLIGHTS = {
    "bench": (FlightTables.from_config(CFG.with_case("offset_dither"), attitude=False), 1),
    "bench_fsw_dither": (FlightTables.from_config(CFG.with_case("offset_dither_fsw"), attitude=False), 1),
    "vehicle": (FlightTables.from_config(CFG.with_case("offset_dither")), 3),
    "vehicle_fsw_dither": (FlightTables.from_config(CFG.with_case("offset_dither_fsw")), 3),
}


def _run(name, inputs, tmp_path):
    tables, n = FLIGHTS[name]
    fs = FlightSoftware(tables, n)
    rows = []
    for inp, slips, lag in inputs:
        out = fs.step(inp)
        _check_outputs(out, n)
        rows.append(record_row(inp, out, n, slips, lag))
        fs.events.drain()
    _write_and_read(tmp_path, n, rows)
    assert math.isfinite(fs.last_t_s)


@pytest.mark.parametrize("name,n_wheels", [("bench", 1), ("bench_fsw_dither", 1), ("vehicle", 3),
                                            ("vehicle_fsw_dither", 3)])
@SETTINGS
@given(data=st.data())
def test_step_any_inputs(tmp_path, name, n_wheels, data):
    _run(name, data.draw(cycles(n_wheels)), tmp_path)


# --- decoders --------------------------------------------------------------------------------------
def _chunked(data: bytes, cuts: list[int]) -> list[bytes]:
    pos, out = 0, []
    for c in sorted(set(k % (len(data) + 1) for k in cuts)):
        out.append(data[pos:c])
        pos = c
    out.append(data[pos:])
    return out


nsp_frame = st.builds(lambda d, s, c, data: nsp_packet(d, s, c, data=data), st.integers(0, 255),
                      st.integers(0, 255), st.integers(0, 31),
                      st.one_of(st.binary(max_size=80), st.integers(0, 700).map(lambda n: b"\xc0\xdb" * (n // 2))))
nsp_stream = st.lists(st.one_of(nsp_frame, st.binary(max_size=40), st.sampled_from([b"\xc0", b"\xdb", b"\xc0\xc0"])),
                      max_size=8).map(b"".join)


@SETTINGS
@given(data=nsp_stream, cuts=st.lists(st.integers(0, 10_000), max_size=12), limit=st.sampled_from([64, 100, 512, 2048]))
def test_nsp_decoder_any_bytes_any_chunking(data, cuts, limit):
    whole, parts = NspDecoder(limit), NspDecoder(limit)
    a = whole.feed(data)
    b = [p for chunk in _chunked(data, cuts) for p in parts.feed(chunk)]
    assert a == b
    assert whole.counters == parts.counters
    assert whole.counters["internal_errors"] == 0
    for p in a:
        assert len(p.data) + 5 <= limit          # a decoded frame is never beyond the limit


torque_frame = st.builds(lambda q, t, v, s: encode_sample(q, t, v, s), st.integers(0, 65535), st.integers(0, 2**32 - 1),
                         st.floats(width=32, allow_nan=True, allow_infinity=True), st.integers(0, 255))
torque_stream = st.lists(st.one_of(torque_frame, st.binary(max_size=30), st.just(b"\x00")), max_size=10).map(b"".join)


@SETTINGS
@given(data=torque_stream, cuts=st.lists(st.integers(0, 10_000), max_size=12), synced=st.booleans())
def test_torque_frame_decoder_any_bytes_any_chunking(data, cuts, synced):
    whole, parts = FrameDecoder(synced), FrameDecoder(synced)
    a = whole.feed(data)
    b = [s for chunk in _chunked(data, cuts) for s in parts.feed(chunk)]
    assert [repr(x) for x in a] == [repr(x) for x in b]          # repr: a NaN torque equals itself
    assert whole.counters == parts.counters
    assert whole.pending <= 15


P = can_params()
FMT = CFG.tach_format()
can_msg = st.builds(
    lambda t, cob, data, ext, rtr, err: can.Message(timestamp=t, arbitration_id=cob, data=data, is_extended_id=ext,
                                                   is_remote_frame=rtr, is_error_frame=err),
    st.one_of(st.floats(0.0, 100.0), any_float), st.one_of(st.sampled_from([0x000, 0x080, 0x185, 0x285, 0x205,
                                                                             0x305, 0x585, 0x605, 0x705, 0x701,
                                                                             0x085, 0x186]),
                                                           st.integers(0, 0x7FF)),
    st.binary(max_size=8), st.booleans().map(lambda b: b and False), st.booleans(), st.booleans())


@SETTINGS
@given(msgs=st.lists(can_msg, max_size=30))
def test_can_frame_decoder_any_frames(msgs):
    d = CanFrameDecoder(P, FMT)
    log = logging.getLogger("rwdither.drivers.can_decoder")
    seen = []

    class _H(logging.Handler):
        def emit(self, record):
            if record.exc_info is not None:          # the catch-all's log.exception
                seen.append(record.getMessage())
    h = _H()
    log.addHandler(h)
    try:
        for m in msgs:
            d.feed(m)
            s = d.read_tach()
            assert isinstance(s.counts, int) and 0 <= s.counts <= FMT.max_counts
            d.read_drive_torque()
    finally:
        log.removeHandler(h)
    assert not seen, seen            # never the catch-all: every frame is handled or counted
