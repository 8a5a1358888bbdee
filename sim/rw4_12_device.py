"""A simulated RW4-12 reaction wheel: speaks its NSP dialect (``drivers.rw4_12``) byte for byte around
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
from collections.abc import Callable, Iterable

import sliplib
from rwdither.drivers import rw4_12 as rw
from rwdither.drivers.nsp import Packet, packet_body
from rwdither.fsw.config import WheelParams
from rwdither.sim.nsp_wheel_device import FaultKind, FaultSpec, NspWheelDevice, wire_time_s

# the names the fault schedule (and ``--fault ...:commands=``) gives each command
FAULT_NAMES = {rw.Command.PING: "ping", rw.Command.INIT: "init", rw.Command.PEEK: "peek", rw.Command.POKE: "poke",
               rw.Command.READ_FILE: "read_telemetry", rw.Command.WRITE_FILE: "write_mode"}


class Rw412WheelDevice(NspWheelDevice):
    """Simulated RW4-12 (``wheel``: the truth model; ``counters`` as ``NspWheelDevice``'s)."""

    BOOTLOADER_ID = b"Sinclair Interplanetary Bootloader 1.0.159 RW4-12 Reaction Wheel"
    ID_STRING = b"rwdither RW4-12 emulator (application)"
    device_name = "rw4-12-device"

    def __init__(self, port_write: Callable[[bytes], None] | None, wheel_params: WheelParams,
                 table=None, baudrate: int = 115200, address: int | None = None, *,
                 rate_rad_s: float = 0.0, dt_s: float = 1e-3, command_timeout_s: float = math.inf,
                 speed_kp_nm_per_rad_s: float = 0.05, speed_loop_period_s: float = 0.005,
                 faults: Iterable[FaultSpec] = (), torque_per_amp_nm_a: float = 0.05,
                 bus_voltage_v: float = 28.0, vcc_v: float = 3.3, temperature_c: float = 22.0,
                 start_address: int = rw.INIT_ADDRESS) -> None:
        super().__init__(port_write, wheel_params, table, baudrate,
                         rw.WHEEL_ADDRESS if address is None else address, rate_rad_s=rate_rad_s, dt_s=dt_s,
                         command_timeout_s=command_timeout_s, speed_kp_nm_per_rad_s=speed_kp_nm_per_rad_s,
                         speed_loop_period_s=speed_loop_period_s, faults=faults)
        self.decoder = rw.decoder()
        self.torque_per_amp_nm_a = float(torque_per_amp_nm_a)
        self.bus_voltage_v = float(bus_voltage_v)
        self.vcc_v = float(vcc_v)
        self.temperature_c = float(temperature_c)
        self.start_address = int(start_address)
        self.mode_code = rw.Mode.IDLE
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
        if kind is not FaultKind.STUCK and pkt.command == rw.Command.READ_FILE:
            self._frozen.clear()
        if not pkt.poll:
            return                              # no reply requested
        if kind is FaultKind.CORRUPT_CRC:
            body = bytearray(packet_body(pkt.src, self.address, pkt.command, True, ack, data, ack_bit=rw.ACK_BIT))
            body[-1] ^= 0x5A
            wire = b"\xc0" + sliplib.encode(bytes(body)) + b"\xc0"
            self.counters["corrupted"] += 1
        else:
            wire = rw.encode_reply(pkt.src, self.address, pkt.command, ack, data)
        release = t_s
        if wire_delay:
            release += wire_time_s(len(rw.encode_request(pkt.dest, pkt.src, pkt.command, pkt.data)) + len(wire),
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
        values = {
            rw.File.COMMAND_VALUE: self.command_value,
            rw.File.VBUS: self.bus_voltage_v,
            rw.File.VCC: self.vcc_v,
            rw.File.SPEED: w.rate_rad_s,
            rw.File.MOMENTUM: j * w.rate_rad_s,
            rw.File.CURRENT: w.motor_torque_nm / kt if kt > 0 else 0.0,
            rw.File.INERTIA: j,
            rw.File.HALL_DIGITAL: 0.0,
        }
        for i in range(4):
            values[rw.File.TEMP0 + i] = self.temperature_c
        return values.get(file)

    def _execute_request(self, pkt: Packet, t_s: float, stuck: bool) -> tuple[bool, bytes]:
        cmd, data = pkt.command, pkt.data
        if cmd == rw.Command.PING:
            return True, (self.ID_STRING if self.booted else self.BOOTLOADER_ID)
        if cmd == rw.Command.INIT:
            try:
                ok = rw.parse_init(data) == self.start_address
            except rw.PayloadError:
                ok = False
            if not ok:
                self.counters["bad_requests"] += 1
                return False, data
            self.booted = True
            return True, b""
        if not self.booted:
            return False, data                  # the bootloader NACKs the application's commands
        if cmd == rw.Command.READ_FILE:
            try:
                file = rw.parse_read_file(data)
            except rw.PayloadError:
                self.counters["bad_requests"] += 1
                return False, data
            value = self.file_value(file)
            if value is None:
                self.counters["bad_requests"] += 1
                return False, data
            if stuck:
                self.counters["stuck"] += 1
                value = self._frozen.setdefault(file, value)
            return True, rw.file_reply_data(file, value)
        if cmd == rw.Command.WRITE_FILE:
            try:
                file, mode, value = rw.parse_write_file(data)
            except rw.PayloadError:
                self.counters["bad_requests"] += 1
                return False, data
            if file != rw.File.COMMAND_VALUE or mode not in tuple(rw.Mode) or not math.isfinite(value):
                self.counters["bad_requests"] += 1
                return False, data
            self._set_mode(rw.Mode(mode), value)
            self._last_accept_s = t_s
            return True, data
        return False, data                      # PEEK, POKE, DIAGNOSTIC, CRC and unknown commands

    def _set_mode(self, mode: rw.Mode, value: float) -> None:
        self.mode_code, self.command_value = mode, value
        if mode == rw.Mode.IDLE:
            self.mode, self.setpoint_si = "idle", 0.0
        elif mode == rw.Mode.TORQUE:
            self.mode, self.setpoint_si = "torque", value
        elif mode == rw.Mode.SPEED:
            self.mode, self.setpoint_si = "speed", value
        else:                                   # MOMENTUM: the speed that holds it
            self.mode, self.setpoint_si = "speed", value / self.wheel_params.inertia_kg_m2

    def _watchdog_trip(self) -> None:
        super()._watchdog_trip()
        self.mode_code, self.command_value = rw.Mode.IDLE, 0.0

    @classmethod
    def open_pty(cls, wheel_params: WheelParams, baudrate: int = 115200, table=None, **kw
                 ) -> tuple[Rw412WheelDevice, str]:
        """The emulator serving a raw pty's master -> (device, slave path); ``start()`` serves."""
        return super().open_pty(wheel_params, baudrate, table, **kw)
