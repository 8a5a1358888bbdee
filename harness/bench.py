"""``rwdither bench CONFIG``: the paper's experiments on a wheel bench, with the same flight code.

The bench is a wheel backend (CANopen CiA 402 drive or NSP serial wheel, ``bench.wheel_bus``) plus an
optional reaction-torque sensor on a serial port. One loop ticks at the drive's cycle (100 Hz CAN,
50 Hz serial) and runs the flight code every ``drive_hz / controller.rate_hz`` ticks; each tick
records the high-rate samples (drive rate, tach, measured and drive-reported torque).

Experiments (``--experiment``):
- ``coastdown``: spin up, then coast with zero torque; damped frequency and decay of the reaction
  torque at rest (Fig. 3a);
- ``reversal``: a slow torque ramp through zero rate, once per compensation case
  (uncompensated, offset, offset_dither); stuck time of the wheel (Figs. 5-7 in miniature);
- ``dither-sweep``: the wheel at rest under the dither alone at the paper's frequencies (Fig. 4);
- ``zero-crossing``: hardware in the loop: the paper's spacecraft simulated around the bench wheel as
  the roll wheel, driven by the *measured* reaction torque (or the drive's torque), the flight code's
  attitude controller commanding the real wheel. The run starts shortly before the crossing from a
  warm start of the simulation (``--start``), after spinning the bench wheel to the roll wheel's rate.

A latched backend fault (the drive or wheel lost, or faulted beyond its own recovery) ends the
experiment: the phase under way stops at that control cycle (the backend has already zeroed the
torque and the flight code is in SAFE), no further phase starts against the dead device, and every
metric of the phase and of the phases not run is marked ``measured: false`` (``None`` values).
``Rig.backend_fault`` names the fault; ``LOST_FAULTS`` are the ones that mean the device is gone.

``--emulated`` runs everything in this process in lockstep on a simulated clock against the
emulated drive (virtual CAN bus or an in-process serial loopback) and a simulated torque sensor on
a pty: no hardware, fast and repeatable (this is what the tests use). Without it the bench runs in
real time against whatever the config names (``rwdither emulate --write-config`` for a try-out).
"""
from __future__ import annotations

import logging
import math
import sys
import uuid
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from rwdither.analysis.metrics import reach_zero_time_s, stuck_time_s
from rwdither.backends.bench import HR_COLUMNS, BenchPhase, BenchSession, HilBackend  # noqa: F401 (re-exported)
from rwdither.fsw import config as cfgmod
from rwdither.fsw.app import FlightSoftware
from rwdither.fsw.clock import Clock, MonotonicClock, SimClock
from rwdither.fsw.config import ConfigError, build_table, choice, text
from rwdither.fsw.interfaces import Mode, TorqueSample

EXPERIMENTS = ("coastdown", "reversal", "dither-sweep", "zero-crossing")
#: backend faults that mean the device is gone (no answer, no heartbeat, no PDO, the bus itself)
LOST_FAULTS = frozenset({"silent", "heartbeat_lost", "tpdo_timeout", "bus_error", "port_lost"})
REVERSAL_CASES = ("uncompensated", "offset", "offset_dither")
ROLL = 1


@dataclass(frozen=True)
class BenchParams:
    """Section ``bench`` of a bench config."""

    wheel_bus: str = choice("can", "serial", doc="which wheel backend", default="can")
    flight_config: str = text(doc="'paper' or a path: the flight code's tables (controller, compensation, tach)",
                              default="paper")
    hil_torque_source: str = choice("sensor", "drive", "drive_rate",
                                    doc="zero-crossing: what drives the vehicle: the measured reaction torque "
                                        "(sensor), the drive's reported motor torque (drive: friction unseen), "
                                        "or -J dw/dt of the drive's reported rate (drive_rate)", default="sensor")
    can_log: str = text(doc="raw CAN log for CAN benches (.asc/.blf), '' = <out>/bench_can.asc", default="")


def load_bench(path: str | None) -> dict:
    """Read a bench YAML: sections bench, can | serial_wheel, torque_sensor (optional); a flight config
    (sections of ``fsw.config``) is taken as the flight tables with the bench's defaults."""
    if path is None:
        data: dict = {}
    else:
        p = Path(path)
        if not p.exists():
            raise ConfigError(f"{p}: no such bench config")
        data = cfgmod.load_yaml_file(p, "bench config") or {}     # a binary or huge file: one line
    if not isinstance(data, dict):
        raise ConfigError("bench config: top level must be a mapping")
    bench_sections = ("bench", "can", "serial_wheel", "torque_sensor")
    if path is not None and data and not any(k in bench_sections for k in data) and \
            any(k in cfgmod.SECTIONS or k in ("base", "cases") for k in data):
        # a flight config (e.g. what `rwdither design --write-config` wrote): the bench's defaults
        # around it, so `rwdither bench --emulated can OUT.yaml` flies the designed compensation
        bench = build_table(BenchParams, {"flight_config": str(path)}, "bench")
        return {"bench": bench, "flight": cfgmod.load(str(path)), "raw": {}}
    for k in data:
        if k not in bench_sections:
            raise ConfigError(f"{k}: unknown section (known: bench, can, serial_wheel, torque_sensor)")
    bench = build_table(BenchParams, data.get("bench") or {}, "bench")
    if bench.can_log:
        from rwdither.drivers.canopen_wheel import LOG_SUFFIXES
        if Path(bench.can_log).suffix.lower() not in LOG_SUFFIXES:
            raise ConfigError(f"bench.can_log: must end in one of {', '.join(LOG_SUFFIXES)}, got {bench.can_log!r}")
    flight = cfgmod.load(None if bench.flight_config == "paper" else bench.flight_config)
    can_sec = data.get("can")
    if path is not None and isinstance(can_sec, dict) and isinstance(can_sec.get("eds"), str) and can_sec["eds"]:
        # can.eds is relative to the bench config file
        eds = Path(path).parent / can_sec["eds"]
        if not eds.is_file():
            raise ConfigError(f"can.eds: no such EDS file {str(eds)!r}")
        node_id = can_sec.get("node_id")
        if can_sec.get("profile") == "oresat":
            from rwdither.drivers.oresat_wheel import load_oresat_eds
            load_oresat_eds(eds, node_id if isinstance(node_id, int) and 1 <= node_id <= 127 else 0x3C)
        else:
            from rwdither.drivers.cia402 import load_eds
            load_eds(eds, node_id if isinstance(node_id, int) and 1 <= node_id <= 127 else 5)   # EdsError: exit 2
        data = {**data, "can": {**can_sec, "eds": str(eds)}}
    return {"bench": bench, "flight": flight, "raw": data}


class ThrottledStderr(logging.Handler):
    """The drivers' warnings on stderr, each kind (logger + message template) at most ``first`` times,
    then once at every power of ten with its count: a dead device's per-cycle I/O errors are a few
    lines, not thousands. Install with ``throttled_warnings()``."""

    def __init__(self, first: int = 3, stream: Any = None) -> None:
        super().__init__(logging.WARNING)
        self.first = first
        self.stream = stream
        self.counts: dict[tuple[str, str], int] = {}
        self.suppressed = 0

    def emit(self, record: logging.LogRecord) -> None:
        key = (record.name, str(record.msg))
        n = self.counts.get(key, 0) + 1
        self.counts[key] = n
        if n > self.first and not _power_of_ten(n):
            self.suppressed += 1
            return
        try:
            text = record.getMessage()
            if n > self.first:
                text += f" (x{n}; like messages throttled)"
            stream = self.stream or sys.stderr
            stream.write(text + "\n")
            stream.flush()
        except Exception:  # noqa: BLE001 - logging must not raise
            self.handleError(record)


def _power_of_ten(n: int) -> bool:
    while n >= 10 and n % 10 == 0:
        n //= 10
    return n == 1


@contextmanager
def throttled_warnings(first: int = 3) -> Iterator[ThrottledStderr]:
    """Route the project's warnings (loggers ``rwdither.*``, ``can``, ``canopen``) through one
    ``ThrottledStderr`` for the block."""
    h = ThrottledStderr(first)
    names = ("rwdither", "can", "canopen")
    loggers = [logging.getLogger(n) for n in names]
    saved = [lg.propagate for lg in loggers]
    for lg in loggers:
        lg.addHandler(h)
        lg.propagate = False
    try:
        yield h
    finally:
        for lg, prop in zip(loggers, saved, strict=False):
            lg.removeHandler(h)
            lg.propagate = prop


# ------------------------------------------------------------------------------------------------
# Rigs: real (threaded, real time) and emulated (in-process lockstep)
# ------------------------------------------------------------------------------------------------
class Rig:
    """A wheel backend + optional torque sensor + the clock and tick that drive them."""

    backend: Any
    sensor: Any
    clock: Clock
    drive_hz: float
    lockstep: bool
    truth: Any = None            # WheelModel of an emulated wheel (tests only read it)
    last_tick_s: float | None = None
    # every BenchPhase on this rig streams its logs to log_files_for(n, phase) = (record log, high-rate
    # log), n = the loop's phase number on this rig (0, 1, ...), phase its name; None = no logs
    log_files_for: Callable[[int, str], tuple[str, str]] | None = None
    can_log_path: str | None = None   # raw CAN log the backend writes (CAN benches), None = none
    loops: list | None = None
    calibration: dict | None = None   # the torque sensor's tare and check (harness.calibration), once made:
                                      # the meta of every later phase's logs records it
    calibration_loops: list | None = None   # its phases (BenchPhase), apart from the experiment's loops
    session: BenchSession | None = None     # the rig's one tick driver and flight loop (first phase on)
    sinks: tuple = ()                 # further sinks of every phase made from then on (a live view:
                                      # ground.foxglove.FoxgloveSink); on_high_rate, if any, gets each tick's sample

    @property
    def backend_fault(self) -> str | None:
        """The backend's latched fault (None: healthy). Once set, the experiment ends."""
        f = self.backend.fault
        return str(f) if f else None

    def next_tick_s(self) -> float:
        now = self.clock.now_s()
        if self.last_tick_s is None:
            return now
        return max(now, self.last_tick_s + 1.0 / self.drive_hz)

    def new_session(self) -> BenchSession:
        """The rig's one bench session (its tick driver and flight loop, built here)."""
        from rwdither.fsw.loop import FlightLoop
        return BenchSession(self, FlightLoop)

    def start(self) -> None:
        self.backend.start()
        if self.sensor is not None:
            self.sensor.start()
        if not self.lockstep:
            # real time: the devices cycle on the session's tick from now on, phase or not
            if self.session is None:
                self.session = self.new_session()
            self.session.start_ticks()

    def tick(self, t_s: float) -> None:
        """Drive cycle ``t_s`` (the session's tick is due): each device's one cycle."""
        self.clock.sleep_until(t_s)
        self.last_tick_s = t_s
        self.backend.cycle_once(t_s)
        self._tick_sensor(t_s)

    def _tick_sensor(self, t_s: float) -> None:
        if self.sensor is not None:
            self.sensor.poll()

    def drive_rate_rad_s(self) -> float:
        b = self.backend
        r = getattr(b, "drive_rate_rad_s", None)
        if r is not None and not callable(r):
            return float(r)
        tel = getattr(b, "telemetry", None)
        if tel and "speed" in tel:
            return float(tel["speed"])
        s = b.read_tach()
        return b.tach_format.decode(s.counts, s.sign) if hasattr(b, "tach_format") else 0.0

    def torque_sample(self, source: str) -> TorqueSample | None:
        if source == "sensor" and self.sensor is not None:
            return self.sensor.read_torque()
        return self.backend.read_drive_torque()

    def close(self) -> None:
        try:
            if self.session is not None:
                self.session.close()       # the ticks end first: nothing cycles a stopped device
        finally:
            try:
                self.backend.stop()
            finally:
                if self.sensor is not None:
                    self.sensor.stop()


def _implemented(name: str) -> None:
    """Refuse, in one line, a profile whose driver this build does not have."""
    from rwdither.harness import wheels
    if name not in ("cia402", "oresat") and not wheels.has_module(name):
        raise ConfigError(f"wheel profile {name}: no driver for it in this build")


def _profile_of(raw: dict, bus: str) -> str:
    """The bench config's wheel profile for ``bus`` (its section's ``profile``), checked."""
    from rwdither.harness import wheels
    key = "can" if bus == "can" else "serial_wheel"
    section = raw.get(key)
    name = wheels.profile(section.get("profile") if isinstance(section, dict) else None, bus, f"{key}.profile")
    _implemented(name)
    return name


class RealRig(Rig):
    def __init__(self, bench: dict, out: Path) -> None:
        raw = bench["raw"]
        self.wheel_profile = _profile_of(raw, bench["bench"].wheel_bus)
        fmt = bench["flight"].tach_format()
        self.clock = MonotonicClock()
        self.lockstep = False
        self.sensor = None
        if bench["bench"].wheel_bus == "can" and not isinstance(raw.get("can"), dict):
            # without it the driver's defaults would open a virtual bus that no drive is on
            raise ConfigError("can: missing section (bench.wheel_bus is can): a real bench names its bus there "
                              "(or serial_wheel: with bench.wheel_bus: serial); --emulated can|serial runs without")
        if bench["bench"].wheel_bus == "can":
            from rwdither.drivers.canopen_wheel import CanopenWheel, can_params
            can_raw = dict(raw.get("can") or {})
            if not can_raw.get("can_log_path"):
                can_raw["can_log_path"] = bench["bench"].can_log or str(out / "bench_can.asc")
            if self.wheel_profile == "oresat":
                from rwdither.drivers.oresat_wheel import OresatWheel, oresat_params
                p = oresat_params(can_raw)
                self.backend = OresatWheel(p, fmt, self.clock, threaded=False, lockstep=False,
                                           torque_constant_nm_per_a=p.torque_constant_nm_per_a)
            else:
                p = can_params(can_raw)
                self.backend = CanopenWheel(p, fmt, self.clock, threaded=False, lockstep=False)
            self.can_log_path = p.can_log_path or None
            self.drive_hz = p.cycle_hz
        else:
            from rwdither.harness import wheels
            if "serial_wheel" not in raw:
                raise ConfigError("serial_wheel: missing section (bench.wheel_bus is serial)")
            profile = wheels.serial_module(self.wheel_profile)
            p = profile.params(raw["serial_wheel"])
            self.backend = profile.driver(p, fmt, self.clock, threaded=False)
            self.drive_hz = p.poll_hz
        if raw.get("torque_sensor"):
            from rwdither.harness import sensors
            self.sensor = sensors.build(raw["torque_sensor"], self.clock, threaded=False,
                                        ctx=sensors.SensorContext(backend=self.backend))


class EmulatedRig(Rig):
    """Emulated drive + torque sensor in this process, stepped in lockstep on a SimClock."""

    def __init__(self, flight: cfgmod.Config, wheel_bus: str = "can", *, sensor: bool = True,
                 sensor_noise_nm: float = 0.0, drive_hz: float | None = None, rate_rad_s: float = 0.0,
                 can_log_path: str = "", eds_path: str = "", sensor_kind: str = "native",
                 sensor_gain: float = 1.0, sensor_offset_nm: float = 0.0,
                 wheel_profile: str | None = None, plant_wheel: Any = None) -> None:
        """``can_log_path``: raw CAN log of the emulated bus (``.asc``, ``.blf``, ...; '' = none).
        ``eds_path``: CAN: the EDS the emulated drive presents (with its defaults) and the driver
        reads ('' = the project's).
        ``sensor_kind``: the torque sensor's kind (``harness.sensors``); ``cia404`` is a CANopen node
        beside the drive on the CAN bus (``harness.cia404``).
        ``sensor_gain``, ``sensor_offset_nm``: the simulated sensor reports ``gain * T_r + offset``
        (a reversed, mis-scaled or offset sensor for the calibration's tests).
        ``wheel_profile``: the wheel product emulated and driven (``harness.wheels``; None: the
        bus's default).
        ``plant_wheel``: the emulated wheel's parameters when they differ from the flight config's
        (``--plant-set``; None: the flight config's wheel)."""
        from rwdither.harness import sensors, wheels
        self.wheel_profile = wheels.profile(wheel_profile, wheel_bus, "--wheel")
        _implemented(self.wheel_profile)
        sensors.get(sensor_kind, "sensor kind")
        if sensor_kind == "cia404" and wheel_bus != "can":
            raise ConfigError("sensor kind cia404: needs the CAN wheel bus")
        self.sensor_kind = sensor_kind
        self.node_device = None
        self.clock = SimClock(0.0)
        self.lockstep = True
        fmt = flight.tach_format()
        wp = plant_wheel if plant_wheel is not None else flight.wheel
        self.plant_wheel = plant_wheel         # the HIL's warm start simulates this wheel too
        self._closers: list[Callable[[], None]] = []
        self.wheel_node = None           # the emulated OreSat wheel (stepped by the rig's tick)
        if wheel_bus == "can" and self.wheel_profile == "oresat":
            ch = self._oresat(wp, fmt, drive_hz, rate_rad_s, can_log_path, eds_path)
        elif wheel_bus == "can":
            import can
            import canopen
            from rwdither.drivers.canopen_wheel import CanopenWheel, can_params
            from rwdither.sim.cia402_drive import SimCia402Drive
            canopen.Network.NOTIFIER_CYCLE = 0.01
            ch = f"rwdither-bench-{uuid.uuid4().hex[:10]}"
            self.drive_hz = drive_hz or 100.0
            from rwdither.drivers.cia402 import default_eds_path, load_eds
            od = load_eds(eds_path or default_eds_path(), 5)          # EdsError before any bus opens
            self._drive_bus = can.Bus(interface="virtual", channel=ch, receive_own_messages=False)
            self.drive = SimCia402Drive(self._drive_bus, 5, wp, cycle_hz=self.drive_hz, rate_rad_s=rate_rad_s,
                                        rated_torque_nm=wp.motor_torque_limit_nm, eds_path=od)
            self.drive.start()
            self._closers += [self.drive.stop, self._drive_bus.shutdown]
            if sensor and sensor_kind == "cia404":
                from rwdither.harness.cia404 import start_emulated_node
                truth_ = self.drive.wheel
                self.node_device = start_emulated_node(
                    self.drive.network, lambda: sensor_gain * truth_.reaction_torque_nm + sensor_offset_nm,
                    cycle_hz=self.drive_hz, noise_nm=sensor_noise_nm)
                self._closers.insert(0, self.node_device.stop)
            p = can_params({"channel": ch, "node_id": 5, "cycle_hz": self.drive_hz, "mode": self.drive.torque_mode,
                            "rated_torque_nm": wp.motor_torque_limit_nm,
                            "torque_limit_nm": wp.motor_torque_limit_nm,
                            "tpdo_timeout_s": max(0.05, 3.0 / self.drive_hz),
                            "can_log_path": can_log_path, "eds": eds_path,
                            "torque_constant_nm_per_a": self.drive.torque_constant_nm_per_a})
            self.can_log_path = p.can_log_path or None
            self.backend = CanopenWheel(p, fmt, self.clock, threaded=False)
            self.truth = self.drive.wheel
        else:
            profile = wheels.serial_module(self.wheel_profile)
            self.drive_hz = drive_hz or 50.0
            self.device = profile.emulated(wp, rate_rad_s=rate_rad_s)
            p = profile.params({"port": "loopback", "torque_limit_nm": wp.motor_torque_limit_nm,
                                "poll_hz": self.drive_hz, "profile": self.wheel_profile})
            self.backend = profile.driver(p, fmt, self.clock, threaded=False,
                                          transport=self.device.loopback(self.clock))
            self.truth = self.device.wheel
        self.sensor = None
        self.sensor_device = None
        if sensor and sensor_kind == "cia404":
            from rwdither.harness.cia404 import emulated_section
            self.sensor = sensors.build(emulated_section(), self.clock, threaded=False,
                                        ctx=sensors.SensorContext(backend=self.backend))
        elif sensor:
            truth = self.truth
            emu = sensors.emulate(sensor_kind, sensors.EmulatorContext(
                source=lambda: sensor_gain * truth.reaction_torque_nm + sensor_offset_nm, rate_hz=self.drive_hz,
                noise_nm=sensor_noise_nm, seed=7, lockstep=True, can_channel=ch if wheel_bus == "can" else None))
            self.sensor_device = emu.device
            self._closers.insert(0, self.sensor_device.close)
            self.sensor = sensors.build(emu.section, self.clock, threaded=False,
                                        ctx=sensors.SensorContext(backend=self.backend))

    def _oresat(self, wp, fmt, drive_hz, rate_rad_s: float, can_log_path: str, eds_path: str) -> str:
        """The emulated OreSat wheel (``sim.oresat_node``) and its driver on a virtual bus: the wheel's
        time is the rig's tick (``tick`` steps it, then waits until the driver has its frames)."""
        import can
        import canopen
        from rwdither.drivers.oresat_wheel import OresatWheel, dictionary, oresat_params
        from rwdither.sim.oresat_node import SimOresatWheel
        canopen.Network.NOTIFIER_CYCLE = 0.01
        ch = f"rwdither-bench-{uuid.uuid4().hex[:10]}"
        self.drive_hz = drive_hz or 100.0
        node_id = 0x3C
        od = dictionary(eds_path, node_id)                 # EdsError before any bus opens
        self._drive_bus = can.Bus(interface="virtual", channel=ch, receive_own_messages=False)
        self.drive = self.wheel_node = SimOresatWheel(self._drive_bus, node_id, wp, od, rate_rad_s=rate_rad_s)
        self.drive.start()
        self._closers += [self.drive.stop, self._drive_bus.shutdown]
        p = oresat_params({"channel": ch, "node_id": node_id, "cycle_hz": self.drive_hz,
                           "torque_limit_nm": wp.motor_torque_limit_nm, "can_log_path": can_log_path,
                           "eds": eds_path, "torque_constant_nm_per_a": self.drive.torque_constant_nm_per_a})
        self.can_log_path = p.can_log_path or None
        self.backend = OresatWheel(p, fmt, self.clock, threaded=False,
                                   torque_constant_nm_per_a=p.torque_constant_nm_per_a)
        self.truth = self.drive.wheel
        self._frames_base = 0
        return ch

    def start(self) -> None:
        super().start()
        if self.wheel_node is not None:      # the frames the node sent before the driver listened
            self._frames_base = self.wheel_node.counters["frames_out"] - self.backend.counters["node_frames_rx"]

    def tick(self, t_s: float) -> None:
        node = self.wheel_node
        if node is not None:
            # the wheel's time to this tick, then the driver's cycle once it has what the wheel sent
            self.clock.sleep_until(t_s)
            node.advance_to(t_s)
            self.backend.wait_node_frames(node.counters["frames_out"] - self._frames_base)
        super().tick(t_s)

    def _tick_sensor(self, t_s: float) -> None:
        if self.sensor_device is not None:
            self.sensor_device.emit_once(t_s)
            self.sensor.poll()
        elif self.node_device is not None and self.sensor is not None:
            self.sensor.poll()               # the CiA 404 node's TPDO answering this cycle's SYNC

    def close(self) -> None:
        try:
            super().close()
        finally:
            for c in self._closers:
                try:
                    c()
                except Exception:  # noqa: BLE001 - teardown must finish
                    pass


# ------------------------------------------------------------------------------------------------
# Phases (the bench backend, its session and its tick: rwdither.backends.bench)
# ------------------------------------------------------------------------------------------------
def _phase_config(flight: cfgmod.Config, case: str | None = None, comp: dict | None = None) -> cfgmod.Config:
    """The flight config of one bench phase: a case of the flight config, or explicit compensation."""
    c = flight.with_case(case) if case else flight
    if comp:
        c = c.with_overrides({"compensation": comp})
    return c


OFF = {"viscous_ff": False, "coulomb_ff": False, "offset": False, "dither": False}


def spin_to(loop: BenchPhase, target_rad_s: float, timeout_s: float = 60.0, kp: float = 0.05) -> None:
    """Bring the wheel to ``target_rad_s``: P control plus drag and coulomb feed-forward (the loop's
    own compensation is off), until within 2 % (or 0.01 rad/s), or the flight code is in SAFE."""
    lim = loop.fsw.tables.controller.torque_limit_nm
    comp = loop.cfg.compensation
    sgn = 1.0 if target_rad_s >= 0 else -1.0

    def request(t, w):
        u = kp * (target_rad_s - w) + comp.viscous_nm_s_rad * w + comp.coulomb_nm * sgn
        return max(-lim, min(lim, u))
    # a faulted wheel (SAFE: zero torque) will not get there: stop at once instead of at the timeout
    loop.run(timeout_s, request,
             stop_when=lambda t, w: (abs(w - target_rad_s) < max(0.02 * abs(target_rad_s), 0.01)
                                     or loop.fsw.mode == Mode.SAFE))


START_RATE_RAD_S = {"coastdown": 10.0, "reversal": 0.5}    # --rate defaults per experiment


def start_rate_rad_s(args, experiment: str) -> float:
    """``--rate`` if given, else the experiment's default (START_RATE_RAD_S)."""
    r = getattr(args, "rate", None)
    return START_RATE_RAD_S[experiment] if r is None else float(r)


START_RATE_TOLERANCE = 0.05     # a spin-up that ends further than this (relative) from its target is warned about


def start_rate_reached(spin: BenchPhase, requested_rad_s: float, what: str = "") -> tuple[float | None, str | None]:
    """The drive rate a spin-up ended at (None: no sample), and a warning when it falls short of
    ``requested_rad_s`` by more than START_RATE_TOLERANCE: the wheel's drag met the torque limit
    below it (``D w + beta2 = controller.torque_limit_nm``), or the spin-up's time ran out, and the
    experiment then measures from the rate reached, not the one asked for."""
    if not spin.hr:
        return None, None
    w = float(spin.hr[-1]["rate_rad_s"])
    if abs(w - requested_rad_s) <= START_RATE_TOLERANCE * abs(requested_rad_s):
        return w, None
    return w, (f"{what + ': ' if what else ''}start rate {w:.4g} rad/s reached, {requested_rad_s:g} rad/s requested "
               f"(more than {START_RATE_TOLERANCE:.0%} off: the drag met the torque limit "
               f"{spin.fsw.tables.controller.torque_limit_nm:g} N-m, or the spin-up timed out); "
               "measured from the rate reached")


def log_paths_at(path: str | Path) -> Callable[[int, str], tuple[str, str]]:
    """Log names for ``--log PATH``: the experiment's first measurement phase (the first that is not
    a spin-up) logs at PATH itself; every other phase n beside it: ``run.log.csv`` -> high-rate
    ``run.hr.csv``, phase n ``run_<n>.log.csv`` / ``run_<n>.hr.csv``; any other name ``run.csv`` (or
    ``run``) -> ``run.hr.csv``, ``run_<n>.csv`` / ``run_<n>.hr.csv``."""
    p = Path(path)
    name = p.name
    if name.lower().endswith(".log.csv"):
        base, ext, hr_ext = name[:-len(".log.csv")], name[-len(".log.csv"):], ".hr.csv"
    else:
        base, ext = p.stem, p.suffix
        hr_ext = ".hr" + (ext or ".csv")
    claimed = [False]

    def paths(n: int, phase: str = "") -> tuple[str, str]:
        if not claimed[0] and not phase.startswith("spin-up"):
            claimed[0] = True
            return str(p), str(p.with_name(base + hr_ext))
        b = f"{base}_{n}"
        return str(p.with_name(b + ext)), str(p.with_name(b + hr_ext))
    return paths


def default_log_paths(out: Path, experiment: str) -> Callable[[int, str], tuple[str, str]]:
    """Without ``--log``: ``<out>/bench_<experiment>_<n>.log.csv`` / ``.hr.csv`` per phase n."""
    def paths(n: int, phase: str = "") -> tuple[str, str]:
        stem = out / f"bench_{experiment}_{n}"
        return f"{stem}.log.csv", f"{stem}.hr.csv"
    return paths


def not_measured(metrics: dict, names, fault: str) -> dict:
    """``metrics`` with each of ``names`` set to None and ``measured: false`` (why: the fault)."""
    return {**metrics, **{k: None for k in names}, "measured": False, "backend_fault": fault}


def ended_by(rig: Rig, *loops: BenchPhase) -> str | None:
    """The latched backend fault that ended (or kept from starting) these phases, if any."""
    for lp in loops:
        if lp.backend_fault is not None:
            return lp.backend_fault
    return rig.backend_fault


def experiment_coastdown(rig, flight, args, prog) -> dict:
    from rwdither.analysis.metrics import coastdown_metrics as analyze
    spin = BenchPhase(rig, _phase_config(flight, comp=OFF), progress=prog, end_on_fault=True, phase="spin-up")
    target = start_rate_rad_s(args, "coastdown")
    spin_to(spin, target)
    w0, warn = start_rate_reached(spin, target)
    start: dict[str, Any] = {"start_rate_rad_s": w0, "requested_rate_rad_s": target,
                             "warnings": [warn] if warn else []}
    fault = ended_by(rig, spin)
    if fault is not None:
        spin.zero()
        m = not_measured(start, ("stop_t_s", "damped_freq_rad_s", "decay_s"), fault)
        return {"loop": spin, "series": None, "backend_fault": fault,
                "metrics": {**m, "cycles": len(spin.records), "faults": spin.faults}}
    loop = BenchPhase(rig, _phase_config(flight, comp=OFF), progress=prog, t0_s=spin.t(),
        end_on_fault=True, phase="coast")
    loop.run(args.duration or 40.0, lambda t, w: 0.0)
    hr = loop.hr
    t = np.array([h["t_s"] for h in hr])
    w = np.array([h["rate_rad_s"] for h in hr])
    tr = np.array([h["reaction_torque_nm"] for h in hr])
    loop.zero()
    fault = ended_by(rig, spin, loop)
    if fault is not None or len(hr) < 2:
        m = not_measured(start, ("stop_t_s", "damped_freq_rad_s", "decay_s"), fault or "no samples")
        return {"loop": loop, "series": None, "backend_fault": fault,
                "metrics": {**m, "cycles": len(loop.records), "faults": loop.faults}}
    m = analyze(t, w, tr, flight.wheel.beta2_nm)
    if m.get("decay_reason"):
        start["warnings"].append(f"decay_s not measured: {m['decay_reason']}")
    return {"loop": loop, "series": (t, w, tr, m),
            "metrics": {**m, **start, "cycles": len(loop.records), "faults": loop.faults}}


def experiment_reversal(rig, flight, args, prog, cases=REVERSAL_CASES) -> dict:
    """Per case: from +w0, a torque ramp from -0.3 beta2 to -2 beta2 over the run."""
    b2 = flight.wheel.beta2_nm
    dur = args.duration or 40.0
    out, loops = {}, {}
    names = ("stuck_s", "crossing_s", "min_rate_rad_s", "max_rate_rad_s")
    fault = None
    warnings: list[str] = []
    for case in cases:
        if fault is not None:               # the device is gone: the remaining cases are not run
            out[case] = not_measured({"cycles": 0, "faults": 0}, names, fault)
            continue
        spin = BenchPhase(rig, _phase_config(flight, comp=OFF), progress=prog,
            end_on_fault=True, phase=f"spin-up {case}")
        target = start_rate_rad_s(args, "reversal")
        spin_to(spin, target)
        w0, warn = start_rate_reached(spin, target, case)
        if warn:
            warnings.append(warn)
        fault = ended_by(rig, spin)
        if fault is not None:
            spin.zero()
            out[case] = not_measured({"cycles": len(spin.records), "faults": spin.faults}, names, fault)
            continue
        t_start = spin.t()
        loop = BenchPhase(rig, _phase_config(flight, case), progress=prog, t0_s=t_start,
            end_on_fault=True, phase=f"ramp {case}")
        loop.run(dur, lambda t, w: -b2 * (0.3 + 1.7 * (t - t_start) / dur))  # noqa: B023 (run here)
        loops[case] = loop
        loop.zero()
        fault = ended_by(rig, loop)
        if fault is not None or not loop.hr:
            out[case] = not_measured({"cycles": len(loop.records), "faults": loop.faults}, names,
                                     fault or "no samples")
            continue
        hr = loop.hr
        t = np.array([h["t_s"] for h in hr])
        w = np.array([h["rate_rad_s"] for h in hr])
        out[case] = {"stuck_s": stuck_time_s(t, w), "crossing_s": reach_zero_time_s(t - t_start, w),
                     "cycles": len(loop.records), "faults": loop.faults,
                     "min_rate_rad_s": float(w.min()), "max_rate_rad_s": float(w.max()), "start_rate_rad_s": w0}
    m = {"cases": out, "stuck_s": out[cases[-1]]["stuck_s"], "warnings": warnings,
         "cycles": sum(v["cycles"] for v in out.values()),
         "faults": sum(v["faults"] for v in out.values())}
    if fault is not None:
        m.update(measured=False, backend_fault=fault)
    return {"loop": loops, "metrics": m, "backend_fault": fault}


def experiment_dither_sweep(rig, flight, args, prog) -> dict:
    b2 = flight.wheel.beta2_nm
    # --duration bounds the five dwells together; by default each lasts 8 s and two dither periods
    dwell = args.duration / 5 if args.duration else None
    rows, all_loops = [], []
    fault = None
    for gamma in (0.25, 2.0, 7.45, 15.0, 22.0):
        if fault is not None:
            break
        comp = {**OFF, "dither": True, "dither_amplitude_nm": b2, "dither_freq_rad_s": gamma,
                "window_rad_s": 1e4, "dither_placement": "electronics"}
        loop = BenchPhase(rig, _phase_config(flight, comp=comp), progress=prog,
                         end_on_fault=True, phase=f"dither {gamma:g} rad/s")
        loop.run(dwell if dwell is not None else max(8.0, 2 * 2 * math.pi / gamma), lambda t, w: 0.0)
        fault = ended_by(rig, loop)
        if fault is not None or not loop.hr:
            loop.zero()
            break
        hr = loop.hr[len(loop.hr) // 2:]
        tr = np.array([h["reaction_torque_nm"] for h in hr])
        w = np.array([h["rate_rad_s"] for h in hr])
        # bearing torque y + D w = T_m + T_r (motor torque as the drive reports it, dither included)
        fr = np.array([h["drive_torque_nm"] for h in hr]) + tr
        rows.append({"gamma_rad_s": gamma, "peak_reaction_torque_nm": float(np.max(np.abs(tr))),
                     "peak_friction_nm": float(np.max(np.abs(fr))),
                     "peak_rate_rad_s": float(np.max(np.abs(w)))})
        all_loops.append(loop)
        loop.zero()
    m = {"sweep": rows, "cycles": sum(len(lp.records) for lp in rig.loops or []),
         "faults": sum(lp.faults for lp in rig.loops or [])}
    if fault is not None:
        m.update(measured=False, backend_fault=fault)      # the rows kept are the dwells measured whole
    return {"loop": all_loops, "metrics": m, "backend_fault": fault}


def warm_start(cfg: cfgmod.Config, t_start_s: float, plant_wheel: Any = None) -> tuple[Any, FlightSoftware]:
    """The pure simulation (one vehicle, the one loop) up to mission time ``t_start_s``.

    ``plant_wheel``: the wheels' parameters when they differ from ``cfg``'s (``--plant-set``): the
    simulated vehicle flies those wheels, the flight code ``cfg``'s tables, so at hand-over the flight
    code has met the wheel the bench emulates (an in-flight estimator has learned it)."""
    import dataclasses

    from rwdither.fsw.app import FlightTables
    from rwdither.harness.simulation import simulation_loop
    plant = cfg if plant_wheel is None else cfg.with_overrides({"wheel": dataclasses.asdict(plant_wheel)})
    loop, be = simulation_loop(plant, keep_truth=False)
    if plant is not cfg:
        loop.switch(FlightSoftware(FlightTables.from_config(cfg), 3), be, [[]])
    while be.sc.t_s < t_start_s - 1e-9:
        loop.cycle()
    return be.sc, loop.fsws[0]


def experiment_zero_crossing(rig, flight, args, prog, case: str = "offset_dither", source: str = "sensor") -> dict:
    """Hardware in the loop: the simulated spacecraft around the bench wheel (REQ HIL-001..003).

    The HIL phase's log carries the flight code's state at hand-over (meta ``initial_state``), so it
    replays from where the warm-started flight code took over, like every other phase."""
    from rwdither.analysis.metrics import crossing_metrics
    cfg = flight.with_case(case)
    t_start = args.start
    # warm start: the pure simulation up to --start (of the emulated wheel, when --plant-set makes it differ)
    sc, fs = warm_start(cfg, t_start, getattr(rig, "plant_wheel", None))
    fs.events.drain()                            # the warm start's events stay with it
    # the roll wheel's tach comes from the bench drive from now on: a new source, whose sequence
    # numbers start afresh (the validator takes any first seq of a source)
    fs.forget_seq(ROLL)
    hand_over = fs.snapshot()
    w_roll = float(sc.plant.wheel_rate_rad_s[0, ROLL])
    # bench wheel to the roll wheel's rate, the spacecraft frozen meanwhile
    spin_loop = BenchPhase(rig, _phase_config(flight, comp=OFF), progress=prog, end_on_fault=True, phase="spin-up")
    spin_to(spin_loop, w_roll)
    fault = ended_by(rig, spin_loop)
    if fault is not None:
        spin_loop.zero()
        m = not_measured({"case": case, "cycles": len(spin_loop.records), "faults": spin_loop.faults,
                          "start_s": t_start}, ("peak_roll_error_arcsec", "stuck_s", "crossing_t_s", "crossed"), fault)
        return {"loop": spin_loop, "result": None, "metrics": m, "backend_fault": fault}
    loop = BenchPhase(rig, cfg, fs, torque_source="sensor" if source == "sensor" else "drive", progress=prog,
                     t0_s=spin_loop.t(), phase=f"hil {case}", initial_state=hand_over, end_on_fault=True)
    # hand over: the proxy starts at the bench wheel's rate (spin-up gets within 2 %: a slightly
    # different initial condition, not a momentum injection); from then on only the measured
    # torque moves it, so the vehicle's momentum balance is exactly the measured reaction torque.
    w_hand_over = rig.drive_rate_rad_s()
    sc.make_momentum_proxy(0, ROLL, w_hand_over)
    hil = HilBackend(sc, source, cfg.wheel.inertia_kg_m2, w_hand_over, sc.t_s - loop.t0)
    dur = args.duration or 300.0
    n_cyc = int(round(dur * cfg.controller.rate_hz))
    loop.run(n_cyc / cfg.controller.rate_hz, None, hil=hil)
    loop.zero()
    fault = ended_by(rig, spin_loop, loop)
    if fault is not None or not hil.samples:
        m = not_measured({"case": case, "cycles": len(loop.records), "faults": loop.faults, "start_s": t_start},
                         ("peak_roll_error_arcsec", "stuck_s", "crossing_t_s", "crossed"), fault or "no samples")
        return {"loop": loop, "result": None, "metrics": m, "backend_fault": fault}
    r = hil.rec.result(0, cfg)
    m = r.metrics = crossing_metrics(r)
    return {"loop": loop, "result": r, "metrics": {**{k: m[k] for k in ("peak_roll_error_arcsec", "stuck_s",
                                                                      "crossing_t_s", "crossed")},
                                                   "case": case, "cycles": len(loop.records),
                                                   "faults": loop.faults, "start_s": t_start}}
