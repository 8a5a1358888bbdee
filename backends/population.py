"""Simulation populations flown compiled: every vehicle of a batch, many cycles per call (REQ SIM-POP-001).

``fly`` is ``fsw.loop.FlightLoop`` over a ``backends.sim.SimulationBackend``, cycle for cycle, in one
numba function: per tick, each vehicle's simulated tachs and attitude sensor are read, its flight
code runs, its commands go to the drives; then the batch's plant advances one period. The flight
code it runs is ``fsw.cycle.vehicle_cycle`` and the functions it calls (``fsw.cycle.CORE``), the
very functions ``FlightSoftware.step`` runs in CPython: they are registered with numba here
(``register_jitable``), never copied. The sensors are the simulation's own (``TachFormat.encode``'s
``encode_tach``, ``sim.spacecraft.measured_attitude``), their noise drawn by each vehicle's numpy
generator in the order the cycle-by-cycle path draws it; the plant is ``sim.kernels.run_vehicles``.

So a population flown here gives exactly the commands, status channels, events, truth and logs of
the same batch flown cycle by cycle (tests/test_population.py: every case of the embedded configs
and samples of every dispersion set). The flight code's ``FlightSoftware`` objects are handed their
final state, the events they emitted (through ``fsw.app.emit_core_events``: the same texts, counts
and throttles), and a ``LogSink``'s writers get the same rows, events and checkpoints.

Compiled once per machine: the kernel is cached on disk (numba ``cache=True``), and the cache is
keyed on the source of every module it compiles (``_SourcesStamp``), so a change to the flight
code recompiles it. With ``NUMBA_DISABLE_JIT=1`` the same functions run as Python, slowly, with
the same results.
"""
from __future__ import annotations

import hashlib
import os
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
from numba import njit
from numba.core import caching
from numba.extending import register_jitable
from rwdither.backends import population_log as plog
from rwdither.fsw import cycle as cy
from rwdither.fsw.app import FlightSoftware, emit_core_events
from rwdither.fsw.interfaces import WheelStatus, encode_tach
from rwdither.sim import kernels as K
from rwdither.sim import spacecraft as scm
from rwdither.sim import vehicle as vmod

for _f in (*cy.CORE, encode_tach, scm.measured_attitude, scm.round_half_even, vmod.small_angle_q):
    register_jitable(_f)

_DEPENDENCIES = [Path(__file__)] + [Path(m.__file__) for m in (cy, cy.adp, K, scm, vmod)] + [
    Path(cy.__file__).parent / "control" / f for f in ("attitude.py", "compensation.py", "limiter.py")] + [
    Path(cy.__file__).parent / "health" / "validator.py", Path(cy.__file__).parent / "interfaces.py"]


def _sources_stamp() -> tuple:
    h = hashlib.sha256()
    for p in sorted(_DEPENDENCIES):
        try:
            h.update(p.read_bytes())
        except OSError:
            h.update(str(p).encode())
    return (h.hexdigest(),)


class _SourcesStamp:
    """A numba cache locator for this module's kernel, stamped with the source of everything it
    compiles (numba's own stamp is this file's mtime and size only: an edit of the flight code
    would go on running the old compiled flight code)."""

    def get_source_stamp(self):
        return _sources_stamp()

    @classmethod
    def from_function(cls, py_func, py_file):
        if os.path.abspath(py_file) != os.path.abspath(__file__):
            return None
        return super().from_function(py_func, py_file)      # type: ignore[misc]


_LOCATORS = [type(f"Sources{c.__name__}", (_SourcesStamp, c), {})
             for c in (caching.UserProvidedCacheLocator, caching.InTreeCacheLocator, caching.UserWideCacheLocator)]
for _c in reversed(_LOCATORS):
    caching.CacheImpl._locator_classes.insert(0, _c)  # type: ignore[arg-type]

_ECAP = cy.event_capacity(3)
LOG_CHUNK = 8192                # ticks of a logged vehicle's rows held before they are written
PIPE_CHUNK = 3000               # ticks per kernel call while a thread writes the logs (the two overlap; a block
#                                 costs the encoder ~8 ms besides its rows, so not much smaller)
EV_ROW = 3 + cy.EV_LEN          # vehicle, tick, t_s, then the event's numbers
ADAPT_WHEEL = 1                 # the roll wheel (harness.simulation.ADAPT_WHEEL): its estimator channels are kept
_ADAPT_AT = cy.O_WHEELS + ADAPT_WHEEL * cy.OW_LEN + cy.OW_STATUS + WheelStatus._fields.index("adapt_coulomb_nm")


@njit(cache=True, nogil=True)       # other threads run while it flies (``rwdither sim`` imports its figures' library)
def _fly(kc0, k0, k1, t0_s, period_s, nsteps, h_s, x, plant_t, seq, vp, wp, u, stats, drift, drift_on,
         drift_factor, S, P, delay, pend, pend_ok, tach_sd, att_noisy, att_sd, quantum, rate_noisy, rate_sd, lsb, maxc,
         rounding, z, zp, keep_truth, tt, tx, tst, tcmd, rec_idx, rin, rout, rtot, rlag, adapt_idx, arows, evb, nev,
         ev_total, clk):
    """Ticks ``k0 .. k1 - 1`` of the batch -> the tick reached (short of ``k1`` when ``evb`` is full).
    ``z[i, zp[i]:]``: vehicle ``i``'s next standard normals; ``rin``/``rout``/``rtot`` rows from tick ``kc0``."""
    n = x.shape[0]
    IN = np.zeros(cy.I_WHEELS + 3 * cy.IW_LEN)
    OUT = np.zeros(cy.O_WHEELS + 3 * cy.OW_LEN)
    ecap = _ECAP
    E = np.zeros(cy.EV_LEN * ecap)
    for k in range(k0, k1):
        if nev[0] + n * ecap > evb.shape[0]:
            return k
        t_k = t0_s + k * period_s
        # the rate group on its SimClock (fsw.scheduler.RateGroup.wait_next, fsw.clock.SimClock)
        now = clk[0]
        if t_k > now:
            now = t_k
        lag = now - t_k
        tp = plant_t[0]
        sq = seq[0]
        if keep_truth:
            tt[k] = t_k
            tx[k] = x
        for i in range(n):
            for j in range(3):
                w = x[i, K.RW0 + j]
                if tach_sd[i] > 0.0:
                    w = w + (0.0 + tach_sd[i] * z[i, zp[i]])
                    zp[i] += 1
                c, sg = encode_tach(w, lsb[i], maxc[i], rounding[i])
                b = cy.I_WHEELS + j * cy.IW_LEN
                IN[b] = 1.0
                IN[b + 1] = 0.0
                IN[b + 2] = tp
                IN[b + 3] = c
                IN[b + 4] = sg
                IN[b + 5] = sq
                IN[b + 6] = 0.0
                IN[b + 7] = 0.0
            qx, qy, qz, qw = x[i, K.QX], x[i, K.QY], x[i, K.QZ], x[i, K.QW]
            wx, wy, wz = x[i, K.WX], x[i, K.WY], x[i, K.WZ]
            if att_noisy[i] or quantum[i] > 0.0 or rate_noisy[i]:
                n0 = n1 = n2 = r0 = r1 = r2 = 0.0
                if att_noisy[i]:
                    n0 = 0.0 + att_sd[i] * z[i, zp[i]]
                    n1 = 0.0 + att_sd[i] * z[i, zp[i] + 1]
                    n2 = 0.0 + att_sd[i] * z[i, zp[i] + 2]
                    zp[i] += 3
                if rate_noisy[i]:
                    r0 = 0.0 + rate_sd[i] * z[i, zp[i]]
                    r1 = 0.0 + rate_sd[i] * z[i, zp[i] + 1]
                    r2 = 0.0 + rate_sd[i] * z[i, zp[i] + 2]
                    zp[i] += 3
                qx, qy, qz, qw, wx, wy, wz = scm.measured_attitude(qx, qy, qz, qw, wx, wy, wz, att_noisy[i],
                                                                   quantum[i], rate_noisy[i], n0, n1, n2, r0, r1, r2)
            IN[cy.I_T] = t_k
            IN[cy.I_TIME_OK] = 1.0
            IN[cy.I_ATT] = 1.0
            IN[cy.I_ATT_OK] = 1.0
            IN[cy.I_ATT_T] = tp
            IN[cy.I_ATT_SEQ] = sq
            IN[cy.I_ATT_SHAPE] = 1.0
            IN[cy.I_Q] = qx
            IN[cy.I_Q + 1] = qy
            IN[cy.I_Q + 2] = qz
            IN[cy.I_Q + 3] = qw
            IN[cy.I_W] = wx
            IN[cy.I_W + 1] = wy
            IN[cy.I_W + 2] = wz
            IN[cy.I_REQ] = 0.0
            ne = cy.vehicle_cycle(S[i], P[i], IN, OUT, E)
            m = nev[0]
            for e in range(ne):
                evb[m, 0] = i
                evb[m, 1] = k
                evb[m, 2] = t_k
                for q in range(cy.EV_LEN):
                    evb[m, 3 + q] = E[e * cy.EV_LEN + q]
                m += 1
            nev[0] = m
            ev_total[i] += ne
            r = rec_idx[i]
            if r >= 0:
                rin[k - kc0, r] = IN
                rout[k - kc0, r] = OUT
                rtot[k - kc0, r] = ev_total[i]
                rlag[k - kc0] = lag
            a = adapt_idx[i]
            if a >= 0:
                for q in range(5):
                    arows[k, a, q] = OUT[_ADAPT_AT + q]
            for j in range(3):
                oc = cy.O_WHEELS + j * cy.OW_LEN
                if keep_truth:
                    tcmd[k, i, j] = OUT[oc + 1]
                if delay[i]:
                    ok = pend_ok[i, j]
                    cmd = pend[i, j].copy()
                    pend[i, j] = OUT[oc:oc + 8]
                    pend_ok[i, j] = True
                    if not ok:
                        continue
                else:
                    cmd = OUT[oc:oc + 8]
                on = cmd[3] != 0.0
                u[i, 0, j] = cmd[1] if on else 0.0
                d = on and cmd[4] != 0.0
                u[i, 1, j] = cmd[5] if d else 0.0
                u[i, 2, j] = cmd[6] if d else 0.0
                u[i, 3, j] = cmd[7] if d else 0.0
        if drift_on:
            tm = plant_t[0] + 0.5 * nsteps * h_s
            for i in range(n):
                f0 = 1.0 + drift[i, 0] * (tm - drift[i, 2])
                f1 = 1.0 + drift[i, 1] * (tm - drift[i, 2])
                g0 = f0 / drift_factor[i, 0]
                g1 = f1 / drift_factor[i, 1]
                for j in range(3):
                    wp[i, j, K.WP_B2] *= g0
                    wp[i, j, K.WP_D] *= g1
                drift_factor[i, 0] = f0
                drift_factor[i, 1] = f1
        K.run_vehicles(x, plant_t[0], h_s, nsteps, u, vp, wp, stats)
        plant_t[0] += nsteps * h_s
        seq[0] += 1
        clk[0] = now + period_s
        if keep_truth:
            tst[k] = stats
    return k1


def _noise_per_tick(c) -> int:
    s = c.sensors
    return 3 * (s.tach_noise_rad_s > 0.0) + 3 * (s.attitude_noise_rad > 0.0) + 3 * (s.rate_noise_rad_s > 0.0)


def state_array(fsws: Sequence[FlightSoftware]) -> np.ndarray:
    """The flight codes' states ``S`` as one float64 array (ints exact below 2**53)."""
    return np.array([[float(v) for v in f.S] for f in fsws])


def take_state(f: FlightSoftware, row: np.ndarray) -> None:
    """Hand a flight code the state a compiled flight left in ``row``, with its CPython types."""
    kinds = cy.state_kinds(f.n)
    f.S = [int(v) if k == "i" else (bool(v) if k == "b" else float(v)) for k, v in zip(kinds, row.tolist(),
                                                                                        strict=True)]


def fly(be, fsws: Sequence[FlightSoftware], logs: Sequence, adapt: Sequence[bool],
        progress: Callable[[int], None] | None = None, chunk: int = 0) -> tuple[list[list], list[np.ndarray | None]]:
    """Fly the batch of ``be`` (a fresh ``SimulationBackend``) for its ``n_cycles`` ticks with the
    flight codes ``fsws`` (three wheels each), compiled.

    ``logs[i]``: a ``LogSink`` for vehicle ``i`` or None (it gets every row, event and checkpoint the
    cycle-by-cycle loop would give it); ``adapt[i]``: keep the roll wheel's estimator channels.
    ``progress(ticks_done)`` is called between chunks of ``chunk`` ticks (0: a few per run).
    -> (each vehicle's events as ``(t_s, id, name, severity, text)``, each vehicle's estimator rows
    (ticks x 5) or None). ``be``'s truth, plant and the flight codes end where the loop would leave them."""
    sc = be.sc
    pl = sc.plant
    n = be.n
    cl = be.configs
    if any(f.n != 3 for f in fsws) or len(fsws) != n:
        raise ValueError("a compiled population flies three wheels per vehicle, one flight code each")
    n_cycles = be.n_cycles
    period_s = 1.0 / be.rate_hz
    nsteps, h_s = pl.steps_for(period_s)
    S = state_array(fsws)
    P = np.array([[float(v) for v in f.P] for f in fsws])
    plant_t = np.array([pl.t_s])
    clk = np.array([be.clock.now_s()])
    seq = np.array([sc.seq], np.int64)
    drift_on = pl.drift is not None
    drift = pl.drift if drift_on else np.zeros((n, 3))
    delay = np.array(sc.delay, np.bool_)
    pend = np.zeros((n, 3, 8))
    pend_ok = np.zeros((n, 3), np.bool_)
    fmt = sc.fmt
    tach_sd = np.array([c.sensors.tach_noise_rad_s for c in cl])
    att_sd = np.array([c.sensors.attitude_noise_rad for c in cl])
    rate_sd = np.array([c.sensors.rate_noise_rad_s for c in cl])
    quantum = np.array([c.sensors.attitude_quantum_rad for c in cl])
    lsb = np.array([f.lsb_rad_s for f in fmt])
    maxc = np.array([f.max_counts for f in fmt], np.int64)
    rounding = np.array([f.quantization == "round" for f in fmt], np.bool_)
    per_tick = [_noise_per_tick(c) for c in cl]
    rec = [i for i in range(n) if logs[i] is not None]
    rec_idx = np.full(n, -1, np.int64)
    rec_idx[rec] = np.arange(len(rec))
    ad = [i for i in range(n) if adapt[i]]
    adapt_idx = np.full(n, -1, np.int64)
    adapt_idx[ad] = np.arange(len(ad))
    arows = np.zeros((n_cycles, max(len(ad), 1) if ad else 0, 5))
    ev_total = np.array([f.events.total for f in fsws], np.int64)
    events: list[list] = [[] for _ in range(n)]
    keep = be.keep_truth
    if keep:
        while len(be._t) < n_cycles:
            be._grow()
    tt, tx, tst, tcmd = (be._t, be._x, be._st, be._cmd) if keep else (np.zeros(1), np.zeros((1, n, 15)),
                                                                        np.zeros((1, n, 12)), np.zeros((1, n, 3)))
    # a few chunks a run (progress between them); a logged run in chunks of up to LOG_CHUNK ticks (its
    # rows are kept for a chunk, then written as one block); a chunk also ends where a log's checkpoint
    # is due (its snapshot is the flight state after that record)
    step = chunk if chunk > 0 else (min(n_cycles, LOG_CHUNK) if rec else max(1, -(-n_cycles // 10)))
    evb = np.zeros((max(4096, 4 * n * cy.event_capacity(3)), EV_ROW))
    base_cycle = [f.cycle for f in fsws]
    cps = [(i, s.checkpoint_writer) for i, s in enumerate(logs) if s is not None and s.checkpoint_writer is not None]
    cp0 = {i: cw.records for i, cw in cps}
    # a logged flight whose rows are not held writes its files on a thread of their own while the kernel
    # flies on, in smaller chunks so that the two overlap
    bw = plog.BlockWriter() if rec and not plog.holding() else None
    if bw is not None and chunk <= 0:
        step = min(step, PIPE_CHUNK)
    k = 0
    try:
        k = _chunks(k, n_cycles, step, cps, cp0, n, per_tick, sc, rec, be, period_s, nsteps, h_s, pl, plant_t,
                    seq, drift, drift_on, S, P, delay, pend, pend_ok, tach_sd, att_sd, quantum, rate_sd, lsb, maxc,
                    rounding, keep, tt, tx, tst, tcmd, rec_idx, adapt_idx, arows, evb, ev_total, clk, fsws, events,
                    logs, base_cycle, bw, progress)
    except BaseException:
        if bw is not None:
            bw.close(raise_error=False)     # the rows flown are written; the error on its way stays the one raised
        raise
    if bw is not None:
        bw.close()
    pl.t_s = float(plant_t[0])
    sc.seq = int(seq[0])
    be._k = n_cycles
    be.clock.sleep_until(float(clk[0]))         # the SimClock where the loop's rate group leaves it
    return events, [arows[:, adapt_idx[i]].copy() if adapt[i] else None for i in range(n)]


def _chunks(k, n_cycles, step, cps, cp0, n, per_tick, sc, rec, be, period_s, nsteps, h_s, pl, plant_t, seq, drift,
            drift_on, S, P, delay, pend, pend_ok, tach_sd, att_sd, quantum, rate_sd, lsb, maxc, rounding, keep, tt,
            tx, tst, tcmd, rec_idx, adapt_idx, arows, evb, ev_total, clk, fsws, events, logs, base_cycle, bw,
            progress) -> int:
    """``fly``'s chunks of ticks from ``k`` to ``n_cycles``: the kernel, then the chunk's events, rows
    and checkpoints handed to the flight codes and the logs (through ``bw``, when given) -> ticks flown."""
    while k < n_cycles:
        if bw is not None:
            bw.raise_error()                # a log that cannot be written stops the run, as in the loop
        k1 = min(n_cycles, k + step)
        for i, cw in cps:
            r = cp0[i] + k
            k1 = min(k1, k + (cw.every - r % cw.every))
        nk = k1 - k
        z = np.zeros((n, max(max(per_tick), 1) * nk))
        for i in range(n):
            if per_tick[i]:
                z[i, :per_tick[i] * nk] = sc.rng[i].standard_normal(per_tick[i] * nk)
        zp = np.zeros(n, np.int64)
        rin = np.zeros((nk, len(rec), cy.input_len(3)))
        rout = np.zeros((nk, len(rec), cy.output_len(3)))
        rtot = np.zeros((nk, len(rec)), np.int64)
        rlag = np.zeros(nk)
        kc0 = k
        ticks_handed = [0] * len(rec)
        while k < k1:
            nev = np.zeros(1, np.int64)
            k = _fly(kc0, k, k1, be.t0_s, period_s, nsteps, h_s, pl.x, plant_t, seq, pl.vp, pl.wp, sc.u, pl.stats,
                     drift, drift_on, pl._drift_factor, S, P, delay, pend, pend_ok, tach_sd, att_sd > 0.0, att_sd,
                     quantum, rate_sd > 0.0, rate_sd, lsb, maxc, rounding, z, zp, keep, tt, tx, tst, tcmd, rec_idx,
                     rin, rout, rtot, rlag, adapt_idx, arows, evb, nev, ev_total, clk)
            evw = _hand_events(fsws, evb, int(nev[0]), events, logs, base_cycle)
            for r, i in enumerate(rec):         # the rows of the ticks the events belong to come first
                if bw is not None and k - kc0 > ticks_handed[r]:
                    a = ticks_handed[r]
                    bw.submit(logs[i], plog.write_rows, logs[i], rin[a:k - kc0, r], rout[a:k - kc0, r],
                              rtot[a:k - kc0, r], rlag[a:k - kc0])
                    ticks_handed[r] = k - kc0
            for i, cycle, recs in evw:
                ew = logs[i].event_writer
                if bw is not None:
                    bw.submit(logs[i], ew.write_events, cycle, recs)
                else:
                    ew.write_events(cycle, recs)
        if bw is None:
            for r, i in enumerate(rec):
                _write_rows(logs[i], rin[:, r], rout[:, r], rtot[:, r], rlag)
        for i in range(n):
            take_state(fsws[i], S[i])
        for i, cw in cps:
            cw.records = cp0[i] + k
            if cw.records % cw.every == 0:
                args = (cw.records, be.t0_s + (k - 1) * period_s, fsws[i].snapshot())
                if bw is not None:
                    bw.submit(logs[i], cw.write, *args)
                else:
                    cw.write(*args)
        if progress is not None:
            progress(k)
    return k


def _hand_events(fsws, evb: np.ndarray, nev: int, events: list[list], logs: Sequence, base_cycle: list) -> list:
    """The compiled flight's events into each flight code's event log (counts and throttles as the
    flight code keeps them), then to the vehicle's event list; -> what the logs' event writers are to
    write, per tick: (vehicle, cycle, event records)."""
    out: list = []
    if not nev:
        return out
    rows = evb[:nev]
    for i, f in enumerate(fsws):
        mine = rows[rows[:, 0] == i]
        if not len(mine):
            continue
        log = f.events
        limit = f.tables.controller.torque_limit_nm
        ew = logs[i] is not None and logs[i].event_writer is not None
        ticks = mine[:, 1]
        starts = np.flatnonzero(np.r_[True, ticks[1:] != ticks[:-1]])
        for a, b in zip(starts, [*starts[1:], len(mine)], strict=True):
            these = mine[a:b]
            emit_core_events(log, float(these[0, 2]), these[:, 3:].ravel().tolist(), len(these), limit, None)
            recs = log.drain()
            if recs:
                events[i] += recs
                if ew:
                    out.append((i, base_cycle[i] + int(these[0, 1]), recs))
    return out


def _write_rows(sink, rin: np.ndarray, rout: np.ndarray, rtot: np.ndarray, rlag: np.ndarray) -> None:
    """A log sink's rows of the ticks flown, as ``fsw.telemetry.recorder.record_row`` makes them:
    written now, or held for the caller to write (``population_log.held_rows``)."""
    if len(rin):
        plog.hand_rows(sink, rin, rout, rtot, rlag)
