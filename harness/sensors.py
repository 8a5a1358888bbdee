"""The reaction-torque sensor kinds: one place that builds a sensor driver, or its emulator, by kind.

``KINDS`` maps a kind name (the ``torque_sensor.kind`` config key; ``native`` when absent) to a
``SensorKind``: how to validate its config section, build its driver, and emulate it. The rigs
(``harness.bench``), ``rwdither emulate --sensor KIND`` and ``rwdither bench --emulated ...
--sensor KIND`` all go through here, so a new kind is one ``register(SensorKind(...))``.

Every driver has the surface of ``drivers.serial_sensor.SerialTorqueSensor``: ``start()``,
``stop()``, ``read_torque()``, ``poll()`` (lockstep), ``fault``, ``silent``, ``last_sample``,
``counters``. Every emulated device has ``emit_once(t_s)`` (lockstep: sample now), ``start()``
(sample on its own thread, real time), ``close()``, and the line faults of its kind.
"""
from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

from rwdither.fsw.clock import Clock
from rwdither.fsw.config import ConfigError

DEFAULT_KIND = "native"


@dataclass
class SensorContext:
    """What a driver may share with the rig it is part of."""

    backend: Any = None          # the wheel backend (a sensor on the wheel's CAN bus joins its network)


@dataclass
class EmulatorContext:
    """What an emulated sensor measures and where it lives."""

    source: Callable[[], float]   # the true reaction torque, N-m
    rate_hz: float = 100.0        # sample rate (lockstep: the rig's tick)
    noise_nm: float = 0.0
    seed: int = 1
    lockstep: bool = True         # False: real time (``rwdither emulate``), the device samples on a thread
    can_channel: str | None = None   # the emulated CAN bus's python-can virtual channel, if any
    extra: dict = field(default_factory=dict)


@dataclass
class EmulatedSensor:
    device: Any                   # emit_once(t_s), start(), close()
    section: dict                 # the torque_sensor config section that connects a driver to it (with kind)


@dataclass(frozen=True)
class SensorKind:
    name: str
    summary: str
    load: Callable[[Mapping[str, Any], str], Any]             # (section without kind, path) -> params
    driver: Callable[[Any, Any, bool, SensorContext], Any]    # (params, clock, threaded, ctx) -> sensor
    emulate: Callable[[EmulatorContext], EmulatedSensor]


KINDS: dict[str, SensorKind] = {}


def register(kind: SensorKind) -> SensorKind:
    KINDS[kind.name] = kind
    return kind


def names() -> list[str]:
    return list(KINDS)


def get(name: str, path: str = "torque_sensor.kind") -> SensorKind:
    """The kind ``name``; ConfigError naming the known kinds otherwise."""
    k = KINDS.get(name) if isinstance(name, str) else None
    if k is None:
        raise ConfigError(f"{path}: sensor kind {name!r} is not available (kinds: {', '.join(KINDS)})")
    return k


def split(section: Mapping[str, Any], path: str = "torque_sensor") -> tuple[SensorKind, dict]:
    if not isinstance(section, Mapping):
        raise ConfigError(f"{path}: must be a mapping, got {type(section).__name__}")
    rest = dict(section)
    return get(rest.pop("kind", DEFAULT_KIND), f"{path}.kind"), rest


def load(section: Mapping[str, Any], path: str = "torque_sensor") -> tuple[SensorKind, Any]:
    """Validate a ``torque_sensor`` section: (its kind, its params). ConfigError names the key."""
    kind, rest = split(section, path)
    return kind, kind.load(rest, path)


def build(section: Mapping[str, Any], clock: Clock, threaded: bool = True, ctx: SensorContext | None = None) -> Any:
    """The driver for a ``torque_sensor`` section (not started)."""
    kind, params = load(section)
    return kind.driver(params, clock, threaded, ctx or SensorContext())


def emulate(name: str, ctx: EmulatorContext) -> EmulatedSensor:
    """An emulated sensor of kind ``name`` (its device open, not sampling yet) and its config section."""
    return get(name, "--sensor").emulate(ctx)


# ------------------------------------------------------------------------------------------------
# native: the project's framed serial protocol (drivers.torque_protocol)
# ------------------------------------------------------------------------------------------------
def _native_load(data: Mapping[str, Any], path: str) -> Any:
    from rwdither.drivers.serial_sensor import load_params
    return load_params(data, path)


def _native_driver(params: Any, clock: Clock, threaded: bool, ctx: SensorContext) -> Any:
    from rwdither.drivers.serial_sensor import SerialTorqueSensor
    return SerialTorqueSensor(params, clock, threaded=threaded)


def _stale_s(ctx: EmulatorContext, real_time_s: float) -> float:
    # lockstep: five ticks of the rig's clock; real time: a pty and two processes in between
    return 5.0 / ctx.rate_hz if ctx.lockstep else real_time_s


def _native_emulate(ctx: EmulatorContext) -> EmulatedSensor:
    from rwdither.sim.torque_sensor_device import TorqueSensorDevice
    dev, path = TorqueSensorDevice.open_pty(source=ctx.source, rate_hz=ctx.rate_hz, noise_nm=ctx.noise_nm,
                                            seed=ctx.seed)
    sec: dict[str, Any] = {"kind": "native", "port": path, "baudrate": 115200}
    if ctx.lockstep:
        sec["stale_after_s"] = _stale_s(ctx, 0.1)
    return EmulatedSensor(dev, sec)


register(SensorKind("native", "the framed serial protocol of docs/torque_sensor.md (COBS, CRC-16)",
                    _native_load, _native_driver, _native_emulate))


# ------------------------------------------------------------------------------------------------
# modbus: Modbus RTU over RS-485 (pymodbus client; pymodbus server as the emulator)
# ------------------------------------------------------------------------------------------------
MODBUS_EMULATED = {"unit_id": 7, "function": "input", "register": 100, "data_type": "int32",
                   "word_order": "big", "byte_order": "big", "scale": 1e-6, "status_register": 102,
                   "status_mask": 0x0003}
"""The emulated Modbus sensor's register map: an int32 in input registers 100-101, 1 uN-m per
count, status bits in register 102 (0x1 overrange, 0x2 fault): a typical strain-gauge amplifier."""


def _modbus_load(data: Mapping[str, Any], path: str) -> Any:
    from rwdither.drivers.modbus_sensor import load_params
    return load_params(data, path)


def _modbus_driver(params: Any, clock: Clock, threaded: bool, ctx: SensorContext) -> Any:
    from rwdither.drivers.modbus_sensor import ModbusTorqueSensor
    return ModbusTorqueSensor(params, clock, threaded=threaded)


def _modbus_emulate(ctx: EmulatorContext) -> EmulatedSensor:
    from rwdither.drivers.modbus_sensor import load_params
    from rwdither.sim.modbus_sensor_device import ModbusSensorDevice
    layout = load_params({"port": "emulated", "baudrate": 115200, **MODBUS_EMULATED})
    dev, path = ModbusSensorDevice.open_pty(ctx.source, layout, rate_hz=ctx.rate_hz, noise_nm=ctx.noise_nm,
                                            seed=ctx.seed)
    sec: dict[str, Any] = {"kind": "modbus", "port": path, "baudrate": 115200, **MODBUS_EMULATED,
                           "poll_hz": float(ctx.rate_hz)}
    if ctx.lockstep:
        # the rig's clock stands still during a poll: the timeout is wall time spent per unanswered
        # poll, not bench time; a reply later than that (a stalled host) is one missed reading
        sec.update({"timeout_s": 0.05, "stale_after_s": _stale_s(ctx, 0.1)})
    else:
        sec.update({"timeout_s": 0.05, "stale_after_s": 0.25})
    return EmulatedSensor(dev, sec)


register(SensorKind("modbus", "Modbus RTU over RS-485: a register polled at poll_hz",
                    _modbus_load, _modbus_driver, _modbus_emulate))


# ------------------------------------------------------------------------------------------------
# ascii: one reading per line
# ------------------------------------------------------------------------------------------------
def _ascii_load(data: Mapping[str, Any], path: str) -> Any:
    from rwdither.drivers.ascii_sensor import load_params
    return load_params(data, path)


def _ascii_driver(params: Any, clock: Clock, threaded: bool, ctx: SensorContext) -> Any:
    from rwdither.drivers.ascii_sensor import AsciiTorqueSensor
    return AsciiTorqueSensor(params, clock, threaded=threaded)


def _ascii_emulate(ctx: EmulatorContext) -> EmulatedSensor:
    from rwdither.sim.ascii_sensor_device import AsciiSensorDevice
    dev, path = AsciiSensorDevice.open_pty(source=ctx.source, rate_hz=ctx.rate_hz, noise_nm=ctx.noise_nm,
                                           seed=ctx.seed)
    sec: dict[str, Any] = {"kind": "ascii", "port": path, "baudrate": 115200, "unit": "N.m", "ok_status": "OK",
                           "terminator": "crlf", "rate_hz": float(ctx.rate_hz)}
    if ctx.lockstep:
        sec["stale_after_s"] = _stale_s(ctx, 0.1)
    return EmulatedSensor(dev, sec)


register(SensorKind("ascii", "one reading per line, matched by a regular expression",
                    _ascii_load, _ascii_driver, _ascii_emulate))


# ------------------------------------------------------------------------------------------------
# cia404: a CANopen measuring device on the wheel's CAN bus (drivers.cia404_sensor, harness.cia404)
# ------------------------------------------------------------------------------------------------
def _cia404_load(data: Mapping[str, Any], path: str) -> Any:
    from rwdither.drivers.cia404_sensor import load_params
    return load_params(data, path)


def _cia404_driver(params: Any, clock: Clock, threaded: bool, ctx: SensorContext) -> Any:
    from rwdither.drivers.canopen_wheel import CanopenWheel
    from rwdither.drivers.cia404_sensor import Cia404TorqueSensor
    if not isinstance(ctx.backend, CanopenWheel):
        raise ConfigError("torque_sensor.kind: cia404 needs the CAN wheel (bench.wheel_bus: can)")
    if params.node_id == ctx.backend.params.node_id:
        raise ConfigError(f"torque_sensor.node_id: {params.node_id} is the drive's node id (can.node_id)")
    return Cia404TorqueSensor(params, ctx.backend, clock, threaded=threaded,
                              lockstep=getattr(ctx.backend, "lockstep", None))


def _cia404_emulate(ctx: EmulatorContext) -> EmulatedSensor:
    # The node answers the drive's SYNC on the drive's own canopen network, so it is made beside the
    # emulated drive (EmulatedRig's CAN branch, `rwdither emulate --wheel-bus can`), not from here.
    raise ConfigError("sensor kind cia404: emulated as a CANopen node beside the emulated CAN drive "
                      "(--wheel-bus can / --emulated can)")


register(SensorKind("cia404", "a CANopen measuring device (CiA 404) beside the drive, its TPDO on the wheel's SYNC",
                    _cia404_load, _cia404_driver, _cia404_emulate))
