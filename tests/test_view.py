"""The browser view: a bench run published live, a recorded log played, read by WebSocket clients and by
headless Chromium (REQ VIEW-001..007; docs/viewing.md, "Live view in the browser").

One lockstep bench run (``rwdither bench --emulated can --experiment coastdown --view 0``) is made once
for the module: its live sink's every frame is kept, and its logs are what ``rwdither view`` plays.
The WebSocket clients are aiohttp's; the stalled one is a raw socket that does the handshake and then
never reads. Nothing here asserts a time: every wait is a bounded poll for a condition.
"""
from __future__ import annotations

import asyncio
import base64
import contextlib
import io
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import aiohttp
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from rwdither.backends.bench import HR_COLUMNS
from rwdither.fsw.telemetry.log import LogError
from rwdither.ground import live
from rwdither.ground.web import player, server
from rwdither.tools.cli import main

CHROMIUM, CHROMEDRIVER = "/usr/bin/chromium", "/usr/bin/chromedriver"


class RecordingFeed(live.LiveFeed):
    """A feed that also keeps every frame put (the server takes them as the run goes)."""

    def __init__(self) -> None:
        super().__init__()
        self.all: list[tuple] = []

    def put(self, frame: tuple) -> None:
        self.all.append(frame)
        super().put(frame)


@pytest.fixture(scope="module")
def bench_run(tmp_path_factory):
    """A short coastdown with ``--view 0``: (logs directory, every frame published, one real cycle's
    (its CycleRecord), the command's stderr)."""
    out = tmp_path_factory.mktemp("bench")
    kept: dict = {}

    class Capturing(live.LiveSink):
        def __init__(self, feed=None) -> None:
            super().__init__(RecordingFeed())
            kept["sink"] = self

        def on_cycle(self, rec) -> None:
            kept.setdefault("cycle", rec)
            super().on_cycle(rec)

    err, sout = io.StringIO(), io.StringIO()
    with pytest.MonkeyPatch.context() as mp, contextlib.redirect_stderr(err), contextlib.redirect_stdout(sout):
        mp.setattr(live, "LiveSink", Capturing)
        rc = main(["bench", "--emulated", "can", "--experiment", "coastdown", "--duration", "3", "--rate", "2",
                   "--no-calibration", "--out", str(out), "--view", "0", "--json"])
    assert rc == 0, err.getvalue()
    return {"out": out, "frames": kept["sink"].feed.all, "cycle": kept["cycle"], "stderr": err.getvalue(),
            "metrics": json.loads(sout.getvalue())}


def test_VIEW_001_bench_view_publishes_every_phase_cycle_and_tick(bench_run):
    """``bench --view`` says where it serves, and its sink publishes every phase (named), every cycle's
    record, every drive tick's high-rate sample (``HR_COLUMNS``) and the events, attitude columns left
    out of a phase without attitude control."""
    assert "rwdither bench: view at http://127.0.0.1:" in bench_run["stderr"]
    frames = bench_run["frames"]
    phases = [f[1] for f in frames if f[0] == "phase"]
    assert phases == [ph["phase"] for ph in bench_run["metrics"]["phases"]] == ["spin-up", "coast"]
    schemas = [f for f in frames if f[0] == "schema"]
    hr = [f for f in schemas if f[1] == "hr"]
    assert hr and all(f[2][0] == HR_COLUMNS for f in hr)
    cyc = [f for f in schemas if f[1] == "cycle"]
    assert len(cyc) == 2
    cols, kept = cyc[0][2]
    shown = [cols[i] for i in kept]
    assert "cmd_torque_nm_0" in shown and "request_nm_0" in shown and "att_err_y_rad" not in shown
    rows = {s: sum(1 for f in frames if f[0] == "row" and f[1] == s) for s in ("cycle", "hr")}
    logs = bench_run["out"]
    from rwdither.ground.logs import read_log
    n_cycle = sum(read_log(logs / f"bench_coastdown_{n}.log.csv").n_records for n in (0, 1))
    n_hr = sum(read_log(logs / f"bench_coastdown_{n}.hr.csv").n_records for n in (0, 1))
    assert rows == {"cycle": n_cycle, "hr": n_hr}
    assert any(f[0] == "events" for f in frames)


def test_VIEW_002_on_cycle_never_blocks_with_the_queue_full(bench_run):
    """The sink's ``on_cycle`` and ``on_high_rate`` return at once with the ring full and the server's
    loop stuck: the oldest frames are overwritten and counted, the ring stays at its capacity."""
    rec = bench_run["cycle"]
    feed = live.LiveFeed(capacity=16)
    sink = live.LiveSink(feed)
    srv = server.ViewServer(server.LiveSource(feed), "127.0.0.1", 0).start()
    stuck, release = threading.Event(), threading.Event()
    srv._loop.call_soon_threadsafe(lambda: (stuck.set(), release.wait(60)))     # the server's loop blocked
    try:
        assert stuck.wait(10)
        sample = dict.fromkeys(HR_COLUMNS, 0.0)
        done = threading.Event()

        def publish() -> None:
            for _ in range(2000):
                sink.on_cycle(rec)
                sink.on_high_rate(sample)
            done.set()
        t = threading.Thread(target=publish, daemon=True)
        t.start()
        assert done.wait(60), "on_cycle waited for the server"
        assert len(feed) == feed.capacity == 16
        assert feed.published >= 4000 and feed.overflow == feed.published - 16
        assert sink.errors == 0
    finally:
        release.set()
        srv.close()


def _stalled_client(port: int) -> socket.socket:
    """A WebSocket client that does the handshake and never reads again (a small receive buffer)."""
    s = socket.socket()
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    s.connect(("127.0.0.1", port))
    key = base64.b64encode(os.urandom(16)).decode()
    s.sendall((f"GET /ws HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
               f"Sec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n\r\n").encode())
    return s


class Reader(threading.Thread):
    """An aiohttp WebSocket client that reads everything: rows per stream, the stats it was sent."""

    def __init__(self, url: str) -> None:
        super().__init__(daemon=True)
        self.url = url
        self.rows = 0
        self.messages: list[dict] = []
        self.stats: list[dict] = []
        self.stop = threading.Event()
        self.error: BaseException | None = None

    def run(self) -> None:
        try:
            asyncio.run(self._main())
        except BaseException as e:  # noqa: BLE001 - the test reports it
            self.error = e

    async def _main(self) -> None:
        async with aiohttp.ClientSession() as s, s.ws_connect(self.url) as ws:
            while not self.stop.is_set():
                try:
                    m = await ws.receive(timeout=0.2)
                except TimeoutError:
                    continue
                if m.type != aiohttp.WSMsgType.TEXT:
                    break
                d = json.loads(m.data)
                if d["type"] == "data":
                    self.rows += sum(len(r) for r in d["rows"].values())
                elif d["type"] == "stats":
                    self.stats.append(d)
                else:
                    self.messages.append(d)


def _until(cond, timeout_s: float = 60.0, step_s: float = 0.02, each=None) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if cond():
            return True
        if each is not None:
            each()
        time.sleep(step_s)
    return cond()


def test_VIEW_003_a_stalled_client_loses_frames_counted_while_another_keeps_receiving(monkeypatch):
    """A viewer that never reads gets its frames dropped and counted (per viewer, sent to every page in
    the stats); a second viewer keeps receiving all of them; publishing never waits."""
    monkeypatch.setattr(server, "CLIENT_QUEUE", 16)
    feed = live.LiveFeed(capacity=100_000)
    sink = live.LiveSink(feed)
    srv = server.ViewServer(server.LiveSource(feed), "127.0.0.1", 0).start()
    stalled = _stalled_client(srv.port)
    good = None
    try:
        assert _until(lambda: len(srv.clients) == 1)
        good = Reader(f"ws://127.0.0.1:{srv.port}/ws")
        good.start()
        assert _until(lambda: len(srv.clients) == 2)
        sink.phase_started("test")
        row = {"t_s": 1.0, **{f"torque_{k}_nm": 0.123456789 * k for k in range(32)}}
        published = [0]

        def publish() -> None:
            for _ in range(100):
                sink.on_high_rate(row)
            published[0] += 100
        c_stalled, c_good = (srv.clients[k] for k in sorted(srv.clients))
        assert _until(lambda: c_stalled.dropped > 0, each=publish)
        assert _until(lambda: good.rows >= published[0])        # the reader has every row
        assert good.rows == published[0] and c_good.dropped == 0
        assert feed.overflow == 0
        # the page is told: the stats name both viewers and the stalled one's dropped frames
        assert _until(lambda: any(next(v["dropped"] for v in s["viewers"] if v["id"] == c_stalled.id) > 0
                                  for s in good.stats))
        assert c_stalled.sent + c_stalled.dropped + sum(n for _, n, _ in c_stalled.pending) <= published[0]
        assert good.error is None
    finally:
        if good is not None:
            good.stop.set()
            good.join(10)
        stalled.close()
        srv.close()


def test_VIEW_004_the_server_is_read_only(bench_run):
    """Only GET: the page, its static files and the WebSocket; anything else is refused, a path out of
    the static folder is not served, and what a page sends on the WebSocket changes nothing."""
    segs = player.load_segments([str(bench_run["out"])])
    srv = server.ViewServer(player.LogSource(segs), "127.0.0.1", 0).start()

    async def probe() -> dict:
        base = f"http://127.0.0.1:{srv.port}"
        got = {}
        async with aiohttp.ClientSession() as s:
            for method, path in (("GET", "/"), ("GET", "/static/view.js"), ("GET", "/static/uPlot.iife.min.js"),
                                 ("POST", "/"), ("PUT", "/ws"), ("DELETE", "/static/view.js"), ("POST", "/ws"),
                                 ("GET", "/static/../server.py"), ("GET", "/static/%2e%2e/server.py"),
                                 ("GET", "/static/")):
                async with s.request(method, base + path) as r:
                    got[(method, path)] = r.status
                    if path == "/" and method == "GET":
                        got["csp"] = r.headers.get("Content-Security-Policy", "")
            async with s.ws_connect(base + "/ws?from=0&speed=50") as ws:
                await ws.send_str(json.dumps({"type": "seek", "pos": 1e9}))
                await ws.send_str("x" * 100)
                n, end_pos = 0, None
                while end_pos is None:
                    m = json.loads((await ws.receive(timeout=30)).data)
                    n += m["type"] == "data"
                    end_pos = m["pos"] if m["type"] == "end" else None
                got["ws"] = (n, end_pos)
        return got
    try:
        got = asyncio.run(probe())
    finally:
        srv.close()
    assert got[("GET", "/")] == got[("GET", "/static/view.js")] == got[("GET", "/static/uPlot.iife.min.js")] == 200
    assert all(got[k] == 405 for k in (("POST", "/"), ("PUT", "/ws"), ("DELETE", "/static/view.js"), ("POST", "/ws")))
    assert all(got[k] in (403, 404) for k in (("GET", "/static/../server.py"), ("GET", "/static/%2e%2e/server.py"),
                                              ("GET", "/static/")))
    assert "default-src 'self'" in got["csp"] and "connect-src 'self'" in got["csp"]
    n, end_pos = got["ws"]
    assert n > 2 and end_pos == pytest.approx(segs[-1].start + segs[-1].duration)


def test_VIEW_005_a_log_plays_to_each_page_on_its_own(bench_run):
    """Two pages at once, each from its own start and speed (the WebSocket GET's query): each gets the
    phases in order from its start point on, every row of the log after it, and the end."""
    segs = player.load_segments([str(bench_run["out"])])
    assert [s.name for s in segs] == ["spin-up", "coast"]
    total = segs[-1].start + segs[-1].duration
    srv = server.ViewServer(player.LogSource(segs), "127.0.0.1", 0).start()

    async def play(query: str) -> dict:
        async with aiohttp.ClientSession() as s, s.ws_connect(f"http://127.0.0.1:{srv.port}/ws?{query}") as ws:
            got: dict = {"phases": [], "t": {"cycle": [], "hr": []}, "cols": {}}
            while True:
                m = json.loads((await ws.receive(timeout=30)).data)
                if m["type"] == "hello":
                    got["hello"] = m
                elif m["type"] == "phase":
                    got["phases"].append(m["phase"])
                elif m["type"] == "schema":
                    got["cols"][m["stream"]] = m["columns"]
                elif m["type"] == "data":
                    for name, rows in m["rows"].items():
                        i = got["cols"][name].index("t_s")
                        got["t"][name] += [r[i] for r in rows]
                elif m["type"] == "end":
                    return got

    async def both():
        return await asyncio.gather(play("from=0&speed=40"), play(f"from={segs[1].start + 1.0}&speed=20"))
    try:
        a, b = asyncio.run(both())
    finally:
        srv.close()
    assert a["phases"] == ["spin-up", "coast"] and b["phases"] == ["coast"]
    assert a["hello"]["log"]["speed"] == 40 and b["hello"]["log"]["pos"] == pytest.approx(segs[1].start + 1.0)
    assert a["hello"]["log"]["duration"] == pytest.approx(total)
    for s in ("cycle", "hr"):
        every = [float(t) for seg in segs for t in seg.streams[s].t]
        assert a["t"][s] == every                          # every row, in order, once
        assert b["t"][s] == [float(t) for t in segs[1].streams[s].t]     # the window before its start, then on


def _chromium():
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service
    assert os.path.exists(CHROMIUM) and os.path.exists(CHROMEDRIVER), \
        "headless Chromium is needed: apt-get install -y chromium chromium-driver (.ci/run installs them)"
    import tempfile
    o = webdriver.ChromeOptions()
    o.binary_location = CHROMIUM
    for a in ("--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
              "--disable-component-update", "--disable-sync", "--no-first-run", "--window-size=1500,1400",
              f"--user-data-dir={tempfile.mkdtemp(prefix='rwdither-chromium-')}"):
        o.add_argument(a)
    return webdriver.Chrome(service=Service(CHROMEDRIVER), options=o), o


def test_VIEW_006_rwdither_view_page_in_headless_chromium(bench_run, tmp_path):
    """``rwdither view DIR --port 0 --no-browser``: the page, loaded by headless Chromium, names the
    channels, their values advance, its charts drew (canvas pixels of a series' colour), the events
    are listed; a screenshot is saved. SIGTERM ends the command with its one line, exit 143."""
    proc = subprocess.Popen([sys.executable, "-m", "rwdither.tools.cli", "view", str(bench_run["out"]), "--port", "0",
                             "--no-browser", "--speed", "0.25"], stderr=subprocess.PIPE, text=True)
    driver = None
    try:
        line = proc.stderr.readline()
        assert "rwdither view: view at http://127.0.0.1:" in line, line
        url = line.split(" at ", 1)[1].strip()
        driver, opts = _chromium()
        driver.get(url)
        text = lambda: driver.execute_script("return document.body.innerText")          # noqa: E731
        assert _until(lambda: all(c in text() for c in ("cmd_torque_nm_0", "reaction_torque_nm", "tach_counts",
                                                        "rate_meas_rad_s_0", "request_nm_0", "drive_torque_nm")),
                      timeout_s=60, step_s=0.2)
        now = lambda: driver.find_element("id", "now").text                              # noqa: E731
        assert _until(lambda: now() not in ("", "-"), timeout_s=60, step_s=0.2)
        first = float(now())
        assert _until(lambda: float(now()) > first, timeout_s=60, step_s=0.2), "the values do not advance"
        titles = driver.execute_script("return [...document.querySelectorAll('.chart h3')].map(h => h.textContent)")
        assert any(t.startswith("wheel rate") for t in titles) and any(t.startswith("command sent") for t in titles)
        colored = driver.execute_script("""
            return [...document.querySelectorAll('.chart canvas')].map(c => {
              const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
              let n = 0;
              for (let i = 0; i < d.length; i += 4)
                if (d[i + 3] > 0 && Math.max(d[i], d[i + 1], d[i + 2]) - Math.min(d[i], d[i + 1], d[i + 2]) > 60) n++;
              return n; });""")
        assert colored and max(colored) > 50, colored
        assert _until(lambda: driver.find_elements("css selector", "#events li"), timeout_s=30, step_s=0.2)
        # the count comes with the server's next status message: wait for it, do not race it
        assert _until(lambda: driver.find_element("id", "viewers").text.startswith("viewers 1"), timeout_s=30,
                      step_s=0.2), driver.find_element("id", "viewers").text
        shot = tmp_path / "view.png"
        assert driver.save_screenshot(str(shot)) and shot.stat().st_size > 10_000
        if os.environ.get("RWDITHER_VIEW_SCREENSHOT"):
            shutil.copy(shot, os.environ["RWDITHER_VIEW_SCREENSHOT"])
    finally:
        if driver is not None:
            driver.quit()
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=30)
    assert proc.returncode == 143
    assert "rwdither view: stopped (SIGTERM)" in err and "Traceback" not in err


def test_VIEW_007_bad_input_is_one_line_exit_2(bench_run, tmp_path, capsys):
    """A port in use, a log that is none, a missing one: one line each, exit 2, no traceback."""
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        assert main(["view", str(bench_run["out"]), "--port", str(port), "--no-browser"]) == 2
        err = capsys.readouterr().err
        assert f"cannot serve the view on 127.0.0.1:{port}" in err and len(err.strip().splitlines()) == 1
    bad = tmp_path / "bad.log.csv"
    bad.write_text("not a log\n")
    for args in ([str(bad)], [str(tmp_path / "missing.log.csv")], [str(bench_run["out"]), "--speed", "0"]):
        assert main(["view", *args, "--no-browser"]) == 2
        err = capsys.readouterr().err
        assert err.startswith("rwdither view: ") and len(err.strip().splitlines()) == 1, err


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(body=st.binary(max_size=300), header=st.sampled_from(["", "# rwdither-log v1\n# meta: {}\n",
                                                             "# rwdither-log v1\n# meta: {\"attitude\":false}\n"]))
def test_VIEW_007_hostile_logs_are_a_log_error(tmp_path, body, header):
    """Whatever bytes a log holds, loading it for the player is a ``LogError`` (one line) or segments."""
    p = tmp_path / "h.log.csv"
    p.write_bytes(header.encode() + body)
    try:
        segs = player.load_segments([str(p)])
    except LogError as e:
        assert "\n" not in str(e).strip()
    else:
        assert segs and all(s.duration >= 0 for s in segs)


@settings(max_examples=100, deadline=None)
@given(text=st.one_of(st.none(), st.text(max_size=20), st.floats(allow_nan=True).map(str)))
def test_VIEW_005_query_numbers_are_clamped(text):
    """A page's ``from`` / ``speed`` is any text: the player takes a finite number within its range or
    its default, never an error."""
    x = player._number(text, 1.0, player.MIN_SPEED, player.MAX_SPEED)
    assert player.MIN_SPEED <= x <= player.MAX_SPEED


def test_VIEW_004_frames_json_never_carries_nan():
    """Values JSON cannot carry (NaN, infinities, numpy scalars) go to the page as null / numbers."""
    import numpy as np
    d = json.loads(server.encode({"rows": {"hr": [[float("nan"), float("inf"), np.int64(3), np.float32(0.5), 1]]}}))
    assert d == {"rows": {"hr": [[None, None, 3, 0.5, 1]]}}
    assert Path(server.STATIC_DIR / "uPlot.LICENSE").read_text().startswith("The MIT License")


def test_VIEW_008_view_foxglove_plays_the_log_to_foxglove(bench_run, capsys):
    """``rwdither view LOG --foxglove PORT`` plays the log through ``ground.foxglove.play_log`` (its
    address and what it played said on stderr) instead of serving the page."""
    log = bench_run["out"] / "bench_coastdown_1.log.csv"
    assert main(["view", str(log), "--foxglove", "0", "--speed", "1000"]) == 0
    err = capsys.readouterr().err
    from rwdither.ground.logs import read_log
    assert f"rwdither view: playing {log} to Foxglove at ws://127.0.0.1:" in err
    assert f"{log}: {read_log(log).n_records} records" in err


def test_VIEW_009_a_page_opened_late_gets_the_recent_rows_in_order_then_the_new_ones():
    """A page that connects during a run first gets the streams' recent history (in messages of a few
    hundred rows: no long encode holds up the loop's thread), in order, then every new row after it."""
    feed = live.LiveFeed()
    sink = live.LiveSink(feed)
    srv = server.ViewServer(server.LiveSource(feed), "127.0.0.1", 0).start()
    sink.phase_started("late")
    for k in range(1500):
        sink.on_high_rate({"t_s": k * 0.01, "reaction_torque_nm": float(k)})
    assert _until(lambda: len(feed) == 0)

    async def late() -> tuple[list, int]:
        ts, sizes = [], []
        async with aiohttp.ClientSession() as s, s.ws_connect(f"ws://127.0.0.1:{srv.port}/ws") as ws:
            while len(ts) < 1510:
                m = json.loads((await ws.receive(timeout=30)).data)
                if m["type"] == "data" and m["rows"].get("hr"):
                    ts += [r[0] for r in m["rows"]["hr"]]
                    sizes.append(len(m["rows"]["hr"]))
                    if len(ts) == 1500:
                        for k in range(1500, 1510):
                            sink.on_high_rate({"t_s": k * 0.01, "reaction_torque_nm": float(k)})
        return ts, max(sizes)
    try:
        ts, biggest = asyncio.run(late())
    finally:
        srv.close()
    assert ts == [k * 0.01 for k in range(1510)]
    assert biggest <= server.HISTORY_CHUNK["hr"]


def test_VIEW_004_only_a_loopback_address_goes_unwarned(capsys):
    """``--view-host``: an address beyond this machine is said on stderr; a loopback one is not."""
    from rwdither.tools.view import is_loopback, start_view
    assert is_loopback("127.0.0.1") and is_loopback("127.0.0.2") and is_loopback("::1") and is_loopback("localhost")
    assert not is_loopback("0.0.0.0") and not is_loopback("192.0.2.1") and not is_loopback("bench.example")
    srv = start_view(server.LiveSource(live.LiveFeed()), "127.0.0.2", 0, "bench")
    srv.close()
    err = capsys.readouterr().err
    assert "WARNING" not in err and f"rwdither bench: view at http://127.0.0.2:{srv.port}/" in err
