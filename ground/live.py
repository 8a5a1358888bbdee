"""The live view's publishing side: a sink that never makes the loop wait for a viewer.

``LiveSink`` is a loop sink (``fsw.loop.Sink``: ``on_cycle(fsw, inputs, outputs)`` gives the cycle's
record and the events it emitted) and the bench's tick sink (``on_high_rate(sample)``: the drive tick's
high-rate sample, a mapping of ``backends.bench.HR_COLUMNS``). Each call builds one tuple and appends
it to a ``LiveFeed``, a ring of at most ``capacity`` frames (``collections.deque`` with ``maxlen``:
an append is one atomic operation, takes no lock the server could hold and never waits). The view's
server thread (``ground.web.server``, its own asyncio loop) empties the ring every ``FLUSH_S`` and
hands the frames to each viewer's own bounded queue. A server that falls behind loses the oldest
frames of the ring (counted: ``LiveFeed.overflow``); a slow or stuck viewer loses the oldest messages
of its own queue (counted per viewer); the loop goes on either way. Nothing here reads the clock.

The channels are the record's columns (``fsw.telemetry.channels.record_columns``) and the keys of the
high-rate sample, whatever they are: the page draws whatever the schema frames name. A phase without
attitude control leaves out the attitude columns (their placeholders say nothing).

Frames (what ``LiveFeed.take`` returns): ``("phase", name, None)``, ``("schema", stream, (columns,
kept indices))``, ``("row", stream, values)``, ``("events", cycle, ((t_s, id, name, severity, text),
...))``; streams are ``"cycle"`` (one record per control cycle) and ``"hr"`` (one sample per drive tick).
"""
from __future__ import annotations

import logging
from collections import deque
from collections.abc import Mapping
from typing import Any

from rwdither.fsw.telemetry.channels import ATTITUDE_COLUMNS, record_columns
from rwdither.fsw.telemetry.recorder import cycle_row

log = logging.getLogger("rwdither.live")

#: frames the ring between the loop and the server holds (40 s of the bench's 100 Hz stream)
FEED_CAPACITY = 4096
#: columns that carry nothing in a phase without attitude control (placeholders)
ATTITUDE_ONLY = frozenset(ATTITUDE_COLUMNS) | {"att_err_x_rad", "att_err_y_rad", "att_err_z_rad"}


class LiveFeed:
    """The hand-off from the loop's thread to the server's: a bounded ring of frames.

    ``put`` never blocks: with the ring full the oldest frame is overwritten and counted in
    ``overflow``. ``take`` (the server's thread) removes and returns the frames waiting."""

    def __init__(self, capacity: int = FEED_CAPACITY) -> None:
        if capacity < 1:
            raise ValueError(f"capacity must be >= 1, got {capacity}")
        self.capacity = capacity
        self._ring: deque = deque(maxlen=capacity)
        self.published = 0          # frames put
        self.overflow = 0           # frames overwritten before the server took them

    def put(self, frame: tuple) -> None:
        if len(self._ring) >= self.capacity:
            self.overflow += 1
        self._ring.append(frame)
        self.published += 1

    def take(self, limit: int | None = None) -> list[tuple]:
        out: list[tuple] = []
        pop = self._ring.popleft
        try:
            for _ in range(self.capacity if limit is None else limit):
                out.append(pop())
        except IndexError:
            pass
        return out

    def __len__(self) -> int:
        return len(self._ring)


class LiveSink:
    """Publishes every cycle's record and events (``on_cycle``) and every drive tick's high-rate
    sample (``on_high_rate``) to ``feed``; ``phase_started(name)`` marks a new phase (a bench phase's
    name). On a bench: ``rig.sinks`` (``backends.bench.BenchPhase`` calls the three).

    It never raises into the loop: a failure is counted (``errors``) and logged once."""

    def __init__(self, feed: LiveFeed | None = None) -> None:
        self.feed = feed if feed is not None else LiveFeed()
        self.phase = ""
        self.errors = 0
        self._fsw: Any = None              # set once the phase's schema went out
        self._hr_keys: tuple | None = None

    def phase_started(self, phase: str) -> None:
        self.phase = phase
        self._fsw = None                   # the phase's first cycle sends its schema
        self._hr_keys = None
        self.feed.put(("phase", phase, None))

    def on_cycle(self, rec: Any) -> None:
        try:
            put = self.feed.put
            out = rec.outputs
            n = len(out.wheels)
            if self._fsw is None:             # the phase's first cycle: its schema
                self._fsw = True
                cols = record_columns(n)
                # a phase without attitude (the bench alone, no simulated vehicle) hides those channels
                hide = ATTITUDE_ONLY if rec.inputs.att is None else frozenset()
                put(("schema", "cycle", (cols, [k for k, c in enumerate(cols) if c not in hide])))
            put(("row", "cycle", cycle_row(rec, n)))
            if rec.events:
                put(("events", out.cycle, rec.events))
        except Exception:                     # noqa: BLE001 - the view must never stop the loop
            self._failed()

    def on_high_rate(self, sample: Mapping[str, Any]) -> None:
        try:
            keys = tuple(sample)
            if keys != self._hr_keys:
                self._hr_keys = keys
                self.feed.put(("schema", "hr", (list(keys), list(range(len(keys))))))
            self.feed.put(("row", "hr", tuple(sample.values())))
        except Exception:                     # noqa: BLE001 - the view must never stop the loop
            self._failed()

    def _failed(self) -> None:
        self.errors += 1
        if self.errors == 1:
            log.exception("live view: a frame could not be published (counted, the loop goes on)")

    def close(self) -> None:
        pass
