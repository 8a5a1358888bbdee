"""What the browser view costs a real-time bench run (a benchmark, not a test).

Each run is a real-time bench against the emulated CAN wheel, as without hardware: ``rwdither emulate
--write-config`` in its own process, then ``rwdither bench bench.yaml --experiment zero-crossing
--duration D --json`` in another (the paper's spacecraft simulated around the emulated wheel, the
drive's 100 Hz high-rate stream), alternately without and with ``--view 0``. With the view, two
viewers connect as soon as the bench says where it serves: one reads everything (an aiohttp
WebSocket client in this process), one does the WebSocket handshake and then never reads (a stalled
page). Reported per configuration, medians over ``--repeats`` runs: the control deadline slips and
drive-tick slips the bench counted, its worst lag, the bench process's CPU (its own rusage, as a
percentage of one core over its wall time), and with the view the server thread's own CPU (its
``time.thread_time``, from the stats the reading viewer receives), the frames the reading viewer got
and the frames dropped for the stalled one. The sink's own cost in the loop's thread is timed apart
(``on_high_rate`` and ``on_cycle`` per call, as a share of one core at 100 Hz and 5 Hz).

With ``--memory-hours H`` it measures instead whether the view's memory stays flat: H hours of the
bench's streams (100 Hz high-rate samples, a record every 20th) published through a ``LiveSink`` to a
``ViewServer`` in this process, as fast as a reading viewer takes them, with a stalled viewer beside
it; the resident set size is sampled every simulated 10 minutes.

    python benchmarks/bench_view.py                       # 60 s HIL runs, 3 of each
    python benchmarks/bench_view.py --duration 20 --repeats 1 --json
    python benchmarks/bench_view.py --memory-hours 2
"""
from __future__ import annotations

import argparse
import asyncio
import base64
import json
import os
import shutil
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, REPO)
sys.path.insert(0, os.path.join(REPO, "benchmarks"))


def start_emulator(cfg_path: Path, duration_s: float) -> subprocess.Popen:
    proc = subprocess.Popen([sys.executable, "-m", "rwdither.tools.cli", "emulate", "--duration", str(duration_s),
                             "--write-config", str(cfg_path)], stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True, cwd=REPO)
    end = time.monotonic() + 60
    while time.monotonic() < end:
        line = proc.stdout.readline()
        if not line:
            break
        if line.startswith("emulating"):
            threading.Thread(target=proc.stdout.read, daemon=True).start()      # drain the rest
            return proc
    proc.kill()
    raise SystemExit("emulator did not start")


class Reader(threading.Thread):
    """Reads every message; keeps the rows received and the last stats."""

    def __init__(self, url: str) -> None:
        super().__init__(daemon=True)
        self.url, self.rows, self.stats, self.stop = url, 0, None, threading.Event()

    def run(self) -> None:
        asyncio.run(self._main())

    async def _main(self) -> None:
        import aiohttp
        async with aiohttp.ClientSession() as s, s.ws_connect(self.url) as ws:
            while not self.stop.is_set():
                try:
                    m = await ws.receive(timeout=0.5)
                except TimeoutError:
                    continue
                if m.type != aiohttp.WSMsgType.TEXT:
                    return
                d = json.loads(m.data)
                if d["type"] == "data":
                    self.rows += sum(len(r) for r in d["rows"].values()) + len(d.get("events") or [])
                elif d["type"] == "stats":
                    self.stats = d


def stalled(port: int) -> socket.socket:
    s = socket.socket()
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    s.connect(("127.0.0.1", port))
    key = base64.b64encode(os.urandom(16)).decode()
    s.sendall((f"GET /ws HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
               f"Sec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n\r\n").encode())
    return s


def run_once(duration_s: float, view: bool) -> dict:
    scratch = Path(tempfile.mkdtemp(prefix="rwdither-bench-view-"))
    emu = start_emulator(scratch / "bench.yaml", duration_s + 300.0)
    clients: dict = {}
    try:
        cmd = [sys.executable, "-m", "rwdither.tools.cli", "bench", str(scratch / "bench.yaml"), "--experiment",
               "zero-crossing", "--duration", str(duration_s), "--json", "--out", str(scratch / "out")]
        if view:
            cmd += ["--view", "0"]
        t0 = time.monotonic()
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO)
        out: list[str] = []
        threading.Thread(target=lambda: out.append(proc.stdout.read()), daemon=True).start()

        err: list[str] = []

        def watch_stderr() -> None:
            for line in proc.stderr:
                err.append(line)
                if " view at http://" in line and view:
                    url = line.split(" at ", 1)[1].strip()
                    port = int(url.rstrip("/").rsplit(":", 1)[1])
                    clients["stalled"] = stalled(port)
                    r = Reader(url.replace("http://", "ws://") + "ws")
                    r.start()
                    clients["reader"] = r
        threading.Thread(target=watch_stderr, daemon=True).start()
        _, status, ru = os.wait4(proc.pid, 0)
        wall_s = time.monotonic() - t0
        proc.returncode = os.waitstatus_to_exitcode(status)
        time.sleep(0.5)
        metrics = json.loads(out[0]) if out and out[0].strip() else {}
        if proc.returncode != 0:
            print("".join(err[-5:]), file=sys.stderr)
        cpu_s = ru.ru_utime + ru.ru_stime
        res = {"view": view, "exit": proc.returncode, "wall_s": wall_s, "cpu_s": cpu_s,
               "cpu_pct_of_core": 100.0 * cpu_s / wall_s, "deadline_slips": metrics.get("deadline_slips"),
               "tick_slips": metrics.get("tick_slips"), "max_lag_s": metrics.get("max_lag_s")}
        r = clients.get("reader")
        if r is not None and r.stats:
            st = r.stats
            others = [v for v in st["viewers"] if v["id"] != st["you"]]
            res.update(view_server_cpu_s=st["server_cpu_s"], view_server_cpu_pct=100.0 * st["server_cpu_s"] / wall_s,
                       reader_frames=r.rows, stalled_dropped=sum(v["dropped"] for v in others),
                       feed_overflow=st["feed_overflow"])
        return res
    finally:
        if clients.get("reader"):
            clients["reader"].stop.set()
        if clients.get("stalled"):
            clients["stalled"].close()
        emu.terminate()
        try:
            emu.wait(10)
        except subprocess.TimeoutExpired:
            emu.kill()
        shutil.rmtree(scratch, ignore_errors=True)


def rss_kib() -> int:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    return -1


def memory(hours: float) -> dict:
    """``hours`` of the bench's streams through the view (see the module's docstring)."""
    from rwdither.backends.bench import HR_COLUMNS
    from rwdither.ground.live import LiveFeed, LiveSink
    from rwdither.ground.web.server import LiveSource, ViewServer
    rec, rate_hz = real_cycle()
    feed = LiveFeed()
    sink = LiveSink(feed)
    srv = ViewServer(LiveSource(feed, "memory"), "127.0.0.1", 0).start()
    stuck = stalled(srv.port)
    reader = Reader(f"ws://127.0.0.1:{srv.port}/ws")
    reader.start()
    while len(srv.clients) < 2:
        time.sleep(0.05)
    reading = srv.clients[max(srv.clients)]
    sink.phase_started("memory")
    ticks = int(hours * 3600 * 100)
    every = int(round(100 / rate_hz))
    samples, t0 = [], time.monotonic()
    sample = dict.fromkeys(HR_COLUMNS, 0.0)
    try:
        for k in range(ticks):
            sample["t_s"] = k * 0.01
            sink.on_high_rate(sample)
            if k % every == 0:
                sink.on_cycle(rec)
            if k % 2000 == 1999:
                while len(feed) > 2000 or len(reading.pending) > 16:      # as fast as the reader takes them
                    time.sleep(0.01)
            if k % 60_000 == 0:
                samples.append((k / 100.0, rss_kib()))
        samples.append((ticks / 100.0, rss_kib()))
        st = srv.stats()
    finally:
        reader.stop.set()
        stuck.close()
        srv.close()
    after_10_min = samples[1][1] if len(samples) > 1 else samples[0][1]
    return {"hours": hours, "wall_s": time.monotonic() - t0, "rss_kib": samples, "rss_after_10_min_kib": after_10_min,
            "rss_end_kib": samples[-1][1], "growth_kib": samples[-1][1] - after_10_min,
            "reader_frames": reader.rows, "viewers": st["viewers"], "feed_overflow": st["feed_overflow"]}


def real_cycle():
    """One real cycle's record (``CycleRecord``) of a short lockstep bench phase, and the control rate."""
    from rwdither.fsw import config as cfgmod
    from rwdither.harness import bench as hb
    from rwdither.harness.bench import EmulatedRig
    kept = {}

    class Keep:
        def on_cycle(self, rec):
            kept.setdefault("c", rec)
    flight = cfgmod.load()
    rig = EmulatedRig(flight, "can")
    rig.sinks = (Keep(),)
    rig.start()
    try:
        ph = hb.BenchPhase(rig, hb._phase_config(flight), phase="probe")
        ph.run(0.5, lambda t, w: 0.01)
    finally:
        rig.close()
    return kept["c"], flight.controller.rate_hz


def sink_cost() -> dict:
    """The sink's cost in the loop's thread, per call (a real cycle of a lockstep bench run)."""
    from rwdither.backends.bench import HR_COLUMNS
    from rwdither.ground.live import LiveFeed, LiveSink
    rec, rate_hz = real_cycle()
    sink = LiveSink(LiveFeed(capacity=4096))
    sample = dict(zip(HR_COLUMNS, [1.0, 0.5, 12, 0, 0.01, 0.01, 0.01, 0], strict=True))
    n = 100_000
    t = time.perf_counter()
    for _ in range(n):
        sink.on_high_rate(sample)
    hr_us = (time.perf_counter() - t) / n * 1e6
    n = 20_000
    t = time.perf_counter()
    for _ in range(n):
        sink.on_cycle(rec)
    cyc_us = (time.perf_counter() - t) / n * 1e6
    return {"on_high_rate_us": hr_us, "on_cycle_us": cyc_us,
            "loop_thread_pct_of_core": (hr_us * 100 + cyc_us * rate_hz) * 1e-6 * 100}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=60.0, help="the HIL run's length (s), default 60")
    ap.add_argument("--repeats", type=int, default=3, help="runs of each configuration (default 3)")
    ap.add_argument("--memory-hours", type=float, default=None, metavar="H",
                    help="measure the view's memory over H hours of streams instead (see above)")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    if a.memory_hours is not None:
        m = memory(a.memory_hours)
        if a.json:
            print(json.dumps(m, indent=2))
        else:
            print(f"{m['hours']:g} h of the bench's streams through the view in {m['wall_s']:.0f} s: resident set "
                  f"{m['rss_after_10_min_kib'] / 1024:.1f} MiB after 10 min, {m['rss_end_kib'] / 1024:.1f} MiB at the "
                  f"end ({m['growth_kib'] / 1024:+.1f} MiB); the reader got {m['reader_frames']} frames; "
                  + ", ".join(f"viewer {v['id']}: {v['dropped']} dropped" for v in m["viewers"]))
        return
    runs = []
    for k in range(a.repeats):
        for view in (False, True):
            r = run_once(a.duration, view)
            runs.append(r)
            print(f"run {k + 1}/{a.repeats} view={view}: " + ", ".join(
                f"{key}={val:.4g}" if isinstance(val, float) else f"{key}={val}" for key, val in r.items()
                if key != "view"), file=sys.stderr)
    keys = ["deadline_slips", "tick_slips", "max_lag_s", "cpu_pct_of_core", "view_server_cpu_pct", "reader_frames",
            "stalled_dropped", "feed_overflow"]
    table = {}
    for view in (False, True):
        rs = [r for r in runs if r["view"] is view]
        table["with view" if view else "without view"] = {
            k: statistics.median([r[k] for r in rs]) if all(r.get(k) is not None for r in rs) else None for k in keys}
    res = {"duration_s": a.duration, "repeats": a.repeats, "load_avg_1min": os.getloadavg()[0],
           "medians": table, "sink": sink_cost(), "runs": runs}
    if a.json:
        print(json.dumps(res, indent=2))
        return
    print(f"real-time bench, zero-crossing HIL {a.duration:g} s, {a.repeats} run(s) each, medians "
          f"(1-min load average at the end {res['load_avg_1min']:.1f})")
    print(f"{'':22}{'without view':>16}{'with view':>16}")
    for k in keys:
        vals = [table[c][k] for c in ("without view", "with view")]
        print(f"{k:22}" + "".join(f"{'-' if v is None else format(v, '.4g'):>16}" for v in vals))
    s = res["sink"]
    print(f"sink in the loop's thread: on_high_rate {s['on_high_rate_us']:.2f} us, on_cycle {s['on_cycle_us']:.1f} us "
          f"per call = {s['loop_thread_pct_of_core']:.3f} % of one core at 100 Hz + the control rate")


if __name__ == "__main__":
    main()
