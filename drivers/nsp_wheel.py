"""Serial (RS-485) reaction wheel backend speaking NSP: ``NspWheel`` implements ``drivers.base.WheelBackend``.

Requirements implemented here (ids used in tests/test_nsp_wheel.py):

* NSW-001 boot: ``start()`` = PING, INIT, read errors (logged), clear errors, torque mode with 0 N-m.
  Any failure raises ``DriverError`` with the low-level cause kept.
* NSW-002 poll cycle at ``poll_hz`` on ``drivers.base.PeriodicDevice`` (own thread on absolute deadlines,
  whole periods skipped and counted in ``overruns``, mirrored in ``poll_slips``; or the caller's
  ``cycle_once(t_s)``): write_mode(torque, setpoint) then
  read_telemetry. The setpoint is the held (2-5 Hz) ``WheelCommand.torque_nm`` plus
  ``cmd.electronics_dither_nm(t_s)`` at the cycle's own time, so the high-rate dither is
  synthesized here. ``enable=False`` commands 0 N-m.
* NSW-003 the setpoint is clamped to ``torque_limit_nm`` *before* encoding; a non-finite setpoint
  becomes 0 and is counted (``nonfinite_commands``).
* NSW-004 telemetry speed is re-quantized with the tachometer format into a ``TachSample``; ``seq``
  advances only on fresh telemetry (the device's sample ``count`` changed); unchanged count ->
  STALE, no telemetry -> TIMEOUT, NACK/CRC/bad payload -> ERROR. ``t_s`` is the cycle time of the
  last fresh telemetry (a STALE/TIMEOUT/ERROR sample repeats the last value and its time).
* NSW-005 timeouts, NACKs, CRC errors, late/unexpected replies and garbage are counted and
  survived; the cycle never raises.
* NSW-006 supervision: no byte from the wheel for ``silent_timeout_s`` -> fault ``"silent"``;
  ``max_consecutive_errors`` failed cycles in a row -> fault ``"errors"``, ``"port_lost"`` when the
  last failure was an I/O error on the port, or ``"silent"`` when not one byte arrived during that
  run (``fault_detail`` names
  the last failure: timeout, nack, crc, stale, io, payload). A fault latches; from the cycle it is
  detected the backend commands 0 N-m in idle mode every cycle until ``clear_fault()``.
* NSW-007 ``stop()``: torque 0, idle mode, close (the base's ``stop()`` -> ``_close()``). Idempotent.

Bus budget: see ``bus_budget()`` and docs/serial_wheel.md.
"""
from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Protocol

from rwdither.drivers.base import DriverError, PeriodicDevice
from rwdither.drivers.nsp import NspDecoder, NspTable, Packet, encode_packet
from rwdither.fsw.clock import Clock
from rwdither.fsw.config import ConfigError, build_table, integer, num, text
from rwdither.fsw.interfaces import SampleStatus, TachFormat, TachSample, TorqueSample, WheelCommand

log = logging.getLogger(__name__)

BITS_PER_BYTE = 10  # 8N1


@dataclass(frozen=True, kw_only=True)
class SerialWheelParams:
    """Serial wheel link and supervision settings (validated table, section ``serial_wheel``); ``port`` and
    ``torque_limit_nm`` have no default."""

    port: str = text(doc="pyserial URL: /dev/ttyUSB0, a pty path, socket://127.0.0.1:PORT, rfc2217://...")
    profile: str = text(doc="the wheel product on the line (harness.wheels, docs/wheels.md): rw4-12, nrwa-t6, "
                            "rwdither-nsp", default="rwdither-nsp")
    baudrate: int = integer(ge=1200, le=4_000_000, doc="UART rate, 8N1", default=115200)
    address: int = integer(ge=0, le=255, doc="NSP address of this wheel", default=0x20)
    poll_hz: float = num(ge=20, le=100, doc="poll cycle rate", default=50.0)
    reply_timeout_s: float = num(gt=0, le=0.5, doc="wait for each reply", default=0.008)
    torque_limit_nm: float = num(gt=0, ge=1e-6, le=100.0, doc="driver clamp on |setpoint| before encoding, 1 uN-m "
                                                              "to 100 N-m; at least one torque LSB and within "
                                                              "the setpoint's wire range (NspWheel checks)")
    max_consecutive_errors: int = integer(ge=1, le=10_000, doc="failed cycles in a row -> fault 'errors'", default=5)
    silent_timeout_s: float = num(gt=0, doc="no byte from the wheel this long -> fault 'silent'", default=0.1)

    def validate(self, path: str) -> None:
        period = 1.0 / self.poll_hz
        if 2.0 * self.reply_timeout_s >= period:
            raise ConfigError(f"{path}.reply_timeout_s: two transactions per poll must fit the period "
                              f"(2 x {self.reply_timeout_s:g} s >= {period:g} s)")
        if self.silent_timeout_s < period:
            raise ConfigError(f"{path}.silent_timeout_s: must be >= one poll period ({period:g} s)")

    @classmethod
    def from_mapping(cls, data: Mapping[str, Any], path: str = "serial_wheel") -> SerialWheelParams:
        """Validate ``data``; absent keys take their fields' defaults (``port`` and ``torque_limit_nm`` have none)."""
        if not isinstance(data, Mapping):
            raise ConfigError(f"{path}: must be a mapping")
        return build_table(cls, data, path)


def check_torque_scaling(params: SerialWheelParams, table: NspTable, path: str = "serial_wheel") -> None:
    """The torque limit must be encodable: at least one LSB (else every command rounds to 0 N-m) and
    within the setpoint type's range (else the wire saturates below the limit and loses the value)."""
    lim = params.torque_limit_nm
    lsb = table.setpoint_lsb("torque")
    top = table.setpoint_range_si("torque")
    if not lsb <= lim <= top:
        raise ConfigError(f"{path}.torque_limit_nm: {lim:g} N-m must be within [{lsb:g}, {top:g}] N-m: at least one "
                          f"torque LSB (nsp.setpoint.torque_nm_per_lsb) and no more than the {table.setpoint.type} "
                          f"setpoint carries")


class NspTransport(Protocol):
    """A byte link to the wheel. ``realtime`` False: an empty ``read`` means nothing more will come."""

    realtime: bool

    def write(self, data: bytes) -> None: ...

    def read(self, timeout_s: float) -> bytes: ...

    def close(self) -> None: ...


class SerialTransport:
    """pyserial link (any ``serial_for_url`` URL). Errors propagate as OSError/SerialException."""

    realtime = True

    def __init__(self, url: str, baudrate: int) -> None:
        import serial  # imported here so lockstep use does not need a port

        # A short fixed read timeout: read() polls until its own deadline, so the deadline is exact
        # without reconfiguring the port (pyserial re-applies termios on every timeout change).
        self._ser = serial.serial_for_url(url, baudrate=baudrate, timeout=0.001, write_timeout=0.1)

    def write(self, data: bytes) -> None:
        self._ser.write(data)

    def read(self, timeout_s: float) -> bytes:
        deadline = time.monotonic() + max(timeout_s, 0.0)
        while True:
            data = self._ser.read(max(1, self._ser.in_waiting))
            if data:
                n = self._ser.in_waiting
                return data + self._ser.read(n) if n else data
            if time.monotonic() >= deadline:
                return b""

    def drain(self) -> bytes:
        n = self._ser.in_waiting
        return self._ser.read(n) if n else b""

    def close(self) -> None:
        self._ser.close()


def bus_budget(table: NspTable, baudrate: int = 115200, *, worst_case: bool = False,
               turnaround_s: float = 0.0) -> dict[str, float]:
    """Bytes and wire time of one poll cycle (write_mode + read_telemetry, both directions).

    Framed size = content (3 header + data + 2 CRC) + 2 END; ``worst_case`` escapes every content
    byte (SLIP doubles it). 8N1 = 10 bits per byte. ``turnaround_s`` is added once per transaction
    (RS-485 direction switch + device processing). Returns bytes per direction, total bytes,
    ``poll_time_s`` and ``max_poll_hz`` (= 1 / poll_time_s).
    """
    def framed(content: int) -> int:
        return (2 * content if worst_case else content) + 2

    req = framed(3 + table.mode_payload_bytes + 2) + framed(3 + 2)
    rep = framed(3 + 2) + framed(3 + table.telemetry_bytes + 2)
    total = req + rep
    t = total * BITS_PER_BYTE / baudrate + 2 * turnaround_s
    return {"request_bytes": req, "reply_bytes": rep, "total_bytes": total,
            "poll_time_s": t, "max_poll_hz": 1.0 / t}


_FAIL_STATUS = {"timeout": SampleStatus.TIMEOUT, "io": SampleStatus.TIMEOUT, "nack": SampleStatus.ERROR,
                "crc": SampleStatus.ERROR, "payload": SampleStatus.ERROR, "stale": SampleStatus.STALE}

COUNTERS = ("polls", "poll_slips", "requests", "replies", "acks", "nacks", "timeouts", "late_replies",
            "stale_telemetry", "bad_payloads", "io_errors", "torque_clamps", "nonfinite_commands",
            "commands", "faults", "mode_mismatches", "device_error_reports", "internal_errors",
            "frames", "crc_errors", "short_frames", "slip_errors", "oversize_frames", "garbage_bytes")


class SerialWheelCycle(PeriodicDevice):
    """What every serial wheel driver's cycle shares (``NspWheel``, ``drivers.rw4_12.Rw412Wheel``,
    ``drivers.nrwa_t6.NrwaT6Wheel``), on the device base: the held command, the
    torque it sends (dither added, limited again here), one poll cycle around the dialect's own
    ``_cycle_inner``, the receive marker of the shared NSP decoder, and the supervision that latches
    ``silent``, ``errors`` or ``port_lost`` through the dialect's ``_trip``. The driver provides
    ``_lock``, ``_cmd``, ``_fault``, ``_tach``, ``decoder``, ``counters``, ``clock``, ``params``
    (``torque_limit_nm``, ``silent_timeout_s``, ``max_consecutive_errors``), ``max_lag_s`` and the
    supervision state (``_consecutive``, ``_heard_in_run``, ``_last_rx_s``)."""

    _lock: Any
    _cmd: WheelCommand | None
    _fault: str | None
    _tach: TachSample
    _consecutive: int
    _heard_in_run: bool
    _last_rx_s: float
    fault_detail: str | None
    decoder: NspDecoder
    params: Any
    max_lag_s: float

    _transport: Any
    _own_transport: bool

    def _where(self) -> str:
        raise NotImplementedError

    def _boot(self) -> None:
        raise NotImplementedError

    def _opened(self) -> None:
        """Log what the boot found (the driver's own line)."""

    def _open(self) -> None:
        """Open the port (unless a transport was given), boot the dialect (a DriverError closes the
        port again and goes on up), start supervising from now."""
        try:
            if self._transport is None:
                self._transport = SerialTransport(self.params.port, self.params.baudrate)
        except Exception as e:  # noqa: BLE001 - serial raises SerialException, OSError, ValueError
            self.counters["io_errors"] += 1
            raise DriverError(f"{self._where()}: cannot open the port: {e}") from e
        try:
            self._boot()
        except DriverError:
            self._close_transport()
            raise
        self._fault = None
        self.fault_detail = None
        self._consecutive = 0
        self._heard_in_run = False
        self._last_rx_s = self.clock.now_s()
        self._opened()

    def _close_transport(self) -> None:
        if self._transport is not None:
            try:
                self._transport.close()
            except Exception as e:  # noqa: BLE001
                log.warning("%s: close failed: %s", self._where(), e)
            if self._own_transport:
                self._transport = None

    def _cycle_inner(self, t_s: float) -> None:
        raise NotImplementedError

    def _trip(self, reason: str, detail: str, t_s: float) -> None:
        raise NotImplementedError

    @property
    def fault(self) -> str | None:
        return self._fault

    def read_tach(self) -> TachSample:
        return self._tach

    def write_command(self, cmd: WheelCommand) -> None:
        with self._lock:
            self._cmd = cmd
        self.counters["commands"] += 1

    def clear_fault(self) -> None:
        """Release a latched fault; the next cycle resumes torque mode."""
        self._fault = None
        self.fault_detail = None
        self._consecutive = 0
        self._heard_in_run = False
        self._last_rx_s = self.clock.now_s()

    def setpoint_nm(self, t_s: float) -> float:
        """NSW-002/003: the torque to encode at ``t_s``: held command + electronics dither, clamped."""
        if self._fault is not None:
            return 0.0
        with self._lock:
            cmd = self._cmd
        if cmd is None or not cmd.enable:
            return 0.0
        tq = cmd.torque_nm + cmd.electronics_dither_nm(t_s)
        if not math.isfinite(tq):
            self.counters["nonfinite_commands"] += 1
            return 0.0
        lim = self.params.torque_limit_nm
        if abs(tq) > lim:
            self.counters["torque_clamps"] += 1
            tq = math.copysign(lim, tq)
        return tq

    def _cycle(self, t_s: float) -> None:
        """One poll cycle at mission time ``t_s``; the clock is first brought to ``t_s`` (lockstep; on
        the own thread it is already there). An exception is counted in ``internal_errors`` here and
        in ``cycle_errors`` (and logged) by the base: NSW-005, the poll loop never raises."""
        self.clock.sleep_until(t_s)
        self.max_lag_s = max(self.max_lag_s, self.clock.now_s() - t_s)
        self.counters["poll_slips"] = self.counters["overruns"]
        try:
            self._cycle_inner(t_s)
        except Exception:
            self.counters["internal_errors"] += 1
            raise

    def _rx_marker(self) -> int:
        c = self.decoder.counters
        return c["frames"] + self.decoder.bad_frames + c["garbage_bytes"]

    def _supervise(self, t_s: float, failure: str | None, heard: bool) -> None:
        """NSW-006. ``heard``: some byte arrived from the wheel in this cycle."""
        if failure is None:
            self._consecutive = 0
            self._heard_in_run = False
            return
        self._consecutive += 1
        self._heard_in_run = self._heard_in_run or heard
        if self._fault is not None:
            return
        # small epsilon so that k whole periods compare as intended despite float sums
        if t_s - self._last_rx_s >= self.params.silent_timeout_s - 1e-9:
            self._trip("silent", failure, t_s)
        elif self._consecutive >= self.params.max_consecutive_errors:
            # A run of failed cycles in which the wheel said nothing at all is silence, whichever
            # limit is reached first (in real time the two race when they are equal).
            # a run ending in I/O errors is the port gone (a lost device), not a faulty wheel
            self._trip("port_lost" if failure == "io" else ("errors" if self._heard_in_run else "silent"),
                       failure, t_s)


class NspWheel(SerialWheelCycle):
    """NSP serial wheel backend (``WheelBackend``). See the module docstring for the contract.

    A ``PeriodicDevice``: ``_open`` boots the wheel, ``_cycle`` is one poll, ``_close`` commands zero
    torque, idle, and closes the port. ``transport``: an ``NspTransport`` to use instead of opening
    ``params.port`` (lockstep tests use ``sim.nsp_wheel_device.NspWheelDevice.loopback(clock)``).
    ``threaded`` False: the caller runs ``cycle_once(t_s)`` each period (the clock is first brought to
    ``t_s``); True: ``start()`` starts the poll thread (needs a real-time clock).
    """

    def __init__(self, params: SerialWheelParams, table: NspTable, tach_format: TachFormat, clock: Clock,
                 threaded: bool = True, transport: NspTransport | None = None) -> None:
        check_torque_scaling(params, table)
        self.params = params
        self.table = table
        self.tach_format = tach_format
        self.device_name = f"nsp-wheel-{params.address:#04x}"
        self.counters: dict[str, int] = {k: 0 for k in COUNTERS}
        super().__init__(clock, 1.0 / params.poll_hz, threaded=threaded)
        self.decoder = NspDecoder()
        self._other_dialect: Packet | None = None     # a reply of our wheel in another NSP dialect (boot)
        self.telemetry: dict[str, float] | None = None      # latest fresh telemetry (SI)
        self.last_setpoint_nm = 0.0                          # last torque setpoint encoded
        self.max_lag_s = 0.0                                 # worst cycle start lateness (threaded)
        self.fault_detail: str | None = None
        # Set to a list to record (start time s, command, round trip s, outcome) per exchange (benchmarks).
        self.rtt_log: list[tuple[float, str, float, str]] | None = None
        self._transport = transport
        self._own_transport = transport is None
        self._host = table.addresses.host
        self._cmd: WheelCommand | None = None
        self._fault: str | None = None
        self._tach = TachSample(0.0, 0, 0, 0, SampleStatus.TIMEOUT)
        self._torque: TorqueSample | None = None
        self._seq = 0
        self._last_count: int | None = None
        self._last_errors = 0
        self._consecutive = 0
        self._heard_in_run = False
        self._last_rx_s = 0.0
        self._lock = threading.Lock()
        self._kt = table.torque_per_amp_nm_a if table.has_field("current") else 0.0

    # ---------------------------------------------------------------------------------------
    # WheelBackend
    # ---------------------------------------------------------------------------------------
    def _where(self) -> str:
        return f"NSP wheel {self.params.address:#04x} on {self.params.port}"

    def _opened(self) -> None:
        log.info("%s: torque mode", self._where())

    def _boot(self) -> None:
        # Boot is not time-critical: allow a wheel that is still coming up ten reply timeouts
        # (at least 0.1 s) per exchange.
        timeout_s = max(10.0 * self.params.reply_timeout_s, 0.1)

        def step(name: str, data: bytes = b"", tries: int = 1) -> Packet:
            outcome, pkt = "timeout", None
            for _ in range(tries):
                outcome, pkt = self._transact(name, data, timeout_s)
                if outcome == "ok":
                    return pkt
            raise DriverError(f"NSP wheel {self.params.address:#04x}: {name} failed ({outcome})"
                              f"{self._dialect_hint()}")

        ident = step("ping", tries=3)
        log.info("NSP wheel %#04x: %s", self.params.address, ident.data.decode("ascii", "replace"))
        step("init")
        errs = step("read_errors")
        if len(errs.data) >= 4 and int.from_bytes(errs.data[:4], "little"):
            log.warning("NSP wheel %#04x: errors at boot: %s", self.params.address,
                        self._error_names(int.from_bytes(errs.data[:4], "little")))
        step("clear_errors")
        step("write_mode", self.table.pack_mode("torque", 0.0))

    def _close(self) -> None:
        """NSW-007: torque 0, idle, close the port (run once by the base's ``stop()``)."""
        if self._transport is not None:
            for mode in ("torque", "idle"):
                try:
                    self._transact("write_mode", self.table.pack_mode(mode, 0.0))
                except Exception:  # noqa: BLE001 - stop() is called from finally blocks
                    self.counters["internal_errors"] += 1
                    log.exception("NSP wheel stop: %s 0 failed", mode)
            self.last_setpoint_nm = 0.0
        self._close_transport()
        self.counters["poll_slips"] = self.counters["overruns"]

    def read_drive_torque(self) -> TorqueSample | None:
        """Motor torque from telemetry current x ``torque_per_amp_nm_a``; None if the table maps none."""
        return self._torque if self._kt > 0 else None

    # ---------------------------------------------------------------------------------------
    # cycle
    # ---------------------------------------------------------------------------------------
    def _cycle_inner(self, t_s: float) -> None:
        self.counters["polls"] += 1
        rx_before = self._rx_marker()
        failure: str | None = None
        if self._fault is None:
            tq = self.setpoint_nm(t_s)
            # NSW-003: clamped in setpoint_nm() and again in LSBs while encoding
            out, _ = self._transact("write_mode", self.table.pack_mode("torque", tq, self.params.torque_limit_nm))
            self.last_setpoint_nm = tq
        else:
            out, _ = self._transact("write_mode", self.table.pack_mode("idle", 0.0))
            self.last_setpoint_nm = 0.0
        if out != "ok":
            failure = out
        out, pkt = self._transact("read_telemetry")
        if out == "ok":
            out = self._take_telemetry(pkt, t_s)
        if out != "ok":
            failure = failure or out
            if out != "stale":
                self._tach = TachSample(self._tach.t_s, self._tach.counts, self._tach.sign, self._seq,
                                        _FAIL_STATUS[out])
        heard = self._rx_marker() != rx_before
        if heard:
            self._last_rx_s = t_s
        self._supervise(t_s, failure, heard)

    def _take_telemetry(self, pkt: Packet, t_s: float) -> str:
        try:
            tel = self.table.unpack_telemetry(pkt.data)
        except ValueError as e:
            self.counters["bad_payloads"] += 1
            log.debug("NSP wheel telemetry: %s", e)
            return "payload"
        if not all(math.isfinite(float(v)) for v in tel.values()):
            self.counters["bad_payloads"] += 1        # possible with float32 fields in a variant table
            return "payload"
        count = int(tel["count"])
        if self._last_count is not None and count == self._last_count:
            self.counters["stale_telemetry"] += 1
            self._tach = TachSample(self._tach.t_s, self._tach.counts, self._tach.sign, self._seq,
                                    SampleStatus.STALE)
            return "stale"
        self._last_count = count
        self._seq += 1
        self.telemetry = tel
        counts, sign = self.tach_format.encode(float(tel["speed"]))
        self._tach = TachSample(t_s, counts, sign, self._seq, SampleStatus.OK)
        if self._kt > 0:
            self._torque = TorqueSample(t_s, float(tel["current"]) * self._kt, self._seq, SampleStatus.OK)
        expect = self.table.mode("idle" if self._fault else "torque")
        if int(tel["mode"]) != expect:
            self.counters["mode_mismatches"] += 1
        errs = int(tel.get("errors", 0))
        if errs != self._last_errors:
            if errs:
                self.counters["device_error_reports"] += 1
                log.warning("NSP wheel %#04x reports errors: %s", self.params.address, self._error_names(errs))
            self._last_errors = errs
        return "ok"

    def _trip(self, reason: str, detail: str, t_s: float) -> None:
        self._fault = reason
        self.fault_detail = detail
        self.counters["faults"] += 1
        log.error("NSP wheel %#04x fault %s (last failure: %s) at t=%.3f s: commanding 0 N-m, idle",
                  self.params.address, reason, detail, t_s)
        # Command zero torque now rather than one period later.
        self.last_setpoint_nm = 0.0
        self._transact("write_mode", self.table.pack_mode("idle", 0.0))

    def _error_names(self, word: int) -> str:
        names = [k for k, b in self.table.errors.items() if word & (1 << b)]
        return ", ".join(names) or f"{word:#x}"

    # ---------------------------------------------------------------------------------------
    # one request/reply exchange
    # ---------------------------------------------------------------------------------------
    def _transact(self, name: str, data: bytes = b"", timeout_s: float | None = None) -> tuple[str, Packet | None]:
        """Send one polled request, wait for its reply. Returns (outcome, packet).

        outcome: ok, nack, timeout, crc (a corrupt frame arrived instead of the reply), io.
        Bytes left over from an earlier exchange (late replies) are decoded and counted first.
        Never raises: transport errors are counted (``io_errors``) and logged with their cause.
        """
        tr = self._transport
        if tr is None:
            return "io", None
        t_send = time.monotonic()
        try:
            outcome, pkt = self._exchange(tr, name, data,
                                          self.params.reply_timeout_s if timeout_s is None else timeout_s)
        except Exception as e:  # noqa: BLE001 - SerialException, OSError, ...
            self.counters["io_errors"] += 1
            log.warning("NSP wheel %#04x %s: I/O error: %r", self.params.address, name, e)
            outcome, pkt = "io", None
        self._sync_decoder_counters()
        if self.rtt_log is not None:
            self.rtt_log.append((t_send, name, time.monotonic() - t_send, outcome))
        return outcome, pkt

    def _exchange(self, tr: NspTransport, name: str, data: bytes, timeout_s: float) -> tuple[str, Packet | None]:
        code = self.table.command(name)
        stale = tr.drain() if hasattr(tr, "drain") else b""
        if stale:
            self._count_packets(self.decoder.feed(stale), None)
        wire = encode_packet(self.params.address, self._host, code, poll=True, ack=False, data=data)
        self.counters["requests"] += 1
        tr.write(wire)
        bad0 = self.decoder.bad_frames
        deadline = time.monotonic() + timeout_s
        while True:
            remaining = deadline - time.monotonic() if tr.realtime else timeout_s
            chunk = tr.read(remaining) if remaining > 0 else b""
            if chunk:
                reply = self._count_packets(self.decoder.feed(chunk), code)
                if reply is not None:
                    self.counters["replies"] += 1
                    if reply.ack:
                        self.counters["acks"] += 1
                        return "ok", reply
                    self.counters["nacks"] += 1
                    return "nack", reply
                if self.decoder.bad_frames != bad0:
                    return "crc", None          # the reply came back corrupt; no second one follows
            elif not tr.realtime or time.monotonic() >= deadline:
                self.counters["timeouts"] += 1
                return "timeout", None

    def _count_packets(self, pkts: list[Packet], code: int | None) -> Packet | None:
        reply = None
        for p in pkts:
            if (reply is None and code is not None and p.command == code and not p.poll
                    and p.src == self.params.address and p.dest == self._host):
                reply = p
            else:
                self.counters["late_replies"] += 1
                if (code is not None and p.command == code and p.src == self.params.address
                        and p.dest == self._host and (p.poll or p.spare)):
                    self._other_dialect = p          # our wheel answering, in another NSP dialect
        return reply

    def _dialect_hint(self) -> str:
        """Why boot failed when the wheel answered in another NSP dialect ('' when it did not)."""
        p = self._other_dialect
        if p is None:
            return ""
        how = [w for w, on in (("the poll bit echoed", p.poll), ("ACK in bit 5", p.spare & 0x20)) if on]
        return (f": the wheel answers in another NSP dialect (control byte {p.control:#04x}: {', '.join(how)}), "
                f"not this project's own (profile rwdither-nsp, ACK in bit 6); name its profile in "
                f"serial_wheel.profile (e.g. rw4-12)")

    def _sync_decoder_counters(self) -> None:
        for k, v in self.decoder.counters.items():
            if k in self.counters:
                self.counters[k] = v
