"""A simulated NSP reaction wheel: speaks the wheel's own serial protocol around ``sim.wheel.WheelModel``.

The device parses requests with the shared codec (``drivers.nsp``), applies them to its drive
electronics model and replies. It runs either

* in lockstep: ``handle_bytes(data, t_s) -> bytes`` advances the wheel to mission time ``t_s``,
  handles every complete request in ``data`` and returns the replies (bus time is not modelled:
  replies are available at ``t_s`` unless a DELAY fault holds them; ``poll(t_s)`` releases held
  replies that are due), or
* threaded on a pseudo-terminal (``open_pty``): the wheel advances in real time, and a reply is
  written no earlier than the wire time of request + reply at ``baudrate`` (10 bits per byte,
  8N1) after the request was read, since a pty delivers bytes instantly but a wire does not. The
  device is a ``drivers.base.PeriodicDevice``: its one cycle waits (``select``) at most 2 ms or
  until the next held reply is due, handles what was read and writes the replies due; a server
  thread (the base's ``_spawn``) runs cycle after cycle.

Drive electronics: ``idle`` = no torque (coast); ``torque`` = the setpoint (the wheel model clamps
it to the motor limit); ``speed`` = proportional speed loop ``kp * (w_set - w)`` updated every
``speed_loop_period_s``. A watchdog drops to idle and latches the ``watchdog`` error bit when no
write_mode is accepted for ``command_timeout_s`` (SIM-NSP-002), so a wheel whose host fell silent
stops producing torque on its own. The wheel boots into its loader: application commands are
NACKed until INIT (SIM-NSP-001).

Faults (SIM-NSP-003), injected from outside with ``inject(FaultSpec)`` or a schedule:
DROP (request lost: not processed, no reply), CORRUPT_CRC (processed, reply CRC corrupted),
DELAY (processed, reply held ``delay_s``), NACK (not processed, NACK reply), STUCK (telemetry
frozen at the block sent when the fault began: speed, current and sample count stop changing).
"""
from __future__ import annotations

import logging
import math
import os
import select
import threading
from collections import deque
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from enum import Enum

import sliplib
from rwdither.drivers.base import PeriodicDevice
from rwdither.drivers.nsp import NspDecoder, NspTable, Packet, encode_packet, packet_body
from rwdither.fsw.clock import MonotonicClock
from rwdither.fsw.config import WheelParams
from rwdither.sim.serial_pty import close_fds, master_writer, open_raw_pty
from rwdither.sim.wheel import WheelModel

log = logging.getLogger(__name__)

BITS_PER_BYTE = 10  # 8N1: start + 8 data + stop


class FaultKind(str, Enum):  # noqa: UP042 (StrEnum would change str(kind) in messages)
    DROP = "drop"
    CORRUPT_CRC = "corrupt_crc"
    DELAY = "delay"
    NACK = "nack"
    STUCK = "stuck"


@dataclass
class FaultSpec:
    """One injected fault: active for requests handled at ``start_s <= t < end_s`` (device time),
    for at most ``count`` requests (None = no limit), on ``commands`` (names; None = all)."""

    kind: FaultKind
    start_s: float = 0.0
    end_s: float = math.inf
    count: int | None = None
    delay_s: float = 0.0
    commands: tuple[str, ...] | None = None

    def applies(self, t_s: float, command: str | None) -> bool:
        if not (self.start_s <= t_s < self.end_s):
            return False
        if self.count is not None and self.count <= 0:
            return False
        if self.kind is FaultKind.STUCK and command != "read_telemetry":
            return False                    # only telemetry can be stuck
        return self.commands is None or command in self.commands


def wire_time_s(n_bytes: int, baudrate: int) -> float:
    """Time to shift ``n_bytes`` through a UART at ``baudrate`` (8N1)."""
    return n_bytes * BITS_PER_BYTE / baudrate


SERVE_WAIT_S = 0.002
"""The server's cycle waits for request bytes at most this long (also the longest a due reply waits)."""


class NspWheelDevice(PeriodicDevice):
    """Simulated NSP wheel. ``wheel`` is the truth model (``WheelModel``); ``counters`` counts events.

    ``port_write(bytes)`` is where the threaded server writes replies (None in pure lockstep use).
    Device time: in lockstep the mission time passed in; threaded, seconds since ``start()``.
    """

    ID_STRING = b"rwdither NSP wheel emulator"
    device_name = "nsp-wheel-device"

    def __init__(self, port_write: Callable[[bytes], None] | None, wheel_params: WheelParams,
                 table: NspTable | None = None, baudrate: int = 115200, address: int | None = None,
                 *, rate_rad_s: float = 0.0, dt_s: float = 1e-3, command_timeout_s: float = 0.5,
                 speed_kp_nm_per_rad_s: float = 0.05, speed_loop_period_s: float = 0.005,
                 faults: Iterable[FaultSpec] = ()) -> None:
        self.table = table if table is not None else NspTable.load()
        self.port_write = port_write
        self.wheel_params = wheel_params
        self.baudrate = int(baudrate)
        self.address = self.table.addresses.wheel if address is None else int(address)
        self.wheel = WheelModel(wheel_params, rate_rad_s=rate_rad_s, dt_s=dt_s)
        # Load the compiled kernel now, not on the first request (a real-time reply would miss).
        WheelModel(wheel_params, rate_rad_s=0.0, dt_s=dt_s).advance(dt_s, 0.0)
        self.dt_s = dt_s
        self.command_timeout_s = command_timeout_s
        self.speed_kp_nm_per_rad_s = speed_kp_nm_per_rad_s
        self.speed_loop_period_s = speed_loop_period_s
        self.decoder = NspDecoder()
        self.counters: dict[str, int] = {k: 0 for k in (
            "requests", "replies", "foreign", "nacks", "dropped", "corrupted", "delayed", "stuck",
            "watchdog_trips", "bad_requests", "write_errors")}
        super().__init__(MonotonicClock(), SERVE_WAIT_S)
        self.booted = False
        self.mode = "idle"
        self.setpoint_si = 0.0
        self.errors = 0
        self.tlm_count = 0
        self.requests: deque[tuple[float, Packet]] = deque(maxlen=200_000)
        self._faults: list[FaultSpec] = list(faults)
        self._frozen_tlm: bytes | None = None
        self._held: list[tuple[float, bytes]] = []       # (release time, wire bytes)
        self._origin_s: float | None = None              # device time of wheel time 0
        self._last_accept_s = 0.0
        self._lock = threading.RLock()
        # threaded server state
        self._master_fd: int | None = None
        self._slave_fd: int | None = None
        self._pty_lost = False

    # ---------------------------------------------------------------------------------------
    # faults
    # ---------------------------------------------------------------------------------------
    def inject(self, fault: FaultSpec | FaultKind | str, **kw) -> FaultSpec:
        """Add a fault (a FaultSpec, or a kind plus FaultSpec keyword fields). Thread-safe."""
        spec = fault if isinstance(fault, FaultSpec) else FaultSpec(FaultKind(fault), **kw)
        with self._lock:
            self._faults.append(spec)
        log.info("fault injected: %s", spec)
        return spec

    def schedule(self, faults: Iterable[FaultSpec]) -> None:
        for f in faults:
            self.inject(f)

    def clear_faults(self) -> None:
        with self._lock:
            self._faults.clear()
            self._frozen_tlm = None

    def _active_fault(self, t_s: float, command: str | None) -> FaultSpec | None:
        for f in self._faults:
            if f.applies(t_s, command):
                if f.count is not None:
                    f.count -= 1
                return f
        return None

    # ---------------------------------------------------------------------------------------
    # plant
    # ---------------------------------------------------------------------------------------
    def _drive_torque_nm(self) -> float:
        if self.mode == "torque":
            return self.setpoint_si
        if self.mode == "speed":
            return self.speed_kp_nm_per_rad_s * (self.setpoint_si - self.wheel.rate_rad_s)
        return 0.0

    def _wheel_time(self, t_s: float) -> float:
        if self._origin_s is None:
            self._origin_s = t_s
            self._last_accept_s = t_s
        return t_s - self._origin_s

    def advance_to(self, t_s: float) -> None:
        """Advance the wheel to device time ``t_s`` under the held drive command (and watchdog)."""
        with self._lock:
            self._advance_to(t_s)

    def _advance_to(self, t_s: float) -> None:
        target = self._wheel_time(t_s)
        origin_s = self._origin_s
        assert origin_s is not None          # set by _wheel_time
        half = 0.5 * self.dt_s
        for _ in range(1_000_000):
            wd_s = self._last_accept_s + self.command_timeout_s - origin_s
            if self.mode != "idle" and wd_s <= target:
                if wd_s - self.wheel.t_s < half:
                    self._watchdog_trip()
                    continue
                seg = wd_s - self.wheel.t_s
            else:
                seg = target - self.wheel.t_s
                if seg < half:
                    break
            if self.mode == "speed":
                seg = min(seg, self.speed_loop_period_s)
            self.wheel.advance(seg, self._drive_torque_nm())
            if abs(self.wheel.rate_rad_s) >= self.wheel_params.max_speed_rad_s and "overspeed" in self.table.errors:
                self.errors |= self.table.error_bit("overspeed")

    def _watchdog_trip(self) -> None:
        self.mode, self.setpoint_si = "idle", 0.0
        if "watchdog" in self.table.errors:
            self.errors |= self.table.error_bit("watchdog")
        self.counters["watchdog_trips"] += 1
        log.warning("NSP wheel %#04x: command watchdog -> idle", self.address)

    # ---------------------------------------------------------------------------------------
    # protocol
    # ---------------------------------------------------------------------------------------
    def handle_bytes(self, data: bytes, t_s: float) -> bytes:
        """Lockstep: advance to ``t_s``, handle the requests in ``data``, return due reply bytes."""
        with self._lock:
            self._receive(data, t_s, wire_delay=False)
            return self._release(t_s)

    def poll(self, t_s: float) -> bytes:
        """Lockstep: held (delayed) replies due by ``t_s``; the wheel is not advanced."""
        with self._lock:
            return self._release(t_s)

    def loopback(self, clock) -> LoopbackTransport:
        """An in-process lockstep transport for ``drivers.nsp_wheel.NspWheel`` (``clock``: mission time)."""
        return LoopbackTransport(self, clock)

    def _release(self, t_s: float) -> bytes:
        due = [b for (tr, b) in self._held if tr <= t_s]
        self._held = [(tr, b) for (tr, b) in self._held if tr > t_s]
        return b"".join(due)

    def _receive(self, data: bytes, t_s: float, wire_delay: bool) -> None:
        bad_before = self.decoder.bad_frames
        pkts = self.decoder.feed(data)
        if self.decoder.bad_frames != bad_before and "comm" in self.table.errors:
            self.errors |= self.table.error_bit("comm")
        self._advance_to(t_s)
        for pkt in pkts:
            self._handle(pkt, t_s, wire_delay)

    def _handle(self, pkt: Packet, t_s: float, wire_delay: bool) -> None:
        if pkt.dest != self.address or (pkt.ack and not pkt.poll):
            # another node's traffic (multi-drop bus) or a reply: not for us
            self.counters["foreign"] += 1
            return
        self.counters["requests"] += 1
        self.requests.append((t_s, pkt))
        name = self.table.command_name(pkt.command)
        fault = self._active_fault(t_s, name)
        kind = fault.kind if fault else None
        if kind is FaultKind.DROP:
            self.counters["dropped"] += 1
            return
        if kind is FaultKind.NACK:
            ack, data = False, b""
            self.counters["nacks"] += 1
        else:
            ack, data = self._execute(name, pkt, t_s, stuck=kind is FaultKind.STUCK)
            if not ack:
                self.counters["nacks"] += 1
        if kind is not FaultKind.STUCK and name == "read_telemetry":
            self._frozen_tlm = None
        if not pkt.poll:
            return                      # no reply requested
        host = pkt.src
        if kind is FaultKind.CORRUPT_CRC:
            body = bytearray(packet_body(host, self.address, pkt.command, False, ack, data))
            body[-1] ^= 0x5A
            wire = b"\xc0" + sliplib.encode(bytes(body)) + b"\xc0"
            self.counters["corrupted"] += 1
        else:
            wire = encode_packet(host, self.address, pkt.command, False, ack, data)
        release = t_s
        if wire_delay:
            release += wire_time_s(len(encode_packet(pkt.dest, pkt.src, pkt.command, True, False, pkt.data))
                                   + len(wire), self.baudrate)
        if kind is FaultKind.DELAY and fault is not None:
            release += fault.delay_s
            self.counters["delayed"] += 1
        self._held.append((release, wire))
        self.counters["replies"] += 1

    def _telemetry_block(self) -> bytes:
        self.tlm_count = (self.tlm_count + 1) & 0xFFFF
        kt = self.table.torque_per_amp_nm_a
        return self.table.pack_telemetry({
            "mode": self.table.mode(self.mode),
            "errors": self.errors & 0xFF,
            "speed": self.wheel.rate_rad_s,
            "current": self.wheel.motor_torque_nm / kt if kt > 0 else 0.0,
            "count": self.tlm_count,
        })

    def _execute(self, name: str | None, pkt: Packet, t_s: float, stuck: bool) -> tuple[bool, bytes]:
        t = self.table
        if name == "ping":
            return True, self.ID_STRING
        if name == "init":
            self.booted = True
            return True, b""
        if not self.booted:
            return False, b""
        if name == "read_telemetry":
            if stuck:
                if self._frozen_tlm is None:
                    self._frozen_tlm = self._telemetry_block()
                self.counters["stuck"] += 1
                return True, self._frozen_tlm
            return True, self._telemetry_block()
        if name == "write_mode":
            try:
                mode, value = t.unpack_mode(pkt.data)
            except ValueError:
                self.counters["bad_requests"] += 1
                return False, b""
            if mode is None or mode not in ("idle", "torque", "speed"):
                self.counters["bad_requests"] += 1
                return False, b""
            if mode == "torque" and abs(value) > self.wheel_params.motor_torque_limit_nm \
                    and "overcurrent" in t.errors:
                self.errors |= t.error_bit("overcurrent")
            self.mode, self.setpoint_si = mode, (0.0 if mode == "idle" else value)
            self._last_accept_s = t_s
            return True, b""
        if name == "read_errors":
            return True, self.errors.to_bytes(4, "little")
        if name == "clear_errors":
            self.errors = 0
            return True, b""
        return False, b""            # peek/poke and unknown commands are not supported

    # ---------------------------------------------------------------------------------------
    # threaded server on a pty
    # ---------------------------------------------------------------------------------------
    @classmethod
    def open_pty(cls, wheel_params: WheelParams, baudrate: int = 115200, table: NspTable | None = None,
                 **kw) -> tuple[NspWheelDevice, str]:
        """Open a pseudo-terminal in raw mode and serve on its master; returns (device, slave path).

        Point a serial backend at the slave path (``serial.Serial(path)`` or
        ``SerialWheelParams.port``). Call ``start()`` to serve and ``stop()`` to close.
        """
        master, slave, path = open_raw_pty()
        dev = cls(master_writer(master), wheel_params, table, baudrate, **kw)
        dev._master_fd, dev._slave_fd = master, slave
        return dev, path

    def now_s(self) -> float:
        """Device time of the threaded server (seconds since ``start()``)."""
        return self.clock.now_s()

    def _open(self) -> None:
        """``start()``: serve the pty on a server thread; device time 0 s from here."""
        if self._master_fd is None:
            raise RuntimeError("start() serves a pty: create the device with open_pty()")
        self.clock = MonotonicClock()
        self._pty_lost = False
        with self._lock:
            self._wheel_time(0.0)
        self._spawn(self._serve, "serve")

    def _close(self) -> None:
        close_fds((self._master_fd, self._slave_fd))
        self._master_fd = self._slave_fd = None

    def stop(self) -> None:
        """Stop serving and close the pty (also when it was never served). Idempotent."""
        super().stop()
        self._close()

    def _serve(self) -> None:
        while not self.stopping and not self._pty_lost:
            self.cycle_once(self.now_s())

    def _cycle(self, t_s: float) -> None:
        fd = self._master_fd
        if fd is None:
            self._pty_lost = True
            return
        with self._lock:
            next_due = min((tr for tr, _ in self._held), default=t_s + SERVE_WAIT_S)
        wait = min(max(next_due - t_s, 0.0), SERVE_WAIT_S)
        try:
            ready, _, _ = select.select([fd], [], [], wait)
            data = os.read(fd, 4096) if ready else b""
        except OSError as e:          # pty closed under us
            if not self.stopping:
                log.error("NSP wheel device: pty read failed: %s", e)
            self._pty_lost = True
            return
        now = self.now_s()
        with self._lock:
            if data:
                self._receive(data, now, wire_delay=True)
            else:
                self._advance_to(now)
            out = self._release(now)
        if out and self.port_write is not None:
            try:
                self.port_write(out)
            except OSError as e:
                self.counters["write_errors"] += 1
                log.warning("NSP wheel device: reply write failed: %s", e)


class LoopbackTransport:
    """Lockstep link from a backend to an ``NspWheelDevice`` in the same process.

    ``write`` hands the bytes to the device at ``clock.now_s()``; ``read(timeout_s)`` returns the
    replies due by ``now + timeout_s`` at once (``realtime = False``: an empty read means nothing
    will arrive within the timeout). ``written`` keeps every byte string written (a wire tap).
    """

    realtime = False

    def __init__(self, device: NspWheelDevice, clock) -> None:
        self.device = device
        self.clock = clock
        self.written: list[bytes] = []
        self._rx = b""

    def write(self, data: bytes) -> None:
        self.written.append(bytes(data))
        self._rx += self.device.handle_bytes(data, self.clock.now_s())

    def read(self, timeout_s: float) -> bytes:
        out = self._rx + self.device.poll(self.clock.now_s() + timeout_s)
        self._rx = b""
        return out

    def drain(self) -> bytes:
        """Bytes that arrived since the last read (late replies), without waiting."""
        out = self._rx + self.device.poll(self.clock.now_s())
        self._rx = b""
        return out

    def close(self) -> None:
        pass
