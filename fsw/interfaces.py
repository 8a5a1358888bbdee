"""HAL message types and capability protocols shared by flight code, drivers and simulation.

Flight code (`fsw.*`) meets hardware (`drivers.*`) and plant models (`sim.*`) only through the
immutable messages and Protocols in this module. Messages are ``NamedTuple``s: as immutable as a
frozen dataclass, and about four times cheaper to build (a cycle builds seven of them). Every input sample carries one timestamp and one
sequence number. Units are SI and carried in the field names.

Sign convention (stated once, used everywhere): a wheel's rate ``rate_rad_s`` is its spin rate
relative to the vehicle about its own axis; a positive motor torque ``torque_nm`` accelerates the
wheel toward positive rate; the vehicle feels the reaction ``T_r = -J * d(rate)/dt``.
"""
from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import IntEnum
from typing import Any, NamedTuple, Protocol, runtime_checkable


class SampleStatus(IntEnum):
    """Validity of one input sample, as reported by the device or its driver."""

    OK = 0
    STALE = 1      # device answered but the value did not refresh (same sequence number)
    TIMEOUT = 2    # no answer within the driver's deadline
    ERROR = 3      # corrupt frame, CRC error, out-of-range value, device fault


class Mode(IntEnum):
    """Flight software modes (a wheel drive only produces torque in CONTROL). The flight code starts
    in CONTROL and latches SAFE on a drive fault; the values are what the record's ``mode`` column
    holds (0 and 1 were OFF and STANDBY, never entered, and stay unused so old logs read the same)."""

    CONTROL = 2
    SAFE = 3


@dataclass(frozen=True, slots=True)
class TachFormat:
    """A digital tachometer word: ``magnitude_bits`` of magnitude plus one sign bit.

    Full scale ``full_scale_rad_s`` maps to the largest magnitude code ``2**bits - 1``; one LSB is
    ``full_scale_rad_s / (2**bits - 1)`` (Table 1: 6000 rpm / 4095 = 0.1534 rad/s).

    ``quantization`` is ``"truncate"`` (the default: a counter of whole LSBs, so a reading of 0 covers
    ``|w| < 1 LSB``) or ``"round"`` (a reading of 0 covers ``|w| < 1/2 LSB``). Magnitudes beyond full
    scale saturate at the largest code. The sign bit is 1 for negative rate and is kept even when the
    magnitude is 0 (a direction-sensing encoder knows the direction of the last edge).
    """

    magnitude_bits: int = 12
    full_scale_rad_s: float = 6000.0 * 2.0 * math.pi / 60.0
    quantization: str = "truncate"
    # derived once (they are read several times per cycle): the largest code and one LSB
    max_counts: int = field(init=False, repr=False, compare=False)
    lsb_rad_s: float = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        mc = (1 << self.magnitude_bits) - 1
        object.__setattr__(self, "max_counts", mc)
        object.__setattr__(self, "lsb_rad_s", self.full_scale_rad_s / mc)

    def encode(self, rate_rad_s: float) -> tuple[int, int]:
        """True rate -> (magnitude counts, sign bit).

        Exact at LSB edges: the count is corrected against the same products ``k * lsb`` that
        ``decode`` uses, so ``encode(decode(k)) == k`` for every code. Infinite rates saturate;
        NaN raises ValueError.
        """
        return encode_tach(rate_rad_s, self.lsb_rad_s, self.max_counts, self.quantization == "round")

    def decode(self, counts: int, sign: int) -> float:
        """(magnitude counts, sign bit) -> rate in rad/s. A zero magnitude decodes to 0.0."""
        if counts < 0 or counts > self.max_counts:
            raise ValueError(f"tach magnitude {counts} outside 0..{self.max_counts}")
        rate = counts * self.lsb_rad_s
        return -rate if sign else rate


def encode_tach(rate_rad_s: float, lsb_rad_s: float, max_counts: int, rounding: bool) -> tuple[int, int]:
    """``TachFormat.encode`` on plain numbers (the simulated tach of a compiled population runs it)."""
    if rate_rad_s != rate_rad_s:
        raise ValueError("tach rate is NaN")
    sign = 1 if rate_rad_s < 0.0 else 0
    a = abs(rate_rad_s)
    lsb = lsb_rad_s
    mc = max_counts
    if a >= (mc + 1) * lsb:
        return mc, sign
    if rounding:
        counts = int(math.floor(a / lsb + 0.5))
        while counts > 0 and a < (counts - 0.5) * lsb:
            counts -= 1
        while a >= (counts + 0.5) * lsb:
            counts += 1
    else:
        counts = int(math.floor(a / lsb))
        while counts > 0 and a < counts * lsb:
            counts -= 1
        while a >= (counts + 1) * lsb:
            counts += 1
    return (counts if counts < mc else mc), sign


class TachSample(NamedTuple):
    """One tachometer reading of one wheel, sampled at ``t_s`` (mission time)."""

    t_s: float
    counts: int
    sign: int
    seq: int
    status: SampleStatus = SampleStatus.OK


class TorqueSample(NamedTuple):
    """One reaction-torque sensor reading (N-m about the wheel axis), time-stamped on arrival."""

    t_s: float
    torque_nm: float
    seq: int
    status: SampleStatus = SampleStatus.OK


class AttitudeSample(NamedTuple):
    """Attitude of the body frame B relative to the LVLH frame L, and body inertial rate.

    ``q_bl`` is the scalar-last unit quaternion (x, y, z, w) rotating L into B;
    ``rate_rad_s`` is the body's inertial angular rate in body axes (a rate-gyro output).
    """

    t_s: float
    q_bl: tuple[float, float, float, float]
    rate_rad_s: tuple[float, float, float]
    seq: int
    status: SampleStatus = SampleStatus.OK


class WheelCommand(NamedTuple):
    """What the flight code asks of one wheel drive for the coming control period.

    ``torque_nm`` is the motor torque setpoint held until the next command (zero-order hold); it
    already includes any flight-software dither. The electronics dither fields switch on a
    continuous generator in the wheel drive electronics that adds
    ``dither_amplitude_nm * sin(dither_freq_rad_s * (t - dither_t0_s))`` to the setpoint at the
    drive's own (high) rate; ``dither_t0_s`` is the mission time at which the flight code enabled
    it, so the generator's phase is a function of logged state.
    ``enable`` False asks the drive to produce no torque at all (safe / standby).
    """

    t_s: float
    torque_nm: float
    seq: int
    enable: bool = True
    dither_enabled: bool = False
    dither_amplitude_nm: float = 0.0
    dither_freq_rad_s: float = 0.0
    dither_t0_s: float = 0.0

    def electronics_dither_nm(self, t_s: float) -> float:
        """The electronics generator's output at mission time ``t_s`` (0 when disabled)."""
        if not (self.enable and self.dither_enabled):
            return 0.0
        return self.dither_amplitude_nm * math.sin(self.dither_freq_rad_s * (t_s - self.dither_t0_s))


@runtime_checkable
class TachSensor(Protocol):
    """A source of tachometer samples for one wheel."""

    def read_tach(self) -> TachSample: ...


@runtime_checkable
class TorqueSensor(Protocol):
    """A source of reaction-torque samples; ``None`` when no new sample arrived since the last call."""

    def read_torque(self) -> TorqueSample | None: ...


@runtime_checkable
class AttitudeSensor(Protocol):
    """A source of attitude + body-rate samples."""

    def read_attitude(self) -> AttitudeSample: ...


@runtime_checkable
class WheelActuator(Protocol):
    """A wheel drive that accepts torque commands. Implementations clamp torque again."""

    def write_command(self, cmd: WheelCommand) -> None: ...


class CycleInputs(NamedTuple):
    """Everything the flight code is given in one control cycle (the HAL's input message).

    A backend builds one per cycle (``fsw.loop.Backend.sample``); the telemetry record logs it whole
    and a replay serves it back. ``tachs[i]`` is wheel ``i``'s sample or ``None`` (absent);
    ``request_nm`` (bench torque profiles) replaces the attitude controller's requests;
    ``drive_faults[i]`` is a backend's supervision verdict (any fault -> SAFE, latched). HAL
    samples only: the cycle's timing (slips, lag) is the rate group's, in ``CycleRecord``.
    """

    t_s: float
    tachs: tuple | list                        # of TachSample | None, one per wheel
    att: AttitudeSample | None = None
    torque: TorqueSample | None = None
    request_nm: tuple | list | None = None     # of float, one per wheel
    drive_faults: tuple | list | None = None   # of str | None, one per wheel


class WheelStatus(NamedTuple):
    """One wheel's part of a cycle's outputs: the compensation terms, verdicts and the command as
    recorded (field order = ``fsw.telemetry.channels.WHEEL_STATUS``)."""

    tach_verdict: int
    rate_meas_rad_s: float
    rate_est_rad_s: float
    request_nm: float
    viscous_nm: float
    coulomb_nm: float
    offset_nm: float
    dither_fsw_nm: float
    in_window: int
    comp_sign: int
    dither_enabled: int
    dither_amp_nm: float
    dither_freq_rad_s: float
    dither_t0_s: float
    cmd_torque_nm: float
    enable: int
    adapt_coulomb_nm: float = 0.0
    adapt_viscous_nm_s_rad: float = 0.0
    adapt_coulomb_sd_nm: float = 0.0
    adapt_viscous_sd_nm_s_rad: float = 0.0
    adapt_status: int = 0


class CycleOutputs(NamedTuple):
    """What one control cycle produced: the commands to apply and the flight code's status."""

    cycle: int
    commands: tuple                            # of WheelCommand, one per wheel
    wheels: tuple                              # of WheelStatus, one per wheel
    mode: int
    att_err_rad: tuple[float, float, float]
    tach_rejects: int
    clamps: int
    events: int                                # events emitted since reset (throttled included)


class CycleRecord(NamedTuple):
    """One cycle as the loop hands it to its sinks (``fsw.loop.Sink``), never the flight code itself.

    ``slips`` and ``lag_s`` are the rate group's: cycles skipped so far and how late this one started
    (a replay serves the logged ones); ``events`` are the event tuples ``(t_s, id, name, severity,
    text)`` the flight code emitted in this cycle, in order, drained by the loop (every sink sees
    them all); ``state()`` is the flight state after the cycle as a snapshot (a checkpoint writer's
    only way in: it reads, it cannot change the flight code)."""

    inputs: CycleInputs
    outputs: CycleOutputs
    slips: int
    lag_s: float
    events: tuple
    state: Callable[[], dict[str, Any]]
