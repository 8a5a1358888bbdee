"""What every wheel backend offers the bench tools, on top of the flight code's HAL.

A wheel backend (``drivers.canopen_wheel.CanopenWheel``, ``drivers.nsp_wheel.NspWheel``) is a
``TachSensor`` and a ``WheelActuator`` for the flight code, plus a lifecycle and supervision for the
bench. It runs its drive cycle either on its own thread (bench, real time) or one cycle at a time
when the bench steps it in lockstep with a simulated clock (tests, fast emulated runs).
"""
from __future__ import annotations

import logging
import threading
from collections.abc import Callable
from typing import Protocol, runtime_checkable

from rwdither.fsw.clock import Clock
from rwdither.fsw.errors import ExitCode, RwditherError
from rwdither.fsw.interfaces import TachSample, TorqueSample, WheelCommand

log = logging.getLogger("rwdither.drivers")


class DriverError(RwditherError, RuntimeError):
    """A backend could not do what was asked; ``__cause__`` keeps the low-level error."""

    exit_code = ExitCode.DEVICE_ERROR


@runtime_checkable
class WheelBackend(Protocol):
    counters: dict[str, int]

    def start(self) -> None:
        """Boot the drive until it accepts torque (CiA 402: OPERATION ENABLED). Raises DriverError."""

    def stop(self) -> None:
        """Zero torque, disable the drive, release the bus. Idempotent; safe in ``finally``."""

    def read_tach(self) -> TachSample:
        """Latest drive velocity re-quantized to the configured tachometer format."""

    def read_drive_torque(self) -> TorqueSample | None:
        """Latest torque the drive reports (motor torque), if it reports one."""

    def write_command(self, cmd: WheelCommand) -> None:
        """Hold this setpoint until the next; clamp to the torque limit; ``enable=False`` -> zero."""

    @property
    def fault(self) -> str | None:
        """None while healthy, else a short reason (``heartbeat_lost``, ``emcy:0x2310``, ...)."""

    def cycle_once(self, t_s: float) -> None:
        """Lockstep: run exactly one drive cycle at mission time ``t_s`` (no own thread)."""


class PeriodicDevice:
    """The one base of every periodic device (REQ DEV-001), drivers and emulated devices alike.

    After python-can's ``BusABC``: a device writes only ``_open()``, ``_cycle(t_s)`` and ``_close()``;
    the base owns the rest, the same for a CiA 402 drive, an NSP wheel, a torque sensor or the
    emulator of one:

    - ``cycle_once(t_s)``, the one verb for "one cycle": the caller's tick (the bench's
      ``RateGroupDriver``, lockstep or real time) runs exactly one cycle at mission time ``t_s``; an
      exception in it is counted (``cycle_errors``) and logged, never raised into the caller;
    - a thread of its own only when ``threaded`` (a device run standalone, e.g. by an emulator): the
      period on absolute deadlines of ``clock``, an overrun skipping whole periods (``overruns``),
      never a burst; ``_spawn`` starts any further thread a device needs (a server), which the base
      joins at ``stop()``;
    - ``start()`` (``_open`` then the thread; a failure to open raises, nothing is left running),
      ``stop()`` idempotent and safe in ``finally`` (never raises), the context manager, and the
      ``counters`` every device reports (``cycles``, ``cycle_errors``, ``overruns`` and its own).
    """

    #: a device's name in thread names and log lines
    device_name = "device"

    def __init__(self, clock: Clock, period_s: float, *, threaded: bool = False) -> None:
        if not period_s > 0:
            raise ValueError(f"{self.device_name}: period must be > 0 s, got {period_s!r}")
        self.clock = clock
        self.period_s = float(period_s)
        self.threaded = bool(threaded)
        if not hasattr(self, "counters"):
            self.counters: dict[str, int] = {}
        for k in ("cycles", "cycle_errors", "overruns"):
            self.counters.setdefault(k, 0)
        self._running = False
        self._stopping = threading.Event()
        self._threads: list[threading.Thread] = []

    # --- what a device writes ---------------------------------------------------------------
    def _open(self) -> None:
        """Open the port or bus and bring the device up (raise ``DriverError`` if it cannot)."""

    def _cycle(self, t_s: float) -> None:
        """One cycle at mission time ``t_s``."""
        raise NotImplementedError

    def _close(self) -> None:
        """Leave the device safe and release the port or bus (called once per ``start``)."""

    # --- what the base owns -----------------------------------------------------------------
    @property
    def running(self) -> bool:
        return self._running

    @property
    def stopping(self) -> bool:
        """True from ``stop()`` on: a device's own thread loops end when it is set."""
        return self._stopping.is_set()

    def start(self) -> None:
        """Open the device, then (``threaded``) start its cycle thread. Idempotent."""
        if self._running:
            return
        self._stopping.clear()
        self._open()
        self._running = True
        if self.threaded:
            self._spawn(self._run_periodic, "cycle")

    def stop(self) -> None:
        """End the threads, then ``_close()``. Idempotent; never raises."""
        self._stopping.set()
        threads, self._threads = self._threads, []
        for th in threads:
            if th is not threading.current_thread():
                th.join(timeout=max(2.0, 3.0 * self.period_s))
        if self._running:
            self._running = False
            try:
                self._close()
            except Exception:  # noqa: BLE001 - stop() runs in finally blocks
                self.counters["cycle_errors"] += 1
                log.exception("%s: close failed", self.device_name)

    def cycle_once(self, t_s: float) -> None:
        """Exactly one cycle at mission time ``t_s`` (the caller's tick)."""
        try:
            self._cycle(t_s)
        except Exception:  # noqa: BLE001 - a device cycle never raises into the tick
            self.counters["cycle_errors"] += 1
            log.exception("%s: cycle failed", self.device_name)
        self.counters["cycles"] += 1

    def _spawn(self, target: Callable[[], None], what: str) -> threading.Thread:
        """Start a daemon thread of this device (joined by ``stop()``)."""
        th = threading.Thread(target=target, name=f"{self.device_name}-{what}", daemon=True)
        self._threads.append(th)
        th.start()
        return th

    def _run_periodic(self) -> None:
        period, clock = self.period_s, self.clock
        t_next = clock.now_s()
        while not self._stopping.is_set():
            self.cycle_once(t_next)
            t_next += period
            now = clock.now_s()
            if now >= t_next:
                missed = int((now - t_next) // period) + 1     # skip whole periods, never burst
                self.counters["overruns"] += missed
                t_next += missed * period
            clock.sleep_until(t_next)

    def __enter__(self) -> PeriodicDevice:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()
