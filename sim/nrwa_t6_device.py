"""A simulated NewSpace NRWA-T6: its NSP dialect (ICD N2-A2a-DD0021 rev 10.02) around ``sim.wheel.WheelModel``.

The server, lockstep and pty machinery, the transport faults (drop, corrupt_crc, delay, nack,
stuck) and the wire timing are those of ``sim.nsp_wheel_device.NspWheelDevice``; this device
speaks the NRWA-T6's messages byte for byte (docs/wheels.md, ``## nrwa-t6``), written here from the
ICD on their own (the driver's codec, ``drivers.nrwa_t6``, is the other transcription the tests
hold it against):

* control byte Poll 0x80 / B 0x40 / A (ACK) 0x20 / command; a reply echoes the telecommand's Poll
  and B bits (ICD §11.4, Table 12-27); no reply unless Poll is set;
* PING -> 5 bytes (device type, serial, firmware 1.0.0); PEEK / POKE of the initialized
  parameters 0x00-0x30 (little-endian words; 0x31-0x9F NACK; 0xA0-0xFF reads 0);
  APPLICATION-TELEMETRY blocks 0x00-0x07 with the ICD's sizes (big-endian fields); APPLICATION-COMMAND
  [mode][setpoint] big-endian, its reply the control-mode register; CLEAR-FAULT and
  CONFIGURE-PROTECTION masks big-endian; TRIP-LCL: no reply, the wheel unpowered (silent, coasting)
  until ``power_cycle()``.
* Modes: IDLE (high-Z, coasting), CURRENT (motor torque = Kt x current), SPEED (proportional loop,
  as the rwdither-nsp emulator's), TORQUE (ideal momentum control: the motor adds the wheel's own
  friction to the setpoint, the closed loop the wheel runs on its Hall sensors), PWM (NACKed: not
  modelled). The current is limited to the soft overcurrent limit (status and fault "current limited").
* Protections: overspeed fault at the threshold (PEEK 0x06, the configured wheel's max speed): fault
  bit 5 latched, the drive high-Z until CLEAR-FAULT clears it; a closed-loop overspeed limit (0x07) that
  holds the motor torque at 0 beyond it (bit 6); CONFIGURE-PROTECTION disables them (status bits 17-21).
* A bad CRC or SLIP frame received latches fault bits 12 / 11 (port A CRC, SLIP frame error).

The emulated Kt (PEEK 0x1C) is the configured wheel's motor torque limit over the 6 A soft overcurrent
limit, so any configured wheel fits the current word (a real NRWA-T6 reports its own). There is no
command watchdog (the ICD describes none).
"""
from __future__ import annotations

import logging
import math
import struct

import sliplib
from rwdither.drivers.nsp import NspDecoder, Packet, crc16
from rwdither.fsw.config import WheelParams
from rwdither.sim.nsp_wheel_device import FaultKind, FaultSpec, NspWheelDevice, wire_time_s

log = logging.getLogger(__name__)

A_BIT, B_BIT, POLL_BIT = 0x20, 0x40, 0x80
DEVICE_TYPE = 0x06                # PING's device type (SPEC.md §16.3; the ICD gives no number)
SERIAL_NUMBER = 0x01
FIRMWARE = (1, 0, 0)
RPM = 2.0 * math.pi / 60.0
SOFT_OVERCURRENT_A = 6.0          # SPEC.md §5.4 / §10: soft overcurrent 6 A

# ICD Table 12-1 codes, with the rwdither-nsp command name a ``FaultSpec.commands`` uses for each
# (``--fault stuck`` freezes APPLICATION-TELEMETRY, ``commands=write_mode`` hits APPLICATION-COMMAND)
COMMANDS = {0x00: "ping", 0x02: "peek", 0x03: "poke", 0x07: "application_telemetry",
            0x08: "application_command", 0x09: "clear_fault", 0x0A: "configure_protection", 0x0B: "trip_lcl"}
FAULT_NAMES = {"ping": "ping", "peek": "peek", "poke": "poke", "application_telemetry": "read_telemetry",
               "application_command": "write_mode", "clear_fault": "clear_errors"}
MODE_CODES = {0x00: "idle", 0x01: "current", 0x02: "speed", 0x04: "torque", 0x08: "pwm"}
CODE_OF = {v: k for k, v in MODE_CODES.items()}
BLOCK_SIZES = {0: 25, 1: 8, 2: 24, 3: 24, 4: 20, 5: 20, 6: 16, 7: 16}

# fault register bits (ICD Table 12-15) this device sets
F_OVERSPEED, F_OVERSPEED_LIMITED, F_CURRENT_LIMITED = 1 << 5, 1 << 6, 1 << 8
F_SLIP_A, F_CRC_A = 1 << 11, 1 << 12
HIGH_Z_FAULTS = (1 << 0) | (1 << 2) | (1 << 4) | F_OVERSPEED      # the drive is high-Z while latched
# status register (Table 12-14)
S_RAM_BOOT, S_OVERSPEED_LIMITED, S_CURRENT_LIMITED = 1 << 0, 1 << 4, 1 << 6
S_DIRECTION, S_DRIVE_STATE = 1 << 8, 1 << 9
S_PGOOD = sum(1 << b for b in range(22, 29))
P_OVERSPEED_FAULT, P_OVERSPEED_LIMIT, P_OVERCURRENT_LIMIT = 1, 2, 4     # CONFIGURE-PROTECTION bits


def _q(value: float, frac_bits: int, bits: int = 32, signed: bool = True) -> int:
    lo, hi = ((-(1 << (bits - 1)), (1 << (bits - 1)) - 1) if signed else (0, (1 << bits) - 1))
    if value != value:
        return 0
    return int(min(max(round(min(max(value, -1e30), 1e30) * (1 << frac_bits)), lo), hi))


class NrwaT6Device(NspWheelDevice):
    """Simulated NRWA-T6 at ``address`` (default 0x01). ``counters`` adds ``no_reply`` (telecommands
    without Poll, TRIP-LCL), ``unpowered`` (telecommands ignored with the LCL tripped),
    ``overspeed_faults`` and ``lcl_trips`` to the rwdither-nsp emulator's."""

    device_name = "nrwa-t6-device"

    def __init__(self, port_write, wheel_params: WheelParams, table=None, baudrate: int = 460800,
                 address: int = 0x01, *,
                 rate_rad_s: float = 0.0, dt_s: float = 1e-3, speed_kp_nm_per_rad_s: float = 0.05,
                 speed_loop_period_s: float = 0.005, faults=()) -> None:
        super().__init__(port_write, wheel_params, None, baudrate, address, rate_rad_s=rate_rad_s, dt_s=dt_s,
                         command_timeout_s=math.inf, speed_kp_nm_per_rad_s=speed_kp_nm_per_rad_s,
                         speed_loop_period_s=speed_loop_period_s, faults=faults)
        self.decoder = NspDecoder(max_frame_bytes=2 * 265, ack_bit=A_BIT)
        for k in ("no_reply", "unpowered", "overspeed_faults", "lcl_trips"):
            self.counters[k] = 0
        self.kt_nm_per_a = wheel_params.motor_torque_limit_nm / SOFT_OVERCURRENT_A
        self.booted = True                 # no INIT: the application runs from power-on
        self.power_cycle()

    # -- state ------------------------------------------------------------------------------
    def power_cycle(self) -> None:
        """Power on (again): IDLE, no faults, protections enabled, the LCL reset, parameters at defaults."""
        self.mode, self.setpoint_si, self.setpoint_raw, self.mode_register = "idle", 0.0, 0, 0
        self.fault_register = 0
        self.protection_disabled = 0
        self.lcl_tripped = False
        self.revolutions = 0.0
        self._rev_t_s: float | None = None
        self._frozen: dict[int, bytes] = {}
        wmax_rpm = self.wheel_params.max_speed_rad_s / RPM
        self.memory: dict[int, int] = {a: 0 for a in range(0x31)}
        self.memory.update({
            0x00: SERIAL_NUMBER, 0x01: DEVICE_TYPE, 0x02: FIRMWARE[0], 0x03: FIRMWARE[1], 0x04: FIRMWARE[2],
            0x05: _q(36.0, 16, signed=False),                              # +30 V overvoltage limit, UQ16.16 V
            0x06: _q(wmax_rpm, 8, signed=False),                           # overspeed fault threshold, UQ24.8 rpm
            0x07: _q(wmax_rpm * 5.0 / 6.0, 18, signed=False),              # active speed limit, UQ14.18 rpm
            0x08: _q(100e3, 14, signed=False),                             # motor overpower, UQ18.14 mW
            0x09: _q(SOFT_OVERCURRENT_A * 1e3, 14, signed=False),          # soft overcurrent, UQ18.14 mA
            0x1C: _q(1.0 / self.kt_nm_per_a, 8),                           # Kt parameter, Q24.8 mA/mN-m
            0x20: _q(31.0, 16, signed=False),                              # braking load setpoint, Q16.16 V
        })

    @property
    def overspeed_fault_rad_s(self) -> float:
        return self.memory[0x06] / 256.0 * RPM

    @property
    def speed_limit_rad_s(self) -> float:
        return self.memory[0x07] / float(1 << 18) * RPM

    @property
    def current_limit_a(self) -> float:
        return self.memory[0x09] / float(1 << 14) / 1e3

    def set_fault_bits(self, mask: int) -> None:
        """Fault injection: latch fault-register bits (a high-Z one stops the drive until CLEAR-FAULT)."""
        with self._lock:
            self.fault_register |= int(mask) & 0x7FFFFF

    def trip_lcl(self) -> None:
        """The latching current limiter trips: no power, no replies, the wheel coasts (until power_cycle)."""
        with self._lock:
            self._trip_lcl()

    def _trip_lcl(self) -> None:
        self.lcl_tripped = True
        self.mode, self.setpoint_si = "idle", 0.0
        self.counters["lcl_trips"] += 1
        log.warning("NRWA-T6 %#04x: LCL tripped", self.address)

    # -- plant ------------------------------------------------------------------------------
    def _high_z(self) -> bool:
        return self.lcl_tripped or bool(self.fault_register & HIGH_Z_FAULTS) or self.mode in ("idle", "pwm")

    def _current_cmd_a(self) -> float:
        """The current the controller asks for (before the limit)."""
        w = self.wheel.rate_rad_s
        if self.mode == "current":
            return self.setpoint_si
        if self.mode == "torque":
            drag_nm = self.wheel.friction_nm + self.wheel_params.viscous_nm_s_rad * w
            return (self.setpoint_si + drag_nm) / self.kt_nm_per_a
        if self.mode == "speed":
            return self.speed_kp_nm_per_rad_s * (self.setpoint_si - w) / self.kt_nm_per_a
        return 0.0

    def _drive_torque_nm(self) -> float:
        if self._high_z():
            return 0.0
        i = self._current_cmd_a()
        lim = self.current_limit_a
        if abs(i) > lim and not self.protection_disabled & P_OVERCURRENT_LIMIT:
            self.fault_register |= F_CURRENT_LIMITED
            i = math.copysign(lim, i)
        tq = self.kt_nm_per_a * i
        w = self.wheel.rate_rad_s
        if (self.mode in ("speed", "torque") and abs(w) >= self.speed_limit_rad_s and tq * w > 0
                and not self.protection_disabled & P_OVERSPEED_LIMIT):
            self.fault_register |= F_OVERSPEED_LIMITED
            tq = 0.0
        return tq

    def _advance_to(self, t_s: float) -> None:
        w0, t0 = self.wheel.rate_rad_s, self.wheel.t_s
        super()._advance_to(t_s)
        self.revolutions += 0.5 * (abs(w0) + abs(self.wheel.rate_rad_s)) * (self.wheel.t_s - t0) / (2.0 * math.pi)
        if (abs(self.wheel.rate_rad_s) >= self.overspeed_fault_rad_s and not self.fault_register & F_OVERSPEED
                and not self.protection_disabled & P_OVERSPEED_FAULT):
            self.fault_register |= F_OVERSPEED
            self.counters["overspeed_faults"] += 1
            log.warning("NRWA-T6 %#04x: overspeed fault at %.1f rpm", self.address, self.wheel.rate_rad_s / RPM)

    # -- protocol ---------------------------------------------------------------------------
    def _receive(self, data: bytes, t_s: float, wire_delay: bool) -> None:
        c0 = dict(self.decoder.counters)
        pkts = self.decoder.feed(data)
        c = self.decoder.counters
        if not self.lcl_tripped:
            if c["crc_errors"] != c0["crc_errors"]:
                self.fault_register |= F_CRC_A
            if c["slip_errors"] != c0["slip_errors"]:
                self.fault_register |= F_SLIP_A
        self._advance_to(t_s)
        for pkt in pkts:
            self._handle(pkt, t_s, wire_delay)

    def _handle(self, pkt: Packet, t_s: float, wire_delay: bool) -> None:
        if pkt.dest != self.address:
            self.counters["foreign"] += 1          # another wheel's telecommand, or a reply on the bus
            return
        if self.lcl_tripped:
            self.counters["unpowered"] += 1
            return
        self.counters["requests"] += 1
        self.requests.append((t_s, pkt))
        name = COMMANDS.get(pkt.command)
        fault = self._active_fault(t_s, FAULT_NAMES.get(name or "", name))
        kind = fault.kind if fault else None
        if kind is FaultKind.DROP:
            self.counters["dropped"] += 1
            return
        ack: bool | None
        if kind is FaultKind.NACK:
            ack, data = False, b""
        else:
            ack, data = self._execute(name, pkt, t_s, stuck=kind is FaultKind.STUCK)
            if ack is None:                        # TRIP-LCL executed: the rails are off, no reply
                self.counters["no_reply"] += 1
                return
        if not ack:
            self.counters["nacks"] += 1
        if name == "application_telemetry" and kind is not FaultKind.STUCK and pkt.data:
            self._frozen.pop(pkt.data[0], None)
        if not pkt.poll:
            self.counters["no_reply"] += 1
            return
        # the reply echoes the telecommand's Poll and B bits (ICD §11.4, Table 12-27)
        ctrl = POLL_BIT | (pkt.spare & B_BIT) | (A_BIT if ack else 0) | pkt.command
        body = bytes((pkt.src, self.address, ctrl)) + bytes(data)
        crc = bytearray(crc16(body).to_bytes(2, "little"))
        if kind is FaultKind.CORRUPT_CRC:
            crc[-1] ^= 0x5A
            self.counters["corrupted"] += 1
        wire = b"\xc0" + sliplib.encode(body + bytes(crc)) + b"\xc0"
        release = t_s
        if wire_delay:
            release += wire_time_s(len(b"\xc0" + sliplib.encode(bytes((pkt.dest, pkt.src, pkt.control)) + pkt.data
                                                               + b"\0\0") + b"\xc0") + len(wire), self.baudrate)
        if kind is FaultKind.DELAY:
            release += fault.delay_s
            self.counters["delayed"] += 1
        self._held.append((release, wire))
        self.counters["replies"] += 1

    def _execute(self, name: str | None, pkt: Packet, t_s: float, stuck: bool) -> tuple[bool | None, bytes]:
        d = pkt.data
        if name == "ping":
            return True, bytes((DEVICE_TYPE, SERIAL_NUMBER, *FIRMWARE))
        if name == "peek":
            if len(d) != 1 or 0x31 <= d[0] <= 0x9F:
                self.counters["bad_requests"] += 1
                return False, b""
            return True, struct.pack("<I", self.memory.get(d[0], 0))
        if name == "poke":
            if len(d) != 5 or 0x31 <= d[0] <= 0x9F:
                self.counters["bad_requests"] += 1
                return False, b""
            if d[0] <= 0x30:
                self.memory[d[0]] = struct.unpack("<I", d[1:])[0]
            return True, b""
        if name == "application_telemetry":
            if len(d) != 1 or d[0] not in BLOCK_SIZES:
                self.counters["bad_requests"] += 1
                return False, b""
            if stuck:
                self.counters["stuck"] += 1
                if d[0] not in self._frozen:
                    self._frozen[d[0]] = self._block(d[0], t_s)
                return True, self._frozen[d[0]]
            return True, self._block(d[0], t_s)
        if name == "application_command":
            return self._command(d, t_s)
        if name == "clear_fault":
            if len(d) != 4:
                self.counters["bad_requests"] += 1
                return False, b""
            self.fault_register &= ~struct.unpack(">I", d)[0]
            return True, b""
        if name == "configure_protection":
            if len(d) != 4:
                self.counters["bad_requests"] += 1
                return False, b""
            self.protection_disabled = struct.unpack(">I", d)[0] & 0x1F
            return True, b""
        if name == "trip_lcl":
            if d:
                self.counters["bad_requests"] += 1
                return False, b""
            self._trip_lcl()
            return None, b""
        return False, b""                  # INIT, CRC, reserved codes: not implemented (Table 12-1)

    def _command(self, d: bytes, t_s: float) -> tuple[bool, bytes]:
        if len(d) != 5:
            self.counters["bad_requests"] += 1
            return False, b""
        mode = MODE_CODES.get(d[0] & 0x0F, "idle")         # an undefined identifier is IDLE (Table 12-25)
        (raw,) = struct.unpack(">i", d[1:])
        if mode == "pwm":
            self.counters["bad_requests"] += 1
            return False, b""
        si = {"current": raw / float(1 << 18) / 1e3, "speed": raw / float(1 << 18) * RPM,
              "torque": raw / float(1 << 22) / 1e3}.get(mode, 0.0)
        self.mode, self.setpoint_si, self.setpoint_raw, self.mode_register = mode, si, raw, d[0]
        self._last_accept_s = t_s
        return True, bytes((d[0],))

    def _block(self, ident: int, t_s: float) -> bytes:
        w = self.wheel.rate_rad_s
        if ident == 0:
            status = S_RAM_BOOT | S_PGOOD | (self.protection_disabled << 17)
            if w < 0:
                status |= S_DIRECTION
            if not self._high_z():
                status |= S_DRIVE_STATE
            if self.fault_register & F_OVERSPEED_LIMITED:
                status |= S_OVERSPEED_LIMITED
            if self.fault_register & F_CURRENT_LIMITED:
                status |= S_CURRENT_LIMITED
            i_cmd = 0.0 if self._high_z() else self._current_cmd_a()
            i_meas = self.wheel.motor_torque_nm / self.kt_nm_per_a if not self._high_z() else 0.0
            return struct.pack(">IIBihhii", status, self.fault_register & 0xFFFFFFFF, self.mode_register & 0xFF,
                               self.setpoint_raw, 0, _q(i_cmd * 1e3, 2, 16), _q(i_meas * 1e3, 12), _q(w / RPM, 8))
        if ident == 4:
            up = t_s - (self._origin_s if self._origin_s is not None else t_s)
            return struct.pack(">IIIII", _q(up, 2, signed=False), int(self.revolutions) & 0xFFFFFFFF, 0, 0, 0)
        return bytes(BLOCK_SIZES[ident])   # temperatures, voltages, currents, EDAC and link blocks: zeros

    @classmethod
    def open_pty(cls, wheel_params: WheelParams, baudrate: int = 460800, table=None, **kw):
        return super().open_pty(wheel_params, baudrate, table, **kw)


__all__ = ["NrwaT6Device", "FaultKind", "FaultSpec", "DEVICE_TYPE"]
