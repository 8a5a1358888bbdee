"""A simulated RW4-12 reaction wheel: speaks its NSP dialect (docs/wheels.md) byte for byte around
``sim.wheel.WheelModel`` (profile ``rw4-12``, docs/wheels.md).

It is the ``rwdither-nsp`` emulator (``sim.nsp_wheel_device.NspWheelDevice``: lockstep
``handle_bytes``/``poll``/``loopback``, the threaded pty server, reply timing at the wire rate, the
fault schedule) with the RW4-12's requests and replies:

* SIM-RW4-001 the wheel boots into its bootloader: PING answers with the bootloader's identification
  (the string the public log of a real wheel shows), READ_FILE and WRITE_FILE are NACKed with the
  request's data echoed (as that log shows for a WRITE_FILE before INIT); INIT with the application
  start address 0x20050000 starts the application (another address is NACKed: nothing to jump to).
* SIM-RW4-002 in the application: PING -> ``ID_STRING``; READ_FILE -> file + float32 (speed 0x15,
  momentum 0x16 = J w, measured current 0x1F = motor torque / ``torque_per_amp_nm_a``, VBUS 0x03,
  VCC 0x08, temperatures 0x10..0x13, inertia 0x28, Hall state 0x1B, the command value's value 0x00);
  WRITE_FILE file 0 -> the mode (IDLE: coast; TORQUE: N-m; SPEED: rad/s on a proportional loop;
  MOMENTUM: N-m-s as speed h/J), the record echoed in the ACK. An unknown file, mode or command
  (PEEK, POKE, DIAGNOSTIC, CRC) is NACKed with its data echoed. Every reply echoes the poll bit and
  carries the ACK in bit 5.
* SIM-RW4-003 faults (``--fault``), as the ``rwdither-nsp`` emulator's: drop, corrupt_crc, delay, nack,
  stuck (READ_FILE values frozen at the fault's start). Their ``commands`` use that emulator's names:
  ``read_telemetry`` is READ_FILE, ``write_mode`` WRITE_FILE, ``ping``, ``init``, ``peek``, ``poke``.
  The public ICD subset has no error word, so overspeed and the other error bits are not reported;
  the wheel model itself holds the speed limit.

No command watchdog by default (``command_timeout_s`` = inf): the sources show none (the owner's
spin test holds a speed for 5 s with no traffic).
"""
from __future__ import annotations

import math
import struct
from collections.abc import Callable, Iterable
from enum import IntEnum

import sliplib
from rwdither.drivers.nsp import NspDecoder, Packet, encode_packet, packet_body
from rwdither.fsw.config import WheelParams
from rwdither.sim.nsp_wheel_device import FaultKind, FaultSpec, NspWheelDevice, wire_time_s

# The wheel's side of the dialect, written here from the sources (docs/wheels.md), not taken from the
# driver (sim imports protocol codecs only): drivers.nsp's SLIP/CRC with the ACK in bit 5.
ACK_BIT = 0x20
WHEEL_ADDRESS = 0x20
INIT_ADDRESS = 0x20050000
_F32_MAX = 3.4028234663852886e38


class Command(IntEnum):
    PING = 0x00
    INIT = 0x01
    PEEK = 0x02
    POKE = 0x03
    DIAGNOSTIC = 0x04
    CRC = 0x06
    READ_FILE = 0x07
    WRITE_FILE = 0x08


class Mode(IntEnum):
    IDLE = 0x00
    SPEED = 0x03
    MOMENTUM = 0x11
    TORQUE = 0x12


class File(IntEnum):
    COMMAND_VALUE = 0x00
    VBUS = 0x03
    VCC = 0x08
    TEMP0 = 0x10
    SPEED = 0x15
    MOMENTUM = 0x16
    HALL_DIGITAL = 0x1B
    CURRENT = 0x1F
    INERTIA = 0x28


def _reply(dest: int, src: int, command: int, ack: bool, data: bytes) -> bytes:
    """A reply frame: the request's poll bit echoed, ACK in bit 5 (0xA0 | command)."""
    return encode_packet(dest, src, command, poll=True, ack=ack, data=data, ack_bit=ACK_BIT)


def _file_data(file: int, value: float) -> bytes:
    v = min(max(value, -_F32_MAX), _F32_MAX) if math.isfinite(value) else value
    return struct.pack("<Bf", file, v)


# the names the fault schedule (and ``--fault ...:commands=``) gives each command
FAULT_NAMES = {Command.PING: "ping", Command.INIT: "init", Command.PEEK: "peek", Command.POKE: "poke",
               Command.READ_FILE: "read_telemetry", Command.WRITE_FILE: "write_mode"}


class Rw412WheelDevice(NspWheelDevice):
    """Simulated RW4-12 (``wheel``: the truth model; ``counters`` as ``NspWheelDevice``'s)."""

    booted: bool                    # the application runs (INIT taken), else the bootloader answers

    BOOTLOADER_ID = b"Sinclair Interplanetary Bootloader 1.0.159 RW4-12 Reaction Wheel"
    ID_STRING = b"rwdither RW4-12 emulator (application)"
    device_name = "rw4-12-device"

    def __init__(self, port_write: Callable[[bytes], None] | None, wheel_params: WheelParams,
                 table=None, baudrate: int = 115200, address: int | None = None, *,
                 rate_rad_s: float = 0.0, dt_s: float = 1e-3, command_timeout_s: float = math.inf,
                 speed_kp_nm_per_rad_s: float = 0.05, speed_loop_period_s: float = 0.005,
                 faults: Iterable[FaultSpec] = (), torque_per_amp_nm_a: float = 0.05,
                 bus_voltage_v: float = 28.0, vcc_v: float = 3.3, temperature_c: float = 22.0,
                 start_address: int = INIT_ADDRESS) -> None:
        super().__init__(port_write, wheel_params, table, baudrate,
                         WHEEL_ADDRESS if address is None else address, rate_rad_s=rate_rad_s, dt_s=dt_s,
                         command_timeout_s=command_timeout_s, speed_kp_nm_per_rad_s=speed_kp_nm_per_rad_s,
                         speed_loop_period_s=speed_loop_period_s, faults=faults)
        self.decoder = NspDecoder(ack_bit=ACK_BIT)
        self.torque_per_amp_nm_a = float(torque_per_amp_nm_a)
        self.bus_voltage_v = float(bus_voltage_v)
        self.vcc_v = float(vcc_v)
        self.temperature_c = float(temperature_c)
        self.start_address = int(start_address)
        self.mode_code = Mode.IDLE
        self.command_value = 0.0
        self._frozen: dict[int, float] = {}

    # ---------------------------------------------------------------------------------------
    # protocol
    # ---------------------------------------------------------------------------------------
    def _handle(self, pkt: Packet, t_s: float, wire_delay: bool) -> None:
        if pkt.dest != self.address or pkt.ack:
            self.counters["foreign"] += 1       # another node's traffic, or a reply (ACK set)
            return
        self.counters["requests"] += 1
        self.requests.append((t_s, pkt))
        name = FAULT_NAMES.get(pkt.command)
        fault = self._active_fault(t_s, name)
        kind = fault.kind if fault else None
        if kind is FaultKind.DROP:
            self.counters["dropped"] += 1
            return
        if kind is FaultKind.NACK:
            ack, data = False, pkt.data
        else:
            ack, data = self._execute_request(pkt, t_s, stuck=kind is FaultKind.STUCK)
        if not ack:
            self.counters["nacks"] += 1
        if kind is not FaultKind.STUCK and pkt.command == Command.READ_FILE:
            self._frozen.clear()
        if not pkt.poll:
            return                              # no reply requested
        if kind is FaultKind.CORRUPT_CRC:
            body = bytearray(packet_body(pkt.src, self.address, pkt.command, True, ack, data, ack_bit=ACK_BIT))
            body[-1] ^= 0x5A
            wire = b"\xc0" + sliplib.encode(bytes(body)) + b"\xc0"
            self.counters["corrupted"] += 1
        else:
            wire = _reply(pkt.src, self.address, pkt.command, ack, data)
        release = t_s
        if wire_delay:
            release += wire_time_s(len(encode_packet(pkt.dest, pkt.src, pkt.command, True, False, pkt.data,
                                                 ack_bit=ACK_BIT)) + len(wire),
                                   self.baudrate)
        if kind is FaultKind.DELAY:
            release += fault.delay_s
            self.counters["delayed"] += 1
        self._held.append((release, wire))
        self.counters["replies"] += 1

    def file_value(self, file: int) -> float | None:
        """The value of EDAC file ``file`` now (None: no such file)."""
        w = self.wheel
        j = self.wheel_params.inertia_kg_m2
        kt = self.torque_per_amp_nm_a
        values: dict[int, float] = {
            File.COMMAND_VALUE: self.command_value,
            File.VBUS: self.bus_voltage_v,
            File.VCC: self.vcc_v,
            File.SPEED: w.rate_rad_s,
            File.MOMENTUM: j * w.rate_rad_s,
            File.CURRENT: w.motor_torque_nm / kt if kt > 0 else 0.0,
            File.INERTIA: j,
            File.HALL_DIGITAL: 0.0,
        }
        for i in range(4):
            values[File.TEMP0 + i] = self.temperature_c
        return values.get(file)

    def _execute_request(self, pkt: Packet, t_s: float, stuck: bool) -> tuple[bool, bytes]:
        cmd, data = pkt.command, pkt.data
        if cmd == Command.PING:
            return True, (self.ID_STRING if self.booted else self.BOOTLOADER_ID)
        if cmd == Command.INIT:
            if len(data) != 4 or struct.unpack("<I", data)[0] != self.start_address:
                self.counters["bad_requests"] += 1
                return False, data
            self.booted = True
            return True, b""
        if not self.booted:
            return False, data                  # the bootloader NACKs the application's commands
        if cmd == Command.READ_FILE:
            value = self.file_value(data[0]) if len(data) == 1 else None
            if value is None:
                self.counters["bad_requests"] += 1
                return False, data
            if stuck:
                self.counters["stuck"] += 1
                value = self._frozen.setdefault(data[0], value)
            return True, _file_data(data[0], value)
        if cmd == Command.WRITE_FILE:
            file, mode, value = struct.unpack("<BBf", data) if len(data) == 6 else (None, None, math.nan)
            if file != File.COMMAND_VALUE or mode not in tuple(Mode) or not math.isfinite(value):
                self.counters["bad_requests"] += 1
                return False, data
            self._set_mode(Mode(mode), value)
            self._last_accept_s = t_s
            return True, data
        return False, data                      # PEEK, POKE, DIAGNOSTIC, CRC and unknown commands

    def _set_mode(self, mode: Mode, value: float) -> None:
        self.mode_code, self.command_value = mode, value
        if mode == Mode.IDLE:
            self.mode, self.setpoint_si = "idle", 0.0
        elif mode == Mode.TORQUE:
            self.mode, self.setpoint_si = "torque", value
        elif mode == Mode.SPEED:
            self.mode, self.setpoint_si = "speed", value
        else:                                   # MOMENTUM: the speed that holds it
            self.mode, self.setpoint_si = "speed", value / self.wheel_params.inertia_kg_m2

    def _watchdog_trip(self) -> None:
        super()._watchdog_trip()
        self.mode_code, self.command_value = Mode.IDLE, 0.0

    @classmethod
    def open_pty(cls, wheel_params: WheelParams, baudrate: int = 115200, table=None, **kw
                 ) -> tuple[Rw412WheelDevice, str]:
        """The emulator serving a raw pty's master -> (device, slave path); ``start()`` serves."""
        return super().open_pty(wheel_params, baudrate, table, **kw)
