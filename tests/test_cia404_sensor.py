"""The CiA 404 torque sensor (drivers.cia404_sensor) and its emulated node, on a python-can virtual bus.

  C404-001 golden TPDOs (hand-worked bytes) decode to the stated torque and status
  C404-002 fuzzing: >= 10^5 mutated TPDOs through the decoder, and mutated frames through the
           driver's receive handlers: no exception escapes, every input is counted once
  C404-003 the boot reads the scaling (0x6131 prefix, 0x6132 decimal digits) over SDO; a config
           scale overrides it; a node that is not CiA 404, or absent, stops the boot
  C404-004 a silent sensor (TPDOs stopped) is ``silent`` at the ``stale_cycles``-th SYNC without a
           TPDO, and the bench ends in SAFE with zero torque within 4 control cycles (lost heartbeat: 6)
  C404-005 a lost heartbeat is ``heartbeat_lost`` within heartbeat_timeout_s + one heartbeat period
           and ends the same way; malformed frames are counted, a burst is a fault
  C404-006 the sensor's frames never reach the wheel's unexpected-frame supervision
  C404-007 the config loader (hypothesis): any mapping -> params or one ConfigError line
"""
from __future__ import annotations

import dataclasses
import math
import random
import struct
import uuid

import can
import canopen
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from rwdither.drivers import cia402 as C
from rwdither.drivers import cia404_sensor as S
from rwdither.drivers.base import DriverError
from rwdither.drivers.canopen_wheel import CanopenWheel
from rwdither.fsw import config
from rwdither.fsw.clock import SimClock
from rwdither.fsw.config import ConfigError
from rwdither.fsw.interfaces import Mode, SampleStatus, WheelCommand
from rwdither.harness import bench
from rwdither.harness.cia404 import build_cia404, emulated_section
from rwdither.sim.cia402_drive import SimCia402Drive
from rwdither.sim.cia404_sensor_device import SimCia404Sensor

FLIGHT = config.load()
INT32 = S.PdoLayout(S.AI_INPUT_PV_INT32, True)
INT16 = S.PdoLayout(S.AI_INPUT_PV_INT16, False)
REAL32 = S.PdoLayout(S.AI_INPUT_PV_REAL32, True)


# ------------------------------------------------------------------------------------------------
# C404-001 golden frames
# ------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("layout,data,scale,torque_nm,status", [
    # 0x9130 INTEGER32, 3 decimal digits of mN-m (1e-6 N-m per count): 12345 counts = 12.345 mN-m
    (INT32, bytes.fromhex("39300000" "00"), 1e-6, 0.012345, SampleStatus.OK),
    # -2500 counts = 0xFFFFF63C little-endian, status 0x02 positive overload -> an error sample
    (INT32, bytes.fromhex("3cf6ffff" "02"), 1e-6, -0.0025, SampleStatus.ERROR),
    # 0x7130 INTEGER16 without status, 2 decimal digits of N-m: 0xFF85 = -123 -> -1.23 N-m
    (INT16, bytes.fromhex("85ff"), 1e-2, -1.23, SampleStatus.OK),
    # 0x6130 REAL32 1.5 (0x3FC00000) in mN-m -> 1.5e-3 N-m
    (REAL32, bytes.fromhex("0000c03f" "00"), 1e-3, 1.5e-3, SampleStatus.OK),
])
def test_C404_001_golden_tpdo_frames(layout, data, scale, torque_nm, status):
    dec = S.PdoDecoder(layout, scale)
    torque, st_, _ = dec.feed(data)
    assert torque == pytest.approx(torque_nm, rel=1e-12, abs=1e-15)
    assert st_ == status
    assert dec.counters["frames"] == 1
    raw, bits = S.decode_pdo(data, layout)
    assert S.encode_pdo(raw, bits, layout) == data


def test_C404_001_unit_prefix_and_mapping_entries():
    assert S.unit_prefix(0xFD210000) == (-3, 0x21)          # milli, newton (CiA 303-2 layout)
    assert S.unit_prefix(0x00000000) == (0, 0)
    assert S.unit_prefix(0x03000000) == (3, 0)
    assert INT32.mapping(1) == [0x91300120, 0x61500108]       # 0x9130:01 32 bit, 0x6150:01 8 bit
    assert INT16.mapping(2) == [0x71300210]


@pytest.mark.parametrize("data,reason", [
    (b"", "bad_length"), (bytes(4), "bad_length"), (bytes(6), "bad_length"),
    (struct.pack("<f", math.nan) + b"\x00", "non_finite"), (struct.pack("<f", -math.inf) + b"\x00", "non_finite"),
])
def test_C404_001_bad_frames_are_named(data, reason):
    layout = REAL32 if reason == "non_finite" else INT32
    with pytest.raises(S.PdoError) as e:
        S.decode_pdo(data, layout)
    assert e.value.reason == reason


# ------------------------------------------------------------------------------------------------
# C404-002 fuzzing
# ------------------------------------------------------------------------------------------------
def _mutations(rng: random.Random, golden: list[bytes], n: int):
    for _ in range(n):
        m = rng.randrange(5)
        base = bytearray(rng.choice(golden))
        if m == 0:                                  # random bytes of a random length
            yield bytes(rng.getrandbits(8) for _ in range(rng.randrange(9)))
        elif m == 1:                                # bit flips
            for _ in range(rng.randrange(1, 4)):
                if base:
                    i = rng.randrange(len(base))
                    base[i] ^= 1 << rng.randrange(8)
            yield bytes(base)
        elif m == 2:                                # truncated / extended
            yield bytes(base[:rng.randrange(len(base) + 1)]) if rng.random() < 0.5 else bytes(base) + b"\x00"
        elif m == 3:                                # special floats in the PV
            v = rng.choice([math.nan, math.inf, -math.inf, 3.4e38, -0.0, 1e-45])
            yield struct.pack("<f", v) + bytes(base[4:])
        else:
            yield bytes(base)


@pytest.mark.parametrize("layout", [INT32, INT16, REAL32], ids=["int32", "int16", "real32"])
def test_C404_002_fuzzed_tpdos_never_raise_and_are_all_counted(layout):
    rng = random.Random(404 + layout.pv_object)
    golden = [S.encode_pdo(v, s, layout) for v, s in ((12345, 0), (-1, 2), (0, 0), (32767, 4))]
    dec = S.PdoDecoder(layout, 1e6 if layout is REAL32 else 1e-6)     # REAL32 x 1e6 can overflow
    n = 40_000
    ok = 0
    for data in _mutations(rng, golden, n):
        out = dec.feed(data)
        if out is not None:
            ok += 1
            assert math.isfinite(out[0])
    c = dec.counters
    assert c["frames"] == ok
    assert c["frames"] + c["bad_length"] + c["non_finite"] == n
    assert c["bad_length"] > 0 and ok > 0
    if layout is REAL32:
        assert c["non_finite"] > 0
    if layout.status:
        assert 0 < c["status_errors"] <= c["frames"]


class _Wheel:
    """Enough of a CanopenWheel for the sensor's receive handlers (no bus)."""

    class params:
        cycle_hz = 100.0
        node_id = 5

    network = None


def test_C404_002_fuzzed_frames_through_the_receive_handlers_are_counted():
    p = S.load_params({})
    clock = SimClock(0.0)
    sen = S.Cia404TorqueSensor(p, _Wheel(), clock, threaded=False)
    sen.decoder = S.PdoDecoder(sen.layout, 1e-6)
    sen._running = True
    sen._started_s = sen._last_hb_s = 0.0
    rng = random.Random(7)
    handlers = [sen._on_tpdo, sen._on_heartbeat, sen._on_emcy, sen._on_other]
    golden = [S.encode_pdo(100, 0, sen.layout), bytes([C.NMT_OPERATIONAL]), C.encode_emcy(0, 0, b""), b"\x01"]
    n = 20_000
    for i, data in enumerate(_mutations(rng, golden, n)):
        clock.advance(0.001)
        handlers[i % 4](0x186, bytearray(data), 0.0)
    c = sen.counters
    assert c["frames"] + c["malformed"] + c["heartbeat_rx"] + c["emcy"] + c["unexpected"] == n
    assert c["malformed"] > 0 and c["frames"] > 0 and c["unexpected"] == n // 4
    assert sen.fault is not None          # bursts of malformed frames (and EMCYs) latched a fault


# ------------------------------------------------------------------------------------------------
# a bus with the drive, the sensor node, the wheel master and the sensor driver
# ------------------------------------------------------------------------------------------------
class Bus:
    def __init__(self, section=None, *, prefix_exp=-3, decimal_digits=3, device_type=None, node=6,
                 fixed_mapping=False):
        canopen.Network.NOTIFIER_CYCLE = 0.01        # as EmulatedRig: notifiers stop in 10 ms, not 1 s
        self.clock = SimClock(0.0)
        ch = f"c404-{uuid.uuid4().hex[:10]}"
        self.bus = can.Bus(interface="virtual", channel=ch, receive_own_messages=False)
        wp = FLIGHT.wheel
        self.drive = SimCia402Drive(self.bus, 5, wp, cycle_hz=100.0, rated_torque_nm=wp.motor_torque_limit_nm)
        self.drive.start()
        self.dev = SimCia404Sensor(self.drive.network, node, lambda: self.drive.wheel.reaction_torque_nm,
                                   prefix_exp=prefix_exp, decimal_digits=decimal_digits, fixed_mapping=fixed_mapping)
        if device_type is not None:
            self.dev.store(C.DEVICE_TYPE, device_type)
        self.dev.start()
        from rwdither.drivers.canopen_wheel import can_params
        p = can_params({"channel": ch, "node_id": 5, "rated_torque_nm": wp.motor_torque_limit_nm,
                        "torque_limit_nm": wp.motor_torque_limit_nm})
        self.wheel = CanopenWheel(p, FLIGHT.tach_format(), self.clock, threaded=False)
        self.wheel.start()
        # a shorter lockstep wait: the silent-sensor tests wait it out once
        self.sensor = build_cia404(section or emulated_section(), self.wheel, self.clock, threaded=False,
                                   lockstep_wait_s=0.5)
        self.k = 0

    def tick(self, n=1):
        for _ in range(n):
            t = self.k * 0.01
            self.clock.sleep_until(t)
            self.wheel.cycle_once(t)
            self.sensor.poll()
            self.k += 1

    def close(self):
        for fn in (self.sensor.stop, self.wheel.stop, self.dev.stop, self.drive.stop, self.bus.shutdown):
            try:
                fn()
            except Exception:  # noqa: BLE001 - teardown
                pass


@pytest.fixture
def make_bus():
    made = []

    def make(*a, **kw):
        b = Bus(*a, **kw)
        made.append(b)
        return b
    yield make
    for b in made:
        b.close()


# ------------------------------------------------------------------------------------------------
# C404-003 boot
# ------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("prefix,digits,pv_object,scale", [
    (-3, 3, 0x9130, 1e-6), (-3, 1, 0x7130, 1e-4), (-3, 3, 0x6130, 1e-3), (0, 5, 0x9130, 1e-5)])
def test_C404_003_scaling_read_over_sdo_at_boot(make_bus, prefix, digits, pv_object, scale):
    b = make_bus(emulated_section(pv_object=pv_object, status=pv_object != 0x7130),
                 prefix_exp=prefix, decimal_digits=digits)
    b.sensor.start()
    assert b.sensor.scale_nm_per_count == pytest.approx(scale, rel=1e-12)
    assert b.sensor.prefix_exp == prefix and b.sensor.unit_code == 0x21
    # the device took the mapping asked for and sends it every SYNC
    assert b.dev._mapping() == S.PdoLayout(pv_object, pv_object != 0x7130).mapping(1)
    b.wheel.write_command(WheelCommand(0.0, 0.05, 0, enable=True))
    b.tick(20)
    s = b.sensor.last_sample
    assert s is not None and s.status == SampleStatus.OK
    res = 1e-6 if pv_object == 0x6130 else scale           # REAL32: float precision of mN-m
    assert s.torque_nm == pytest.approx(b.drive.wheel.reaction_torque_nm, abs=0.5 * res + 1e-12)
    assert abs(s.torque_nm) > 10 * res
    assert b.sensor.counters["frames"] == 20 and b.sensor.fault is None


def test_C404_003_config_scale_and_offset_override_the_device(make_bus):
    b = make_bus(emulated_section(scale=2e-6, offset_nm=0.001))
    b.sensor.start()
    b.wheel.write_command(WheelCommand(0.0, 0.05, 0, enable=True))
    b.tick(10)
    assert b.sensor.scale_nm_per_count == 2e-6
    truth = b.drive.wheel.reaction_torque_nm
    assert b.sensor.last_sample.torque_nm == pytest.approx(2.0 * truth - 0.001, abs=3e-6)


def test_C404_003_a_fixed_mapping_is_used_when_it_is_the_configured_one(make_bus):
    b = make_bus(fixed_mapping=True)                 # fixed to 0x9130:01 + 0x6150:01, the default
    b.sensor.start()
    b.tick(5)
    assert b.sensor.counters["frames"] == 5 and b.sensor.fault is None
    assert b.dev.load(S.TPDO1_COMMUNICATION, 1) == C.COB_TPDO1 + 6          # enabled again


def test_C404_003_a_fixed_mapping_unlike_the_config_stops_the_boot(make_bus):
    b = make_bus(emulated_section(pv_object=0x6130), fixed_mapping=True)
    with pytest.raises(DriverError, match="torque_sensor.pv_object"):
        b.sensor.start()


def test_C404_003_a_node_that_is_not_cia404_stops_the_boot(make_bus):
    b = make_bus(device_type=0x00020192)            # a CiA 402 device type
    with pytest.raises(DriverError, match="not a CiA 404"):
        b.sensor.start()


def test_C404_003_an_absent_node_stops_the_boot(make_bus):
    b = make_bus(emulated_section(node_id=9))
    with pytest.raises(DriverError, match="SDO"):
        b.sensor.start()


def test_C404_003_config_refuses_the_drive_node_id_and_a_serial_wheel(make_bus):
    b = make_bus()
    with pytest.raises(ConfigError, match="torque_sensor.node_id"):
        build_cia404(emulated_section(node_id=5), b.wheel, b.clock, threaded=False)
    with pytest.raises(ConfigError, match="torque_sensor.kind"):
        build_cia404(emulated_section(), object(), b.clock, threaded=False)


# ------------------------------------------------------------------------------------------------
# C404-004 / 005 supervision, alone and on the bench
# ------------------------------------------------------------------------------------------------
def test_C404_004_silent_at_the_stale_cycles_th_sync(make_bus):
    b = make_bus()
    b.sensor.start()
    b.tick(10)
    assert b.sensor.fault is None
    b.dev.stop_tpdo()
    seen = []
    for _ in range(6):
        b.tick()
        seen.append(b.sensor.fault)
    n = b.sensor.params.stale_cycles
    assert seen[:n - 1] == [None] * (n - 1) and seen[n - 1] == "silent", seen
    assert b.sensor.read_torque() is None
    b.dev.resume_tpdo()
    b.tick()
    assert b.sensor.fault is None and b.sensor.counters["timeouts"] == 1


def test_C404_005_heartbeat_lost_within_its_timeout(make_bus):
    b = make_bus()
    b.sensor.start()
    b.tick(20)
    b.dev.stop_heartbeat()
    t_stop = b.clock.now_s()
    while b.sensor.fault is None and b.k < 200:
        b.tick()
    p = b.sensor.params
    assert b.sensor.fault == "heartbeat_lost"
    assert b.clock.now_s() - t_stop <= p.heartbeat_timeout_s + p.heartbeat_period_s + 0.011
    b.dev.resume_heartbeat()
    b.tick(20)
    assert b.sensor.fault == "heartbeat_lost"          # latched


def test_C404_005_malformed_frames_counted_and_a_burst_is_a_fault(make_bus):
    b = make_bus()
    b.sensor.start()
    b.tick(5)
    b.dev.send_malformed(2, "tpdo_dlc")
    b.dev.send_malformed(1, "heartbeat_dlc")
    b.tick(5)
    assert b.sensor.counters["malformed"] == 3 and b.sensor.fault is None
    b.dev.send_malformed(10, "emcy_dlc")
    b.tick(2)
    assert b.sensor.fault == "malformed_frames"
    assert b.wheel.counters["unexpected"] == 0 and b.wheel.counters["malformed"] == 0


@pytest.mark.parametrize("inject", ["stop_tpdo", "stop_heartbeat"])
def test_C404_004_bench_ends_in_safe_with_zero_torque(inject):
    r = bench.EmulatedRig(FLIGHT, "can", sensor_kind="cia404")
    r.start()
    try:
        loop = bench.BenchPhase(r, bench._phase_config(FLIGHT, "offset"))
        loop.run(1.0, lambda t, w: 0.02)
        assert loop.fsw.mode == Mode.CONTROL and loop.last_cmd.torque_nm > 0.0
        n0 = len(loop.records)
        getattr(r.node_device, inject)()
        loop.run(3.0, lambda t, w: 0.02)
        safe_at = next(i for i, rec in enumerate(loop.records[n0:]) if rec["mode"] == int(Mode.SAFE))
        # stated: the driver's detection time in control periods (rounded up), then the bench's
        # SENSOR_SILENT_CYCLES: stop_tpdo 3 SYNCs (30 ms) -> 1 + 3; stop_heartbeat at most one
        # heartbeat period + the timeout (0.45 s) -> 3 + 3
        p = r.sensor.params
        detect_s = (p.stale_cycles / r.drive_hz if inject == "stop_tpdo"
                    else p.heartbeat_period_s + p.heartbeat_timeout_s)
        stated = math.ceil(detect_s * FLIGHT.controller.rate_hz - 1e-9) + bench.BenchPhase.SENSOR_SILENT_CYCLES
        assert stated == (4 if inject == "stop_tpdo" else 6)
        assert safe_at + 1 <= stated, safe_at
        assert loop.last_cmd.torque_nm == 0.0 and not loop.last_cmd.enable
        assert r.drive.applied_torque_nm == 0.0
        assert r.sensor.fault in ("silent", "heartbeat_lost")
        assert r.backend.counters["unexpected"] == 0
    finally:
        r.close()


# ------------------------------------------------------------------------------------------------
# C404-007 config loader
# ------------------------------------------------------------------------------------------------
VALUES = st.one_of(st.none(), st.booleans(), st.integers(-2**40, 2**40), st.floats(allow_nan=True),
                   st.text(max_size=12), st.lists(st.integers(), max_size=3),
                   st.dictionaries(st.text(max_size=4), st.integers(), max_size=2))
KEYS = st.sampled_from(sorted(f.name for f in dataclasses.fields(S.Cia404SensorParams)) + ["bogus", "port"])


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.dictionaries(KEYS, VALUES, max_size=5))
def test_C404_007_any_mapping_gives_params_or_one_config_error(data):
    try:
        p = S.load_params(data)
    except ConfigError as e:
        msg = str(e)
        assert msg.startswith("torque_sensor") and "\n" not in msg and len(msg) < 600
        return
    assert p.pv_object in S.PV_OBJECTS and 1 <= p.node_id <= 127
    assert p.heartbeat_timeout_s > p.heartbeat_period_s and math.isfinite(p.scale)


@settings(max_examples=200, deadline=None)
@given(node_id=st.integers(1, 127), pv=st.sampled_from(sorted(S.PV_OBJECTS)), ch=st.integers(1, 254),
       stale=st.integers(1, 1000), hb=st.floats(0.01, 5.0), scale=st.floats(-1e3, 1e3, allow_nan=False))
def test_C404_007_valid_sections_load_as_given(node_id, pv, ch, stale, hb, scale):
    data = {"kind": "cia404", "node_id": node_id, "pv_object": pv, "channel": ch, "stale_cycles": stale,
            "heartbeat_period_s": hb, "heartbeat_timeout_s": 2 * hb + 0.01, "scale": scale}
    p = S.load_params(data)
    assert (p.node_id, p.pv_object, p.channel, p.stale_cycles, p.scale) == (node_id, pv, ch, stale, scale)


@pytest.mark.parametrize("over,key", [({"pv_object": 0x6100}, "pv_object"), ({"node_id": 0}, "node_id"),
                                      ({"heartbeat_timeout_s": 0.05}, "heartbeat_timeout_s"),
                                      ({"kind": "modbus"}, "kind"), ({"stale_cycles": 0}, "stale_cycles"),
                                      ({"scale": math.inf}, "scale")])
def test_C404_007_bad_values_name_their_key(over, key):
    with pytest.raises(ConfigError, match=f"torque_sensor.{key}"):
        S.load_params({"kind": "cia404", **over})
