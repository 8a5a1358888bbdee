"""The live view's server: the page and a write-only WebSocket, on its own thread and asyncio loop.

``ViewServer(source, host, port).start()`` serves, until ``close()``:

- ``GET /``: the page (``static/index.html``), ``GET /static/<file>``: its script, style and the
  vendored uPlot (no request leaves the machine: the page works offline);
- ``GET /ws``: a WebSocket the server only writes to. Whatever a page sends on it is read and
  discarded (at most ``MAX_CLIENT_MESSAGE`` bytes a message): no request can change the run. A
  recorded log's player (``ground.web.player``) takes its start and speed from the query string of
  that GET (``/ws?from=S&speed=X``); a seek or a pause is a new connection, the player of one page
  never touches another's.

Every viewer has its own bounded queue (``CLIENT_QUEUE`` messages) and a writer task; a viewer that
reads slowly or not at all loses the oldest data messages of its queue, counted in frames
(``Client.dropped``, sent to every page once a second in a ``stats`` message), while the others go on
receiving. The socket's kernel send buffer is capped (``SEND_BUFFER_BYTES``) so a stuck viewer holds
little memory. The source (``LiveSource``: a bench or loop publishing through ``ground.live``; the
player) is pumped every ``FLUSH_S`` on the server's loop, which batches the frames of that interval
into one message shared by every viewer.

aiohttp is the HTTP and WebSocket server: a maintained implementation of both protocols (the
handshake, framing, masking, ping/close), not a hand-written parser.
"""
from __future__ import annotations

import asyncio
import itertools
import json
import logging
import math
import socket
import threading
import time
from collections import deque
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from rwdither.fsw.telemetry.channels import channel

log = logging.getLogger("rwdither.view")

STATIC_DIR = Path(__file__).resolve().parent / "static"
FLUSH_S = 0.05                 # the server's pump period: frames batched per message
STATS_S = 1.0                  # per-viewer counters sent this often
CLIENT_QUEUE = 64              # messages waiting per viewer (about 3 s of the stream)
SEND_BUFFER_BYTES = 256 * 1024  # kernel send buffer of a viewer's socket
MAX_CLIENT_MESSAGE = 4096      # bytes of a message from a page (read and discarded)
HISTORY = {"cycle": 600, "hr": 6000}   # rows a newly connected page receives first (60 s of each stream)
EVENT_HISTORY = 200
HISTORY_CHUNK = {"cycle": 50, "hr": 500}   # rows per message of that history (about 80 KB each)
CSP = ("default-src 'self'; script-src 'self'; style-src 'self'; img-src 'self' data:; connect-src 'self'; "
       "base-uri 'none'; form-action 'none'; frame-ancestors 'none'")


def unit_of(column: str) -> str:
    """A column's SI unit: its telemetry channel's, else read off its name's suffix."""
    try:
        return channel(column).unit
    except KeyError:
        pass
    for suffix, unit in (("_nm", "N-m"), ("_rad_s", "rad/s"), ("_rad", "rad"), ("_s", "s"),
                         ("_kg_m2", "kg-m2")):
        if column.endswith(suffix):
            return unit
    return "-"


def _clean(v: Any) -> Any:
    if isinstance(v, dict):
        return {k: _clean(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_clean(x) for x in v]
    if isinstance(v, (str, bool)) or v is None:
        return v
    if hasattr(v, "item") and not isinstance(v, (int, float)):
        v = v.item()                      # a numpy scalar
    if isinstance(v, int):
        return v
    if isinstance(v, float):
        return v if math.isfinite(v) else None
    return str(v)


def encode(obj: Any) -> str:
    """Compact JSON; a value JSON cannot carry (NaN, infinities, numpy scalars) made one it can."""
    try:
        return json.dumps(obj, separators=(",", ":"), allow_nan=False)
    except (TypeError, ValueError):
        return json.dumps(_clean(obj), separators=(",", ":"), allow_nan=False)


def enums() -> dict:
    """Names of the enumerated channels' values, for the page's text (``mode`` 2: CONTROL)."""
    from rwdither.fsw.health.validator import Verdict
    from rwdither.fsw.interfaces import Mode, SampleStatus
    names = {"mode": Mode, "tach_verdict": Verdict, "att_status": SampleStatus, "tach_status": SampleStatus,
             "torque_sensor_status": SampleStatus}
    return {k: {str(int(m)): m.name for m in e} for k, e in names.items()}


def doc_of(column: str) -> str:
    """A column's text in the channel dictionary ('' for a column that is no telemetry channel)."""
    try:
        return channel(column).doc
    except KeyError:
        return ""


def schema_message(stream: str, columns: list[str], phase: str) -> dict:
    """The columns of a stream, with their units and their channel dictionary's text."""
    return {"type": "schema", "stream": stream, "phase": phase, "columns": columns,
            "units": [unit_of(c) for c in columns], "docs": [doc_of(c) for c in columns]}


class Client:
    """One connected page: its socket, its bounded queue of messages and its counters."""

    def __init__(self, ws: Any, cid: int) -> None:
        self.ws = ws
        self.id = cid
        self.pending: deque = deque()    # (text, frames, keep)
        self.dropped = 0                 # frames lost because the page did not keep up
        self.sent = 0                    # frames handed to the socket
        self.closed = False
        self.wake = asyncio.Event()
        self.transport: Any = None

    def push(self, text: str, frames: int = 0, keep: bool = False) -> None:
        """Queue a message of ``frames`` frames; with the queue full the oldest message that is not
        ``keep`` (a hello or a schema: the page needs them to read the rest) is dropped and counted."""
        if self.closed:
            return
        q = self.pending
        if len(q) >= CLIENT_QUEUE:
            for i, (_, n, k) in enumerate(q):
                if not k:
                    del q[i]
                    self.dropped += n
                    break
            else:
                _, n, _ = q.popleft()
                self.dropped += n
        q.append((text, frames, keep))
        self.wake.set()


class LiveSource:
    """Frames from a ``ground.live.LiveFeed`` (a bench or a loop publishing as it runs) to every page,
    with the last ``HISTORY`` rows of each stream for a page that connects late."""

    mode = "live"

    def __init__(self, feed: Any, title: str = "") -> None:
        self.feed = feed
        self.title = title
        self.phase = ""
        self.schemas: dict[str, list[str]] = {}
        self._keep: dict[str, list[int] | None] = {}
        self.history: dict[str, deque] = {}
        self.events: deque = deque(maxlen=EVENT_HISTORY)

    def hello(self, client: Client) -> dict:
        return {"type": "hello", "mode": self.mode, "title": self.title, "you": client.id, "flush_s": FLUSH_S,
                "enums": enums()}

    async def serve(self, client: Client, query: Any) -> None:
        client.push(encode(self.hello(client)), keep=True)
        client.push(encode({"type": "phase", "phase": self.phase}), keep=True)
        for s, cols in self.schemas.items():
            client.push(encode(schema_message(s, cols, self.phase)), keep=True)
        # the history in small messages (no await between them: the pump's next rows come after): one
        # large encode would hold the interpreter's lock for tens of milliseconds, delaying the loop's thread
        if self.events:
            client.push(encode({"type": "data", "rows": {}, "events": list(self.events)}), len(self.events))
        for s, h in list(self.history.items()):
            rows, step = list(h), HISTORY_CHUNK.get(s, 200)
            for i in range(0, len(rows), step):
                client.push(encode({"type": "data", "rows": {s: rows[i:i + step]}, "events": []}),
                            len(rows[i:i + step]))

    def pump(self, clients: Iterable[Client]) -> None:
        frames = self.feed.take()
        if not frames:
            return
        msgs: list[tuple[str, int, bool]] = []
        rows: dict[str, list] = {}
        evs: list = []
        count = 0

        def flush() -> None:
            nonlocal rows, evs, count
            if count:
                msgs.append((encode({"type": "data", "rows": rows, "events": evs}), count, False))
            rows, evs, count = {}, [], 0

        for kind, a, b in frames:
            if kind == "row":
                keep = self._keep.get(a)
                vals = list(b) if keep is None else [b[i] for i in keep]
                rows.setdefault(a, []).append(vals)
                h = self.history.get(a)
                if h is not None:
                    h.append(vals)
                count += 1
            elif kind == "events":
                for e in b:
                    ev = [a, *e]
                    evs.append(ev)
                    self.events.append(ev)
                count += len(b)
            elif kind == "schema":
                flush()
                all_cols, kept = b
                self.schemas[a] = [all_cols[i] for i in kept]
                self._keep[a] = None if len(kept) == len(all_cols) else list(kept)
                self.history[a] = deque(maxlen=HISTORY.get(a, 1000))
                msgs.append((encode(schema_message(a, self.schemas[a], self.phase)), 0, True))
            elif kind == "phase":
                flush()
                self.phase = a
                msgs.append((encode({"type": "phase", "phase": a}), 0, True))
        flush()
        for c in clients:
            for m in msgs:
                c.push(*m)


class ViewServer:
    """The page and its WebSocket on ``host:port`` (0: any free port; ``port`` is the bound one once
    started), served by aiohttp on a thread of its own with its own asyncio loop."""

    def __init__(self, source: Any, host: str = "127.0.0.1", port: int = 0) -> None:
        self.source = source
        self.host = host
        self.port = port
        self.clients: dict[int, Client] = {}
        self._ids = itertools.count(1)
        self._loop: asyncio.AbstractEventLoop | None = None
        self._thread: threading.Thread | None = None
        self._ready = threading.Event()
        self._error: BaseException | None = None
        self._stop: asyncio.Event | None = None
        self._sock: socket.socket | None = None
        self.cpu_s = 0.0               # CPU time of the server's thread so far (its pump, its sockets)

    @property
    def url(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"http://{host}:{self.port}/"

    def start(self) -> ViewServer:
        """Bind (in the caller's thread: an address that cannot be bound raises ``OSError`` here) and
        serve on the server's own thread."""
        family = socket.AF_INET6 if ":" in self.host else socket.AF_INET
        self._sock = socket.create_server((self.host, self.port), family=family, backlog=16)
        self.port = self._sock.getsockname()[1]
        self._thread = threading.Thread(target=self._run, name="rwdither-view", daemon=True)
        self._thread.start()
        self._ready.wait()
        if self._error is not None:
            self._thread.join()
            raise self._error
        return self

    def close(self) -> None:
        """Stop serving (every socket aborted) and end the thread. Idempotent."""
        loop, stop = self._loop, self._stop
        if loop is not None and stop is not None and self._thread is not None and self._thread.is_alive():
            loop.call_soon_threadsafe(stop.set)
            self._thread.join(timeout=10.0)
        self._thread = None

    def stats(self) -> dict:
        """Per-viewer counters (also what each page receives once a second)."""
        feed = getattr(self.source, "feed", None)
        return {"type": "stats", "viewers": [{"id": c.id, "dropped": c.dropped, "sent": c.sent,
                                              "queued": len(c.pending)} for c in list(self.clients.values())],
                "feed_overflow": getattr(feed, "overflow", 0), "published": getattr(feed, "published", 0),
                "server_cpu_s": self.cpu_s}

    # --- the server's thread -------------------------------------------------------------------
    def _run(self) -> None:
        loop = asyncio.new_event_loop()
        self._loop = loop
        try:
            loop.run_until_complete(self._main())
        except BaseException as e:  # noqa: BLE001 - a bind error goes to start(), the rest is logged
            if not self._ready.is_set():
                self._error = e
                self._ready.set()
            else:
                log.exception("live view server failed")
        finally:
            loop.close()

    async def _main(self) -> None:
        from aiohttp import web
        self._stop = asyncio.Event()
        app = web.Application(client_max_size=MAX_CLIENT_MESSAGE)
        app.router.add_get("/", self._index)
        app.router.add_get("/ws", self._ws)
        app.router.add_get("/favicon.ico", self._no_icon)
        app.router.add_static("/static", STATIC_DIR, show_index=False, follow_symlinks=False)
        app.on_response_prepare.append(self._headers)
        runner = web.AppRunner(app, handle_signals=False, access_log=None, shutdown_timeout=1.0)
        await runner.setup()
        try:
            assert self._sock is not None, "bound in start()"
            await web.SockSite(runner, self._sock).start()
            self._ready.set()
            pump = asyncio.create_task(self._pump())
            await self._stop.wait()
            pump.cancel()
            for c in list(self.clients.values()):
                c.closed = True
                if c.transport is not None:
                    c.transport.abort()
        finally:
            await runner.cleanup()

    async def _headers(self, request: Any, response: Any) -> None:
        response.headers["Content-Security-Policy"] = CSP
        response.headers["X-Content-Type-Options"] = "nosniff"
        response.headers["Cache-Control"] = "no-store"

    async def _index(self, request: Any) -> Any:
        from aiohttp import web
        return web.FileResponse(STATIC_DIR / "index.html")

    async def _no_icon(self, request: Any) -> Any:
        from aiohttp import web
        return web.Response(status=204)

    async def _pump(self) -> None:
        loop = asyncio.get_running_loop()
        next_stats = loop.time() + STATS_S
        while True:
            await asyncio.sleep(FLUSH_S)
            clients = list(self.clients.values())
            try:
                self.source.pump(clients)
            except Exception:  # noqa: BLE001 - a bad frame must not end the view
                log.exception("live view: frames could not be sent")
            self.cpu_s = time.thread_time()
            if loop.time() >= next_stats:
                next_stats = loop.time() + STATS_S
                st = self.stats()
                for c in clients:
                    c.push(encode({**st, "you": c.id}))

    async def _write(self, client: Client) -> None:
        ws = client.ws
        try:
            while not client.closed:
                if not client.pending:
                    client.wake.clear()
                    await client.wake.wait()
                    continue
                text, n, _ = client.pending.popleft()
                await ws.send_str(text)
                client.sent += n
        except (ConnectionError, RuntimeError, asyncio.CancelledError):
            pass
        except Exception:  # noqa: BLE001 - the other viewers go on
            log.exception("live view: viewer %d lost", client.id)

    async def _ws(self, request: Any) -> Any:
        from aiohttp import web
        ws = web.WebSocketResponse(max_msg_size=MAX_CLIENT_MESSAGE, compress=False, timeout=1.0)
        await ws.prepare(request)
        client = Client(ws, next(self._ids))
        client.transport = tr = request.transport
        if tr is not None:
            sock = tr.get_extra_info("socket")
            try:
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, SEND_BUFFER_BYTES)
            except (OSError, AttributeError):
                pass
        self.clients[client.id] = client
        writer = asyncio.create_task(self._write(client))
        feeder = asyncio.create_task(self.source.serve(client, request.query))
        try:
            async for _ in ws:        # whatever the page sends is read and discarded
                pass
        finally:
            client.closed = True
            client.wake.set()
            feeder.cancel()
            writer.cancel()
            self.clients.pop(client.id, None)
        return ws
