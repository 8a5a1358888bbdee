"""The bench behind the one loop: one tick at the drive rate, divided down (REQ BEN-001..004).

A rig (``harness.bench``: a wheel drive, a torque sensor and, in lockstep, their emulators) is driven
by one ``BenchSession``, which lives as long as the rig: one ``RateGroupDriver`` at the drive rate
and one ``FlightLoop``. Each tick runs, in this order::

    devices  every tick     each device's cycle (CiA 402: RPDO if none went this period, SYNC, TPDO;
                            NSP: setpoint, telemetry; sensor: its sample) -> the tick's latch
    flight   every N ticks  FlightLoop.cycle_at: backend.sample (reads the latch), step, backend.apply
                            (the command to the drive at once: a CiA 402 RPDO right after the TPDO)
    record   every tick     the high-rate sample of the tick (a tick sink) and the phase's stop rule

A phase (``BenchPhase``: a spin-up, a coast, a ramp, a dwell, the HIL run) is a flight config, a
backend (``BenchBackend``: a torque profile; ``HilBackend``: the simulated spacecraft around the
bench wheel) and its sinks, switched in at a cycle boundary; the ticks go on between phases. In
lockstep (a ``SimClock``) the caller's thread ticks until the phase ends and no time passes between
phases; in real time the ticks run on the one real-time thread, which keeps the devices cycling
(holding the last command) while the caller prepares the next phase.
"""
from __future__ import annotations

import logging
import threading
from collections.abc import Callable
from typing import Any, NamedTuple

import numpy as np
from rwdither.fsw.app import FlightSoftware, FlightTables
from rwdither.fsw.config import Config, ConfigError
from rwdither.fsw.interfaces import CycleInputs, CycleOutputs, CycleRecord, SampleStatus, TorqueSample, WheelCommand
from rwdither.fsw.loop import FlightLoop
from rwdither.fsw.scheduler import RateGroupDriver
from rwdither.fsw.telemetry.channels import record_columns
from rwdither.fsw.telemetry.recorder import LogSink, RecordSink

log = logging.getLogger("rwdither.bench")

HR_COLUMNS = ["t_s", "rate_rad_s", "tach_counts", "tach_sign", "reaction_torque_nm", "drive_torque_nm",
              "motor_torque_nm", "fault"]
ROLL = 1


class TickLatch(NamedTuple):
    """What one tick's device cycles left: the drive's rate and the torque sample of that tick."""

    t_s: float
    rate_rad_s: float
    torque: TorqueSample | None


def _val(s: TorqueSample | None) -> float:
    return float(s.torque_nm) if s is not None and s.status == SampleStatus.OK else 0.0


class BenchSession:
    """A rig's one tick driver and one flight loop (created with the first phase, kept to the end).

    ``make_loop(fsw, backend, clock, rate_hz, t0_s, sinks)`` builds that loop: the composition
    (``harness.bench``) owns how a flight loop is made; the session only flies it."""

    def __init__(self, rig: Any, make_loop: Callable[..., FlightLoop]) -> None:
        self.rig = rig
        self._make_loop = make_loop
        self.driver: RateGroupDriver | None = None
        self.loop: FlightLoop | None = None
        self.phase: BenchPhase | None = None
        self.latch: TickLatch | None = None
        self.ticks = 0
        self._pending: list[WheelCommand] = []
        self._lock = threading.Lock()
        # real time: the ticks run on the one real-time thread (started with the first phase)
        self._rt: _RealTimeTicks | None = None if rig.lockstep else _RealTimeTicks(self)

    # --- the members of the tick ------------------------------------------------------------
    def _devices(self, k: int, t: float) -> None:
        rig = self.rig
        with self._lock:
            pending, self._pending = self._pending, []
        for cmd in pending:                       # a command from outside the tick (real time)
            rig.backend.write_command(cmd)
        rig.tick(t)
        self.latch = TickLatch(t, rig.drive_rate_rad_s(), rig.torque_sample(self.phase.torque_source
                                                                            if self.phase else "sensor"))
        self.ticks += 1

    def _flight(self, k: int, t: float) -> None:
        ph = self.phase
        assert ph is not None and self.loop is not None and self.driver is not None
        ph.control_slips = ph._slips0 + self.driver.slips("flight") - ph._driver_slips0
        ph.lag_s = self.rig.clock.now_s() - t          # how late this control cycle starts
        self.loop.cycle_at(t, ph.control_slips, ph.lag_s)

    def _record(self, k: int, t: float) -> None:
        ph = self.phase
        if ph is None or ph.done:
            return
        ph._record_tick(k, self.latch)
        if ph.done:
            self._end_phase(ph)

    # --- phases -----------------------------------------------------------------------------
    def _ensure_driver(self, t0_s: float) -> RateGroupDriver:
        if self.driver is None:
            d = RateGroupDriver(self.rig.clock, self.rig.drive_hz, t0_s=t0_s)
            d.add("devices", self._devices)
            d.add("flight", self._flight)
            d.add("record", self._record)
            d.enable("flight", False)
            self.driver = d
        return self.driver

    def start_ticks(self) -> None:
        """Real time: tick from now on (the devices cycle, holding the last command, before and
        between phases), on the one real-time thread. Lockstep ticks only inside a phase."""
        if self._rt is not None:
            self._ensure_driver(self.rig.clock.now_s())
            self._rt.start()

    def next_tick_s(self) -> float | None:
        """Mission time of the tick a phase started now would begin on (None before the first)."""
        if self.driver is None:
            return None
        return self.driver.t_of(self.driver.k + 1)

    def run_phase(self, ph: BenchPhase) -> None:
        """Fly ``ph`` from the next tick until it ends (its ticks, its stop rule, or a fault)."""
        d = self._ensure_driver(ph.t0)
        if self.loop is None:
            self.loop = self._make_loop(ph.fsw, ph.backend(), self.rig.clock, ph.cfg.controller.rate_hz,
                                        t0_s=ph.t0, sinks=[ph])
        if self._rt is not None:
            self._rt.hand_over(ph, self._switch_in)
            return
        self._switch_in(ph)
        while not ph.done:
            d.tick()

    def _switch_in(self, ph: BenchPhase) -> None:
        """Called on the tick thread (or the caller's, in lockstep) between two ticks."""
        d, loop = self.driver, self.loop
        assert d is not None and loop is not None
        k0 = d.k + 1
        ph._begin(k0, d.t_of(k0), d.slips("flight"))
        loop.switch(ph.fsw, ph.backend(), [ph], ph.cfg.controller.rate_hz)
        self.phase = ph
        d.align("flight", k0, ph.decim)
        d.enable("flight", not ph.done)
        if ph.done:
            self._end_phase(ph)

    def _end_phase(self, ph: BenchPhase) -> None:
        assert self.driver is not None
        self.driver.enable("flight", False)
        ph._finish()
        self.phase = None
        if self._rt is not None:
            self._rt.phase_done()

    def write_command(self, cmd: WheelCommand) -> None:
        """A command from outside the tick (zero torque at a phase's end): in real time it goes to
        the drive at the start of the next tick, on the tick's thread; in lockstep at once."""
        if self._rt is not None:
            with self._lock:
                self._pending.append(cmd)
        else:
            self.rig.backend.write_command(cmd)

    def close(self) -> None:
        """Stop the ticks (real time: end the thread). Idempotent."""
        rt, self._rt = self._rt, None
        if rt is not None:
            rt.stop()


class _RealTimeTicks:
    """The one real-time thread: ticks the session's driver from the first phase on, between phases
    too (the devices keep cycling with the last command held), until ``stop()``."""

    def __init__(self, session: BenchSession) -> None:
        self.session = session
        self._stop = threading.Event()
        self._done = threading.Event()
        self._switch: tuple[BenchPhase, Callable[[BenchPhase], None]] | None = None
        self._lock = threading.Lock()
        self._thread: threading.Thread | None = None
        self.error: BaseException | None = None

    def start(self) -> None:
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, name="bench-ticks", daemon=True)
            self._thread.start()

    def hand_over(self, ph: BenchPhase, switch_in: Callable[[BenchPhase], None]) -> None:
        self._done.clear()
        with self._lock:
            self._switch = (ph, switch_in)
        self.start()
        assert self._thread is not None
        # wait in short steps so the caller's signal handlers (Ctrl-C, SIGTERM) run meanwhile
        while not self._done.wait(0.05):
            if self.error is not None or not self._thread.is_alive():
                break
        if self.error is not None:
            raise RuntimeError(f"bench tick thread failed: {self.error}") from self.error

    def phase_done(self) -> None:
        self._done.set()

    def _run(self) -> None:
        d = self.session.driver
        assert d is not None
        try:
            while not self._stop.is_set():
                with self._lock:
                    sw, self._switch = self._switch, None
                if sw is not None:
                    sw[1](sw[0])
                d.tick()
        except BaseException as e:  # noqa: BLE001 - reported to the caller, which raises it
            self.error = e
            log.exception("bench tick thread failed")
            self._done.set()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            self._thread = None
        self._done.set()


class BenchPhase:
    """One bench phase: the rig ticked at its drive rate, the flight code every ``decim`` ticks.

    ``run(duration_s, request, stop_when, hil)`` flies it on the rig's session: ``request(t, rate)``
    -> motor torque request (N-m) each control cycle (``BenchBackend``), or ``hil`` the simulated
    spacecraft around the bench wheel (``HilBackend``). The phase keeps every record (``records``)
    and high-rate sample (``hr``) and streams both to its logs when the rig names them.
    """

    SENSOR_SILENT_CYCLES = 3     # control cycles of a silent torque sensor before it is a fault

    def __init__(self, rig: Any, cfg: Config, fsw: FlightSoftware | None = None, torque_source: str = "sensor",
                 progress: Callable[[dict], None] | None = None, t0_s: float | None = None,
                 phase: str = "", initial_state: dict | None = None, end_on_fault: bool = False) -> None:
        rate_hz = cfg.controller.rate_hz
        self.end_on_fault = end_on_fault     # a latched backend fault ends the phase (the experiments)
        self.cfg = cfg
        fsw = fsw if fsw is not None else FlightSoftware(FlightTables.from_config(cfg, attitude=False), 1)
        ratio = rig.drive_hz / rate_hz
        if abs(ratio - round(ratio)) > 1e-9:
            raise ConfigError(f"controller.rate_hz: the drive cycle ({rig.drive_hz:g} Hz) must be a multiple "
                              f"of the control rate ({rate_hz:g} Hz)")
        self.rig, self.fsw, self.decim = rig, fsw, int(round(ratio))
        self.dt = 1.0 / rig.drive_hz
        self.torque_source = torque_source
        self.phase = phase
        self.k = 0                   # ticks of this phase so far
        if rig.session is None:
            rig.session = rig.new_session()
        nxt = rig.session.next_tick_s()
        # first tick: the session's next (a new phase never repeats a drive cycle)
        self.t0 = nxt if nxt is not None else (rig.next_tick_s() if t0_s is None else t0_s)
        self.hr: list[dict] = []
        self.faults = 0
        self.progress = progress
        self.last_cmd = WheelCommand(0.0, 0.0, 0, enable=False)
        self.slips = 0               # drive ticks skipped because a tick ran late
        self.control_slips = 0       # control cycles among them (deadline slips of the 2-5 Hz loop)
        self.lag_s = 0.0             # the last control cycle's start past its deadline (logged)
        self.max_lag_s = 0.0
        self._silent_cycles = 0
        self._logs: tuple | None = None
        self._sink: LogSink | None = None
        self._keep = RecordSink(fsw.n, events=False)
        # the rig's further sinks (a live view): each cycle before the log drains its events, each tick's
        # high-rate sample to those with on_high_rate
        self._live = tuple(getattr(rig, "sinks", ()))
        self._live_hr = tuple(s for s in self._live if hasattr(s, "on_high_rate"))
        self.records = self._keep.records
        self.log_paths: list[str] = []
        self.event_log_path: str | None = None
        self.done = False
        self.backend_fault: str | None = None     # the latched backend fault that ended this phase
        self._backend_fault_seen = False
        self.hil: HilBackend | None = None
        self._request: Callable[[float, float], float] = lambda t, w: 0.0
        self._stop_when: Callable[[float, float], bool] | None = None
        self._n_ticks = 0
        self._k_start = 0
        self._slips0 = 0
        self._driver_slips0 = 0
        self._fault: str | None = None
        self._fault_period_end = False
        self._started = False
        if rig.loops is None:
            rig.loops = []
        rig.loops.append(self)
        if rig.log_files_for is not None:
            record_path, hr_path = rig.log_files_for(len(rig.loops) - 1, phase)
            self._open_logs(record_path, hr_path, initial_state)

    def _open_logs(self, record_path: str, hr_path: str, initial_state: dict | None = None) -> None:
        """Stream every record as it is made (a Ctrl-C or a crash loses nothing already written)."""
        from rwdither.fsw.telemetry.checkpoints import CheckpointWriter, checkpoints_path_for
        from rwdither.fsw.telemetry.events_log import EventLogWriter, events_path_for
        from rwdither.fsw.telemetry.log import TelemetryLogWriter, make_meta
        attitude = self.fsw.tables.vehicle is not None
        meta = make_meta(self.cfg, kind="bench", attitude=attitude, phase=self.phase)
        if initial_state is not None:
            meta["initial_state"] = initial_state      # a warm start: replay restores it first
        if self.rig.calibration is not None:
            meta["calibration"] = self.rig.calibration  # the tare applied to the sensor readings
        rec = TelemetryLogWriter(record_path, meta, record_columns(self.fsw.n), overwrite=True)
        hr = TelemetryLogWriter(hr_path, {**meta, "kind": "bench-high-rate"}, HR_COLUMNS, overwrite=True)
        self._sink = LogSink(rec, self.fsw.n, EventLogWriter(events_path_for(record_path), overwrite=True),
                             checkpoint_writer=CheckpointWriter(checkpoints_path_for(record_path), overwrite=True))
        self._logs = (rec, hr)
        self.log_paths = [str(w.path) for w in self._logs]
        self.event_log_path = str(self._sink.event_writer.path)

    def _sensor_fault(self) -> str | None:
        """A torque sensor silent for SENSOR_SILENT_CYCLES control cycles in a row (after its first
        frame) is a fault: the bench cannot see the reaction torque it is there to measure."""
        sen = self.rig.sensor
        if sen is None or sen.last_sample is None:
            return None
        self._silent_cycles = self._silent_cycles + 1 if sen.fault else 0
        return "torque_sensor_silent" if self._silent_cycles >= self.SENSOR_SILENT_CYCLES else None

    def close_logs(self) -> None:
        if self._sink is not None:
            self._sink.close()
            self._sink = None
        if self._logs:
            self._logs[1].close()
            self._logs = None

    def t(self) -> float:
        """Mission time of this phase's next tick."""
        if not self._started:
            nxt = self.rig.session.next_tick_s()
            return self.t0 if nxt is None else nxt
        return self.rig.session.driver.t_of(self._k_start + self.k)

    # --- the session's side -----------------------------------------------------------------
    def backend(self) -> Any:
        return self.hil.bind(self) if self.hil is not None else BenchBackend(self)

    def _begin(self, k0: int, t0: float, driver_slips: int) -> None:
        if not self._started:
            self._started = True
            self.t0 = t0
            for s in self._live:                 # a live view names the phase it now shows
                if hasattr(s, "phase_started"):
                    s.phase_started(self.phase)
        self._k_start = k0 - self.k          # a second run goes on counting the phase's ticks
        self._driver_slips0 = driver_slips
        self.done = self.k >= self._n_ticks

    def _finish(self) -> None:
        if self.hil is not None:
            self.hil.finish(self)

    # --- the loop's backend interface (through BenchBackend / HilBackend) ---------------------
    def sample_bench(self, t_k: float) -> tuple[Any, TorqueSample | None, str | None, float]:
        """The control tick's latched samples: (tach, torque sample, fault, drive rate)."""
        lt = self.rig.session.latch
        be = self.rig.backend
        tach = be.read_tach()
        self._backend_fault_seen = bool(be.fault)
        fault = be.fault or self._sensor_fault()
        self._fault = fault
        return tach, lt.torque, fault, lt.rate_rad_s

    def apply_roll(self, cmd: WheelCommand) -> None:
        self.rig.backend.write_command(cmd)
        self.last_cmd = cmd
        if self._fault:
            self.faults += 1
        if self.progress:
            lt = self.rig.session.latch
            self.progress({"t_s": lt.t_s - self.t0, "rate_rad_s": lt.rate_rad_s, "torque_nm": cmd.torque_nm,
                           "mode": self.fsw.mode.name, "fault": self._fault})
        # a latched backend fault the flight code has seen (it is in SAFE now, the zero command
        # recorded): the phase ends with this control period
        if self._backend_fault_seen and self.end_on_fault and self.rig.backend_fault is not None:
            self._fault_period_end = True

    def on_cycle(self, rec: CycleRecord) -> None:
        """Sink: the record to the rig's further sinks, the phase's log (and kept in ``records``)."""
        for s in self._live:
            s.on_cycle(rec)
        if self._sink is not None:
            self._sink.on_cycle(rec)
        self._keep.on_cycle(rec)

    def _record_tick(self, k: int, lt: TickLatch | None) -> None:
        """The high-rate sample of tick ``k`` (a tick sink), then the phase's end rules."""
        if lt is None:
            return
        k_rel = k - self._k_start
        if k_rel > self.k:                     # ticks skipped by an overrun
            self.slips += k_rel - self.k
        self.k = k_rel
        be = self.rig.backend
        tach = be.read_tach()
        tq = lt.torque
        self.max_lag_s = max(self.max_lag_s, self.rig.clock.now_s() - lt.t_s)
        self.hr.append({"t_s": lt.t_s, "rate_rad_s": lt.rate_rad_s, "tach_counts": tach.counts,
                        "tach_sign": tach.sign,
                        "reaction_torque_nm": (tq.torque_nm if tq is not None and tq.status == SampleStatus.OK
                                               else (self.hr[-1]["reaction_torque_nm"] if self.hr else 0.0)),
                        "drive_torque_nm": _val(be.read_drive_torque()),
                        "motor_torque_nm": self.last_cmd.torque_nm if self.last_cmd.enable else 0.0,
                        "fault": 1 if be.fault else 0})
        if self._logs:
            self._logs[1].write(self.hr[-1])
        for s in self._live_hr:
            s.on_high_rate(self.hr[-1])
        self.k += 1
        stop = self._stop_when is not None and self._stop_when(lt.t_s, lt.rate_rad_s)
        period_end = self.k % self.decim == 0
        if self._fault_period_end and period_end:
            self.backend_fault = self.rig.backend_fault
        self.done = stop or self.k >= self._n_ticks or (self._fault_period_end and period_end)

    def run(self, duration_s: float, request: Callable[[float, float], float] | None,
            stop_when: Callable[[float, float], bool] | None = None, hil: HilBackend | None = None) -> None:
        """``request(t, rate)`` -> motor torque request (N-m) each control cycle; ``stop_when(t, rate)``
        ends the phase at the first drive tick where it holds; ``hil`` couples a simulated spacecraft.
        With ``end_on_fault`` a latched backend fault ends it too (``backend_fault``), once the flight
        code has seen it, and a phase started on a faulted backend runs no cycle; without, the phase
        runs on in SAFE with zero torque."""
        bf = self.rig.backend_fault if self.end_on_fault else None
        if bf is not None:
            self.backend_fault = bf
            return
        self._request = request if request is not None else (lambda t, w: 0.0)
        self._stop_when = stop_when
        self.hil = hil
        self._n_ticks = self.k + int(round(duration_s / self.dt))
        self._slips0 = self.control_slips
        self.rig.session.run_phase(self)

    def zero(self) -> None:
        """Zero torque now (SAFE exit path and end of experiment)."""
        self.rig.session.write_command(WheelCommand(self.t(), 0.0, self.fsw.cycle, enable=False))


class BenchBackend:
    """``fsw.loop.Backend`` of a torque-profile phase: the tick's latched samples in, the command out;
    the world moves by ticks, not by ``advance``."""

    done = False

    def __init__(self, phase: BenchPhase) -> None:
        self.phase = phase

    def sample(self, i: int, t_k: float) -> CycleInputs:
        ph = self.phase
        tach, tq, fault, rate = ph.sample_bench(t_k)
        return CycleInputs(t_k, [tach], None, tq, [ph._request(t_k, rate)], [fault])

    def apply(self, i: int, out: CycleOutputs) -> None:
        self.phase.apply_roll(out.commands[0])

    def advance(self, t_k: float, period_s: float) -> None:
        pass


class HilBackend:
    """Hardware in the loop as a backend (REQ HIL-001..003): the simulated spacecraft around the
    bench wheel.

    The bench wheel is the roll wheel: its tach and the measured reaction torque go to the flight
    code with the simulated attitude and the other two (simulated) wheels; the roll command goes to
    the bench drive, the other two to the simulation. Each control period's ticks are recorded
    first; at the next control cycle (and when the phase ends) the spacecraft's roll wheel, a
    frictionless momentum proxy (``SimSpacecraft.make_momentum_proxy``), is driven over the period
    by its mean measured reaction torque (``drive_momentum_proxy``), so the vehicle's momentum
    balance is exactly the measured one; the truth is kept for the paper's metrics.
    """

    done = False

    def __init__(self, sc: Any, source: str, inertia_kg_m2: float, w_hand_over: float, offset_s: float) -> None:
        from rwdither.sim.truth import Recorder
        self.sc, self.source, self.j_kg_m2 = sc, source, inertia_kg_m2
        self.w_prev = w_hand_over
        self.offset_s = offset_s            # mission time = bench time + offset
        self.rec = Recorder()
        self.samples: list[float] = []
        self._att: Any = None
        self._t = 0.0
        self._k0: int | None = None         # hr index of the period under way
        self.phase: BenchPhase | None = None
        self.period_s = 0.0

    def sample(self, i: int, t_k: float) -> CycleInputs:
        ph = self.phase
        assert ph is not None
        if self._k0 is not None:
            self._advance_vehicle(ph, self._k0)        # the period that just ended
        self._k0 = len(ph.hr)
        tach, tq, fault, _ = ph.sample_bench(t_k)
        sc = self.sc
        att = sc.read_attitude(0)._replace(t_s=t_k)
        tachs = [sc.read_tach(0, j)._replace(t_s=t_k) for j in range(3)]
        tachs[ROLL] = tach
        self._att = sc.plant.attitude_error_rad()[0].copy()
        self._t = t_k
        return CycleInputs(t_k, tachs, att, tq, None, [None, fault, None])

    def apply(self, i: int, out: CycleOutputs) -> None:
        assert self.phase is not None
        self.phase.apply_roll(out.commands[ROLL])
        for j in (0, 2):
            self.sc.write_command(0, j, out.commands[j])

    def advance(self, t_k: float, period_s: float) -> None:
        self.period_s = period_s

    def bind(self, phase: BenchPhase) -> HilBackend:
        self.phase = phase
        self.period_s = 1.0 / phase.cfg.controller.rate_hz
        return self

    def finish(self, phase: BenchPhase) -> None:
        """The phase ended: the last period moves the vehicle too."""
        if self._k0 is not None:
            self._advance_vehicle(phase, self._k0)
            self._k0 = None

    def _advance_vehicle(self, phase: BenchPhase, k0: int) -> None:
        sc = self.sc
        hr = phase.hr[k0:]
        period_s = self.period_s
        if self.source == "drive_rate":
            # momentum exchanged over the period, from the drive's own rate: -J (w_end - w_start) / T
            w_prev = phase.hr[k0 - 1]["rate_rad_s"] if k0 > 0 else self.w_prev
            tr_mean = -self.j_kg_m2 * (hr[-1]["rate_rad_s"] - w_prev) / period_s if hr else 0.0
        else:
            tr = [h["reaction_torque_nm"] if self.source == "sensor" else -h["drive_torque_nm"] for h in hr]
            tr_mean = float(np.mean(tr)) if tr else 0.0
        sc.drive_momentum_proxy(0, ROLL, -tr_mean)
        cmd = sc.cmd.copy()
        brate = sc.plant.body_rate_rad_s[0].copy()
        wrate = sc.plant.wheel_rate_rad_s[0].copy()
        modal = sc.plant.modal.copy()
        st = sc.advance(period_s)
        wm = st[0, 0:3].copy()
        wm[ROLL] = float(np.mean([h["rate_rad_s"] for h in hr]))
        self.rec.add(self._t + self.offset_s, att=self._att[None, :], attmax=st[:, 3:6].copy(),
                     brate=brate[None, :], wrate=wrate[None, :], wmean=wm[None, :], trm=st[:, 6:9].copy(),
                     modal=modal, cmd=cmd)
        self.samples.append(tr_mean)
