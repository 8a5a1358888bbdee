"""Run a public RW4-12 driver, unmodified, against ``rwdither emulate --wheel rw4-12`` and record the wire.

    python benchmarks/rw4_12_public_driver_capture.py DRIVER_DIR [OUT.txt]

``DRIVER_DIR`` is a checkout of a repository with ``rw_wheel/driver.py`` defining ``ReactionWheel``
(``ReactionWheel(port, baud, wheel_addr, host_addr)`` with ``ping``, ``initialize_application``,
``read_speed``, ``read_current``, ``set_torque``, ``set_idle``, ... as the public rxnReflect driver
has them), e.g. ``git -C MIRROR archive HEAD | tar -x -C /tmp/rxn``. Nothing of it is copied: this
script imports it from there, points it at a pty of its own and relays that pty to the emulator's,
recording every byte each way with its time. The emulator runs as its own process with the wheel at
rest (``--rate-rpm 0``).

The session: PING (bootloader), INIT, PING (application), read speed, current, inertia, bus
voltage, momentum, the four temperatures, set torque +0.05 N-m, 1 s wait, read speed and current,
set idle (and the idle its context manager sends on exit). Each call's outcome is printed; OUT gets
the transcription (tests/data/rw4_12_public_driver_session.txt is one): ``# call`` lines, then ``>``
(host to wheel) and ``<`` (wheel to host) frames with their time in seconds since the first byte.
Exit status 0 when every call got its ACK and the speed read after the torque has risen.
"""
from __future__ import annotations

import os
import select
import subprocess
import sys
import threading
import time
import tty
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
SOURCE = "github.com/Rivercraft911/rxnReflect rw_wheel/driver.py (ReactionWheel), unmodified"


class Relay:
    """Bytes between the driver's pty (we hold its master) and the emulator's pty (we open its slave)."""

    def __init__(self, emulator_path: str) -> None:
        from rwdither.sim.serial_pty import open_raw_pty
        self.master, self._slave, self.path = open_raw_pty()
        self.wheel = os.open(emulator_path, os.O_RDWR | os.O_NOCTTY)
        tty.setraw(self.wheel)
        self.chunks: list[tuple[float, str, bytes]] = []
        self._stop = threading.Event()
        self._t0: float | None = None
        self._th = threading.Thread(target=self._run, daemon=True)
        self._th.start()

    def _run(self) -> None:
        route = {self.master: (self.wheel, ">"), self.wheel: (self.master, "<")}
        while not self._stop.is_set():
            ready, _, _ = select.select(list(route), [], [], 0.05)
            for fd in ready:
                data = os.read(fd, 4096)
                if not data:
                    continue
                now = time.monotonic()
                if self._t0 is None:
                    self._t0 = now
                self.chunks.append((now - self._t0, route[fd][1], data))
                os.write(route[fd][0], data)

    def close(self) -> None:
        self._stop.set()
        self._th.join(2.0)
        for fd in (self.master, self._slave, self.wheel):
            os.close(fd)


def frames(chunks: list[tuple[float, str, bytes]]) -> list[tuple[float, str, bytes]]:
    """The recorded chunks cut into SLIP frames ``END ... END`` per direction (time of each frame's last byte)."""
    out: list[tuple[float, str, bytes]] = []
    buf = {">": b"", "<": b""}
    for t, d, data in chunks:
        for b in data:
            buf[d] += bytes((b,))
            if b == 0xC0 and len(buf[d]) > 1:
                out.append((t, d, buf[d]))
                buf[d] = b""
            elif buf[d] == b"\xc0\xc0":
                buf[d] = b"\xc0"
    return out


def main(argv: list[str]) -> int:
    if not argv or argv[0] in ("-h", "--help"):
        print(__doc__)
        return 2
    driver_dir = Path(argv[0]).resolve()
    out_path = Path(argv[1]) if len(argv) > 1 else None
    if not (driver_dir / "rw_wheel" / "driver.py").exists():
        print(f"{driver_dir}: no rw_wheel/driver.py", file=sys.stderr)
        return 2
    sys.path.insert(0, str(driver_dir))
    from rw_wheel.driver import ReactionWheel  # the public driver, as it is

    emu = subprocess.Popen([sys.executable, "-m", "rwdither.tools.cli", "emulate", "--wheel", "rw4-12",
                            "--rate-rpm", "0", "--duration", "120"],
                           stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=REPO)
    wheel_path = None
    for line in emu.stdout:
        if line.startswith("serial wheel (rw4-12"):
            wheel_path = line.rsplit(": ", 1)[1].strip()
        if line.startswith("emulating"):
            break
    if wheel_path is None:
        emu.kill()
        print("the emulator did not start", file=sys.stderr)
        return 1
    relay = Relay(wheel_path)
    calls: list[tuple[str, str]] = []
    ok = True
    speeds: list[float] = []
    try:
        with ReactionWheel(port=relay.path, baud=115200, wheel_addr=0x20, host_addr=0x11) as wheel:
            def call(label: str, fn, *a):
                nonlocal ok
                try:
                    r = fn(*a)
                    calls.append((label, f"ACK -> {r!r}"))
                    return r
                except Exception as e:  # noqa: BLE001 - the outcome is the record
                    ok = False
                    calls.append((label, f"FAILED: {type(e).__name__}: {e}"))
                    return None
            call("ping", wheel.ping)
            call("initialize_application", wheel.initialize_application)
            call("ping", wheel.ping)
            speeds.append(call("read_speed", wheel.read_speed))
            call("read_current", wheel.read_current)
            call("read_inertia", wheel.read_inertia)
            call("read_vbus", wheel.read_vbus)
            call("read_momentum", wheel.read_momentum)
            for i in range(4):
                call(f"read_temperature({i})", wheel.read_temperature, i)
            call("set_torque(0.05)", wheel.set_torque, 0.05)
            time.sleep(1.0)
            speeds.append(call("read_speed", wheel.read_speed))
            call("read_current", wheel.read_current)
            call("set_idle", wheel.set_idle)
        calls.append(("__exit__ (set_idle)", "done"))
        time.sleep(0.1)
    finally:
        relay.close()
        emu.terminate()
        emu.communicate(timeout=15)
    risen = len(speeds) == 2 and None not in speeds and speeds[1] > speeds[0]
    for label, outcome in calls:
        print(f"{label}: {outcome}")
    print(f"speed before / after 1 s of +0.05 N-m: {speeds} rad/s ({'risen' if risen else 'NOT risen'})")
    if out_path is not None:
        lines = [f"# source: {SOURCE}, run by benchmarks/rw4_12_public_driver_capture.py against",
                 "# `rwdither emulate --wheel rw4-12 --rate-rpm 0` (115200 8N1, wheel 0x20, host 0x11).",
                 "# '>' host to wheel, '<' wheel to host: time in s since the first byte, then the SLIP frame.",
                 *(f"# call: {label}: {outcome}" for label, outcome in calls)]
        lines += [f"{d} {t:.6f} {f.hex(' ')}" for t, d, f in frames(relay.chunks)]
        out_path.write_text("\n".join(lines) + "\n")
        print(f"transcription: {out_path}")
    return 0 if ok and risen else 1


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
