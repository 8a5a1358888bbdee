"""A compiled population's telemetry rows: the columns ``fsw.telemetry.recorder.record_row`` writes,
built from the flight cycle's plain input and output arrays (``fsw.cycle`` layout) of many ticks.

``held_rows()``: while its block runs, the blocks a compiled flight hands its sinks are kept, not
encoded, and ``HeldRows.write()`` writes them later, in order (``rwdither sim`` writes its logs while
its figures are drawn)."""
from __future__ import annotations

import contextvars
from collections.abc import Iterator
from contextlib import contextmanager

import numpy as np
from rwdither.fsw import cycle as cy
from rwdither.fsw.telemetry.channels import ABSENT_TORQUE, is_integer_column, record_columns


def columns(rin: np.ndarray, rout: np.ndarray, rtot: np.ndarray, rlag: np.ndarray) -> list[np.ndarray]:
    """The ``record_columns(3)`` of ``len(rin)`` ticks of one simulated vehicle (its attitude and
    tach samples always present, no torque sensor, no drive fault), each an array over the ticks."""
    k = len(rin)
    zero = np.zeros(k)
    cols = [rout[:, cy.O_CYCLE], rin[:, cy.I_T], rout[:, cy.O_MODE], zero, rlag,
            rin[:, cy.I_ATT_T], rin[:, cy.I_ATT_SEQ], zero]
    cols += [rin[:, cy.I_Q + j] for j in range(4)] + [rin[:, cy.I_W + j] for j in range(3)]
    cols += [rout[:, cy.O_ERR + j] for j in range(3)]
    cols += [np.full(k, float(v)) for v in ABSENT_TORQUE]
    cols += [rout[:, cy.O_TACH_REJECTS], rout[:, cy.O_CLAMPS], rtot.astype(float)]
    for i in range(3):
        b = cy.I_WHEELS + i * cy.IW_LEN
        st = cy.O_WHEELS + i * cy.OW_LEN + cy.OW_STATUS
        cols += [rin[:, b + cy.IW_T], rin[:, b + cy.IW_COUNTS], rin[:, b + cy.IW_SIGN], rin[:, b + cy.IW_SEQ], zero,
                 zero]
        cols += [rout[:, st + j] for j in range(cy.N_STATUS)]
    return cols


_INTEGER = [is_integer_column(c) for c in record_columns(3)]


def write_rows(sink, rin: np.ndarray, rout: np.ndarray, rtot: np.ndarray, rlag: np.ndarray) -> None:
    """Append the ticks' rows to ``sink`` (a ``LogSink``): its telemetry writer gets them as one
    block, byte for byte the rows ``LogSink.on_cycle`` writes."""
    from rwdither.ground.encode import encode_rows
    cols = columns(rin, rout, rtot, rlag)
    sink.writer.write_encoded(encode_rows(cols, _INTEGER), len(rin))


class HeldRows:
    """Row blocks handed to log sinks and not written yet (``held_rows``), oldest first."""

    def __init__(self) -> None:
        self.blocks: list[tuple] = []
        self.failed: set[int] = set()        # id() of the sinks whose writer raised

    def add(self, sink, rin: np.ndarray, rout: np.ndarray, rtot: np.ndarray, rlag: np.ndarray) -> None:
        self.blocks.append((sink, rin, rout, rtot, rlag))

    @property
    def rows(self) -> int:
        return sum(len(b[1]) for b in self.blocks)

    def write(self) -> None:
        """Write every block held, in the order they came, each to its sink. A sink whose writer
        raises gets no later block (its log ends with the rows before the failed block, no gap);
        the other sinks' blocks are still written, then the first error is raised."""
        error: Exception | None = None
        while self.blocks:
            sink, rin, rout, rtot, rlag = self.blocks.pop(0)
            if id(sink) in self.failed:
                continue
            try:
                write_rows(sink, rin, rout, rtot, rlag)
            except Exception as e:      # raised below, once the other logs are written
                self.failed.add(id(sink))
                error = error or e
        if error is not None:
            raise error


_HOLDER: contextvars.ContextVar[HeldRows | None] = contextvars.ContextVar("rwdither_held_rows", default=None)


@contextmanager
def held_rows(held: HeldRows | None = None) -> Iterator[HeldRows]:
    """Within the block, a compiled flight's log rows (``hand_rows``) are held in ``held`` (default:
    a new ``HeldRows``), yielded, instead of being written; the caller writes them (``write()``)
    before it closes the logs. Its events and checkpoints are written as they come."""
    held = held if held is not None else HeldRows()
    token = _HOLDER.set(held)
    try:
        yield held
    finally:
        _HOLDER.reset(token)


def hand_rows(sink, rin: np.ndarray, rout: np.ndarray, rtot: np.ndarray, rlag: np.ndarray) -> None:
    """A block of ``sink``'s rows from a compiled flight: written now, or held (``held_rows``)."""
    held = _HOLDER.get()
    if held is not None:
        held.add(sink, rin, rout, rtot, rlag)
    else:
        write_rows(sink, rin, rout, rtot, rlag)


def holding() -> bool:
    """Whether the rows handed now are held (inside ``held_rows``)."""
    return _HOLDER.get() is not None


class BlockWriter:
    """Writes a compiled flight's log files on one thread of its own while the kernel flies the
    next ticks (the kernel holds no GIL): each sink's rows, events and checkpoints in the order
    they were handed over, as the cycle-by-cycle loop writes them. A sink whose writer raises gets
    nothing more (its files end before the failed block, no gap); ``raise_error`` and ``close``
    raise the first error once, in the caller's thread."""

    def __init__(self) -> None:
        import queue
        import threading
        self._q: queue.SimpleQueue = queue.SimpleQueue()
        self._failed: set[int] = set()
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, name="rwdither-log-writer", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while True:
            item = self._q.get()
            if item is None:
                return
            sink, fn, args = item
            if id(sink) in self._failed:
                continue
            try:
                fn(*args)
            except BaseException as e:      # handed to the caller's thread (raise_error, close)
                self._failed.add(id(sink))
                if self._error is None:
                    self._error = e

    def submit(self, sink, fn, *args) -> None:
        """Call ``fn(*args)`` for ``sink``'s files after everything submitted before it."""
        self._q.put((sink, fn, args))

    def raise_error(self) -> None:
        """The first error a write raised so far, raised here (once)."""
        e, self._error = self._error, None
        if e is not None:
            raise e

    def close(self, raise_error: bool = True) -> None:
        """Wait until every block submitted is written, end the thread, then ``raise_error``."""
        self._q.put(None)
        self._thread.join()
        if raise_error:
            self.raise_error()
