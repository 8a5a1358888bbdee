"""The CiA 402 driver against public vendor dictionaries (tests/data/eds, unmodified).

The emulated drive presents each EDS with its default values; the driver boots from the same
EDS. Bench runs go through the CLI (``rwdither bench --emulated can --eds FILE``) with the
shortest reversal that still reverses; the rest are lockstep rigs on python-can ``virtual``.
"""
from __future__ import annotations

import json
import math
import re
import struct
import subprocess
import sys
import time
import uuid
from pathlib import Path

import can
import canopen
import numpy as np
import pytest
from rwdither.drivers import cia402 as C
from rwdither.drivers.base import DriverError
from rwdither.drivers.canopen_wheel import CanopenWheel, can_params
from rwdither.fsw import config
from rwdither.fsw.clock import SimClock
from rwdither.fsw.errors import ExitCode
from rwdither.fsw.interfaces import WheelCommand
from rwdither.sim.cia402_drive import SimCia402Drive

canopen.Network.NOTIFIER_CYCLE = 0.01
REPO = Path(__file__).resolve().parents[1]
EDS_DIR = REPO / "tests" / "data" / "eds"
TORQUE_EDS = sorted(p for p in EDS_DIR.glob("*.eds") if not p.name.startswith("faulhaber"))
POSITION_ONLY_EDS = EDS_DIR / "faulhaber_MCDC3006_605.3150.68-B.eds"
NANOTEC = EDS_DIR / "nanotec_C5-E-2-09.eds"
SEVCON = EDS_DIR / "sevcon_Gen4_pc0x07013041_rev0x0001000d.eds"
CFG = config.load()
NODE = 5
DT = 0.01


def test_the_test_data_is_what_sources_md_says():
    text = (EDS_DIR / "SOURCES.md").read_text()
    files = sorted(EDS_DIR.glob("*.eds"))
    assert len(TORQUE_EDS) >= 3 and POSITION_ONLY_EDS in files
    vendors = set()
    for f in files:
        assert f"`{f.name}`" in text
        od = canopen.import_od(str(f), NODE)
        modes = od[C.SUPPORTED_DRIVE_MODES].default
        has_torque = bool(modes & C.SUPPORTED_MODES_BITS) and C.TARGET_TORQUE in od
        assert has_torque == (f in TORQUE_EDS), f.name
        if has_torque:
            vendors.add(re.sub(r"\s+", " ", str(od.device_information.vendor_name)).split()[0])
    assert len(vendors) >= 2


def _bench(eds: Path, tmp_path: Path, *extra: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "rwdither.tools.cli", "bench", "--emulated", "can", "--eds",
                           str(eds), "--experiment", "reversal", "--json", "--duration", "1.5", "--rate", "0.1",
                           "--out", str(tmp_path / "out"), *extra],
                          capture_output=True, text=True, cwd=REPO, timeout=300)


@pytest.mark.parametrize("eds", TORQUE_EDS, ids=lambda p: p.stem)
def test_vendor_drive_runs_a_reversal_without_faults(eds, tmp_path):
    r = _bench(eds, tmp_path)
    assert r.returncode == 0, r.stderr
    m = json.loads(r.stdout)
    assert m["faults"] == 0 and m["ended_in_safe"] == []
    for case, v in m["cases"].items():
        assert v["cycles"] > 0 and v["min_rate_rad_s"] < 0.0 < v["max_rate_rad_s"], case   # it reversed


@pytest.mark.parametrize("eds", TORQUE_EDS, ids=lambda p: p.stem)
def test_the_emulated_bench_configures_a_torque_mode_the_drive_offers(eds):
    modes = canopen.import_od(str(eds), NODE)[C.SUPPORTED_DRIVE_MODES].default
    bus = can.Bus(interface="virtual", channel=f"modes-{uuid.uuid4().hex[:10]}", receive_own_messages=False)
    try:
        mode = SimCia402Drive(bus, NODE, CFG.wheel, eds_path=str(eds)).torque_mode
    finally:
        bus.shutdown()
    assert modes >> C.MODE_SUPPORT_BIT[C.MODES[mode]] & 1
    assert mode == "cst" or not modes >> C.MODE_SUPPORT_BIT[C.MODE_CYCLIC_SYNC_TORQUE] & 1


def test_position_only_eds_is_refused_before_the_bus_naming_the_torque_mode(tmp_path):
    r = _bench(POSITION_ONLY_EDS, tmp_path)
    assert r.returncode == ExitCode.BAD_INPUT
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "no torque mode" in lines[0] and "0x6502" in lines[0], r.stderr
    assert POSITION_ONLY_EDS.name in lines[0] and "lacks 0x6071 (target torque)" in lines[0]


def _cut(text: str, index: str) -> str:
    return re.sub(rf"\[{index}\][^\[]*", "", text)


BAD_EDS = {
    "empty": (lambda t: "", "the file is empty"),
    "duplicated_section": (lambda t: t + "\n[6041]\nParameterName=again\n", "section [6041] appears twice"),
    "no_6077": (lambda t: _cut(t, "6077"), "lacks 0x6077 (torque actual value)"),
    "bad_datatype": (lambda t: re.sub(r"(\[6071\][^\[]*?DataType=)\S+", r"\g<1>0x0009", t),
                     "0x6071 (target torque) has DataType 0x0009"),
    "truncated": (lambda t: t[:len(t) // 3].rsplit("=", 1)[0], "not a key=value line"),
}


@pytest.mark.parametrize("case", sorted(BAD_EDS))
def test_bad_eds_is_one_line_exit_2_before_any_bus(tmp_path, case):
    """``rwdither bench --emulated can --eds FILE`` and a bench config's ``can.eds`` (the real drive
    path): one line naming the file and what is wrong, exit 2, nothing started."""
    edit, expect = BAD_EDS[case]
    eds = tmp_path / "drive.eds"
    eds.write_text(edit(Path(C.default_eds_path()).read_text()))
    r = _bench(eds, tmp_path)
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert r.returncode == ExitCode.BAD_INPUT, r.stderr
    assert len(lines) == 1 and str(eds) in lines[0] and expect in lines[0], r.stderr
    assert "Traceback" not in r.stderr and not (tmp_path / "out").exists()
    cfg = tmp_path / "bench.yaml"
    cfg.write_text("can:\n  interface: socketcan\n  channel: rwdither-no-such-bus\n  eds: drive.eds\n")
    r = subprocess.run([sys.executable, "-m", "rwdither.tools.cli", "bench", str(cfg), "--experiment", "reversal",
                        "--duration", "1", "--out", str(tmp_path / "out2")], capture_output=True, text=True,
                       cwd=REPO, timeout=120)
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert r.returncode == ExitCode.BAD_INPUT, r.stderr
    assert len(lines) == 1 and "drive.eds" in lines[0] and expect in lines[0], r.stderr


# ------------------------------------------------------------------------------------------------
# lockstep rigs
# ------------------------------------------------------------------------------------------------
class Rig:
    def __init__(self, eds: Path | None = None, heartbeat_clock: str = "sync", **over):
        self.channel = f"vendor-{uuid.uuid4().hex[:10]}"
        self.drive_bus = can.Bus(interface="virtual", channel=self.channel, receive_own_messages=False)
        self.sniff = can.Bus(interface="virtual", channel=self.channel, receive_own_messages=False)
        self.drive = SimCia402Drive(self.drive_bus, NODE, CFG.wheel, eds_path=str(eds) if eds else None,
                                    heartbeat_clock=heartbeat_clock)
        self.drive.start()
        self.params = can_params({"channel": self.channel, "node_id": NODE, "eds": str(eds) if eds else "",
                                  **over})
        self.wheel = CanopenWheel(self.params, CFG.tach_format(), SimClock(), threaded=False)
        self.k = 0

    def run(self, n: int, cmd_at=None) -> None:
        for _ in range(n):
            if cmd_at is not None:
                self.wheel.write_command(cmd_at(self.k * DT))
            self.wheel.cycle_once(self.k * DT)
            self.k += 1

    def frames(self) -> list[can.Message]:
        out = []
        while (m := self.sniff.recv(timeout=0.0)) is not None:
            out.append(m)
        return out

    def close(self) -> None:
        try:
            self.wheel.stop()
        finally:
            self.drive.stop()
            self.drive_bus.shutdown()
            self.sniff.shutdown()


@pytest.fixture
def rig():
    made = []

    def make(*a, **k):
        r = Rig(*a, **k)
        made.append(r)
        return r
    yield make
    for r in made:
        r.close()


def test_eds_missing_a_mapped_object_is_refused_naming_it(rig, tmp_path):
    text = Path(C.default_eds_path()).read_text()
    cut = re.sub(r"\[6077\][^\[]*", "", text).replace("21=0x6077\n", "")
    eds = tmp_path / "no6077.eds"
    eds.write_text(cut)
    with pytest.raises(C.EdsError, match=r"0x6077 \(torque actual value\)"):
        rig(eds)                               # the emulated drive refuses it, before the bus
    with pytest.raises(C.EdsError, match=r"no6077.eds: lacks 0x6077 \(torque actual value\)"):
        CanopenWheel(can_params({"interface": "socketcan", "channel": "rwdither-no-such-bus", "eds": str(eds)}),
                     CFG.tach_format(), SimClock(), threaded=False)     # so does the driver, before opening it


def test_vendor_tpdo2_enabled_by_default_is_disabled_at_boot(rig):
    r = rig(NANOTEC)
    d = r.drive
    assert not d._load(0x1801, 1) & 0x80000000          # the vendor default: TPDO2 (position) valid
    r.wheel.start()
    assert 0x1801 in r.wheel.disabled_pdos and d._load(0x1801, 1) & 0x80000000
    r.frames()
    r.run(60)
    ids = {m.arbitration_id for m in r.frames()}
    assert C.COB_TPDO1 + NODE in ids and not ids & {0x280 + NODE, 0x380 + NODE, 0x480 + NODE}
    assert r.wheel.fault is None and r.wheel.counters["unexpected"] == 0


def test_vendor_sync_producer_default_is_stopped_at_boot(rig):
    r = rig(SEVCON, mode="tq", rated_torque_nm=CFG.wheel.motor_torque_limit_nm,
            torque_limit_nm=CFG.wheel.motor_torque_limit_nm)
    d = r.drive
    assert d._load(C.COB_ID_SYNC) == 0x40000080          # the vendor default: the drive generates SYNC
    r.wheel.start()
    assert d._load(C.COB_ID_SYNC) == 0x80
    r.run(20)
    assert r.wheel.fault is None


def test_writes_are_saturated_to_the_vendor_limits_the_emulated_drive_enforces(rig):
    r = rig(SEVCON, mode="tq", rated_torque_nm=CFG.wheel.motor_torque_limit_nm,
            torque_limit_nm=CFG.wheel.motor_torque_limit_nm)
    d = r.drive
    high = d._od(C.TORQUE_SLOPE).max
    assert high == 65535 and d._load(C.TORQUE_SLOPE) == 40000
    r.wheel.start()
    assert d._load(C.TORQUE_SLOPE) == high              # "the largest the object holds" is its HighLimit
    with pytest.raises(canopen.SdoAbortedError) as e:
        r.wheel.node.sdo.download(C.TORQUE_SLOPE, 0, struct.pack("<I", high + 1))
    assert e.value.code == C.SDO_ABORT_VALUE_TOO_HIGH and d._load(C.TORQUE_SLOPE) == high
    low = d._od(C.CYCLE_PERIOD).min
    with pytest.raises(canopen.SdoAbortedError) as e:
        r.wheel.node.sdo.download(C.CYCLE_PERIOD, 0, struct.pack("<I", low - 1))
    assert e.value.code == C.SDO_ABORT_VALUE_TOO_LOW
    r.run(20)
    assert r.wheel.fault is None


def test_informational_emcy_is_counted_not_fatal(rig):
    r = rig()
    r.wheel.start()
    r.run(5)
    r.drive.emit_emcy(0x8120)                 # CAN in error passive mode: informational by default
    r.run(5)
    assert r.wheel.fault is None and r.wheel.counters["emcy_info"] == 1 and r.wheel.emcy_counts[0x8120] == 1
    r.drive.emit_emcy(0x2310)                 # continuous over-current: fatal
    r.run(3)
    assert r.wheel.fault == "emcy:0x2310"


def test_emcy_informational_list_is_configurable(rig):
    r = rig(emcy_informational="0x23xx")
    r.wheel.start()
    r.run(3)
    r.drive.emit_emcy(0x2310)
    r.drive.emit_emcy(0x8120)
    r.run(3)
    assert r.wheel.counters["emcy_info"] == 1 and r.wheel.fault == "emcy:0x8120"


@pytest.mark.parametrize("reset", [False, True])
def test_emcy_at_boot_is_reported_by_start(rig, reset):
    r = rig()
    d = r.drive

    def on_mode_write(index, subindex, od, data):
        if index == C.MODES_OF_OPERATION:
            d.emit_emcy(0x4310)               # excess temperature, while the master is booting
            if reset:
                d.emit_emcy(C.EMCY_ERROR_RESET, 0)
    d.node.add_write_callback(on_mode_write)
    if reset:
        r.wheel.start()
        assert [c for c, _ in r.wheel.boot_emcy] == [0x4310, 0] and r.wheel.fault is None
    else:
        with pytest.raises(DriverError, match=r"EMCY 0x4310 .*during boot"):
            r.wheel.start()


def test_no_heartbeat_emcy_after_stop(rig):
    r = rig(heartbeat_clock="wall")
    r.wheel.start()
    t_end = time.monotonic() + 0.5
    while time.monotonic() < t_end:          # real time: the drive's consumer sees our heartbeat
        r.run(1)
        time.sleep(0.005)
    assert r.drive._consumer_node == 1
    r.wheel.stop()
    r.frames()
    time.sleep(2.5 * r.params.heartbeat_timeout_s + 0.3)
    emcy = [m for m in r.frames() if m.arbitration_id == C.COB_EMCY + NODE]
    assert r.drive._consumer_node is None
    assert not [m for m in emcy if C.decode_emcy(bytes(m.data))[0] == C.EMCY_HEARTBEAT]


def _fit_amplitude(t: np.ndarray, y: np.ndarray, w: float) -> float:
    a = np.column_stack([np.sin(w * t), np.cos(w * t), np.ones_like(t)])
    coef, *_ = np.linalg.lstsq(a, y, rcond=None)
    return float(math.hypot(coef[0], coef[1]))


@pytest.mark.parametrize("mode", ["tq", "cst"])
@pytest.mark.parametrize("eds", [None, NANOTEC], ids=["project", "nanotec"])
def test_dither_at_22_rad_s_reaches_the_motor(rig, mode, eds):
    amp, w = 0.014, 22.0
    r = rig(eds, mode=mode, rated_torque_nm=CFG.wheel.motor_torque_limit_nm,
            torque_limit_nm=CFG.wheel.motor_torque_limit_nm)
    r.wheel.start()
    d = r.drive
    if mode == "tq" and d._has(C.TORQUE_SLOPE):
        assert d._load(C.TORQUE_SLOPE) >= 0x7FFFFFFF     # the largest slope the object holds
    if mode == "cst":
        assert d._load(C.INTERPOLATION_PERIOD, 1) * 10.0 ** d._load(C.INTERPOLATION_PERIOD, 2) == pytest.approx(DT)
    ts, ys = [], []

    def cmd(t):
        return WheelCommand(t, 0.0, 1, dither_enabled=True, dither_amplitude_nm=amp, dither_freq_rad_s=w)
    for _ in range(200):
        r.run(1, cmd_at=cmd)
        ts.append((r.k - 1) * DT)
        ys.append(d.applied_torque_nm)
    t, y = np.array(ts[20:]), np.array(ys[20:])
    assert _fit_amplitude(t, y, w) == pytest.approx(amp, rel=0.05)
    assert r.wheel.fault is None


def test_tq_with_the_drive_default_slope_would_not_reach_it(rig):
    """The check above can fail: a 100 per-mille/s slope (the Nanotec default) flattens the dither."""
    r = rig(NANOTEC, mode="tq", torque_slope_permille_s=100, rated_torque_nm=CFG.wheel.motor_torque_limit_nm)
    r.wheel.start()
    ys = []
    for _ in range(200):
        r.run(1, cmd_at=lambda t: WheelCommand(t, 0.0, 1, dither_enabled=True, dither_amplitude_nm=0.014,
                                               dither_freq_rad_s=22.0))
        ys.append(r.drive.applied_torque_nm)
    assert max(abs(v) for v in ys[20:]) < 0.5 * 0.014


def test_cst_drive_not_following_is_a_fault(rig):
    r = rig()
    r.wheel.start()
    r.run(5)
    assert r.wheel.fault is None
    r.drive._store(C.INTERPOLATION_PERIOD, 1, 1)      # the drive's own 1 ms: bit 12 drops
    r.run(5)
    assert r.wheel.fault == "drive_not_following" and r.wheel.counters["not_following"] >= 3


def test_torque_scale_from_rated_current_and_refusal_without_any(rig):
    r = rig(NANOTEC, rated_torque_nm=0.0, torque_constant_nm_per_a=0.1)
    r.wheel.start()
    assert r.wheel.rated_torque_nm == pytest.approx(r.drive.rated_torque_nm, rel=1e-3)
    r2 = rig(EDS_DIR / "yiyou_EuServo_V1.4.eds", rated_torque_nm=0.0)
    with pytest.raises(DriverError, match=r"no torque scale: .*0x6076.*can.rated_torque_nm.*0x6075"):
        r2.wheel.start()


def test_velocity_unit_from_the_drives_si_unit(rig):
    r = rig(NANOTEC)
    r.wheel.start()
    assert (r.wheel.params.velocity_unit, r.wheel.params.velocity_scale) == ("rpm", 1.0)


def test_can_eds_is_relative_to_the_bench_config(tmp_path):
    from rwdither.fsw.config import ConfigError
    from rwdither.harness.bench import load_bench
    (tmp_path / "drive").mkdir()
    (tmp_path / "drive" / "d.eds").write_text(NANOTEC.read_text())
    cfg = tmp_path / "bench.yaml"
    cfg.write_text("can:\n  eds: drive/d.eds\n")
    b = load_bench(str(cfg))
    assert b["raw"]["can"]["eds"] == str(tmp_path / "drive" / "d.eds")
    cfg.write_text("can:\n  eds: drive/none.eds\n")
    with pytest.raises(ConfigError, match="can.eds"):
        load_bench(str(cfg))
