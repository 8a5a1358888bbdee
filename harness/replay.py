"""Replay composition: the one loop built around a replay backend (``backends.replay``).

``replay_log`` flies a fresh flight code over a telemetry log's inputs; ``replay_outputs`` does it
keeping only the outputs, in pieces from the log's checkpoints on several cores; ``replay_can`` runs
a raw CAN log through the CAN driver (listen-only) and a one-wheel flight code; ``replay_tach_csv``
a plain tach CSV through one wheel's compensation. What they return is ``ground.replay``'s.
"""
from __future__ import annotations

import os
import sys
import time
from collections.abc import Mapping

import numpy as np
from rwdither.ground.replay import (
    CanReplayRun,
    OutputRun,
    Piece,
    ReplayInputError,
    ReplayRun,
    _collect,
    _DecodedStats,
    _same_state,
    piece_bounds,
)


def _replay_setup(log_data, cfg, n_wheels, attitude, initial_state):
    """The backend, the flight code (restored to the log's hand-over state) and the wheel count."""
    from rwdither.backends.replay import ReplayBackend, wheel_count
    from rwdither.fsw.app import FlightSoftware, FlightTables
    from rwdither.ground.logs import ReplayError

    n = n_wheels if n_wheels is not None else wheel_count(log_data)
    if attitude is None:
        attitude = log_data.meta.get("attitude", True) is not False
    be = ReplayBackend(log_data, n, request_inputs=not attitude, torque_limit_nm=cfg.controller.torque_limit_nm)
    tables = FlightTables.from_config(cfg, attitude=attitude)
    fsw = FlightSoftware(tables, n)
    state = initial_state if initial_state is not None else log_data.meta.get("initial_state")
    if state is not None:
        try:
            fsw.restore(state)
        except ValueError as e:
            raise ReplayError(f"{log_data.path}:2: meta initial_state: {e}") from None
    return be, fsw, tables, n


def _fly(fsw, be, cfg, sinks: list) -> None:
    """The one loop over the backend's records (from its cursor to its ``end``)."""
    from rwdither.fsw.clock import SimClock
    from rwdither.fsw.loop import FlightLoop, paused_gc

    t_first = be.times_s[be.k + 1]
    loop = FlightLoop(fsw, be, SimClock(t_first), cfg.controller.rate_hz, t0_s=t_first, sinks=sinks)
    with paused_gc():
        loop.run(be.end - be.k - 1)


def replay_log(log_data, cfg, *, n_wheels: int | None = None, realtime: bool = False,
               attitude: bool | None = None, initial_state: dict | None = None,
               sinks: tuple = ()) -> ReplayRun:
    """Run a fresh ``FlightSoftware`` built from ``cfg`` over a telemetry log's inputs (REQ RPL-002).

    ``attitude`` None: from the meta (``"attitude": false`` = a torque-profile log whose logged
    ``request_nm_i`` are inputs). ``initial_state`` (default: the meta's ``"initial_state"``, which a
    warm-started or hardware-in-the-loop phase logs) is the flight code's state at hand-over: the
    fresh flight code restores it first, so the replay starts where the logged flight code started.
    ``realtime`` paces cycle k at ``t_k - t_0`` seconds after the start; otherwise cycles run back to
    back. The one loop (``fsw.loop.FlightLoop``) flies it; the records are kept as rows. ``sinks``
    see every cycle too (e.g. a ``CheckpointSink``).
    """
    from rwdither.fsw.clock import MonotonicClock
    from rwdither.fsw.telemetry.recorder import CycleSink

    be, fsw, _, n = _replay_setup(log_data, cfg, n_wheels, attitude, initial_state)
    if realtime:
        be.wall = MonotonicClock()
    sink = CycleSink(n)
    t0 = time.perf_counter()
    _fly(fsw, be, cfg, [sink, *sinks])
    return ReplayRun(sink, be, time.perf_counter() - t0)


def _run_piece(fsw, be, cfg, n: int, first: int, end: int, outputs: np.ndarray) -> tuple[dict, list, dict]:
    """Fly records ``first .. end - 1`` into ``outputs[first:end]``; -> final state, events, counters."""
    from rwdither.fsw.telemetry.recorder import OutputSink

    be.seek(first, end)
    sink = OutputSink(n)
    _fly(fsw, be, cfg, [sink])
    if len(sink.rows) != end - first:
        raise RuntimeError(f"piece {first}..{end - 1}: {len(sink.rows)} cycles flown")
    outputs[first:end] = np.array(sink.rows, dtype=np.float64).reshape(len(sink.rows), outputs.shape[1])
    return fsw.snapshot(), sink.cycle_events, dict(be.counters)


def _fork_piece(fsw_factory, be, cfg, n, first, end, state, outputs):
    """A forked process that flies one piece from ``state``; -> (pid, read end of its result pipe)."""
    import pickle
    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:                                    # the child: fly, report, leave without cleanup
        try:
            os.close(r)
            try:
                fsw = fsw_factory()
                fsw.restore(state)
                res: dict = {"result": _run_piece(fsw, be, cfg, n, first, end, outputs)}
            except BaseException as e:              # noqa: BLE001 (reported to the parent, which reruns)
                res = {"error": f"{type(e).__name__}: {e}"}
            data = pickle.dumps(res, protocol=pickle.HIGHEST_PROTOCOL)
            view = memoryview(data)
            while view:
                view = view[os.write(w, view):]
            os.close(w)
        finally:
            os._exit(0)
    os.close(w)
    return pid, r


def replay_outputs(log_data, cfg, *, n_wheels: int | None = None, attitude: bool | None = None,
                   initial_state: dict | None = None, checkpoints: Mapping[int, dict] | None = None,
                   jobs: int = 1, piece_timeout_s: float | None = None) -> OutputRun:
    """``replay_log`` keeping only the outputs and events, in up to ``jobs`` pieces run at once.

    ``checkpoints`` (``{record: state}``, from ``fsw.telemetry.checkpoints.read_checkpoints``) say
    where a piece may start. Piece 0 runs here from the log's start; each other piece in a forked
    process (Linux), from its checkpoint. A piece counts only when the piece before it ended in
    exactly its checkpointed state: then the pieces together are, bit for bit, the replay from the
    start. Where that fails (a stale, edited or corrupt checkpoint; a changed flight code whose
    state drifts; a failed or hung process, past ``piece_timeout_s``, default 3x this process's own
    piece + 60 s), everything from that piece on is replayed here from the verified state. Without
    checkpoints, with ``jobs`` 1 or off Linux, it is one piece.
    """
    be, fsw, tables, n = _replay_setup(log_data, cfg, n_wheels, attitude, initial_state)
    from rwdither.fsw.app import FlightSoftware
    from rwdither.fsw.telemetry.channels import output_columns

    n_rec = be.n_cycles
    cps = dict(checkpoints or {})
    firsts = piece_bounds(n_rec, cps, jobs if sys.platform.startswith("linux") else 1)
    bounds = list(zip(firsts, firsts[1:] + [n_rec], strict=False))
    n_out = len(output_columns(n))
    t0 = time.perf_counter()
    if len(bounds) > 1:
        import mmap
        buf = mmap.mmap(-1, max(1, n_rec * n_out * 8))          # anonymous, shared with the children
        outputs = np.frombuffer(buf, dtype=np.float64, count=n_rec * n_out).reshape(n_rec, n_out)
    else:
        outputs = np.empty((n_rec, n_out))
    factory = lambda: FlightSoftware(tables, n)                 # noqa: E731
    procs = {j: _fork_piece(factory, be, cfg, n, a, b, cps[a], outputs) for j, (a, b) in enumerate(bounds) if j}
    try:
        pieces = [Piece(a, b, "child" if j else "here") for j, (a, b) in enumerate(bounds)]
        state, events, counters = _run_piece(fsw, be, cfg, n, *bounds[0], outputs)
        pieces[0].done_s = time.perf_counter() - t0
        total = dict(counters)
        deadline = time.monotonic() + (piece_timeout_s if piece_timeout_s is not None
                                       else 3 * pieces[0].done_s + 60.0)
        for j in range(1, len(bounds)):
            pc = pieces[j]
            res, why = _collect(*procs.pop(j), deadline)
            pc.done_s = time.perf_counter() - t0
            pc.verified = _same_state(state, cps[pc.first])
            if not pc.verified:
                res, why = None, "the piece before it did not end in the checkpointed state"
            if res is None:                          # from here on, one piece replayed here
                for pid, fd in procs.values():
                    _collect(pid, fd, 0.0)           # stopped
                procs.clear()
                fsw = factory()
                fsw.restore(state)
                res = _run_piece(fsw, be, cfg, n, pc.first, n_rec, outputs)
                pc.rerun, pc.why, pc.end, pc.where = True, why, n_rec, "here"
                pc.done_s = time.perf_counter() - t0
                del pieces[j + 1:]
            state, evs, cnt = res
            events += evs
            for k, v in cnt.items():
                total[k] = total.get(k, 0) + v
            if pc.rerun:
                break
    finally:
        for pid, fd in procs.values():              # only after an exception here (Ctrl-C)
            _collect(pid, fd, 0.0)
    return OutputRun(outputs, n, events, total, time.perf_counter() - t0, pieces)


def replay_can(path, cfg, params=None, *, channel: str | None = None, realtime: bool = False,
               request=None, wait_s: float = 5.0, other_nodes=()) -> CanReplayRun:
    """A raw CAN log through the CAN driver and the flight code (REQ RPL-006).

    ``ground.can_logs.CanLogPlayer`` sends the logged frames, in order, stamped with their logged
    times (mission time 0 at the log's first frame), onto a python-can ``virtual`` bus on
    ``channel`` (default: a new unique one), where ``drivers.can_decoder.ListenOnlyCanWheel(params)``
    decodes them with the live driver's TPDO1 / EMCY / heartbeat handling. A ``SimClock`` follows the
    logged timeline. Control cycle ``j`` is at ``t_j = t_sync0 + j / controller.rate_hz`` (the
    first SYNC is the first drive cycle; cycles up to the last SYNC): every frame up to half a
    drive period after ``t_j`` is sent and handled first (so the TPDO1 answering the SYNC at
    ``t_j`` is in, the next SYNC is not, as on the bench), then a one-wheel ``FlightSoftware``
    (no attitude control) steps at ``t_j`` with the driver's ``read_tach()`` (velocity actual
    re-quantized to ``cfg``'s tach word), ``read_drive_torque()`` as the torque input, the
    driver's fault as ``drive_faults`` and ``request(t_j)`` (default 0 N-m) as the request; its
    command is written to the driver (which sends nothing) and kept. ``params``: the ``can``
    section of the run that made the log (``can_params()`` by default); node id, velocity unit
    and scale and the rated torque must match it. Deterministic: the records are a function of
    the log, ``cfg``, ``params`` and ``request``.
    """
    import dataclasses
    import uuid

    from rwdither.backends.replay import CanLogBackend
    from rwdither.drivers import cia402 as C
    from rwdither.drivers.base import DriverError
    from rwdither.drivers.can_decoder import ListenOnlyCanWheel
    from rwdither.drivers.canopen_wheel import can_params
    from rwdither.fsw.app import FlightSoftware, FlightTables
    from rwdither.fsw.clock import SimClock
    from rwdither.fsw.loop import FlightLoop
    from rwdither.fsw.telemetry.recorder import ColumnSink
    from rwdither.ground.can_logs import CanLogPlayer

    params = params if params is not None else can_params()
    channel = channel or f"rwdither-replay-{uuid.uuid4().hex[:12]}"
    params = dataclasses.replace(params, interface="virtual", channel=channel, can_log_path="")
    fmt = cfg.tach_format()
    player = CanLogPlayer(path, channel, realtime=realtime)      # a bad log raises before any bus work
    sync_t = [t for m, t in zip(player.msgs, player.times_s, strict=False)
              if m.arbitration_id == C.COB_SYNC and not (m.is_extended_id or m.is_error_frame or m.is_remote_frame)]
    sync_period = float(np.median(np.diff(sync_t))) if len(sync_t) > 1 else None
    half = 0.5 * (sync_period if sync_period else 1.0 / params.cycle_hz)
    period = 1.0 / cfg.controller.rate_hz
    clock = SimClock(0.0)
    try:
        wheel = ListenOnlyCanWheel(params, fmt, clock)
        for n in other_nodes:           # other devices on the bus (a CiA 404 sensor): not the drive's
            wheel.share_cob_ids(C.node_cob_ids(n))
    except DriverError as e:
        player.close()
        raise ReplayInputError(f"{path}: {e}") from e
    dec = _DecodedStats(fmt)
    wheel.on_sample, wheel.on_target = dec.sample, dec.target
    fsw = FlightSoftware(FlightTables.from_config(cfg, attitude=False), 1)
    keep = ColumnSink(1)
    t0 = time.perf_counter()
    try:
        try:
            wheel.start()
        except DriverError as e:
            raise ReplayInputError(f"{path}: {e}") from e
        be = CanLogBackend(player, wheel, clock, sync_t, period, half, wait_s, request)
        loop = FlightLoop(fsw, be, SimClock(sync_t[0] if sync_t else 0.0), cfg.controller.rate_hz,
                          t0_s=sync_t[0] if sync_t else 0.0, sinks=[keep])
        loop.run(be.n_cycles)
        be.finish()
        complete = be.complete
        commands = be.commands
        records = keep.records()
    finally:
        wheel.stop()
        player.close()
    emcy = sorted(f"0x{code:04X}" for code in wheel.emcy_counts)
    return CanReplayRun(records, commands, wheel, player.stats, complete, wheel.frames_seen, period, sync_period,
                        time.perf_counter() - t0, dec.n, dec.rate_min, dec.rate_max, dec.target_max, emcy,
                        [e for e in keep.events])


def replay_tach_csv(data, cfg, *, realtime: bool = False) -> tuple:
    """A plain tach CSV (``ground.logs.read_tach_csv``) through one wheel's compensation, without
    attitude control (``backends.replay.CsvTachReplay``); -> (the backend, the records, wall s)."""
    from rwdither.backends.replay import CsvTachReplay
    from rwdither.fsw.app import FlightSoftware, FlightTables
    from rwdither.fsw.clock import MonotonicClock, SimClock
    from rwdither.fsw.loop import FlightLoop
    from rwdither.fsw.telemetry.recorder import ColumnSink

    src = CsvTachReplay(data, cfg.tach_format())
    tables = FlightTables(cfg.controller, cfg.compensation, cfg.tach_format(), None, cfg.wheel.inertia_kg_m2)
    fsw = FlightSoftware(tables, 1)
    if realtime:
        src.wall = MonotonicClock()
    keep = ColumnSink(1)
    loop = FlightLoop(fsw, src, SimClock(src.times_s[0]), cfg.controller.rate_hz, t0_s=src.times_s[0], sinks=[keep])
    t0 = time.perf_counter()
    loop.run(src.n_cycles)
    recs = keep.records()
    return src, recs, time.perf_counter() - t0
