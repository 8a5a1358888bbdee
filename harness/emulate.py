"""The bench hardware, emulated (``rwdither emulate``), for trying the bench without hardware.

One process presents

* an SLCAN (LAWICEL ASCII) CAN adapter on a pty, bridged to an internal python-can ``virtual``
  bus on which a ``SimCia402Drive`` runs (its SYNC comes from the bench master through the
  adapter), or with ``--wheel-bus serial`` an NSP serial wheel on a pty, its replies timed at
  ``--baudrate`` (8N1) and its faults chosen with ``--fault KIND[:NAME=VALUE...]`` (repeatable;
  the fields of ``sim.nsp_wheel_device.FaultSpec``);
* the reaction-torque sensor on a second pty, reading the emulated wheel's reaction torque, or,
  with sensor kind ``cia404`` (``args.sensor``), a CiA 404 node beside the drive on the CAN bus
  (``harness.cia404``).

It prints both pty paths (and the active serial-wheel faults) and, with ``--write-config FILE``,
writes a bench config that connects to them. Ctrl-C stops cleanly.

``SlcanBridge`` speaks the LAWICEL commands python-can's ``slcan`` interface sends (``C``,
``O``, ``L``, ``S0``-``S9`` (``S9`` = 83.3 kbit/s), ``s``, ``V``, ``v``, ``N``, ``F``, ``Z``,
``M``, ``m``, frames ``t``/``T``/``r``/``R``), answering ``\\r`` for OK and ``\\a`` for an
error; transmitted frames are acknowledged ``z\\r`` / ``Z\\r``. Frames from the bus reach the
serial side only while the channel is open.
"""
from __future__ import annotations

import logging
import math
import os
import select
import signal
import sys
import termios
import threading
import time
import tty
import uuid
from pathlib import Path
from typing import Any

import can
import yaml
from rwdither.fsw.errors import ExitCode

log = logging.getLogger(__name__)

_BITRATES = {0: 10_000, 1: 20_000, 2: 50_000, 3: 100_000, 4: 125_000, 5: 250_000, 6: 500_000,
             7: 750_000, 8: 1_000_000, 9: 83_300}
_HEX = set("0123456789abcdefABCDEF")


class SlcanBridge:
    """A LAWICEL/SLCAN adapter on the master side of a pty, bridged to a python-can bus.

    ``bus`` is the bus side (typically a ``virtual`` bus shared with simulated nodes). Use
    ``open_pty(bus)`` to get ``(bridge, slave_path)``; point ``can.Bus(interface="slcan",
    channel=slave_path)`` at the path. ``counters``: commands, frames_to_bus, frames_to_serial,
    errors (answered with BEL), dropped (bus frames while closed or pty full), bus_errors,
    reopened (the channel closed while in use by a second client on the pty: after the close a
    bit rate, an open or a frame came without the fresh close a new client starts with; a client
    that closes and goes away is a normal stop and not counted). ``listen_only``: a
    tap that only mirrors the bus (``O`` opens it listen-only, frames from the serial side are
    refused), for python-can's own tools (``python -m can.viewer -i slcan -c PATH``).
    """

    HW_VERSION = "10"
    SW_VERSION = "13"
    SERIAL = "RWD1"

    def __init__(self, bus: can.BusABC, master_fd: int, slave_fd: int, listen_only: bool = False) -> None:
        self.bus = bus
        self.tap = bool(listen_only)
        self._master = master_fd
        self._slave = slave_fd
        self.slave_path = os.ttyname(slave_fd)
        self._open = False
        self._listen_only = False
        self._timestamps = False
        self.bitrate = 500_000
        self._buf = bytearray()
        self._closed_in_use: int | None = None    # frames sent before a close of the channel in use
        self._wlock = threading.Lock()
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self.counters: dict[str, int] = {k: 0 for k in (
            "commands", "frames_to_bus", "frames_to_serial", "errors", "dropped", "bus_errors", "reopened")}

    @classmethod
    def open_pty(cls, bus: can.BusABC, listen_only: bool = False) -> tuple[SlcanBridge, str]:
        master, slave = os.openpty()
        try:
            tty.setraw(slave, termios.TCSANOW)
            tty.setraw(master, termios.TCSANOW)
            os.set_blocking(master, False)
        except OSError:
            os.close(master)
            os.close(slave)
            raise
        # The bridge keeps the slave open itself so the pty survives a client closing and
        # reopening the path (and reading the master never sees EIO).
        br = cls(bus, master, slave, listen_only=listen_only)
        return br, br.slave_path

    @property
    def is_open(self) -> bool:
        return self._open

    def start(self) -> None:
        if self._threads:
            return
        self._stop.clear()
        for target, name in ((self._serial_loop, "slcan-serial"), (self._bus_loop, "slcan-bus")):
            t = threading.Thread(target=target, name=name, daemon=True)
            t.start()
            self._threads.append(t)

    def stop(self) -> None:
        """Stop both directions and release the pty (idempotent). The bus stays the caller's."""
        self._stop.set()
        for t in self._threads:
            t.join(timeout=2.0)
        self._threads = []
        for fd in (self._master, self._slave):
            if fd >= 0:
                try:
                    os.close(fd)
                except OSError:
                    pass
        self._master = self._slave = -1

    # -------------------------------------------------------------------- serial -> bus
    def _serial_loop(self) -> None:
        while not self._stop.is_set():
            try:
                r, _, _ = select.select([self._master], [], [], 0.05)
                if not r:
                    continue
                chunk = os.read(self._master, 4096)
            except (OSError, ValueError):
                if self._stop.is_set():
                    return
                time.sleep(0.01)
                continue
            self._buf.extend(chunk)
            while True:
                i = self._buf.find(b"\r")
                if i < 0:
                    if len(self._buf) > 64:             # no terminator in a line's worth: junk
                        self._buf.clear()
                        self.counters["errors"] += 1
                    break
                line = bytes(self._buf[:i]).replace(b"\n", b"")
                del self._buf[:i + 1]
                self._write(self.handle(line.decode("ascii", "replace")))

    def handle(self, line: str) -> bytes:
        """One LAWICEL command (without its CR) -> the reply bytes."""
        self.counters["commands"] += 1
        ok = b"\r"
        if not line:
            return ok
        c, arg = line[0], line[1:]
        if self._closed_in_use is not None and c in "CSsOLtTrR":
            # after a close of a channel in use, a client that starts clean closes first (python-can:
            # C, S, O); a bit rate, an open or a frame instead comes from a client that never closed:
            # two on one pty. A client that closes and goes away (a normal stop) sends nothing more.
            if c != "C":
                self._second_client(self._closed_in_use)
            self._closed_in_use = None
        if c == "O" or c == "L":
            self._open, self._listen_only = True, c == "L" or self.tap
            return ok
        if c == "C":
            if self._open and not self.tap and self.counters["frames_to_bus"]:
                self._closed_in_use = self.counters["frames_to_bus"]
            self._open = False
            try:
                # A new client starts clean: drop what the last one left unread.
                termios.tcflush(self._slave, termios.TCIFLUSH)
            except (OSError, termios.error):
                pass
            return ok
        if c == "S":
            if self._open or len(arg) != 1 or not arg.isdigit() or int(arg) not in _BITRATES:
                return self._error()
            self.bitrate = _BITRATES[int(arg)]
            return ok
        if c == "s":
            if self._open or len(arg) != 4 or not set(arg) <= _HEX:
                return self._error()
            return ok
        if c == "V":
            return f"V{self.HW_VERSION}{self.SW_VERSION}\r".encode()
        if c == "v":
            return f"v{self.SW_VERSION}{self.HW_VERSION}\r".encode()
        if c == "N":
            return f"N{self.SERIAL}\r".encode()
        if c == "F":
            flags = 0x08 if self.counters["dropped"] else 0x00       # bit 3: data overrun
            return f"F{flags:02X}\r".encode()
        if c == "Z":
            if arg not in ("0", "1"):
                return self._error()
            self._timestamps = arg == "1"
            return ok
        if c in "Mm":
            return ok if len(arg) == 8 and set(arg) <= _HEX else self._error()
        if c in "tTrR":
            return self._frame_to_bus(c, arg)
        return self._error()

    def _second_client(self, frames: int) -> None:
        self.counters["reopened"] += 1
        log.warning("SLCAN adapter %s: channel closed while in use (%d frames sent): a second client on the "
                    "pty? Watch the bus on the listen-only tap instead", self.slave_path, frames)

    def _error(self) -> bytes:
        self.counters["errors"] += 1
        return b"\a"

    def _frame_to_bus(self, c: str, arg: str) -> bytes:
        if not self._open or self._listen_only:
            return self._error()
        ext = c in "TR"
        n_id = 8 if ext else 3
        if len(arg) < n_id + 1 or not set(arg) <= _HEX:
            return self._error()
        try:
            can_id = int(arg[:n_id], 16)
            dlc = int(arg[n_id])
        except ValueError:
            return self._error()
        if dlc > 8 or can_id > (0x1FFFFFFF if ext else 0x7FF):
            return self._error()
        remote = c in "rR"
        data = b""
        if not remote:
            hexdata = arg[n_id + 1:]
            if len(hexdata) != 2 * dlc:
                return self._error()
            data = bytes.fromhex(hexdata)
        elif len(arg) != n_id + 1:
            return self._error()
        msg = can.Message(arbitration_id=can_id, is_extended_id=ext, is_remote_frame=remote,
                          dlc=dlc, data=data)
        try:
            self.bus.send(msg)
        except can.CanError as e:
            self.counters["bus_errors"] += 1
            log.warning("SLCAN bridge: bus send failed: %s", e)
            return self._error()
        self.counters["frames_to_bus"] += 1
        return b"Z\r" if ext else b"z\r"

    # -------------------------------------------------------------------- bus -> serial
    def _bus_loop(self) -> None:
        while not self._stop.is_set():
            try:
                msg = self.bus.recv(timeout=0.05)
            except can.CanError as e:
                self.counters["bus_errors"] += 1
                log.warning("SLCAN bridge: bus receive failed: %s", e)
                time.sleep(0.05)
                continue
            if msg is None or msg.is_error_frame:
                continue
            if not self._open:
                self.counters["dropped"] += 1
                continue
            if self._write(self.encode(msg)):
                self.counters["frames_to_serial"] += 1

    def encode(self, msg: can.Message) -> bytes:
        """A bus frame as the LAWICEL line the adapter sends (with a ms timestamp after ``Z1``)."""
        dlc = min(msg.dlc, 8)
        if msg.is_extended_id:
            head = f"{'R' if msg.is_remote_frame else 'T'}{msg.arbitration_id:08X}{dlc:d}"
        else:
            head = f"{'r' if msg.is_remote_frame else 't'}{msg.arbitration_id:03X}{dlc:d}"
        body = "" if msg.is_remote_frame else bytes(msg.data[:dlc]).hex().upper()
        stamp = f"{int(time.monotonic() * 1000) % 60000:04X}" if self._timestamps else ""
        return f"{head}{body}{stamp}\r".encode()

    def _write(self, data: bytes) -> bool:
        with self._wlock:
            try:
                view = memoryview(data)
                while view:
                    n = os.write(self._master, view)
                    view = view[n:]
                return True
            except BlockingIOError:
                # Nobody reads the pty: drop rather than stall the bus side.
                self.counters["dropped"] += 1
                return False
            except OSError:
                return False


# ------------------------------------------------------------------------------------------
# The emulator process
# ------------------------------------------------------------------------------------------
SERIAL_BAUDRATE = 115200          # the serial wheel's default link rate (8N1)
_SLACK_S = 0.005                  # reply-timeout margin over the wire time: pty, two processes
_POLL_HZ = (50.0, 40.0, 30.0, 20.0)   # multiples of every control rate the bench's paper config uses


def _baudrate_bounds() -> tuple[int, int]:
    """The ``serial_wheel.baudrate`` bounds of the backend's validated table."""
    from dataclasses import fields

    from rwdither.drivers.nsp_wheel import SerialWheelParams
    spec = next(f for f in fields(SerialWheelParams) if f.name == "baudrate").metadata["spec"]
    return int(spec["ge"]), int(spec["le"])


def serial_link_settings(baudrate: int) -> dict[str, float]:
    """``serial_wheel`` poll settings a bench needs at ``baudrate`` beyond the backend's defaults.

    The longest exchange of a poll (read_telemetry request + reply, SLIP framed, 8N1) plus a
    margin must fit the reply timeout, and two timeouts one poll period. Empty when the defaults
    (50 Hz, 8 ms) fit; else a longer ``reply_timeout_s`` and the fastest ``poll_hz`` that fits it.
    ``ValueError`` (naming the rate) when not even a 20 Hz poll fits.
    """
    from rwdither.drivers.nsp import NspTable
    from rwdither.drivers.nsp_wheel import SerialWheelParams
    from rwdither.fsw.config import field_default
    t = NspTable.load()
    frames = {"write_mode": (3 + t.mode_payload_bytes + 2 + 2) + (3 + 2 + 2),
              "read_telemetry": (3 + 2 + 2) + (3 + t.telemetry_bytes + 2 + 2)}
    wire_s = max(frames.values()) * 10 / baudrate
    need_s = wire_s + _SLACK_S
    if need_s <= field_default(SerialWheelParams, "reply_timeout_s"):
        return {}
    timeout_s = math.ceil(need_s * 1e4) / 1e4
    for hz in _POLL_HZ:
        if 2.0 * timeout_s < 1.0 / hz:
            return {"poll_hz": hz, "reply_timeout_s": timeout_s}
    slowest = _POLL_HZ[-1]
    raise ValueError(f"{baudrate} baud is too slow for the bench's serial poll: one exchange takes "
                     f"{wire_s * 1e3:.1f} ms on the wire, and two of them must fit a "
                     f"{1e3 / slowest:.0f} ms period ({slowest:g} Hz, the slowest poll)")


def describe_fault(spec) -> str:
    """A ``FaultSpec`` as the ``--fault`` token that makes it (fields at their defaults left out)."""
    parts = [spec.kind.value]
    if spec.start_s:
        parts.append(f"start_s={spec.start_s:g}")
    if math.isfinite(spec.end_s):
        parts.append(f"end_s={spec.end_s:g}")
    if spec.count is not None:
        parts.append(f"count={spec.count}")
    if spec.delay_s:
        parts.append(f"delay_s={spec.delay_s:g}")
    if spec.commands is not None:
        parts.append("commands=" + ",".join(spec.commands))
    return ":".join(parts)


def bench_config(wheel_bus: str, port: str, torque_port: str | None, can_section: dict[str, Any],
                 torque_limit_nm: float | None = None, baudrate: int = SERIAL_BAUDRATE,
                 torque_section: dict[str, Any] | None = None, profile: str | None = None) -> dict[str, Any]:
    """The bench config mapping that connects to this emulator (``baudrate``: the serial wheel's
    link; below ~80 kbaud it also sets the poll rate and reply timeout that fit it;
    ``torque_section``: the emulated sensor's ``torque_sensor`` section, else a native sensor on
    ``torque_port``; ``profile``: the wheel profile, written as the section's ``profile``)."""
    out: dict[str, Any] = {"bench": {"wheel_bus": wheel_bus}}
    if wheel_bus == "can":
        out["can"] = can_section
    else:
        from rwdither.harness import wheels
        link = wheels.serial_module(profile or wheels.DEFAULT_PROFILE["serial"]).link_settings(int(baudrate))
        out["serial_wheel"] = {"port": port, "baudrate": int(baudrate), **link}
        if torque_limit_nm is not None:
            # the wheel's motor limit; a pty and two processes in between: a relaxed silence timeout
            out["serial_wheel"].update({"torque_limit_nm": float(torque_limit_nm), "silent_timeout_s": 0.5,
                                        "max_consecutive_errors": 10})
    if profile is not None:
        out["can" if wheel_bus == "can" else "serial_wheel"]["profile"] = profile
    if torque_section is not None:
        out["torque_sensor"] = dict(torque_section)
    elif torque_port is not None:
        out["torque_sensor"] = {"port": torque_port, "baudrate": 115200}
    return out


def _start_torque_sensor(source, kind: str = "native", can_channel: str | None = None):
    """The emulated sensor of ``kind`` (``harness.sensors``), sampling in real time at 100 Hz:
    (device, its config section), or (None, None) if it cannot be emulated here."""
    from rwdither.harness import sensors
    try:
        emu = sensors.emulate(kind, sensors.EmulatorContext(source=source, rate_hz=100.0, noise_nm=0.0, seed=1,
                                                            lockstep=False, can_channel=can_channel))
    except ImportError as e:
        print(f"note: no torque sensor emulated ({e})", flush=True)
        return None, None
    emu.device.start()
    return emu.device, emu.section


def baudrate_value(text: str) -> int:
    """``--baudrate``: a whole number of baud that the backend accepts and a bench poll fits (else
    ValueError naming the text)."""
    try:
        n = int(text.strip(), 10)
    except ValueError:
        raise ValueError(f"{text!r}: not a whole number of baud") from None
    lo, hi = _baudrate_bounds()
    if not lo <= n <= hi:
        raise ValueError(f"{text!r}: must be {lo}..{hi} baud")
    try:
        serial_link_settings(n)
    except ValueError as e:
        raise ValueError(f"{text!r}: {e}") from None
    return n


def fault_spec(token: str):
    """``--fault KIND[:NAME=VALUE...]`` -> ``sim.nsp_wheel_device.FaultSpec`` (ValueError naming the token).

    KIND is a ``FaultKind`` value; the NAMEs are the ``FaultSpec`` fields: ``start_s`` and
    ``end_s`` (device seconds since the emulator started), ``count`` (requests affected),
    ``delay_s`` (delay only, required) and ``commands`` (NSP command names, comma separated).
    ``delay:SECONDS`` is short for ``delay:delay_s=SECONDS``.
    """
    from dataclasses import fields

    from rwdither.drivers.nsp import NspTable
    from rwdither.sim.nsp_wheel_device import FaultKind, FaultSpec

    def bad(msg: str) -> ValueError:
        return ValueError(f"{token!r}: {msg}")

    kinds = [k.value for k in FaultKind]
    names = [f.name for f in fields(FaultSpec) if f.name != "kind"]
    kind_s, *items = token.split(":")
    if kind_s not in kinds:
        raise bad(f"unknown fault kind {kind_s!r} (kinds: {', '.join(kinds)})")
    kind = FaultKind(kind_s)
    kw: dict = {}
    for i, item in enumerate(items):
        name, eq, value = item.partition("=")
        if not eq:
            if kind is FaultKind.DELAY and i == 0:
                name, value = "delay_s", item
            else:
                raise bad(f"{item!r} is not NAME=VALUE (names: {', '.join(names)}); a fault applies to "
                          f"every request in its window, limit it with count= or start_s=/end_s=")
        name, value = name.strip(), value.strip()
        if name not in names:
            raise bad(f"unknown field {name!r} in {item!r} (names: {', '.join(names)})")
        if name in kw:
            raise bad(f"{name} given twice")
        if name == "commands":
            known = list(NspTable.load().commands)
            cmds = tuple(c.strip() for c in value.split(","))
            for c in cmds:
                if c not in known:
                    raise bad(f"unknown command {c!r} in {item!r} (commands: {', '.join(known)})")
            if kind is FaultKind.STUCK and cmds != ("read_telemetry",):
                raise bad("stuck freezes read_telemetry only: commands=read_telemetry or no commands")
            kw[name] = cmds
        elif name == "count":
            try:
                kw[name] = int(value, 10)
            except ValueError:
                raise bad(f"{item!r}: count must be a whole number of requests") from None
            if kw[name] < 1:
                raise bad(f"{item!r}: count must be >= 1")
        else:
            try:
                x = float(value)
            except ValueError:
                raise bad(f"{item!r}: {name} must be a number of seconds") from None
            if not math.isfinite(x) or x < 0 or (name == "delay_s" and x <= 0):
                raise bad(f"{item!r}: {name} must be a finite number of seconds "
                          f"{'> 0' if name == 'delay_s' else '>= 0'}")
            kw[name] = x
    if "delay_s" in kw and kind is not FaultKind.DELAY:
        raise bad("delay_s applies to delay faults only")
    if kind is FaultKind.DELAY and "delay_s" not in kw:
        raise bad("delay needs a delay in seconds: delay:0.02 or delay:delay_s=0.02")
    if "end_s" in kw and kw["end_s"] <= kw.get("start_s", 0.0):
        raise bad("end_s must be after start_s")
    return FaultSpec(kind, **kw)


def _oresat_section(args: Any, port: str, eds: str, wheel_params: Any, node: Any) -> dict[str, Any]:
    """The ``can`` section of a bench config that drives the emulated OreSat wheel."""
    from rwdither.drivers.oresat_wheel import oresat_params
    # a pty and two processes in between, often on a loaded host: 10 TPDO periods, not a flight margin
    return oresat_params({"interface": "slcan", "channel": port, "node_id": args.node_id, "cycle_hz": args.cycle_hz,
                          "torque_limit_nm": wheel_params.motor_torque_limit_nm,
                          "eds": str(Path(eds).resolve()) if eds else "", "tpdo_timeout_s": 1.0,
                          "torque_constant_nm_per_a": node.torque_constant_nm_per_a}).__dict__


def run(args: Any) -> int:

    from rwdither.drivers.canopen_wheel import can_params
    from rwdither.fsw import config
    from rwdither.sim.cia402_drive import SimCia402Drive

    logging.basicConfig(level=logging.WARNING if not args.verbose else logging.INFO,
                        format="%(asctime)s %(name)s %(levelname)s %(message)s")
    if args.wheel_bus != "serial":
        extra = [o for o, v in (("--baudrate", getattr(args, "baudrate", None) is not None),
                                ("--fault", bool(getattr(args, "fault", None)))) if v]
        if extra:
            verb = "apply" if len(extra) > 1 else "applies"
            print(f"rwdither emulate: {' and '.join(extra)} {verb} to --wheel-bus serial only", file=sys.stderr)
            return ExitCode.BAD_INPUT
    from rwdither.harness import wheels
    from rwdither.harness.bench import _implemented
    profile = wheels.profile(getattr(args, "wheel", None), args.wheel_bus, "--wheel")
    _implemented(profile)
    baudrate = getattr(args, "baudrate", None) or (        # else the profile's own (nrwa-t6: 460800)
        getattr(wheels.serial_module(profile), "DEFAULT_BAUDRATE", SERIAL_BAUDRATE) if args.wheel_bus == "serial"
        else SERIAL_BAUDRATE)
    faults = list(getattr(args, "fault", None) or [])
    cfg = config.load(args.config)
    if args.set:
        cfg = cfg.with_overrides(config.parse_set(args.set))
    wheel_params = wheels.plant_config(cfg, list(getattr(args, "plant_set", None) or [])).wheel
    rate0 = args.rate_rpm * 2.0 * 3.141592653589793 / 60.0
    sensor_kind = getattr(args, "sensor", None) or "native"
    if sensor_kind == "cia404" and args.wheel_bus != "can":
        print("rwdither emulate: the cia404 sensor is a node on the CAN bus: needs --wheel-bus can", file=sys.stderr)
        return ExitCode.BAD_INPUT
    node = None
    stop = threading.Event()
    cleanups: list = []
    try:
        if args.wheel_bus == "can":
            from rwdither.drivers.cia402 import default_eds_path, load_eds
            eds = getattr(args, "eds", None) or ""
            if profile == "oresat":
                from rwdither.drivers.oresat_wheel import dictionary
                od = dictionary(eds, args.node_id)                      # EdsError (exit 2) before any bus
            else:
                od = load_eds(eds or default_eds_path(), args.node_id)  # EdsError (exit 2) before any bus
            channel = f"rwdither-emulate-{os.getpid()}-{uuid.uuid4().hex[:6]}"
            drive_bus = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
            bridge_bus = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
            cleanups += [drive_bus.shutdown, bridge_bus.shutdown]
            if profile == "oresat":
                from rwdither.sim.oresat_node import SimOresatWheel
                drive = SimOresatWheel(drive_bus, args.node_id, wheel_params, od, rate_rad_s=rate0,
                                       heartbeat_clock="wall")
            else:
                drive = SimCia402Drive(drive_bus, args.node_id, wheel_params, cycle_hz=args.cycle_hz,
                                       rate_rad_s=rate0, velocity_unit="rpm", velocity_scale=100.0,
                                       heartbeat_clock="wall", eds_path=od)
            drive.start()
            cleanups.append(drive.stop)
            if sensor_kind == "cia404":
                # the CiA 404 torque sensor: a second node beside the drive, on the drive's network
                from rwdither.harness.cia404 import EMULATED_NODE_ID, start_emulated_node
                wheel_ = drive.wheel
                node = start_emulated_node(drive.network, lambda: wheel_.reaction_torque_nm,
                                           cycle_hz=args.cycle_hz, heartbeat_clock="wall")
                cleanups.append(node.stop)
                print(f"torque sensor: CiA 404 node {EMULATED_NODE_ID} on the CAN bus", flush=True)
            bridge, port = SlcanBridge.open_pty(bridge_bus)
            bridge.start()
            cleanups.append(bridge.stop)
            # A second adapter on its own pty that only mirrors the bus: a bus monitor joins here,
            # never on the bench's pty (two readers on one pty steal each other's bytes).
            tap_bus = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
            cleanups.append(tap_bus.shutdown)
            tap, tap_port = SlcanBridge.open_pty(tap_bus, listen_only=True)
            tap.start()
            cleanups.append(tap.stop)
            wheel = drive.wheel
            can_section = _oresat_section(args, port, eds, wheel_params, drive) if profile == "oresat" else can_params({
                "interface": "slcan", "channel": port, "node_id": args.node_id,
                "cycle_hz": args.cycle_hz, "mode": drive.torque_mode, "rated_torque_nm": drive.rated_torque_nm,
                "torque_limit_nm": min(wheel_params.motor_torque_limit_nm, drive.rated_torque_nm),
                "velocity_unit": "rpm", "velocity_scale": 100.0,
                "eds": str(Path(eds).resolve()) if eds else "",
                "torque_constant_nm_per_a": drive.torque_constant_nm_per_a,
                # A pty and two processes sit between master and drive, often on a shared host
                # that stalls threads for tens of ms: 25 cycles and 1 s, not a flight margin.
                "tpdo_timeout_s": 25.0 / args.cycle_hz, "heartbeat_timeout_s": 1.0}).__dict__
            print(f"CAN wheel ({profile + ', ' if profile != 'cia402' else ''}SLCAN adapter, node {args.node_id}): "
                  f"{port}", flush=True)
            print(f"bus tap (listen only): {tap_port}  e.g. python -m can.viewer -i slcan -c {tap_port} -b 500000",
                  flush=True)
        else:
            dev, port = wheels.serial_module(profile).open_pty(wheel_params, rate_rad_s=rate0, baudrate=baudrate,
                                                               faults=faults)
            dev.start()
            cleanups.append(dev.stop)
            wheel = dev.wheel
            can_section = {}
            print(f"serial wheel ({profile}, {baudrate} baud): {port}", flush=True)
            print("faults: " + (", ".join(describe_fault(f) for f in faults) or "none"), flush=True)
        kind = getattr(args, "sensor", None) or "native"
        if node is not None:
            tdev, tsec = None, None
        else:
            tdev, tsec = _start_torque_sensor(lambda: wheel.reaction_torque_nm, kind,
                                              channel if args.wheel_bus == "can" else None)
        tport = tsec.get("port") if tsec else None
        if tdev is not None:
            cleanups.append(getattr(tdev, "close", tdev.stop))
            print(f"torque sensor ({kind}): {tport or tsec}", flush=True)
        if args.write_config:
            doc = bench_config(args.wheel_bus, port, tport, dict(can_section),
                               torque_limit_nm=wheel_params.motor_torque_limit_nm, baudrate=baudrate,
                               torque_section=tsec, profile=profile)
            if node is not None:
                from rwdither.harness.cia404 import emulated_section
                # a pty and two processes in between (as for the drive): a relaxed silence bound
                doc["torque_sensor"] = emulated_section(stale_cycles=25, heartbeat_timeout_s=1.0)
            Path(args.write_config).write_text(
                "# Bench config for the running `rwdither emulate` (pty paths change every run).\n"
                + yaml.safe_dump(doc, sort_keys=False))
            print(f"bench config: {args.write_config}", flush=True)
        print("emulating; Ctrl-C to stop", flush=True)

        def _term(*_a):
            stop.set()
        old_term = signal.signal(signal.SIGTERM, _term)
        cleanups.append(lambda: signal.signal(signal.SIGTERM, old_term))   # not left behind in a caller
        end = time.monotonic() + args.duration if args.duration > 0 else None
        try:
            while not stop.is_set():
                if end is not None and time.monotonic() >= end:
                    break
                stop.wait(0.2)
        except KeyboardInterrupt:
            pass
        if args.wheel_bus == "can":
            print(f"drive: {drive.counters}; bridge: {bridge.counters}", flush=True)
            if node is not None:
                print(f"torque sensor node: {node.counters}", flush=True)
        else:
            print(f"wheel: {dev.counters}", flush=True)
        return 0
    finally:
        for fn in reversed(cleanups):
            try:
                fn()
            except Exception as e:      # keep cleaning up the rest
                log.warning("cleanup: %s", e)
