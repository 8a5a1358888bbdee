"""Bench sessions against the in-process emulators (lockstep, simulated clock), over CAN and serial.

Tolerances are stated per test; the emulated wheel is the same Dahl model as the simulation, so the
differences come from the bench's own parts: the 100 Hz (CAN) / 50 Hz (serial) drive cycle, the drive's
velocity resolution re-quantized to the 12-bit tach, and the torque sensor's sampling of T_r.
"""
import argparse
import json
import math

import can
import pytest
from rwdither.drivers import cia402 as C
from rwdither.fsw import config
from rwdither.fsw.clock import SimClock
from rwdither.fsw.interfaces import Mode, SampleStatus, TachSample, TorqueSample
from rwdither.harness import bench
from rwdither.harness.simulation import run
from rwdither.sim.nsp_wheel_device import FaultKind
from rwdither.sim.wheel import WheelModel

FLIGHT = config.load()


def args(**kw):
    d = {"duration": None, "rate": 0.5, "start": 700.0}
    d.update(kw)
    return argparse.Namespace(**d)


def rig(bus):
    r = bench.EmulatedRig(FLIGHT, bus)
    r.start()
    return r


@pytest.fixture(scope="module")
def sim_ref():
    c = FLIGHT
    out = {}
    for case in ("uncompensated", "offset_dither"):
        out[case] = run(c.with_case(case).with_overrides({"scenario": {"duration_s": 840.0}}))[0].metrics
    return out


@pytest.mark.parametrize("bus", ["can", "serial"])
@pytest.mark.parametrize("case", ["uncompensated", "offset_dither"])
def test_HIL_001_zero_crossing_matches_simulation(bus, case, sim_ref):
    """The spacecraft around the emulated bench wheel reproduces rwdither sim: peak roll error within
    10 % and stuck time within 3 s (REQ HIL-003)."""
    r = rig(bus)
    try:
        res = bench.experiment_zero_crossing(r, FLIGHT, args(duration=120.0 if case == "uncompensated" else 90.0),
                                             None, case, "sensor")
    finally:
        r.close()
    m, ref = res["metrics"], sim_ref[case]
    assert m["crossed"]
    assert m["peak_roll_error_arcsec"] == pytest.approx(ref["peak_roll_error_arcsec"], rel=0.10)
    assert abs(m["stuck_s"] - ref["stuck_s"]) <= 3.0
    assert m["faults"] == 0


class _PureWheel:
    """The pure simulation of one bench wheel: the isolated Dahl wheel model (``sim.wheel.WheelModel``)
    behind the drive cycle's timing contract (the command written after cycle k-1 acts over
    [t_k, t_k+1); the sample of cycle k is the rate at t_k), with no bus, no drive electronics and no
    scaling: the exact rate, the torque unquantized, the electronics dither continuous."""

    def __init__(self, flight: config.Config) -> None:
        self.wheel = WheelModel(flight.wheel, 0.0, 1e-3)
        self.tach_format = flight.tach_format()
        self.fault = None
        self.drive_rate_rad_s = 0.0
        self._cmd = self._applied = None
        self._t = None
        self.seq = 0

    def start(self) -> None:
        pass

    def stop(self) -> None:
        pass

    def write_command(self, cmd) -> None:
        self._cmd = cmd

    def cycle_once(self, t_s: float) -> None:
        c = self._applied
        if self._t is not None and t_s > self._t:
            if c is None or not c.enable:
                self.wheel.advance(t_s - self._t, 0.0)
            else:
                self.wheel.advance(t_s - self._t, c.torque_nm, c.dither_amplitude_nm if c.dither_enabled else 0.0,
                                   c.dither_freq_rad_s, c.dither_t0_s)
        self._t = t_s
        self.seq += 1
        self.drive_rate_rad_s = self.wheel.rate_rad_s
        self._applied = self._cmd

    def read_tach(self) -> TachSample:
        counts, sign = self.tach_format.encode(self.drive_rate_rad_s)
        return TachSample(self._t, counts, sign, self.seq)

    def read_drive_torque(self) -> TorqueSample:
        return TorqueSample(self._t, self.wheel.motor_torque_nm, self.seq, SampleStatus.OK)


class _PureRig(bench.Rig):
    """``_PureWheel`` on a SimClock at the drive rate, with a perfect reaction-torque sensor."""

    def __init__(self, flight: config.Config, drive_hz: float) -> None:
        self.clock, self.lockstep, self.drive_hz = SimClock(0.0), True, drive_hz
        self.backend, self.sensor, self.loops = _PureWheel(flight), None, None
        self.truth = self.backend.wheel

    def tick(self, t_s: float) -> None:
        super().tick(t_s)
        self.backend.cycle_once(t_s)

    def torque_sample(self, source: str) -> TorqueSample:
        b = self.backend
        return TorqueSample(b._t, b.wheel.reaction_torque_nm, b.seq, SampleStatus.OK)


@pytest.fixture(scope="module")
def can_session():
    """A whole bench session over CAN: boot, then the reversal experiment (three cases), with every
    drive cycle traced: (t, TPDOs received, SYNCs sent, TPDOs the drive sent, drive state)."""
    r = rig("can")
    boot = {"drive_state": r.drive.state, "nmt": r.drive.nmt_state}
    trace = []
    tick = r.tick

    def traced(t_s):
        tick(t_s)
        trace.append((t_s, r.backend.counters["tpdo_rx"], r.backend.counters["sync_tx"],
                      r.drive.counters["tpdo_tx"], r.backend.drive_state))
    r.tick = traced
    try:
        res = bench.experiment_reversal(r, FLIGHT, args(duration=25.0), None)
    finally:
        r.close()
    return {"boot": boot, "trace": trace, "metrics": res["metrics"], "loops": list(r.loops)}


@pytest.fixture(scope="module")
def reversals(can_session):
    out = {"can": can_session["metrics"]}
    r = rig("serial")
    try:
        out["serial"] = bench.experiment_reversal(r, FLIGHT, args(duration=25.0), None)["metrics"]
    finally:
        r.close()
    return out


@pytest.fixture(scope="module")
def pure_reversal():
    r = _PureRig(FLIGHT, 100.0)
    r.start()
    try:
        return bench.experiment_reversal(r, FLIGHT, args(duration=25.0), None)["metrics"]
    finally:
        r.close()


@pytest.mark.parametrize("bus", ["can", "serial"])
def test_BEN_001_reversal_sticks_without_compensation_only(bus, reversals):
    c = reversals[bus]["cases"]
    assert c["uncompensated"]["stuck_s"] > 3.0
    assert c["offset"]["stuck_s"] < 1.0 and c["offset_dither"]["stuck_s"] < 1.0
    for v in c.values():
        assert v["min_rate_rad_s"] < -0.1        # every case went through zero
        assert v["faults"] == 0


def test_BEN_011_session_boots_runs_100hz_pdos_and_5hz_loop(can_session):
    """Boot ends in OPERATION ENABLED (NMT operational) and the drive stays there for the whole
    session; every simulated second carries 100 SYNCs, the drive sends 100 TPDOs and the master
    receives 100 +- 1 (a TPDO that misses its lockstep wait on a stalled host is counted in the
    next cycle, possibly the next second), and the flight code runs exactly 5 times."""
    assert can_session["boot"] == {"drive_state": C.State.OPERATION_ENABLED, "nmt": C.NMT_OPERATIONAL}
    trace = can_session["trace"]
    assert trace[0][4] == C.State.OPERATION_ENABLED       # the first TPDO after boot already says so
    assert all(st == C.State.OPERATION_ENABLED for *_, st in trace)
    t0, t_end = trace[0][0], trace[-1][0]
    n_sec = int(math.floor(t_end - t0))
    assert n_sec >= 60                          # three cases: spin-up + 25 s ramp each
    # counters after the last tick of each second [t0 + n, t0 + n + 1)
    last = {}
    for t, rx, sync, tx, _ in trace:
        last[int(math.floor(t - t0 + 1e-9))] = (rx, sync, tx)
    for n in range(1, n_sec):
        d = [a - b for a, b in zip(last[n], last[n - 1], strict=False)]
        assert d[1] == 100 and d[2] == 100, (n, d)
        assert 99 <= d[0] <= 101, (n, d)
    rx_total = trace[-1][1] - trace[0][1]
    assert abs(rx_total - (len(trace) - 1)) <= 2
    # the 5 Hz loop: within each phase (each restarts the schedule on its first drive cycle) one
    # flight step every 20 drive cycles, exactly 0.2 s apart
    for lp in can_session["loops"]:
        assert lp.decim == 20 and len(lp.records) == math.ceil(len(lp.hr) / 20) > 0
        dts = {round(b["t_s"] - a["t_s"], 9) for a, b in zip(lp.records, lp.records[1:], strict=False)}
        assert dts <= {0.2}
    ramps = [lp for lp in can_session["loops"] if lp.phase.startswith("ramp")]
    assert [len(lp.records) for lp in ramps] == [125] * 3          # 25 s at 5 Hz, per case


@pytest.mark.parametrize("case", bench.REVERSAL_CASES)
def test_BEN_012_reversal_sticks_as_in_the_pure_simulation(case, can_session, pure_reversal):
    """The same torque ramp through the same flight code, once over CAN against the emulated drive
    and once on the pure simulation (the isolated wheel model, ``_PureWheel``): the stuck time
    within 0.5 s and the time the rate first reaches zero within 0.05 s, uncompensated and
    compensated.

    Why these tolerances: the drive takes torque in per mille of its rated torque (0.5 mN-m steps,
    3.6 % of beta2) and reports velocity in 0.01 rpm, where the pure model has neither. The ramp
    rises by 1.7 beta2 / 25 s = 0.95 mN-m/s, so half a per-mille step moves the breakaway of a stuck
    wheel by ~0.26 s (measured: 0.23 s uncompensated); 0.5 s is two such half steps. The approach to
    zero is driven by the full ramp, not by a threshold, so it moves by less than one drive cycle
    (measured: 0 s); 0.05 s is five drive cycles, a quarter of a control period."""
    bus = can_session["metrics"]["cases"][case]
    ref = pure_reversal["cases"][case]
    assert abs(bus["stuck_s"] - ref["stuck_s"]) <= 0.5, (bus["stuck_s"], ref["stuck_s"])
    assert bus["crossing_s"] is not None and ref["crossing_s"] is not None
    assert abs(bus["crossing_s"] - ref["crossing_s"]) <= 0.05, (bus["crossing_s"], ref["crossing_s"])
    # the behaviour itself, in both: sticking only without compensation
    for m in (bus, ref):
        if case == "uncompensated":
            assert m["stuck_s"] > 3.0
        else:
            assert m["stuck_s"] < 1.0


def test_BEN_002_serial_and_can_backends_agree(reversals):
    """Same wheel, same experiment, either bus: stuck times within 1.5 s (the buses' cycle rates differ)."""
    for case in bench.REVERSAL_CASES:
        a = reversals["can"]["cases"][case]["stuck_s"]
        b = reversals["serial"]["cases"][case]["stuck_s"]
        assert abs(a - b) <= 1.5, case


def test_BEN_003_coastdown_rings_at_the_rest_frequency():
    r = rig("can")
    try:
        m = bench.experiment_coastdown(r, FLIGHT, args(rate=10.0, duration=30.0), None)["metrics"]
    finally:
        r.close()
    assert m["damped_freq_rad_s"] == pytest.approx(7.41, rel=0.02)
    assert m["decay_s"] == pytest.approx(8.4, abs=1.0)


def test_BEN_004_dither_sweep_relay_at_low_and_under_half_at_high_frequency():
    r = rig("serial")
    try:
        rows = bench.experiment_dither_sweep(r, FLIGHT, args(duration=25.0), None)["metrics"]["sweep"]
    finally:
        r.close()
    b2 = FLIGHT.wheel.beta2_nm
    assert rows[0]["peak_friction_nm"] == pytest.approx(b2, rel=0.1)
    assert rows[-1]["peak_friction_nm"] < 0.5 * b2


def test_BEN_005_drive_fault_puts_flight_code_in_safe_with_zero_torque():
    r = rig("can")
    try:
        loop = bench.BenchPhase(r, bench._phase_config(FLIGHT, "offset_dither"))
        loop.run(1.0, lambda t, w: 0.05)
        assert loop.fsw.mode == Mode.CONTROL and loop.last_cmd.torque_nm > 0.0
        r.drive.enter_fault(0x2310)
        loop.run(1.0, lambda t, w: 0.05)
        assert loop.fsw.mode == Mode.SAFE
        assert loop.last_cmd.torque_nm == 0.0 and not loop.last_cmd.enable
        assert r.drive.applied_torque_nm == 0.0
        assert loop.faults >= 1
    finally:
        r.close()


def test_BEN_006_cli_json_contract(tmp_path, capsys):
    from rwdither.tools.cli import main
    rc = main(["bench", "--emulated", "serial", "--experiment", "coastdown", "--duration", "25",
               "--out", str(tmp_path), "--json"])
    assert rc == 0
    d = json.loads(capsys.readouterr().out)
    assert {"cycles", "faults", "damped_freq_rad_s"} <= set(d)
    assert d["cycles"] > 0 and d["faults"] == 0
    assert list(tmp_path.glob("bench_coastdown_0.log.csv")) and list(tmp_path.glob("bench_coastdown_0.hr.csv"))
    rc = main(["bench", "--emulated", "can", "--experiment", "reversal", "--duration", "15", "--rate", "0.4",
               "--out", str(tmp_path), "--json"])
    d = json.loads(capsys.readouterr().out)
    assert rc == 0 and {"cycles", "faults", "stuck_s"} <= set(d)


def test_BEN_007_bench_config_errors_named(tmp_path, capsys):
    from rwdither.tools.cli import main
    p = tmp_path / "b.yaml"
    p.write_text("bench: {wheel_bus: usb}\n")
    assert main(["bench", str(p)]) == 2
    assert "bench.wheel_bus: must be one of" in capsys.readouterr().err
    p.write_text("bench: {wheel_bus: serial}\n")
    assert main(["bench", str(p)]) == 2
    assert "serial_wheel: missing section" in capsys.readouterr().err


def test_BEN_008_bench_log_replays_bit_for_bit(tmp_path, capsys):
    """A bench session's telemetry log, replayed through the flight code, gives zero differences."""
    from rwdither.tools.cli import main
    assert main(["bench", "--emulated", "can", "--experiment", "reversal", "--duration", "10",
                 "--out", str(tmp_path), "--json"]) == 0
    capsys.readouterr()
    logs = sorted(tmp_path.glob("bench_reversal_*.log.csv"))
    assert len(logs) == 6            # per case: the spin-up phase and the ramp phase
    for lp in logs:
        rc = main(["replay", str(lp), "--diff", "--json", "--out", str(tmp_path / "r")])
        d = json.loads(capsys.readouterr().out)
        assert rc == 0 and d["differences"] == 0 and d["cycles"] > 0, lp.name


def test_BEN_009_ctrl_c_zero_torque_disable_logs_flushed(tmp_path, monkeypatch, capsys):
    """Ctrl-C mid-experiment: exit 130, the drive ends with zero torque and disabled, every record
    written so far is in the log."""
    from rwdither.ground.logs import read_log
    from rwdither.tools.cli import main
    seen = {}

    def interrupted(rig, flight, args, prog):
        loop = bench.BenchPhase(rig, bench._phase_config(flight, "offset"))
        loop.run(2.0, lambda t, w: 0.05)
        seen["rig"], seen["n"] = rig, len(loop.records)
        raise KeyboardInterrupt
    monkeypatch.setattr(bench, "experiment_coastdown", interrupted)
    assert main(["bench", "--emulated", "can", "--experiment", "coastdown", "--out", str(tmp_path)]) == 130
    assert "interrupted" in capsys.readouterr().err
    drive = seen["rig"].drive
    assert drive.applied_torque_nm == 0.0 and drive.state.name != "OPERATION_ENABLED"
    log = read_log(tmp_path / "bench_coastdown_0.log.csv")
    assert log.n_records == seen["n"] > 0 and not log.truncated


def test_BEN_010_silent_torque_sensor_ends_in_zero_torque_garbage_survived():
    """Garbage on the sensor line is counted and survived; a sensor that goes silent is a fault within
    SENSOR_SILENT_CYCLES + 1 control cycles, and the flight code ends in SAFE with zero torque."""
    r = rig("can")
    try:
        loop = bench.BenchPhase(r, bench._phase_config(FLIGHT, "offset"))
        loop.run(1.0, lambda t, w: 0.02)
        r.sensor_device.inject_garbage(500)
        loop.run(1.0, lambda t, w: 0.02)
        assert r.sensor.counters["garbage_bytes"] > 0
        assert loop.fsw.mode == Mode.CONTROL and loop.last_cmd.torque_nm > 0.0
        n0 = len(loop.records)
        r.sensor_device.go_silent()
        loop.run(2.0, lambda t, w: 0.02)
        safe_at = next(i for i, rec in enumerate(loop.records[n0:]) if rec["mode"] == int(Mode.SAFE))
        assert safe_at <= bench.BenchPhase.SENSOR_SILENT_CYCLES + 1
        assert loop.last_cmd.torque_nm == 0.0 and not loop.last_cmd.enable
        assert r.drive.applied_torque_nm == 0.0
    finally:
        r.close()


def test_HIL_002_vehicle_driven_by_the_drive_rate_matches_simulation(sim_ref):
    """hil_torque_source drive_rate (-J dw/dt of the drive's reported rate) also reproduces rwdither sim
    (10 % / 3 s); the drive's reported motor torque alone does not, since it leaves out the bearing
    friction the vehicle feels (documented in docs/bench.md)."""
    out = {}
    for src in ("drive_rate", "drive"):
        r = rig("can")
        try:
            out[src] = bench.experiment_zero_crossing(r, FLIGHT, args(duration=120.0), None, "uncompensated",
                                                      src)["metrics"]
        finally:
            r.close()
    ref = sim_ref["uncompensated"]
    assert out["drive_rate"]["peak_roll_error_arcsec"] == pytest.approx(ref["peak_roll_error_arcsec"], rel=0.10)
    assert abs(out["drive_rate"]["stuck_s"] - ref["stuck_s"]) <= 3.0
    assert abs(out["drive"]["peak_roll_error_arcsec"] - ref["peak_roll_error_arcsec"]) > 0.2 * ref["peak_roll_error_arcsec"]


# NSP emulator faults during a bench run, with the cycles to SAFE: the backend trips after
# max_consecutive_errors (5) failed polls = 0.1 s at 50 Hz, less than one control period (0.2 s),
# so the flight code is in SAFE at the latest at the second control cycle after the fault began.
# The wheel is idle at once when it still takes commands (corrupt_crc: requests processed, replies
# corrupted) and by its own watchdog, command_timeout_s (0.5 s), when it no longer does (drop);
# both are checked 3 control cycles (0.6 s) after the fault began.
SERIAL_SAFE_CYCLES = 2


@pytest.mark.parametrize("kind", [FaultKind.CORRUPT_CRC, FaultKind.NACK, FaultKind.DROP])
def test_BEN_013_nsp_wheel_fault_puts_flight_code_in_safe_wheel_idle(kind):
    """The serial twin of test_BEN_005: an NSP emulator fault during a bench run ends in SAFE mode,
    zero torque and the wheel idle within SERIAL_SAFE_CYCLES control cycles, and the loop keeps
    running (every later cycle recorded, still SAFE, still zero torque). This project's NSP dialect: its
    emulator's command watchdog idles a wheel the host can no longer reach (the rw4-12 default has none)."""
    r = bench.EmulatedRig(FLIGHT, "serial", wheel_profile="rwdither-nsp")
    r.start()
    try:
        loop = bench.BenchPhase(r, bench._phase_config(FLIGHT, "offset_dither"))
        loop.run(1.0, lambda t, w: 0.05)
        assert loop.fsw.mode == Mode.CONTROL and loop.last_cmd.torque_nm > 0.0
        assert r.device.mode == "torque" and r.truth.motor_torque_nm > 0.0
        n0 = len(loop.records)
        r.device.inject(kind)
        loop.run(0.6, lambda t, w: 0.05)
        recs = loop.records[n0:]
        safe_at = next(i for i, rec in enumerate(recs) if rec["mode"] == int(Mode.SAFE))
        assert safe_at + 1 <= SERIAL_SAFE_CYCLES, safe_at
        assert r.backend.fault is not None and loop.faults >= 1
        assert all(rec["mode"] == int(Mode.SAFE) for rec in recs[safe_at:])
        assert loop.last_cmd.torque_nm == 0.0 and not loop.last_cmd.enable
        assert r.backend.last_setpoint_nm == 0.0
        assert r.device.mode == "idle" and r.truth.motor_torque_nm == 0.0
        # the loop keeps running: 2 s more, 10 more cycles, all SAFE with zero torque
        n1 = len(loop.records)
        loop.run(2.0, lambda t, w: 0.05)
        later = loop.records[n1:]
        assert len(later) == 10
        assert all(rec["mode"] == int(Mode.SAFE) for rec in later)
        assert loop.last_cmd.torque_nm == 0.0 and r.device.mode == "idle" and r.truth.motor_torque_nm == 0.0
    finally:
        r.close()


def test_BEN_014_log_path_is_exact_and_phases_derive_from_it(tmp_path, capsys):
    """--log PATH: the experiment's first measurement phase (not the spin-up) logs at exactly PATH,
    its high-rate stream and the other phases beside it with names derived from PATH; --json names
    them all; --out holds no default-named logs then."""
    from rwdither.ground.logs import read_log
    from rwdither.tools.cli import main
    path = tmp_path / "logs" / "run.log.csv"
    out = tmp_path / "out"
    assert main(["bench", "--emulated", "serial", "--experiment", "coastdown", "--duration", "3",
                 "--out", str(out), "--log", str(path), "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    want = [path.with_name("run_0.log.csv"), path.with_name("run_0.hr.csv"), path, path.with_name("run.hr.csv")]
    assert d["log"] == str(path)
    assert d["logs"] == [str(p) for p in want]
    assert d["phases"] == [{"phase": "spin-up", "log": str(want[0]), "hr": str(want[1])},
                           {"phase": "coast", "log": str(want[2]), "hr": str(want[3])}]
    assert all(p.exists() for p in want)
    assert not list(out.glob("*.csv"))
    log = read_log(path)
    assert log.n_records > 0 and log.meta["phase"] == "coast"
    assert read_log(want[0]).meta["phase"] == "spin-up"
    # other names: the suffix is kept, the high-rate stream is <stem>.hr<suffix>
    assert bench.log_paths_at("a/run.csv")(0, "ramp offset") == ("a/run.csv", "a/run.hr.csv")
    paths = bench.log_paths_at("a/run.csv")
    assert paths(0, "spin-up offset") == ("a/run_0.csv", "a/run_0.hr.csv")
    assert paths(1, "ramp offset") == ("a/run.csv", "a/run.hr.csv")
    assert paths(3, "ramp uncompensated") == ("a/run_3.csv", "a/run_3.hr.csv")
    assert bench.log_paths_at("run")(1, "spin-up") == ("run_1", "run_1.hr.csv")
    # a directory is refused with a message
    assert main(["bench", "--emulated", "serial", "--log", str(tmp_path)]) == 2
    assert "--log:" in capsys.readouterr().err


def test_BEN_015_emulated_can_writes_raw_can_log(tmp_path, capsys):
    """`bench --emulated can` writes the raw CAN traffic to <out>/bench_can.asc (bench.can_log
    overrides it), and python-can's ASCReader reads the PDOs, SYNCs and heartbeats back."""
    from rwdither.tools.cli import main
    assert main(["bench", "--emulated", "can", "--experiment", "coastdown", "--duration", "2",
                 "--out", str(tmp_path), "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    asc = tmp_path / "bench_can.asc"
    assert d["can_log"] == str(asc) and asc.exists()
    ids = {}
    for msg in can.ASCReader(str(asc)):
        ids[msg.arbitration_id] = ids.get(msg.arbitration_id, 0) + 1
    node = 5
    assert ids.get(C.COB_TPDO1 + node, 0) > 100            # the drive's TPDO1, one per SYNC
    assert ids.get(C.COB_RPDO1 + node, 0) > 100            # our RPDO1
    assert ids.get(C.COB_SYNC, 0) > 100
    assert ids.get(0x700 + node, 0) > 0                    # the drive's heartbeat
    # lockstep: frames carry the session's own (simulated) time, so SYNCs are 10 ms apart in the
    # log although the session ran faster than real time, and the log replays at its drive cycle
    syncs = [m.timestamp for m in can.ASCReader(str(asc)) if m.arbitration_id == C.COB_SYNC]
    gaps = [b - a for a, b in zip(syncs, syncs[1:], strict=False)]
    # all but the boot's first and the orderly disable's last few (sent at the final instant);
    # 0.1 ms: frames at one instant are stamped 1 us apart to keep their bus order
    assert sum(1 for g in gaps if abs(g - 0.01) < 1e-4) >= len(gaps) - 4 and len(gaps) > 100
    assert main(["replay", str(asc), "--json"]) == 0
    rp = json.loads(capsys.readouterr().out)
    assert rp["cycles"] >= 9 and not [w for w in rp.get("warnings", []) if "SYNC" in w]
    cfg = tmp_path / "b.yaml"
    other = tmp_path / "raw" / "other.asc"
    other.parent.mkdir()
    cfg.write_text(f"bench: {{can_log: '{other}'}}\n")
    assert main(["bench", str(cfg), "--emulated", "can", "--experiment", "coastdown", "--duration", "1",
                 "--out", str(tmp_path / "o2"), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["can_log"] == str(other)
    assert any(m.arbitration_id == C.COB_TPDO1 + node for m in can.ASCReader(str(other)))
    assert not (tmp_path / "o2" / "bench_can.asc").exists()
    cfg.write_text("bench: {can_log: raw.txt}\n")
    assert main(["bench", str(cfg), "--emulated", "can"]) == 2
    assert "bench.can_log: must end in one of" in capsys.readouterr().err


def test_BEN_016_rate_default_per_experiment_explicit_value_kept(tmp_path, monkeypatch, capsys):
    """--rate: coast-down 10 rad/s and reversal 0.5 rad/s by default (shown in --help); an explicit
    value is used as given for either, 10 included; a non-positive one is refused by name."""
    from rwdither.tools.cli import main
    targets = []
    monkeypatch.setattr(bench, "spin_to", lambda loop, target, **kw: targets.append(target))

    def run_(*extra):
        targets.clear()
        assert main(["bench", "--emulated", "serial", "--duration", "0.4", "--out", str(tmp_path), *extra]) == 0
        capsys.readouterr()
        return set(targets)
    assert run_("--experiment", "reversal") == {0.5}
    assert run_("--experiment", "reversal", "--rate", "10") == {10.0}
    assert run_("--experiment", "coastdown") == {10.0}
    assert run_("--experiment", "coastdown", "--rate", "0.5") == {0.5}
    assert main(["bench", "--emulated", "serial", "--rate", "0"]) == 2
    assert "--rate: must be" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["bench", "--help"])
    h = " ".join(capsys.readouterr().out.split())
    assert "coastdown 10, reversal 0.5" in h
