"""Wheel profile ``rw4-12`` (drivers/rw4_12.py, sim/rw4_12_device.py, harness/wheel_rw4_12.py).

Golden frames from outside (tests/data/SOURCES.md): the PING address scan an RW4-12 owner logged,
that owner's log of a real wheel answering in its bootloader, and the public driver written from
the ICD run unmodified against ``rwdither emulate --wheel rw4-12`` (its wire recorded by
benchmarks/rw4_12_public_driver_capture.py). Lockstep (SimClock, ``loopback``) everywhere except
the two-process bench.
"""
from __future__ import annotations

import json
import math
import signal
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from emulator_proc import REPO, start_emulator, without_torque_sensor
from hypothesis import given, settings
from hypothesis import strategies as st
from rwdither.drivers import rw4_12 as rw
from rwdither.drivers.base import DriverError
from rwdither.drivers.nsp import NspDecoder
from rwdither.fsw import config
from rwdither.fsw.clock import SimClock
from rwdither.fsw.config import ConfigError
from rwdither.fsw.interfaces import SampleStatus, WheelCommand
from rwdither.harness import wheel_rw4_12, wheels
from rwdither.sim.nsp_wheel_device import FaultKind, FaultSpec, NspWheelDevice
from rwdither.sim.rw4_12_device import Rw412WheelDevice

DATA = Path(__file__).parent / "data"
CFG = config.load()
WHEEL = CFG.wheel
TACH = CFG.tach_format()
T = 0.02
LIMIT_NM = 0.2


def frame(hex_text: str) -> bytes:
    return bytes.fromhex(hex_text)


def lockstep(rate_rad_s: float = 0.0, faults=(), **over):
    clk = SimClock()
    dev = Rw412WheelDevice(None, WHEEL, rate_rad_s=rate_rad_s, faults=faults)
    tap = dev.loopback(clk)
    p = rw.Rw412Params.from_mapping({"port": "loopback", "torque_limit_nm": LIMIT_NM, **over})
    return clk, dev, tap, rw.Rw412Wheel(p, TACH, clk, threaded=False, transport=tap)


def run(w, t0_s: float, n: int, torque_nm: float = 0.0) -> float:
    w.write_command(WheelCommand(t0_s, torque_nm, 1))
    for k in range(n):
        w.cycle_once(t0_s + k * T)
    return t0_s + n * T


def written(tap) -> list:
    d = rw.decoder()
    pkts = [p for c in tap.written for p in d.feed(c)]
    assert d.bad_frames == 0
    return pkts


# ---------------------------------------------------------------------------------------------
# golden frames from the public sources
# ---------------------------------------------------------------------------------------------
def test_RW4_001_the_owners_ping_address_scan_decodes():
    """255 PING requests from host 0x02, one to every other address, as the owner's driver logged
    them (rw4_12_ping_scan.txt): each SLIP frame decodes to its logged packet, CRC good, and this
    codec encodes the same bytes (six of them need an escape)."""
    lines = [ln for ln in (DATA / "rw4_12_ping_scan.txt").read_text().splitlines() if not ln.startswith("#")]
    assert len(lines) == 255
    d = rw.decoder()
    dests = []
    for ln in lines:
        raw, wire = (frame(x) for x in ln.split("|"))
        (pkt,) = d.feed(wire)
        assert (pkt.src, pkt.command, pkt.poll, pkt.ack, pkt.data, pkt.spare) == (0x02, rw.Command.PING, True,
                                                                                 False, b"", 0)
        assert bytes((pkt.dest, pkt.src, pkt.control)) == raw[:3] and pkt.control == 0x80
        assert rw.encode_request(pkt.dest, 0x02, rw.Command.PING) == wire
        dests.append(pkt.dest)
    assert dests == [a for a in range(256) if a != 0x02]
    assert d.counters["frames"] == 255 and d.bad_frames == 0 and d.counters["garbage_bytes"] == 0
    assert sum(b"\xdb" in frame(ln.split("|")[1]) for ln in lines) == 6


def owner_log() -> list[tuple[str, bytes]]:
    return [(ln[0], frame(ln[2:])) for ln in (DATA / "rw4_12_owner_log.txt").read_text().splitlines()
            if ln[:1] in "<>"]


def test_RW4_001_a_real_wheel_acks_in_bit_5_and_echoes_the_poll_bit():
    """The owner's log of a real RW4-12 in its bootloader: the PING reply is an ACK with control 0xA0
    (poll echoed, ACK bit 5), the WRITE_FILE before INIT a NACK (0x88) with the request's data echoed;
    the rwdither-nsp decoder (ACK bit 6) would read both as NACKs."""
    (_, ping), (_, ping_reply), (_, write), (_, write_reply) = owner_log()
    d = rw.decoder()
    (req,) = d.feed(ping)
    (rep,) = d.feed(ping_reply)
    assert (req.dest, req.src, req.control) == (0x20, 0x11, 0x80)
    assert (rep.dest, rep.src, rep.control, rep.ack, rep.poll) == (0x11, 0x20, 0xA0, True, True)
    assert rep.data == b"Sinclair Interplanetary Bootloader 1.0.159 RW4-12 Reaction Wheel"
    (wreq,) = d.feed(write)
    (wrep,) = d.feed(write_reply)
    assert rw.parse_write_file(wreq.data) == (rw.File.COMMAND_VALUE, rw.Mode.IDLE, 0.0)
    assert (wrep.control, wrep.ack, wrep.data) == (0x88, False, wreq.data)
    assert rw.encode_request(0x20, 0x11, rw.Command.WRITE_FILE, rw.write_file_data(rw.Mode.IDLE, 0.0)) == write
    assert [p.ack for p in NspDecoder().feed(ping_reply + write_reply)] == [False, False]


def test_SIM_RW4_001_the_emulator_answers_the_owners_requests_byte_for_byte():
    """Fed the owner's two requests, the emulator (in its bootloader, as the wheel was) replies with
    exactly the bytes the real wheel sent."""
    dev = Rw412WheelDevice(None, WHEEL)
    log = owner_log()
    for (d_req, req), (d_rep, rep) in zip(log[::2], log[1::2], strict=True):
        assert (d_req, d_rep) == (">", "<")
        assert dev.handle_bytes(req, 0.0) == rep


def session() -> tuple[list[str], list[tuple[str, float, bytes]]]:
    calls, frames = [], []
    for ln in (DATA / "rw4_12_public_driver_session.txt").read_text().splitlines():
        if ln.startswith("# call: "):
            calls.append(ln[len("# call: "):])
        elif ln[:1] in "<>":
            d, t, hx = ln.split(" ", 2)
            frames.append((d, float(t), frame(hx)))
    return calls, frames


def test_RW4_008_the_public_driver_gets_its_acks_and_sees_the_speed_rise():
    """The public driver's recorded requests (rw4_12_public_driver_session.txt: ping, INIT, ping, read
    speed, current, inertia, VBUS, momentum, temperatures, set torque +0.05 N-m, 1 s, read speed and
    current, set idle twice) replayed at their times to a lockstep emulator at rest: every reply is
    an ACK (bit 5) of the request's command in the layout that driver parses (READ_FILE: the file
    echoed + float32), the non-telemetry replies equal the recorded ones byte for byte, and the
    speed read after 1 s of +0.05 N-m (above the 0.014 N-m coulomb friction) has risen. The
    recording itself says every call got its ACK."""
    calls, frames = session()
    assert len(calls) == 17 and all("ACK" in c for c in calls[:-1]), calls
    requests = [(t, f) for d, t, f in frames if d == ">"]
    recorded = [f for d, _, f in frames if d == "<"]
    assert len(requests) == len(recorded) == 17
    dev = Rw412WheelDevice(None, WHEEL)
    dreq, drep = rw.decoder(), rw.decoder()
    speeds = []
    for (t, req), rec in zip(requests, recorded, strict=True):
        out = dev.handle_bytes(req, t)
        (q,) = dreq.feed(req)
        (r,) = drep.feed(out)
        assert r.ack and r.poll and r.command == q.command and (r.src, r.dest) == (0x20, 0x11), rw.describe(r)
        assert r.control & 0x20 and not r.spare
        if q.command == rw.Command.READ_FILE:
            value = rw.parse_file_reply(r.data, q.data[0])        # struct '<Bf', the file echoed
            assert len(out) == len(rec)
            if q.data[0] == rw.File.SPEED:
                speeds.append(value)
        else:
            assert out == rec, (rw.describe(q), out.hex(" "), rec.hex(" "))
    assert speeds[0] == 0.0 and speeds[1] > 0.5, speeds
    assert dev.counters["nacks"] == 0 and dev.counters["requests"] == 17


# ---------------------------------------------------------------------------------------------
# parsers: any bytes -> a value or the one documented error
# ---------------------------------------------------------------------------------------------
@settings(max_examples=150, deadline=None)
@given(st.binary(max_size=12), st.integers(0, 255))
def test_RW4_009_payload_parsers_any_bytes(data, file):
    for fn, args in ((rw.parse_file_reply, (file,)), (rw.parse_write_file, ()), (rw.parse_init, ()),
                     (rw.parse_read_file, ())):
        try:
            v = fn(data, *args)
        except rw.PayloadError as e:
            assert "\n" not in str(e)
            continue
        if fn is rw.parse_file_reply:
            assert len(data) == 5 and data[0] == file and math.isfinite(v)


@settings(max_examples=100, deadline=None)
@given(st.lists(st.one_of(st.binary(max_size=40), st.sampled_from([
    rw.encode_request(0x20, 0x11, rw.Command.INIT, rw.init_data()),
    rw.encode_request(0x20, 0x11, rw.Command.READ_FILE, b"\x15"),
    rw.encode_request(0x20, 0x11, rw.Command.WRITE_FILE, rw.write_file_data(rw.Mode.TORQUE, 0.01)),
    rw.encode_request(0x20, 0x11, rw.Command.PEEK, b"\x00\x00"),
    rw.encode_request(0x21, 0x11, rw.Command.PING)])), max_size=12))
def test_SIM_RW4_002_emulator_any_bytes_never_raises_and_counters_add_up(chunks):
    """Any byte stream: the emulator never raises; every good frame is a request or foreign, every
    request to it with poll set gets exactly one reply (ACK or NACK)."""
    dev = Rw412WheelDevice(None, WHEEL)
    out = b"".join(dev.handle_bytes(c, 0.01 * i) for i, c in enumerate(chunks))
    c = dev.counters
    assert dev.decoder.counters["frames"] == c["requests"] + c["foreign"]
    replies = rw.decoder().feed(out)
    assert len(replies) == c["replies"] and all(r.src == 0x20 for r in replies)
    assert sum(not r.ack for r in replies) == c["nacks"]


@settings(max_examples=60, deadline=None)
@given(st.lists(st.binary(max_size=30), min_size=1, max_size=8))
def test_RW4_009_driver_cycle_survives_any_reply_bytes(replies):
    """A wheel answering anything: the cycle never raises, bad frames and payloads are counted, and
    a tach sample that is not OK repeats the last value."""
    clk, dev, tap, w = lockstep()
    w.start()
    c = w.counters
    booted = dict(c)
    it = iter(replies * 10)
    tap.device.handle_bytes = lambda data, t_s: next(it, b"")     # the wheel now says whatever comes
    run(w, 0.0, 5, 0.05)
    n = {k: c[k] - booted[k] for k in ("requests", "acks", "nacks", "timeouts", "dialect_errors")}
    assert c["cycle_errors"] == 0 and c["internal_errors"] == 0 and c["polls"] == 5
    assert n["requests"] == 15 + c["faults"]          # a fault's own IDLE at the cycle it latches
    assert n["acks"] + n["nacks"] + n["timeouts"] + n["dialect_errors"] <= n["requests"]
    s = w.read_tach()
    assert s.status in (SampleStatus.OK, SampleStatus.ERROR, SampleStatus.TIMEOUT)


# ---------------------------------------------------------------------------------------------
# the driver against its emulator
# ---------------------------------------------------------------------------------------------
def test_RW4_004_boot_and_RW4_005_cycle_on_the_wire():
    """Boot: PING, INIT 0x20050000, PING, READ_FILE inertia, READ_FILE speed, WRITE_FILE torque 0; then per
    cycle WRITE_FILE torque, READ_FILE speed, READ_FILE current. The float speed is quantized to
    the 12-bit tach the flight code reads, and kept unquantized for the high-rate log."""
    clk, dev, tap, w = lockstep(rate_rad_s=5.0)
    w.start()
    boot = written(tap)
    assert [p.command for p in boot] == [0, 1, 0, 7, 7, 8]
    assert rw.parse_init(boot[1].data) == 0x20050000 and boot[3].data == b"\x28" and boot[4].data == b"\x15"
    assert w.inertia_kg_m2 == pytest.approx(WHEEL.inertia_kg_m2, rel=1e-6) and w.identity == dev.ID_STRING.decode()
    tap.written.clear()
    run(w, 0.0, 50, 0.1)
    pkts = written(tap)
    assert [p.command for p in pkts[:3]] == [8, 7, 7] and [p.data for p in pkts[1:3]] == [b"\x15", b"\x1f"]
    assert rw.parse_write_file(pkts[0].data) == (0, rw.Mode.TORQUE, pytest.approx(0.1))
    assert w.drive_rate_rad_s == pytest.approx(dev.wheel.rate_rad_s, abs=1e-5) and w.drive_rate_rad_s > 5.0
    s = w.read_tach()
    assert s.status == SampleStatus.OK and (s.counts, s.sign) == TACH.encode(w.drive_rate_rad_s)
    assert w.read_drive_torque().torque_nm == pytest.approx(0.1, rel=1e-6)
    assert w.fault is None and w.counters["nacks"] == w.counters["timeouts"] == 0


@settings(max_examples=60, deadline=None)
@given(st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.sampled_from([LIMIT_NM, -LIMIT_NM,
                                                                                 LIMIT_NM * (1 + 1e-9)])))
def test_RW4_005_no_torque_above_the_limit_is_ever_written(torque_nm):
    clk, dev, tap, w = lockstep()
    w.start()
    tap.written.clear()
    run(w, 0.0, 2, torque_nm)
    vals = [rw.parse_write_file(p.data)[2] for p in written(tap) if p.command == rw.Command.WRITE_FILE]
    assert vals and all(math.isfinite(v) and abs(v) <= LIMIT_NM for v in vals), vals


def test_RW4_007_stop_sends_torque_0_then_idle():
    clk, dev, tap, w = lockstep()
    w.start()
    run(w, 0.0, 3, 0.1)
    tap.written.clear()
    w.stop()
    w.stop()
    modes = [rw.parse_write_file(p.data)[1:] for p in written(tap)]
    assert modes == [(rw.Mode.TORQUE, 0.0), (rw.Mode.IDLE, 0.0)] and dev.mode_code == rw.Mode.IDLE


@pytest.mark.parametrize("kind,fault,detail", [
    (FaultKind.DROP, "silent", "timeout"),
    (FaultKind.NACK, "errors", "nack"),
    (FaultKind.CORRUPT_CRC, "errors", "crc"),
])
def test_RW4_006_a_persistent_fault_latches_and_idles_the_wheel(kind, fault, detail):
    """From 0.2 s on every request is dropped / NACKed / CRC-corrupted: the driver counts, then
    latches its fault within the supervision limits and commands IDLE (the emulator keeps its last
    accepted mode when it cannot hear: drop)."""
    clk, dev, tap, w = lockstep(faults=[FaultSpec(kind, start_s=0.2)])
    w.start()
    run(w, 0.0, 25, 0.1)
    assert (w.fault, w.fault_detail) == (fault, detail)
    assert w.last_setpoint_nm == 0.0 and w.read_tach().status != SampleStatus.OK
    if kind is not FaultKind.DROP:
        assert w.counters["nacks" if kind is FaultKind.NACK else "crc_errors"] >= 5
    w.clear_fault()
    dev.clear_faults()
    run(w, 1.0, 3, 0.1)
    assert w.fault is None and dev.mode_code == rw.Mode.TORQUE


def test_RW4_006_a_transient_delay_is_counted_and_survived():
    clk, dev, tap, w = lockstep(faults=[FaultSpec(FaultKind.DELAY, start_s=0.1, count=2, delay_s=0.05)])
    w.start()
    run(w, 0.0, 20, 0.05)
    assert w.fault is None and w.counters["timeouts"] == 2 and w.counters["late_replies"] == 2


def test_SIM_RW4_003_stuck_freezes_every_file_the_driver_reads():
    """``stuck``: READ_FILE values frozen at the fault's start while the wheel spins up. The dialect
    has no sample counter, so the driver cannot tell (docs/wheels.md): its tach stays put."""
    clk, dev, tap, w = lockstep(faults=[FaultSpec(FaultKind.STUCK, start_s=0.1)])
    w.start()
    run(w, 0.0, 6, 0.2)
    frozen = w.drive_rate_rad_s
    run(w, 0.12, 20, 0.2)
    assert w.drive_rate_rad_s == frozen and dev.wheel.rate_rad_s > frozen + 0.5 and w.fault is None
    assert dev.counters["stuck"] >= 40


def test_RW4_004_refuses_the_rwdither_nsp_wheel_in_one_line_and_the_reverse():
    clk = SimClock()
    other = NspWheelDevice(None, WHEEL)
    p = rw.Rw412Params.from_mapping({"port": "loopback", "torque_limit_nm": LIMIT_NM})
    w = rw.Rw412Wheel(p, TACH, clk, threaded=False, transport=other.loopback(clk))
    with pytest.raises(DriverError) as e:
        w.start()
    msg = str(e.value)
    assert "\n" not in msg and "rwdither-nsp dialect" in msg and "bit 6 (0x40)" in msg and "PING" in msg, msg
    assert other.counters["requests"] == 1 and other.mode == "idle"           # never driven
    # the reverse: the rwdither-nsp driver against an RW4-12 (its replies keep the poll bit, ACK in bit 5)
    from rwdither.harness import wheel_rwdither_nsp as ns
    dev = Rw412WheelDevice(None, WHEEL)
    nw = ns.driver(ns.params({"port": "loopback", "torque_limit_nm": LIMIT_NM}), TACH, clk,
                   transport=dev.loopback(clk))
    with pytest.raises(DriverError) as e:
        nw.start()
    msg = str(e.value)
    assert "\n" not in msg and "ping failed" in msg and "another NSP dialect" in msg, msg
    assert "the poll bit echoed, ACK in bit 5" in msg and "serial_wheel.profile" in msg, msg
    assert dev.mode == "idle" and dev.counters["requests"] == 3


def test_RW4_004_refuses_an_nrwa_t6_wheel_in_one_line():
    """At the NRWA-T6's own address its PING reply is 5 binary bytes, not an RW4-12's ASCII name; at the
    RW4-12's address nothing answers: one line each, the wheel never driven."""
    from rwdither.harness import wheel_nrwa_t6 as t6
    for address, msg in ((0x01, "not the rw4-12 dialect: its PING reply is 5 bytes"),
                         (0x20, "PING failed (timeout) (no reply: wrong port, address or baud rate?)")):
        clk = SimClock()
        other = t6.emulated(WHEEL)
        p = rw.Rw412Params.from_mapping({"port": "loopback", "torque_limit_nm": LIMIT_NM, "address": address})
        with pytest.raises(DriverError) as e:
            rw.Rw412Wheel(p, TACH, clk, threaded=False, transport=other.loopback(clk)).start()
        assert msg in str(e.value) and "\n" not in str(e.value), str(e.value)


def test_RW4_004_rwdither_bench_exits_3_against_the_rwdither_nsp_wheel(tmp_path, capsys):
    """A bench config naming rw4-12 on a line where the rwdither-nsp emulator answers: exit 3, one line."""
    from rwdither.tools.cli import main
    dev, path = NspWheelDevice.open_pty(WHEEL)
    dev.start()
    try:
        cfg = tmp_path / "b.yaml"
        cfg.write_text(yaml.safe_dump({"bench": {"wheel_bus": "serial"}, "serial_wheel": {
            "port": path, "profile": "rw4-12", "torque_limit_nm": 0.5, **wheel_rw4_12.link_settings(115200)}}))
        rc = main(["bench", str(cfg), "--experiment", "reversal", "--out", str(tmp_path / "o")])
    finally:
        dev.stop()
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 3 and any("rwdither-nsp dialect" in ln for ln in err), err
    assert dev.counters["requests"] == 1


@pytest.mark.parametrize("over,msg", [
    ({"profile": "nrwa-t6"}, "serial_wheel.profile: 'nrwa-t6' is not rw4-12"),
    ({"reply_timeout_s": 0.007}, "serial_wheel.reply_timeout_s: 3 exchanges per poll"),
    ({"address": 0x11}, "serial_wheel.address: must differ"),
    ({"bogus": 1}, "serial_wheel.bogus: unknown key"),
])
def test_RW4_010_params_defaults_and_bad_fields_named(over, msg):
    p = rw.Rw412Params.from_mapping({"port": "x", "torque_limit_nm": 0.5})
    assert (p.baudrate, p.address, p.host_address, p.init_address, p.poll_hz) == (115200, 0x20, 0x11, 0x20050000, 50)
    with pytest.raises(ConfigError) as e:
        rw.Rw412Params.from_mapping({"port": "x", "torque_limit_nm": 0.5, **over})
    assert str(e.value).startswith(msg) and "\n" not in str(e.value)
    assert rw.Rw412Params.from_mapping({"port": "x", "torque_limit_nm": 0.5, "reply_timeout_s": 0.007,
                                        "torque_per_amp_nm_a": 0}).exchanges_per_poll == 2


def test_RW4_011_bus_budget_and_link_settings():
    b = rw.bus_budget(115200, rate_hz=5.0)
    assert b["total_bytes"] == 26 + 20 + 20 and b["poll_time_s"] == pytest.approx(66 * 10 / 115200)
    assert b["line_share"] == pytest.approx(5 * 66 * 10 / 115200)
    assert wheel_rw4_12.link_settings(115200) == {"poll_hz": 40.0, "reply_timeout_s": 0.0073}
    assert wheel_rw4_12.link_settings(19200)["torque_per_amp_nm_a"] == 0.0
    with pytest.raises(ValueError, match="9600 baud is too slow"):
        wheel_rw4_12.link_settings(9600)
    for baud in (115200, 38400, 19200):
        rw.Rw412Params.from_mapping({"port": "x", "torque_limit_nm": 0.5, **wheel_rw4_12.link_settings(baud)})


def test_RW4_012_emulated_bench_reversal_has_no_fault(tmp_path, capsys):
    from rwdither.tools.cli import main
    rc = main(["bench", "--emulated", "serial", "--wheel", "rw4-12", "--experiment", "reversal", "--duration", "2",
               "--no-calibration", "--json", "--out", str(tmp_path)])
    m = json.loads(capsys.readouterr().out)
    assert rc == 0 and m["faults"] == 0 and m["cycles"] > 0
    for name, c in m["cases"].items():
        assert c["faults"] == 0 and c["max_rate_rad_s"] > 0.0 > c["min_rate_rad_s"], (name, c)
    for lp in sorted(tmp_path.glob("bench_reversal_*.log.csv"))[:2]:
        assert main(["replay", str(lp), "--diff", "--json", "--out", str(tmp_path / "r")]) == 0
        assert json.loads(capsys.readouterr().out)["differences"] == 0


def test_RW4_013_bench_reversal_against_the_emulator_process(tmp_path):
    """``rwdither emulate --wheel rw4-12 --write-config`` and ``rwdither bench CFG`` in two processes,
    in real time over the pty: the profile is in the written config, each case reverses through
    zero, no fault, every request answered."""
    cfg = tmp_path / "bench.yaml"
    proc, lines = start_emulator(cfg, "--wheel", "rw4-12")
    try:
        assert any(ln.startswith("serial wheel (rw4-12, 115200 baud): /dev/") for ln in lines), lines
        doc = yaml.safe_load(without_torque_sensor(cfg).read_text())
        assert doc["serial_wheel"]["profile"] == "rw4-12" and doc["serial_wheel"]["poll_hz"] == 40.0
        r = subprocess.run([sys.executable, "-m", "rwdither.tools.cli", "bench", str(cfg), "--experiment",
                            "reversal", "--duration", "1.5", "--json", "--out", str(tmp_path / "o")],
                           capture_output=True, text=True, cwd=REPO, timeout=120)
    finally:
        proc.send_signal(signal.SIGTERM)
        out, _ = proc.communicate(timeout=15)
    assert r.returncode == 0, r.stderr
    m = json.loads(r.stdout)
    assert m["faults"] == 0 and m["cycles"] > 0, m
    for name, c in m["cases"].items():
        assert c["faults"] == 0 and c["max_rate_rad_s"] > 0.0 > c["min_rate_rad_s"], (name, c)
    counters = eval(next(ln for ln in out.splitlines() if ln.startswith("wheel: "))[len("wheel: "):])  # noqa: S307
    assert counters["requests"] > 0 and counters["replies"] == counters["requests"] and counters["nacks"] == 0


def test_RW4_014_the_profile_is_live_and_the_serial_default():
    assert wheels.has_module("rw4-12") and wheels.serial_module("rw4-12") is wheel_rw4_12
    assert wheels.DEFAULT_PROFILE["serial"] == "rw4-12" and wheels.profile(None, "serial") == "rw4-12"
    from rwdither.harness.bench import EmulatedRig
    rig = EmulatedRig(CFG, "serial", sensor=False)
    try:
        assert isinstance(rig.backend, rw.Rw412Wheel) and isinstance(rig.device, Rw412WheelDevice)
    finally:
        rig.close()
