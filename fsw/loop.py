"""The one control loop (REQ LOOP-001): the only caller of ``FlightSoftware.step``.

Every backend (batched simulation, bench in lockstep or real time, hardware in the loop, telemetry-log
replay, raw CAN-log replay, tach-CSV import) is flown by ``FlightLoop``; a new backend is a new class,
never a new loop. One cycle::

    k, t_k = rate_group.wait_next()                   # absolute deadline; slips counted, never burst
    for each flight instance i (a simulation batch flies N vehicles, each its own flight code):
        inputs  = backend.sample(i, t_k)               # CycleInputs: tach, attitude, torque, faults
        outputs = fsw[i].step(inputs)                  # CycleOutputs: commands + status
        backend.apply(i, outputs)                      # commands to the drives (clamped again there)
        record  = CycleRecord(inputs, outputs, slips, lag, events drained, state)   # the loop's own
        sink.on_cycle(record)                          # telemetry, events, metrics (none: nothing built)
    backend.advance(t_k, period)                       # lockstep: step the plant / devices; real time: wait

A backend may serve its own cycle time in ``inputs.t_s`` (a replay serves the logged one, a bench its
drive-tick time), and its own timing (``timing(i, slips, lag_s)``: a replay serves the logged slips and
lag); the rate group only paces the loop. Sinks never see the flight code: the record the loop builds
carries the cycle's events (drained from the flight code by the loop, so every sink sees all of them)
and a read-only snapshot accessor for checkpoints. An instance without sinks keeps its events in the
flight code (nothing is built). ``backend.done`` ends the run early (end of a
log, a stop condition, a latched backend fault).
"""
from __future__ import annotations

import contextlib
import gc
from collections.abc import Callable, Iterator, Sequence
from typing import Any, Protocol

from rwdither.fsw.app import FlightSoftware
from rwdither.fsw.clock import Clock
from rwdither.fsw.interfaces import CycleInputs, CycleOutputs, CycleRecord
from rwdither.fsw.scheduler import RateGroup


class Backend(Protocol):
    """What the loop needs of a world: samples in, commands out, time forward."""

    done: bool

    def sample(self, i: int, t_s: float) -> CycleInputs: ...

    def apply(self, i: int, outputs: CycleOutputs) -> None: ...

    def advance(self, t_s: float, period_s: float) -> None: ...


class Sink(Protocol):
    """Observes every cycle (telemetry recorder, event writer, metrics) through the loop's record."""

    def on_cycle(self, record: CycleRecord) -> None: ...


_tn: Any = tuple.__new__     # a NamedTuple built in C from all its fields in order (fsw.app, "Speed")


class FlightLoop:
    """Flies ``fsws`` (one per vehicle of the backend) at the rate group's rate.

    ``sinks[i]`` are the sinks of flight instance ``i`` (a sequence per instance, or one sequence for
    a single instance). ``on_cycle(k, t_k)`` is called after each cycle (progress reporting).
    """

    def __init__(self, fsws: FlightSoftware | Sequence[FlightSoftware], backend: Backend, clock: Clock,
                 rate_hz: float, t0_s: float | None = None, sinks: Sequence | None = None) -> None:
        self.rate_group = RateGroup(clock, rate_hz, t0_s=t0_s)
        self.cycles = 0
        self.switch(fsws, backend, sinks)

    def switch(self, fsws: FlightSoftware | Sequence[FlightSoftware], backend: Backend,
               sinks: Sequence | None = None, rate_hz: float | None = None) -> None:
        """Fly ``fsws`` against ``backend`` from the next cycle on (a bench phase switched in at a
        cycle boundary: the loop, its tick and its cycle count go on)."""
        self.fsws = [fsws] if isinstance(fsws, FlightSoftware) else list(fsws)
        self.backend = backend
        self.period_s = self.rate_group.period_s if rate_hz is None else 1.0 / rate_hz
        n = len(self.fsws)
        if sinks is None:
            self.sinks: list[list[Any]] = [[] for _ in range(n)]
        elif n == 1 and sinks and not isinstance(sinks[0], (list, tuple)):
            self.sinks = [list(sinks)]
        else:
            self.sinks = [list(s) for s in sinks]
        if len(self.sinks) != n:
            raise ValueError(f"{len(self.sinks)} sink lists for {n} flight instances")
        self.last_outputs: list[CycleOutputs | None] = [None] * n
        # a backend that serves logged timing (a replay): timing(i, slips, lag_s) -> (slips, lag_s)
        self._timing: Callable[[int, int, float], tuple[int, float]] | None = getattr(backend, "timing", None)

    def cycle(self) -> float:
        """One control cycle of every flight instance, then the world over one period; -> t_k."""
        rg = self.rate_group
        _, t_k = rg.wait_next()
        self.cycle_at(t_k, rg.slips, rg.lag_s)
        return t_k

    def cycle_at(self, t_k: float, slips: int = 0, lag_s: float = 0.0) -> None:
        """The cycle due at ``t_k`` when a tick source outside the loop keeps the time (the bench's
        ``RateGroupDriver`` calls it every N-th drive tick): ``slips`` and ``lag_s`` are its count."""
        be = self.backend
        sample, apply, timing = be.sample, be.apply, self._timing
        for i, fsw in enumerate(self.fsws):
            inp = sample(i, t_k)
            out = fsw.step(inp)
            apply(i, out)
            self.last_outputs[i] = out
            sinks = self.sinks[i]
            if sinks:
                ev = fsw.events
                evs = tuple(ev.drain()) if ev.records else ()
                sl, lag = timing(i, slips, lag_s) if timing is not None else (slips, lag_s)
                rec = _tn(CycleRecord, (inp, out, sl, lag, evs, fsw.snapshot))
                for s in sinks:
                    s.on_cycle(rec)
        be.advance(t_k, self.period_s)
        self.cycles += 1

    def run(self, n_cycles: int, on_cycle: Callable[[int, float], None] | None = None) -> int:
        """Up to ``n_cycles`` cycles (fewer if the backend is done); -> cycles run."""
        be = self.backend
        k = 0
        while k < n_cycles and not be.done:
            t_k = self.cycle()
            k += 1
            if on_cycle is not None:
                on_cycle(k, t_k)
        return k


@contextlib.contextmanager
def paused_gc() -> Iterator[None]:
    """Pause Python's cyclic garbage collector for a lockstep run (simulation, replay).

    The loop's messages are tuples that hold no reference cycles, so reference counting frees them;
    but a run that keeps its records grows the heap by a few objects a cycle, and every collection
    pass walks all of them: on a 24 h replay that costs more than the flight code. Not for real-time
    runs against devices, whose driver threads may make cyclic garbage."""
    was = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if was:
            gc.enable()
