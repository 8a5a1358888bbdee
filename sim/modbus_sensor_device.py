"""Simulated Modbus RTU torque sensor: pymodbus's serial server on a pty pair, serving the torque.

Two pseudo-terminals joined by a relay thread make a null-modem RS-485 line: pymodbus's
``ModbusSerialServer`` (RTU framer, its own asyncio loop on a thread) opens one end, the driver
opens the other (``slave_path``, exactly as it would open ``/dev/ttyUSB0``). The server answers
read-holding-registers (0x03) and read-input-registers (0x04) from a register image that
``emit_once(t_s)`` (lockstep) or the sampling thread (``start()``, at ``rate_hz``) refreshes. The
device is a ``drivers.base.PeriodicDevice`` whose one cycle is ``emit_once``; the server and the
relay run from ``open_pty`` on threads of the base's ``_spawn``, all joined at ``stop()``. The image holds the
source torque (N-m) + seeded Gaussian noise, divided by the layout's ``scale`` into the configured
data type, word and byte order, and the status register's bits (``STATUS_OVERRANGE`` when the
torque saturates at ``full_scale_nm``, ``STATUS_FAULT`` when the source fails).

Line faults are injected in the relay (the server itself stays a correct Modbus device):
  ``go_silent()`` / ``resume()``  nothing reaches the driver (requests and replies are dropped)
  ``corrupt_next_crc()``          the next reply's CRC is inverted
  ``truncate_next()``             the next reply loses its last byte
  ``inject_garbage(n_bytes)``     n random bytes written toward the driver now
  ``answer_exception(code)``      replies become Modbus exception replies (``code``; 0 = off)
  ``wrong_function_next()``       the next reply carries the other read function code, CRC valid
  ``delay_next(delay_s)``         the next reply reaches the driver ``delay_s`` late; requests
                                  that come meanwhile are dropped (a busy half-duplex device)

``ScriptedModbusLine`` (with ``scripted_line``) is a port without a server: a script answers each
request on a virtual clock, for deterministic tests and fuzzing of the driver's reply checks.
"""
from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import os
import select
import struct
import threading
import time
from collections.abc import Callable, Iterator
from typing import Any

import numpy as np
from rwdither.drivers.base import PeriodicDevice
from rwdither.fsw.clock import Clock, MonotonicClock
from rwdither.sim.serial_pty import close_fds, open_raw_pty

log = logging.getLogger(__name__)

# The device's own register encoding (written independently of the driver's decoder, so a test of one
# against the other checks both): type -> (registers, struct format, integer limits or None).
_TYPES = {"int16": (1, ">h", (-32768, 32767)), "uint16": (1, ">H", (0, 65535)),
          "int32": (2, ">i", (-(1 << 31), (1 << 31) - 1)), "float32": (2, ">f", None)}


def encode_registers(value: float, data_type: str, word_order: str = "big", byte_order: str = "big") -> list[int]:
    """``value`` in the registers of ``data_type``: integers rounded and saturated at the type's
    limits, float32 saturating to +-inf; ``word_order`` big = most significant register first,
    ``byte_order`` little = the two bytes of each register swapped."""
    n, fmt, limits = _TYPES[data_type]
    if limits is None:
        try:
            b = struct.pack(fmt, float(value))
        except OverflowError:
            b = struct.pack(fmt, math.copysign(math.inf, value))
    else:
        lo, hi = limits
        v = int(round(value)) if math.isfinite(value) else (hi if value > 0 else lo)
        b = struct.pack(fmt, min(hi, max(lo, v)))
    if byte_order != "big":
        b = b"".join(b[i:i + 2][::-1] for i in range(0, len(b), 2))
    words = [int.from_bytes(b[2 * i:2 * i + 2], "big") for i in range(n)]
    return words if word_order == "big" else words[::-1]

def _crc_wire(body: bytes) -> bytes:
    """CRC-16/MODBUS of ``body`` as its two bytes on the wire (low byte first)."""
    crc = 0xFFFF
    for byte in body:
        crc ^= byte
        for _ in range(8):
            crc = (crc >> 1) ^ 0xA001 if crc & 1 else crc >> 1
    return crc.to_bytes(2, "little")


STATUS_OVERRANGE = 0x0001
STATUS_FAULT = 0x0002


class ModbusSensorDevice(PeriodicDevice):
    """A Modbus RTU torque sensor (pymodbus server) behind a faultable pty line.

    ``layout`` is any object with the register map's attributes (a driver's
    ``ModbusSensorParams`` serves): ``unit_id``, ``function`` (``holding``/``input``),
    ``register``, ``data_type``, ``word_order``, ``byte_order``, ``scale``, ``offset_nm``,
    ``status_register`` (-1 = none), and the line's ``baudrate``, ``parity``, ``stopbits``; the
    device serves what a driver with that map reads.
    """

    device_name = "modbus-sensor-device"

    def __init__(self, source: Callable[[], float], layout: Any, rate_hz: float = 100.0,
                 noise_nm: float = 0.0, seed: int = 1, *, full_scale_nm: float = 2.0) -> None:
        if not (rate_hz > 0 and math.isfinite(rate_hz)):
            raise ValueError(f"rate_hz must be > 0, got {rate_hz!r}")
        if not noise_nm >= 0:
            raise ValueError(f"noise_nm must be >= 0, got {noise_nm!r}")
        self.source = source
        self.layout = layout
        self.rate_hz = float(rate_hz)
        self.noise_nm = float(noise_nm)
        self.full_scale_nm = float(full_scale_nm)
        noise_seq, garbage_seq = np.random.SeedSequence(seed).spawn(2)
        self._rng = np.random.default_rng(noise_seq)
        self._garbage_rng = np.random.default_rng(garbage_seq)
        self.counters: dict[str, int] = {k: 0 for k in (
            "samples", "requests", "replies", "dropped", "crc_corrupted", "truncated", "garbage_bytes",
            "exceptions", "source_errors", "overruns", "wrong_function", "delayed")}
        super().__init__(MonotonicClock(), 1.0 / self.rate_hz, threaded=True)
        lo = min(layout.register, layout.status_register if layout.status_register >= 0 else layout.register)
        if layout.data_type not in _TYPES or layout.function not in ("holding", "input"):
            raise ValueError(f"unsupported register map: {layout.data_type} in {layout.function} registers")
        n = max(layout.register + _TYPES[layout.data_type][0],
                layout.status_register + 1 if layout.status_register >= 0 else 0) - lo
        self._block_start = lo
        self._block = [0] * n
        self._silent = False
        self._corrupt = False
        self._truncate = False
        self._exception = 0
        self._wrong_function = False
        self._delay_s = 0.0
        self._timers: list[threading.Timer] = []
        self._lock = threading.Lock()
        self._loop: asyncio.AbstractEventLoop | None = None
        self._server: Any = None
        self._fds: list[int] = []
        self.slave_path: str | None = None
        self.server_path: str | None = None

    # ---------------------------------------------------------------- line
    @classmethod
    def open_pty(cls, source: Callable[[], float], layout: Any, rate_hz: float = 100.0,
                 noise_nm: float = 0.0, seed: int = 1) -> tuple[ModbusSensorDevice, str]:
        """Start the server on a pty pair; returns ``(device, path the driver opens)``. The register
        image holds the torque at ``t = 0`` until the first ``emit_once``/``start``."""
        dev = cls(source, layout, rate_hz=rate_hz, noise_nm=noise_nm, seed=seed)
        try:
            dev._open_line()
        except BaseException:
            dev.close()
            raise
        return dev, dev.slave_path  # type: ignore[return-value]

    def _open_line(self) -> None:
        m_srv, s_srv, p_srv = open_raw_pty(blocking=False)
        self._fds += [m_srv, s_srv]
        m_drv, s_drv, p_drv = open_raw_pty(blocking=False)
        self._fds += [m_drv, s_drv]
        self._m_srv, self._m_drv = m_srv, m_drv
        self.server_path, self.slave_path = p_srv, p_drv
        self.emit_once(0.0)
        ready = threading.Event()
        errors: list[BaseException] = []
        self._spawn(lambda: self._serve(ready, errors), "server")
        if not ready.wait(5.0) or errors:
            raise RuntimeError(f"Modbus sensor server did not start: {errors[0] if errors else 'timeout'}")
        self._spawn(self._relay, "line")

    def _serve(self, ready: threading.Event, errors: list[BaseException]) -> None:
        from pymodbus.framer import FramerType
        from pymodbus.server import ModbusSerialServer
        from pymodbus.simulator import DataType, SimData, SimDevice
        if logging.getLogger("pymodbus").level == logging.NOTSET:
            logging.getLogger("pymodbus").setLevel(logging.CRITICAL)   # the driver counts and logs
        loop = asyncio.new_event_loop()
        self._loop = loop
        asyncio.set_event_loop(loop)
        lay = self.layout
        block = SimData(self._block_start, count=len(self._block), values=0, datatype=DataType.REGISTERS)
        empty = [SimData(0, count=1, values=0, datatype=DataType.REGISTERS)]
        regs = [block]
        # non-shared blocks: coils, discrete inputs, holding, input
        simdata = ([SimData(0, count=1, values=False, datatype=DataType.BITS)],
                   [SimData(0, count=1, values=False, datatype=DataType.BITS)],
                   regs if lay.function == "holding" else empty, regs if lay.function == "input" else empty)

        async def action(function_code, start_address, address, count, current_registers, set_values):
            self.counters["requests"] += 1
            if self._exception:
                self.counters["exceptions"] += 1
                from pymodbus.constants import ExcCodes
                return ExcCodes(self._exception)
            with self._lock:
                image = list(self._block)
            off = self._block_start - start_address
            current_registers[off:off + len(image)] = image
            return None

        async def main() -> None:
            try:
                device = SimDevice(id=lay.unit_id, simdata=simdata, action=action)
                assert self.server_path is not None, "start() opens the pty first"
                self._server = ModbusSerialServer(device, framer=FramerType.RTU, port=self.server_path,
                                                  baudrate=lay.baudrate, parity=lay.parity, stopbits=lay.stopbits)
                await self._server.serve_forever(background=True)
            except BaseException as e:      # noqa: BLE001 - reported to open_pty
                errors.append(e)
                ready.set()
                return
            ready.set()
            while not self.stopping:
                await asyncio.sleep(0.05)
            await self._server.shutdown()

        try:
            loop.run_until_complete(main())
        finally:
            loop.close()

    def _relay(self) -> None:
        """Copy bytes both ways between the server's pty and the driver's pty, applying line faults."""
        m_srv, m_drv = self._m_srv, self._m_drv
        rx = bytearray()          # reply bytes from the server not yet forwarded (to apply faults per reply)
        want = 0
        while not self.stopping:
            try:
                r, _, _ = select.select([m_srv, m_drv], [], [], 0.05)
            except (OSError, ValueError):
                return
            for fd in r:
                try:
                    data = os.read(fd, 4096)
                except BlockingIOError:
                    continue
                except OSError:
                    return
                if fd == m_drv:                        # request toward the server
                    if self._silent or any(t.is_alive() for t in self._timers):
                        # silent, or busy: a device still sending a delayed reply does not listen
                        self.counters["dropped"] += 1
                        continue
                    if len(data) >= 6:
                        want = 5 + 2 * int.from_bytes(data[4:6], "big")
                    self._write(m_srv, data)
                else:                                  # reply toward the driver
                    rx += data
                    if self._exception and len(rx) >= 5 and rx[1] & 0x80:
                        want = 5
                    if want and len(rx) >= want:
                        self._forward(m_drv, bytes(rx))
                        rx.clear()
                        want = 0
                    elif not want:
                        self._forward(m_drv, bytes(rx))
                        rx.clear()

    def _forward(self, fd: int, reply: bytes) -> None:
        if self._silent:
            self.counters["dropped"] += 1
            return
        b = bytearray(reply)
        if self._corrupt and len(b) >= 2:
            self._corrupt = False
            b[-1] ^= 0xFF
            b[-2] ^= 0xFF
            self.counters["crc_corrupted"] += 1
        if self._truncate and b:
            self._truncate = False
            del b[-1]
            self.counters["truncated"] += 1
        if self._wrong_function and len(b) >= 4 and not b[1] & 0x80:
            self._wrong_function = False
            b[1] = 0x03 if b[1] == 0x04 else 0x04
            b[-2:] = _crc_wire(bytes(b[:-2]))       # a valid frame, the other read function
            self.counters["wrong_function"] += 1
        self.counters["replies"] += 1
        if self._delay_s > 0.0:
            delay, self._delay_s = self._delay_s, 0.0
            self.counters["delayed"] += 1
            t = threading.Timer(delay, self._write, args=(fd, bytes(b)))
            t.daemon = True
            t.start()
            self._timers.append(t)
            return
        self._write(fd, bytes(b))

    @staticmethod
    def _write(fd: int, data: bytes) -> None:
        view = memoryview(data)
        deadline = time.monotonic() + 0.5
        while view and time.monotonic() < deadline:
            try:
                n = os.write(fd, view)
                view = view[n:]
            except BlockingIOError:
                time.sleep(0.001)
            except OSError:
                return

    # ---------------------------------------------------------------- faults
    def go_silent(self) -> None:
        self._silent = True

    def resume(self) -> None:
        self._silent = False

    @property
    def is_silent(self) -> bool:
        return self._silent

    def corrupt_next_crc(self) -> None:
        self._corrupt = True

    def truncate_next(self) -> None:
        self._truncate = True

    def wrong_function_next(self) -> None:
        """The next reply comes back with the other read function code (0x03 <-> 0x04), CRC valid."""
        self._wrong_function = True

    def delay_next(self, delay_s: float) -> None:
        """The next reply reaches the driver ``delay_s`` late (after its poll's timeout, if longer)."""
        self._delay_s = float(delay_s)

    def answer_exception(self, code: int) -> None:
        """Answer every read with Modbus exception ``code`` (e.g. 4, device failure); 0 stops."""
        self._exception = int(code)

    def inject_garbage(self, n_bytes: int) -> bytes:
        junk = self._garbage_rng.integers(0, 256, size=int(n_bytes), dtype=np.uint8).tobytes()
        if junk and self._fds:
            self._write(self._m_drv, junk)
            self.counters["garbage_bytes"] += len(junk)
        return junk

    # ---------------------------------------------------------------- sampling
    def emit_once(self, t_s: float) -> list[int]:
        """Sample the source at device time ``t_s`` into the register image; returns the image."""
        lay = self.layout
        status = 0
        try:
            torque = float(self.source())
            if not math.isfinite(torque):
                raise ValueError(f"non-finite source torque {torque!r}")
        except Exception as e:                         # a broken source is a sensor fault, not a crash
            self.counters["source_errors"] += 1
            if self.counters["source_errors"] == 1:
                log.warning("Modbus sensor device: source failed: %r", e)
            torque, status = 0.0, STATUS_FAULT
        if self.noise_nm > 0.0:
            torque += self.noise_nm * float(self._rng.standard_normal())
        if abs(torque) > self.full_scale_nm:
            torque = math.copysign(self.full_scale_nm, torque)
            status |= STATUS_OVERRANGE
        raw = (torque + lay.offset_nm) / lay.scale
        limits = _TYPES[lay.data_type][2]
        if limits is not None and not limits[0] < round(raw) < limits[1]:
            status |= STATUS_OVERRANGE
        regs = encode_registers(raw, lay.data_type, lay.word_order, lay.byte_order)
        image = list(self._block)
        off = lay.register - self._block_start
        image[off:off + len(regs)] = regs
        if lay.status_register >= 0:
            image[lay.status_register - self._block_start] = status
        with self._lock:
            self._block = image
        self.counters["samples"] += 1
        return image

    # ``start()`` samples at ``rate_hz`` on the own thread (real time, device time 0 s at start); the
    # server answers from the newest image.
    def _open(self) -> None:
        self.clock = MonotonicClock()

    def _cycle(self, t_s: float) -> None:
        self.emit_once(t_s)

    def _close(self) -> None:
        """Cancel delayed replies and release both ptys (the threads are joined by then)."""
        for timer in self._timers:
            timer.cancel()
        for timer in self._timers:
            timer.join(timeout=3.0)
        fds, self._fds = self._fds, []
        close_fds(fds)

    def stop(self) -> None:
        self.close()

    def close(self) -> None:
        """Stop the server, the relay and the sampler; release both ptys (also when the device was
        never started). Idempotent."""
        super().stop()
        self._close()

    def __enter__(self) -> ModbusSensorDevice:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()



class ScriptedModbusLine:
    """A pyserial-like port whose far end is a script, on a virtual clock: deterministic line faults.

    ``respond(request, t_s)`` returns the device's answer to each request written as a list of
    ``(delay_s, bytes)`` chunks, each arriving ``delay_s`` after the request; a late reply is one
    whose delay exceeds the driver's timeout. ``clock`` (a ``SimClock``) is the only time: a
    blocking ``read`` jumps it to the next arrival or to the end of the port's ``timeout``. Open it
    with ``scripted_line(line, clock)``, which routes the URL ``scripted://`` to this port and runs
    pymodbus's serial client on the same clock.
    """

    def __init__(self, clock: Clock, respond: Callable[[bytes, float], list[tuple[float, bytes]]]) -> None:
        self.clock = clock
        self.respond = respond
        self.timeout: float | None = 0.05
        self.write_timeout: float | None = None
        self.inter_byte_timeout: float | None = None
        self.is_open = True
        self.requests: list[bytes] = []
        self._pending: list[tuple[float, int, bytes]] = []
        self._rx = bytearray()
        self._n = 0

    def _arrive(self) -> None:
        now = self.clock.now_s()
        while self._pending and self._pending[0][0] <= now:
            self._rx += self._pending.pop(0)[2]

    @property
    def in_waiting(self) -> int:
        self._arrive()
        return len(self._rx)

    def read(self, size: int = 1) -> bytes:
        """Up to ``size`` bytes; waits (on the virtual clock) at most ``timeout`` for them."""
        deadline = self.clock.now_s() + (self.timeout or 0.0)
        while True:
            self._arrive()
            if len(self._rx) >= size:
                break
            if self._pending and self._pending[0][0] <= deadline:
                self.clock.sleep_until(self._pending[0][0])
                continue
            self.clock.sleep_until(deadline)
            self._arrive()
            break
        out = bytes(self._rx[:size])
        del self._rx[:size]
        return out

    def write(self, data: bytes) -> int:
        data = bytes(data)
        self.requests.append(data)
        now = self.clock.now_s()
        for delay_s, chunk in self.respond(data, now):
            self._n += 1
            self._pending.append((now + max(0.0, float(delay_s)), self._n, bytes(chunk)))
        self._pending.sort()
        return len(data)

    def inject(self, data: bytes, delay_s: float = 0.0) -> None:
        """Bytes toward the driver ``delay_s`` from now, answering nothing."""
        self._n += 1
        self._pending.append((self.clock.now_s() + delay_s, self._n, bytes(data)))
        self._pending.sort()

    def flush(self) -> None:
        pass

    def reset_input_buffer(self) -> None:
        self._arrive()
        self._rx.clear()

    def close(self) -> None:
        self.is_open = False


class _VirtualTime:
    """The part of the ``time`` module pymodbus's serial client uses, on a ``SimClock``."""

    def __init__(self, clock: Clock) -> None:
        self._clock = clock

    def time(self) -> float:
        return self._clock.now_s()

    monotonic = time

    def sleep(self, dt_s: float) -> None:
        self._clock.advance(max(0.0, float(dt_s)))


@contextlib.contextmanager
def scripted_line(line: ScriptedModbusLine, clock: Clock) -> Iterator[str]:
    """Within the block, opening the port ``scripted://`` gives ``line``, and pymodbus's serial
    client waits on ``clock`` (its sleeps advance it); yields the URL."""
    import serial
    from pymodbus.client import serial as client_serial
    from pymodbus.transaction import transaction
    saved = (serial.serial_for_url, client_serial.time, transaction.monotonic)
    real_for_url = saved[0]

    def for_url(url: str, *args: Any, **kw: Any) -> Any:
        if str(url).startswith("scripted://"):
            line.timeout = kw.get("timeout", line.timeout)
            line.is_open = True
            return line
        return real_for_url(url, *args, **kw)

    vt = _VirtualTime(clock)
    serial.serial_for_url, client_serial.time, transaction.monotonic = for_url, vt, vt.time  # type: ignore[assignment]
    try:
        yield "scripted://modbus"
    finally:
        serial.serial_for_url, client_serial.time, transaction.monotonic = saved
