"""Foxglove live: the flight record on a Foxglove WebSocket server (``foxglove-sdk``), from a running
loop or from a recorded log (docs/viewing.md, "Foxglove live").

The server listens on 127.0.0.1 (``host`` to change it) and advertises the channels of the export
(``ground.export``): ``/vehicle``, ``/wheel/<i>``, ``/events``, ``/bench/high_rate``, JSON messages
with JSON schemas, each message's log time its ``t_s`` in ns after the Unix epoch (the log's time
base). ``/rwdither/session`` says ``running`` at the first cycle and ``ended`` at the close, with
what was published and dropped.

- :class:`FoxgloveSink` is a flight-loop sink (``fsw.loop.Sink``): ``on_cycle`` builds the cycle's
  record (``cycle_row``) and hands it to a bounded queue, never waiting: when the queue is full (the
  publisher thread behind) the cycle is dropped and counted (``dropped``, a warning at the 1st, 10th,
  100th, ...). The publisher thread encodes and publishes; the SDK keeps a backlog of
  ``backlog`` messages per client (16,384: a lockstep bench run outpaces any client) and drops a
  slow client's oldest beyond it (the SDK reports no count of those).
- :func:`play_log` plays a recorded log to the server at a chosen speed.
"""
from __future__ import annotations

import logging
import math
import queue
import sys
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from rwdither.fsw.telemetry.channels import record_columns
from rwdither.fsw.telemetry.recorder import cycle_row
from rwdither.ground import export as ge

log = logging.getLogger(__name__)

DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 8765
SESSION_TOPIC = "/rwdither/session"
_U64_MAX = (1 << 64) - 1
_SESSION = ge.Group(SESSION_TOPIC, "rwdither.Session", ("state", "cycles", "published", "dropped"),
                    ("state", "cycles", "published", "dropped"), ("string", "integer", "integer", "integer"),
                    ("-", "-", "-", "-"), ("running or ended", "control cycles seen", "messages published",
                                           "cycles and samples dropped (publisher behind)"))


def time_ns(t_s: float) -> int:
    """A log time: ``t_s`` in ns after the Unix epoch, clamped to 0 .. 2**64 - 1 (NaN: 0)."""
    if not t_s > 0.0:
        return 0
    return _U64_MAX if t_s >= 1.8446744073709552e10 else min(_U64_MAX, round(t_s * 1e9))


def _json_value(v: Any, t: str) -> str:
    if t == "integer" and type(v) is not float:
        return str(int(v))
    if t == "string":
        import json
        return json.dumps(str(v), ensure_ascii=False)
    f = float(v)
    return repr(f) if math.isfinite(f) else "null"


def encode(g: ge.Group, values: Sequence[Any], template: str | None = None) -> bytes:
    """One JSON message of group ``g`` from ``values`` in the group's field order."""
    tmpl = template if template is not None else ge.message_template(g)
    return (tmpl % tuple(_json_value(v, t) for v, t in zip(values, g.types, strict=True))).encode()


class _Listener:
    """The server's subscriptions (client id, channel id), for the waits before and after a run."""

    def __init__(self) -> None:
        self.subs: set[tuple[int, int]] = set()
        self.cv = threading.Condition()

    def on_subscribe(self, client: Any, channel: Any) -> None:
        with self.cv:
            self.subs.add((client.id, channel.id))
            self.cv.notify_all()

    def on_unsubscribe(self, client: Any, channel: Any) -> None:
        with self.cv:
            self.subs.discard((client.id, channel.id))
            self.cv.notify_all()


#: how long a first subscription waits for a client's further ones (``LiveServer.wait_for_subscriber``)
SUBSCRIBE_SETTLE_S = 0.3


class LiveServer:
    """A Foxglove WebSocket server on ``host:port`` (port 0: any free port) with its own SDK context,
    publishing the project's channels (``add``, ``publish``). A port that cannot be bound is an
    ``OSError`` naming it (the command line: one line, exit 2)."""

    def __init__(self, host: str = DEFAULT_HOST, port: int = DEFAULT_PORT, *, name: str = "rwdither",
                 backlog: int = 1 << 14) -> None:
        import foxglove
        from foxglove.websocket import Capability
        if type(port) is not int or not 0 <= port <= 65535:
            raise OSError(f"Foxglove server: port {port!r}: must be an integer 0..65535 (0: any free port)")
        self._foxglove = foxglove
        self._ctx = foxglove.Context()
        self._listener = _Listener()
        try:
            self._server = foxglove.start_server(name=name, host=host, port=port, context=self._ctx,
                                                 server_listener=self._listener,  # type: ignore[arg-type]
                                                 capabilities=[Capability.Time],
                                                 message_backlog_size=backlog)
        except (RuntimeError, OverflowError, TypeError, ValueError) as e:
            why = str(e).removeprefix("FoxgloveError: ")
            raise OSError(f"Foxglove server: cannot listen on {host}:{port}: {why}") from None
        self.host = host
        self.port = int(self._server.port)
        self._channels: dict[str, tuple[Any, ge.Group, str]] = {}
        self._closed = False

    @property
    def url(self) -> str:
        """The WebSocket URL Foxglove opens (Open connection, Foxglove WebSocket)."""
        return f"ws://{self.host}:{self.port}"

    def add(self, g: ge.Group) -> None:
        """Advertise group ``g`` (a JSON channel with its JSON schema); a topic already there is kept."""
        if g.topic in self._channels:
            return
        import json
        schema = self._foxglove.Schema(name=g.schema_name, encoding="jsonschema", data=json.dumps(g.schema()).encode())
        ch = self._foxglove.Channel(g.topic, schema=schema, message_encoding="json", context=self._ctx)
        self._channels[g.topic] = (ch, g, ge.message_template(g))

    def has(self, topic: str) -> bool:
        return topic in self._channels

    def publish(self, topic: str, payload: bytes, log_time_ns: int) -> None:
        """Send one JSON message on ``topic`` to its subscribers (never waits for a client)."""
        self._channels[topic][0].log(payload, log_time=log_time_ns)

    def publish_values(self, topic: str, values: Sequence[Any], log_time_ns: int) -> None:
        ch, g, tmpl = self._channels[topic]
        ch.log(encode(g, values, tmpl), log_time=log_time_ns)

    def broadcast_time(self, log_time_ns: int) -> None:
        """Foxglove's current time (the player's clock) at ``log_time_ns``."""
        self._server.broadcast_time(log_time_ns)

    def subscribed_topics(self) -> set[str]:
        with self._listener.cv:
            ids = {c for _, c in self._listener.subs}
        return {t for t, (ch, _, _) in self._channels.items() if ch.id() in ids}

    def wait_for_subscriber(self, timeout_s: float, topics: Callable[[str], bool] | None = None,
                            settle_s: float = SUBSCRIBE_SETTLE_S) -> bool:
        """Wait up to ``timeout_s`` for a client to subscribe to a channel (one ``topics`` accepts);
        -> whether one did. Once one has, wait until no further subscription has come for
        ``settle_s`` (a client subscribes to its channels one after another: the first alone must
        not start what the others would miss, e.g. the session's end)."""
        pick = topics or (lambda t: True)
        end = time.monotonic() + max(0.0, timeout_s)
        with self._listener.cv:
            while True:
                ids = {c for _, c in self._listener.subs}
                if any(pick(t) and ch.id() in ids for t, (ch, _, _) in self._channels.items()):
                    break
                left = end - time.monotonic()
                if left <= 0:
                    return False
                self._listener.cv.wait(min(left, 0.25))
            seen = len(self._listener.subs)
            quiet_until = time.monotonic() + settle_s
            while (left := quiet_until - time.monotonic()) > 0:
                self._listener.cv.wait(left)
                if len(self._listener.subs) != seen:
                    seen = len(self._listener.subs)
                    quiet_until = time.monotonic() + settle_s
            return True

    def wait_until_unsubscribed(self, timeout_s: float) -> bool:
        """Wait up to ``timeout_s`` for every client to leave (each has had what was sent to it)."""
        end = time.monotonic() + max(0.0, timeout_s)
        with self._listener.cv:
            while self._listener.subs:
                left = end - time.monotonic()
                if left <= 0:
                    return False
                self._listener.cv.wait(min(left, 0.25))
        return True

    def close(self) -> None:
        """Stop the server (idempotent)."""
        if not self._closed:
            self._closed = True
            for ch, _, _ in self._channels.values():
                ch.close()
            self._server.stop()


def is_record_topic(topic: str) -> bool:
    """A channel of the flight record (``/vehicle``, ``/wheel/<i>``)."""
    return topic == "/vehicle" or topic.startswith("/wheel/")


class FoxgloveSink:
    """A flight-loop sink publishing each cycle's record live on ``server`` (module docstring).

    ``n_wheels``: the wheel channels advertised at once (one more is added when a loop flies more);
    ``high_rate_columns``: the columns of the bench's high-rate samples (``on_high_rate``), advertised
    as ``/bench/high_rate`` (None: none); ``queue_max``: the items (cycles, samples) the publisher may
    be behind before a new one is dropped. The sink must see a cycle before any sink that drains the
    flight code's events (``LogSink``) for ``/events`` to carry them."""

    def __init__(self, server: LiveServer, n_wheels: int = 3, *, high_rate_columns: Sequence[str] | None = None,
                 queue_max: int = 4096, owns_server: bool = True) -> None:
        self.server = server
        self.owns_server = owns_server
        self.cycles = 0            # cycles seen by on_cycle
        self.dropped = 0           # cycles and samples not published (the queue was full)
        self.published = 0         # messages handed to the server
        self.errors = 0            # messages the publisher could not publish (logged once)
        self._groups: dict[int, list[tuple[ge.Group, list[int]]]] = {}
        for g in ge.live_record_groups(n_wheels):
            server.add(g)
        server.add(ge.events_group())
        server.add(_SESSION)
        self._hr_group = None
        if high_rate_columns is not None:
            cols = list(high_rate_columns)
            types = {c: "integer" if ge.unit_of(c)[0] == "-" else "number" for c in cols}
            self._hr_group = ge.high_rate_group(cols, types)
            server.add(self._hr_group)
        self._q: queue.Queue = queue.Queue(maxsize=queue_max)
        self._started = False
        self._closed = False
        self._last_ns = 0
        self._thread = threading.Thread(target=self._run, name="foxglove-publisher", daemon=True)
        self._thread.start()

    # -- the loop's side: never waits -------------------------------------------------------------
    def _put(self, item: tuple) -> None:
        try:
            self._q.put_nowait(item)
        except queue.Full:
            self.dropped += 1
            d = self.dropped
            if d & (d - 1) == 0 or d % 1000 == 0:      # 1, 2, 4, ... then every 1000th
                log.warning("Foxglove live: %d item(s) dropped so far (the publisher is behind)", d)

    def on_cycle(self, rec: Any) -> None:
        """Sink: the cycle's record and the events emitted in it (``CycleRecord``), queued for the
        publisher."""
        self.cycles += 1
        out = rec.outputs
        n = len(out.wheels)
        self._put(("cycle", n, cycle_row(rec, n), out.cycle, rec.events))

    def on_high_rate(self, sample: Mapping[str, Any]) -> None:
        """A high-rate bench sample (``BenchPhase.hr`` row), queued for the publisher."""
        if self._hr_group is not None:
            self._put(("hr", tuple(sample[c] for c in self._hr_group.columns)))

    # -- the publisher thread ---------------------------------------------------------------------
    def _record_groups(self, n: int) -> list[tuple[ge.Group, list[int]]]:
        got = self._groups.get(n)
        if got is None:
            idx = {c: k for k, c in enumerate(record_columns(n))}
            got = []
            for g in ge.live_record_groups(n):
                self.server.add(g)                  # a wheel beyond those advertised at the start
                got.append((g, [idx[c] for c in g.columns]))
            self._groups[n] = got
        return got

    def _publish(self, item: tuple) -> None:
        srv = self.server
        if item[0] == "cycle":
            _, n, row, cycle, events = item
            ns = self._last_ns = time_ns(row[1])
            if not self._started:
                self._started = True
                srv.publish_values(SESSION_TOPIC, ("running", self.cycles, self.published, self.dropped), ns)
            for g, ix in self._record_groups(n):
                srv.publish_values(g.topic, [row[k] for k in ix], ns)
                self.published += 1
            for t_s, eid, name, sev, text in events:
                srv.publish_values("/events", (cycle, t_s, eid, name, sev, str(text).replace("\n", " ")), time_ns(t_s))
                self.published += 1
            srv.broadcast_time(ns)
        elif item[0] == "hr" and self._hr_group is not None:
            values = item[1]
            srv.publish_values(self._hr_group.topic, values, time_ns(values[0]))
            self.published += 1

    def _run(self) -> None:
        while True:
            item = self._q.get()
            if item is None:
                return
            try:
                self._publish(item)
            except Exception as e:  # noqa: BLE001 - the publisher never takes the loop down
                self.errors += 1
                if self.errors == 1:
                    log.warning("Foxglove live: a message was not published: %s", e)

    def await_client(self, wait_s: float, who: str = "rwdither") -> bool:
        """Wait up to ``wait_s`` for a client to subscribe to the record (``/vehicle``, ``/wheel/<i>``),
        saying so on stderr; -> whether one did (``wait_s`` 0: no wait)."""
        if wait_s <= 0:
            return False
        print(f"{who}: waiting up to {wait_s:g} s for a Foxglove client to subscribe", file=sys.stderr)
        ok = self.server.wait_for_subscriber(wait_s, is_record_topic)
        if not ok:
            print(f"{who}: no Foxglove client subscribed; going on without one", file=sys.stderr)
        return ok

    def close(self, linger_s: float = 0.0) -> None:
        """Publish what is queued and ``ended`` on ``/rwdither/session``; then wait up to ``linger_s``
        for the subscribed clients to leave (each has had everything sent before) and stop the
        server (when the sink owns it). Idempotent."""
        if self._closed:
            return
        self._closed = True
        self._q.put(None)                  # behind everything queued: the thread publishes it all first
        self._thread.join()
        try:
            self.server.publish_values(SESSION_TOPIC, ("ended", self.cycles, self.published, self.dropped),
                                       self._last_ns)
        except Exception as e:  # noqa: BLE001
            log.warning("Foxglove live: the session's end was not published: %s", e)
        if linger_s > 0:
            self.server.wait_until_unsubscribed(linger_s)
        if self.owns_server:
            self.server.close()


def bench_view(rig: Any, host: str, port: int, high_rate_columns: Sequence[str], who: str = "rwdither") -> FoxgloveSink:
    """A live server on ``host:port`` and its sink on ``rig`` (``rig.sinks``: every bench phase made from
    now on feeds it its cycles and its high-rate samples), its URL said on stderr. ``OSError`` when the
    port cannot be bound."""
    sink = FoxgloveSink(LiveServer(host, port), high_rate_columns=high_rate_columns)
    rig.sinks = (*getattr(rig, "sinks", ()), sink)
    print(f"{who}: Foxglove live at {sink.server.url}", file=sys.stderr)
    return sink


@dataclass
class PlayResult:
    """What :func:`play_log` published: messages per topic, the records played, whether it was stopped."""

    url: str
    messages: dict[str, int]
    records: int
    stopped: bool


def play_log(path: str, host: str = DEFAULT_HOST, port: int = DEFAULT_PORT, speed: float = 1.0, *,
             wait_for_client_s: float = 0.0, linger_s: float = 0.0, stop: threading.Event | None = None,
             on_ready: Callable[[str], None] | None = None) -> PlayResult:
    """Play a recorded telemetry log to a Foxglove WebSocket server on ``host:port`` and return when
    the log has been played (or ``stop`` is set).

    The log is read like ``rwdither export`` reads it (its event log and, for a bench log, its
    high-rate stream beside it go along; a torn last line is dropped with a warning; a corrupt log
    is ``LogError``) and published on the same channels as the export (``/vehicle``, ``/wheel/<i>``,
    ``/events``, ``/bench/high_rate``; ``/log`` for another log), in log-time order, each message at
    its ``t_s`` divided by ``speed`` after the first (``speed`` > 0; ``math.inf``: as fast as the
    server takes them), with Foxglove's clock (the Time capability) following the log.

    ``on_ready(url)`` is called once the server listens (``port`` 0: any free port, named in the
    URL). ``wait_for_client_s``: wait up to that long for a client to subscribe before playing;
    ``linger_s``: after the last message, wait up to that long for the clients to leave before the
    server stops. A port that cannot be bound is ``OSError``.
    """
    if not (isinstance(speed, (int, float)) and speed > 0):
        raise ValueError(f"speed: must be > 0 (math.inf: as fast as possible), got {speed!r}")
    ex = ge.load(path, allow_truncated=True)
    pl = ge.plan(ex)
    server = LiveServer(host, port)
    try:
        for g in pl.groups:
            server.add(g)
        server.add(_SESSION)
        if on_ready is not None:
            on_ready(server.url)
        if wait_for_client_s > 0:
            server.wait_for_subscriber(wait_for_client_s)
        topics = [g.topic for g in pl.groups]
        counts = dict.fromkeys(topics, 0)
        first_ns: int | None = None
        wall0 = time.monotonic()
        stopped = False
        last_ns = 0
        for ts, gi, _, msg in pl.messages():
            if stop is not None and stop.is_set():
                stopped = True
                break
            if first_ns is None:
                first_ns = ts
                server.publish(SESSION_TOPIC, encode(_SESSION, ("running", 0, 0, 0)), ts)
            if math.isfinite(speed):
                due = wall0 + (ts - first_ns) / 1e9 / speed
                dt = due - time.monotonic()
                if dt > 0:
                    if stop is not None:
                        if stop.wait(dt):
                            stopped = True
                            break
                    else:
                        time.sleep(dt)
            server.publish(topics[gi], msg, ts)
            if ts != last_ns:
                server.broadcast_time(ts)
                last_ns = ts
            counts[topics[gi]] += 1
        n = sum(counts.values())
        server.publish(SESSION_TOPIC, encode(_SESSION, ("ended", ex.log.n_records, n, 0)), last_ns)
        if linger_s > 0:
            server.wait_until_unsubscribed(linger_s)
        return PlayResult(server.url, counts, ex.log.n_records, stopped)
    finally:
        server.close()


__all__ = ["DEFAULT_HOST", "DEFAULT_PORT", "SESSION_TOPIC", "LiveServer", "FoxgloveSink", "PlayResult", "play_log",
           "time_ns", "encode", "is_record_topic", "bench_view"]
