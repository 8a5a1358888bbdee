"""Simulation runs: N vehicles, each flown by its own flight code, through the one loop (REQ SIM-001)."""
from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np
from rwdither.analysis.metrics import crossing_metrics
from rwdither.backends.sim import SimulationBackend
from rwdither.fsw.app import FlightSoftware, FlightTables
from rwdither.fsw.clock import SimClock
from rwdither.fsw.config import Config
from rwdither.fsw.interfaces import WheelStatus
from rwdither.fsw.loop import FlightLoop, paused_gc
from rwdither.fsw.telemetry.recorder import LogSink, RecordSink, cycle_row, record_columns
from rwdither.sim.truth import RunResult

#: the per-run columns of an adaptive case (``adaptive_metrics``; NaN for a case without the estimator)
ADAPT_METRICS = ("adapt_coulomb_nm_at_crossing", "adapt_viscous_nm_s_rad_at_crossing", "adapt_coulomb_err_at_crossing",
                 "adapt_viscous_err_at_crossing", "adapt_coulomb_nm_final", "adapt_viscous_nm_s_rad_final",
                 "adapt_coulomb_err_final", "adapt_viscous_err_final")
ADAPT_WHEEL = 1                     # the roll wheel: the one that crosses zero
_A0 = WheelStatus._fields.index("adapt_coulomb_nm")
# WheelStatus: adapt_coulomb_nm .. adapt_status (backends.population keeps the same channels)
_ADAPT_FIELDS = slice(_A0, _A0 + 5)


class _AdaptSink:
    """Keeps the roll wheel's estimator channels of every cycle (estimates, 1-sigma, status)."""

    def __init__(self) -> None:
        self.rows: list[tuple] = []

    def on_cycle(self, rec) -> None:
        self.rows.append(rec.outputs.wheels[ADAPT_WHEEL][_ADAPT_FIELDS])


def true_friction(cfg: Config, t_s) -> tuple:
    """The simulated wheel's beta2 and D at ``t_s`` (with ``wheel.beta2_drift`` / ``viscous_drift``:
    linear over the run, as ``sim.vehicle.VehiclePlant`` applies them)."""
    w, sc = cfg.wheel, cfg.scenario
    x = (np.asarray(t_s, float) - sc.t0_s) / sc.duration_s
    return w.beta2_nm * (1.0 + w.beta2_drift * x), w.viscous_nm_s_rad * (1.0 + w.viscous_drift * x)


def adaptive_metrics(r: RunResult, rows: list[tuple] | None) -> dict:
    """The estimates at the crossing (the values frozen through it) and at the end, and their
    relative errors against the simulated wheel's truth at those times; NaN without the estimator."""
    if not rows:
        return dict.fromkeys(ADAPT_METRICS, float("nan"))
    a = np.asarray(rows, float)
    tc = r.metrics.get("crossing_t_s")
    k = min(int(np.searchsorted(r.t_s, tc)), len(a) - 1) if tc is not None else len(a) - 1
    out: dict[str, float] = {}
    for keys, j in ((ADAPT_METRICS[:4], k), (ADAPT_METRICS[4:], len(a) - 1)):     # at the crossing, at the end
        b2, d = true_friction(r.config, r.t_s[j])
        out.update(zip(keys, (float(a[j, 0]), float(a[j, 1]), float(a[j, 0] / b2 - 1.0),
                              float(a[j, 1] / d - 1.0) if d > 0 else float("nan")), strict=True))
    return out


class _EventSink:
    """Keeps every event of a vehicle's run (each cycle's, as the loop hands them on)."""

    def __init__(self) -> None:
        self.events: list[tuple] = []

    def on_cycle(self, rec) -> None:
        if rec.events:
            self.events += rec.events


class _DictSink:
    """Adapts a ``callable(record_dict)`` to the loop's sink interface."""

    def __init__(self, fn: Callable[[dict], None], n_wheels: int = 3) -> None:
        self.fn = fn
        self.n = n_wheels
        self.columns = record_columns(n_wheels)

    def on_cycle(self, rec) -> None:
        self.fn(dict(zip(self.columns, cycle_row(rec, self.n), strict=False)))


def simulation_loop(configs: Config | list[Config], sinks: Sequence[Sequence] | None = None,
                    keep_truth: bool = True) -> tuple[FlightLoop, SimulationBackend]:
    """The loop and backend of a batch (all configs share rate, duration and t0)."""
    cl = configs if isinstance(configs, list) else [configs]
    be = SimulationBackend(cl, keep_truth=keep_truth)
    fsws = [FlightSoftware(FlightTables.from_config(c), 3) for c in cl]
    loop = FlightLoop(fsws, be, be.clock, be.rate_hz, t0_s=be.t0_s,
                      sinks=sinks if sinks is not None else [[] for _ in cl])
    return loop, be


def flight_loop(cfg: Config, backend, t0_s: float = 0.0, sinks: Sequence | None = None) -> FlightLoop:
    """One vehicle's flight code (``cfg``'s tables, three wheels) around any ``backend``, on a
    ``SimClock`` from ``t0_s`` (a benchmark's own plant, a replay)."""
    return FlightLoop(FlightSoftware(FlightTables.from_config(cfg), 3), backend, SimClock(t0_s),
                      cfg.controller.rate_hz, t0_s=t0_s, sinks=sinks)


def compilable(sinks: Sequence[Sequence] | None, keep_records: bool = False, record_sink=None) -> bool:
    """Whether ``run`` flies a batch with these sinks compiled (``backends.population``): nothing kept
    per record, and at most one ``LogSink`` (keeping no records) per vehicle; any other sink needs
    the cycle-by-cycle loop."""
    if keep_records or record_sink:
        return False
    return all(len(p) <= 1 and all(type(s) is LogSink and not s.keep for s in p) for p in (sinks or ()))


def run(configs: Config | list[Config], *, keep_records: bool = False,
        progress: Callable[[float, float], None] | None = None,
        record_sink: list[Callable[[dict], None]] | None = None,
        sinks: Sequence[Sequence] | None = None, compiled: bool | None = None) -> list[RunResult]:
    """Run N scenarios in lockstep (all must share rate, duration and plant step) -> one result each.

    ``sinks[i]``: loop sinks of vehicle ``i`` (e.g. a ``LogSink``); ``record_sink[i]``: a callable given
    each record as a dict; ``keep_records``: keep every record in the result. Every event is kept
    in the result (the loop hands each cycle's events to all of a vehicle's sinks; one keeps them).

    ``compiled``: fly the batch compiled (``backends.population``: the same flight code, bit for
    bit, many cycles per call) or through ``FlightLoop`` cycle by cycle; None (the default): compiled
    whenever the sinks allow it (``compilable``).
    """
    cl = configs if isinstance(configs, list) else [configs]
    n = len(cl)
    if compiled is None:
        compiled = compilable(sinks, keep_records, record_sink)
    elif compiled and not compilable(sinks, keep_records, record_sink):
        raise ValueError("a compiled population takes at most one LogSink per vehicle and keeps no records")
    if compiled:
        return _run_compiled(cl, sinks, progress)
    per = [list(s) for s in sinks] if sinks is not None else [[] for _ in range(n)]
    keepers = []
    adapt = [_AdaptSink() if c.compensation.adaptive.enabled else None for c in cl]
    events = [_EventSink() for _ in range(n)]
    for i in range(n):
        per[i].append(events[i])
        if adapt[i] is not None:
            per[i].append(adapt[i])
        if record_sink:
            per[i].append(_DictSink(record_sink[i]))
        if keep_records:
            k = RecordSink(3, events=False)
            per[i].append(k)
            keepers.append(k)
    loop, be = simulation_loop(cl, per)
    duration_s = cl[0].scenario.duration_s
    every = max(1, be.n_cycles // 50)
    period = loop.period_s

    def tick(k: int, t_k: float) -> None:
        if progress and (k % every == 1 % every or k == be.n_cycles):
            progress(t_k + period - be.t0_s, duration_s)
    with paused_gc():
        loop.run(be.n_cycles, tick if progress else None)
    rec = be.recorder()
    results = [rec.result(i, cl[i], keepers[i].records if keep_records else [], events[i].events)
               for i in range(n)]
    return _finish(results, [a.rows if a is not None else None for a in adapt])


def _finish(results: list[RunResult], adapt_rows: list) -> list[RunResult]:
    for r, rows in zip(results, adapt_rows, strict=True):
        r.metrics = crossing_metrics(r)
        r.metrics.update(adaptive_metrics(r, rows if rows is not None and len(rows) else None))
        if rows is not None and len(rows):
            # the roll wheel's estimator channels per cycle, for the figures (tools.plots)
            r.metrics["adaptive_series"] = np.asarray(rows, float)
    return results


def _run_compiled(cl: list[Config], sinks: Sequence[Sequence] | None,
                  progress: Callable[[float, float], None] | None) -> list[RunResult]:
    """``run`` of a batch flown compiled (``backends.population.fly``)."""
    from rwdither.backends import population
    n = len(cl)
    be = SimulationBackend(cl)
    fsws = [FlightSoftware(FlightTables.from_config(c), 3) for c in cl]
    logs = [(list(sinks[i])[0] if sinks is not None and list(sinks[i]) else None) for i in range(n)]
    duration_s = cl[0].scenario.duration_s
    period = 1.0 / be.rate_hz
    tick = (lambda k: progress(k * period, duration_s)) if progress else None
    events, rows = population.fly(be, fsws, logs, [c.compensation.adaptive.enabled for c in cl], progress=tick)
    rec = be.recorder()
    results = [rec.result(i, cl[i], [], events[i]) for i in range(n)]
    return _finish(results, [list(map(tuple, r.tolist())) if r is not None else None for r in rows])
