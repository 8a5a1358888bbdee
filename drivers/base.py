"""What every wheel backend offers the bench tools, on top of the flight code's HAL.

A wheel backend (``drivers.canopen_wheel.CanopenWheel``, ``drivers.nsp_wheel.NspWheel``) is a
``TachSensor`` and a ``WheelActuator`` for the flight code, plus a lifecycle and supervision for the
bench. It runs its drive cycle either on its own thread (bench, real time) or one cycle at a time
when the bench steps it in lockstep with a simulated clock (tests, fast emulated runs).
"""
from __future__ import annotations

from typing import Protocol, runtime_checkable

from rwdither.fsw.errors import ExitCode, RwditherError
from rwdither.fsw.interfaces import TachSample, TorqueSample, WheelCommand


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
