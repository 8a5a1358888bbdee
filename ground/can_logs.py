"""Bounded reading of raw CAN logs written by other tools (BLF, ASC, candump .log, TRC, CSV, MF4).

``open_can_log(path)`` yields the file's ``can.Message`` objects through python-can's own
readers (``can.LogReader`` picks one by suffix) and guarantees that a corrupt or hostile file
ends in one ``CanLogError`` naming the file, in bounded time and memory, instead of a hang:

- the file must be a regular file of at most ``MAX_FILE_BYTES``;
- a BLF file is walked first (``check_blf``): every object header is checked the way
  python-can's ``BLFReader`` will read it. That reader advances by each object's own size
  field, so an object of size 0 with an unknown header version makes it loop forever (logging
  one warning per turn), and one of size 0 with version 1 or 2 makes it yield the same frame
  forever. Such a file, an object smaller than its header or its frame, a zlib container
  that inflates past ``BLF_MAX_CONTAINER_BYTES`` (a decompression bomb) or an object over
  ``BLF_MAX_OBJECT_BYTES`` is refused before python-can sees it;
- at most ``max_messages`` frames and ``max_seconds`` of wall time (checked at every frame and
  at every warning the reader logs, so a reader that spins without yielding is stopped too);
- python-can's per-object warnings (``can.io.*`` loggers) are shown ``WARNINGS_SHOWN`` times
  per file, then counted, and the count is logged once at the end.

The limits are parameters; the defaults are far above any log this project reads (the
bench's own CAN logs hold ~300 frames per second of run).

On top of it: ``read_can_log`` (the frames checked and in time order, a ``ReplayError`` otherwise),
``CanLogPlayer`` (a log sent frame by frame onto a python-can bus on the logged timeline, for
``backends.replay.CanLogBackend``), ``replay_can_log`` (a whole log onto a bus for any listener),
``canopen_kind`` and ``CanReplayStats`` (what was sent, by CANopen service).
"""
from __future__ import annotations

import logging
import math
import struct
import time
import zlib
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can
from rwdither.fsw.telemetry.log import LogError
from rwdither.ground.logs import ReplayError

log = logging.getLogger(__name__)

#: Largest CAN log read (any format).
MAX_FILE_BYTES = 1 << 30
#: Most frames read from one log (~1.5 GB of ``can.Message`` objects when all are kept).
MAX_MESSAGES = 5_000_000
#: Wall-time budget for reading one log.
MAX_SECONDS = 600.0
#: python-can reader warnings shown per file (the rest are counted).
WARNINGS_SHOWN = 3
#: Largest inflated BLF log container (python-can and Vector tools write 128 KiB ones).
BLF_MAX_CONTAINER_BYTES = 16 << 20
#: Largest inflated BLF data in total.
BLF_MAX_UNCOMPRESSED_BYTES = 2 << 30
#: Largest single BLF object (a CAN FD frame object is under 200 bytes).
BLF_MAX_OBJECT_BYTES = 1 << 20

# BLF layout (Vector binlog): file header "LOGG", objects "LOBJ" with a 16-byte base header
# (signature, header size, header version, object size, object type), then a v1 or v2 header.
_FILE_HEADER = struct.Struct("<4sL")
_FILE_HEADER_SIZE = 144
_OBJ_BASE = struct.Struct("<4sHHLL")
_OBJ_HEADER_SIZE = {1: _OBJ_BASE.size + struct.calcsize("<LHHQ"), 2: _OBJ_BASE.size + struct.calcsize("<LBxHQ8x")}
_CONTAINER = struct.Struct("<H6xL4x")
_LOG_CONTAINER = 10
_NO_COMPRESSION, _ZLIB_DEFLATE = 0, 2
#: object type -> bytes of its frame record after the object header (what the reader unpacks)
_FRAME_BYTES = {1: struct.calcsize("<HBBL8s"), 86: struct.calcsize("<HBBL8s"), 73: struct.calcsize("<HHLBBBxLLH2x8s"),
                100: struct.calcsize("<HBBLLBBB5x64s"), 101: struct.calcsize("<BBBBLLLLLLLHBBL")}


class CanLogError(LogError):
    """A CAN log that cannot be read; the message names the file (and where in it)."""


# ----------------------------------------------------------------------------------------------
# BLF pre-check
# ----------------------------------------------------------------------------------------------

def check_blf(path: str | Path, *, max_container_bytes: int = BLF_MAX_CONTAINER_BYTES,
              max_uncompressed_bytes: int = BLF_MAX_UNCOMPRESSED_BYTES,
              max_object_bytes: int = BLF_MAX_OBJECT_BYTES) -> int:
    """Walk a BLF file's object headers as python-can's ``BLFReader`` will; -> objects seen.

    Raises ``CanLogError`` naming the file and byte offset (``byte N`` in the file, or
    ``inflated byte N`` in the stream of container data) for anything on which that reader would
    loop, yield without end or run out of memory, and for headers it would fail on anyway.
    A last object cut short by the end of the file is accepted (the reader drops it).
    """
    p = Path(path)
    size = p.stat().st_size

    def bad(msg: str) -> CanLogError:
        return CanLogError(f"{p}: corrupt BLF: {msg}")

    n_obj = 0
    total = 0
    tail = b""
    tail_at = 0             # inflated offset of tail[0]
    with p.open("rb") as f:
        head = f.read(_FILE_HEADER_SIZE)
        if len(head) < _FILE_HEADER_SIZE:
            raise bad(f"{len(head)} bytes, shorter than the {_FILE_HEADER_SIZE}-byte file header")
        sig, header_size = _FILE_HEADER.unpack_from(head)
        if sig != b"LOGG":
            raise bad("no 'LOGG' file signature")
        if not _FILE_HEADER_SIZE <= header_size <= size:
            raise bad(f"file header size {header_size} outside {_FILE_HEADER_SIZE}..{size}")
        f.seek(header_size)
        at = header_size
        while True:
            base = f.read(_OBJ_BASE.size)
            if not base:
                break
            if len(base) < _OBJ_BASE.size:
                raise bad(f"byte {at}: object header cut short ({len(base)} of {_OBJ_BASE.size} bytes)")
            sig, _, _, obj_size, obj_type = _OBJ_BASE.unpack(base)
            if sig != b"LOBJ":
                raise bad(f"byte {at}: no 'LOBJ' object signature")
            if obj_size < _OBJ_BASE.size:
                raise bad(f"byte {at}: object size {obj_size} is smaller than its header")
            body = f.read(obj_size - _OBJ_BASE.size)
            f.read(obj_size % 4)
            obj_at, at = at, at + obj_size + obj_size % 4
            if obj_type != _LOG_CONTAINER:
                continue            # the reader skips other top-level objects
            if len(body) < _CONTAINER.size:
                raise bad(f"byte {obj_at}: log container of {len(body)} bytes, shorter than its header")
            method, _ = _CONTAINER.unpack_from(body)
            data = body[_CONTAINER.size:]
            if method == _ZLIB_DEFLATE:
                try:
                    z = zlib.decompressobj()
                    data = z.decompress(data, max_container_bytes + 1)
                except zlib.error as e:
                    raise bad(f"byte {obj_at}: log container does not inflate ({e})") from None
                if len(data) > max_container_bytes or z.unconsumed_tail:
                    raise bad(f"byte {obj_at}: log container inflates past {max_container_bytes} bytes")
            elif method != _NO_COMPRESSION:
                continue            # the reader skips it (with a warning)
            total += len(data)
            if total > max_uncompressed_bytes:
                raise bad(f"inflated data past {max_uncompressed_bytes} bytes")
            n, tail, tail_at = _walk_objects(tail + data, tail_at, bad, max_object_bytes)
            n_obj += n
    return n_obj


def _walk_objects(buf: bytes, buf_at: int, bad: Any, max_object_bytes: int) -> tuple[int, bytes, int]:
    """Objects of inflated container data ``buf`` (at inflated offset ``buf_at``); -> (objects
    complete in ``buf``, the unparsed rest, its inflated offset), mirroring the reader's loop."""
    pos = 0
    n = 0
    end = len(buf)
    while True:
        i = buf.find(b"LOBJ", pos, pos + 8)     # objects are padded to 4 (v1) or 8 bytes
        if i < 0:
            if pos + 8 > end:
                break                            # needs the next container
            raise bad(f"inflated byte {buf_at + pos}: no 'LOBJ' object signature")
        if i + _OBJ_BASE.size > end:
            break
        _, _, version, obj_size, obj_type = _OBJ_BASE.unpack_from(buf, i)
        where = f"inflated byte {buf_at + i}"
        if obj_size < _OBJ_BASE.size:
            raise bad(f"{where}: object size {obj_size} is smaller than its header (version {version}); "
                      f"a reader would not advance")
        if obj_size > max_object_bytes:
            raise bad(f"{where}: object size {obj_size} above {max_object_bytes} bytes")
        need = _OBJ_HEADER_SIZE.get(version)
        if need is not None:
            need += _FRAME_BYTES.get(obj_type, 0)
            if obj_size < need:
                raise bad(f"{where}: object type {obj_type} (header version {version}) of {obj_size} bytes, "
                          f"smaller than the {need} it needs")
        if i + obj_size > end:
            break
        pos = i + obj_size
        n += 1
    return n, buf[pos:], buf_at + pos


# ----------------------------------------------------------------------------------------------
# bounded reading
# ----------------------------------------------------------------------------------------------

class _ReaderGuard(logging.Filter):
    """On python-can's ``can.io.*`` loggers while a log is read: lets ``WARNINGS_SHOWN`` records
    through, counts the rest, and stops a reader that logs past the wall-time budget."""

    def __init__(self, path: Path, deadline: float, shown: int) -> None:
        super().__init__()
        self.path, self.deadline, self.shown = path, deadline, shown
        self.count = 0

    def filter(self, record: logging.LogRecord) -> bool:
        self.count += 1
        if time.monotonic() > self.deadline:
            raise CanLogError(f"{self.path}: reading the CAN log took longer than its budget "
                              f"({self.count} reader warnings so far: a corrupt file)")
        if self.count <= self.shown:
            record.msg = f"{self.path}: %s" % (record.getMessage(),)
            record.args = ()
            return True
        return False


def _reader_loggers() -> list[logging.Logger]:
    names = {n for n in logging.root.manager.loggerDict if n.startswith("can.io")}
    names |= {"can.io.blf", "can.io.asc", "can.io.canutils", "can.io.csv", "can.io.trc", "can.io.mf4"}
    return [logging.getLogger(n) for n in sorted(names)]


@contextmanager
def _guarded(loggers: list[logging.Logger], guard: _ReaderGuard) -> Iterator[None]:
    for lg in loggers:
        lg.addFilter(guard)
    try:
        yield
    finally:
        for lg in loggers:
            lg.removeFilter(guard)


#: python-can's readers by suffix (what ``can.LogReader`` picks; it also scans the installed
#: plugins' entry points at every call, which costs more than reading a small log)
_READERS = {".blf": "BLFReader", ".asc": "ASCReader", ".log": "CanutilsLogReader", ".csv": "CSVReader",
            ".trc": "TRCReader", ".mf4": "MF4Reader"}


def _open_reader(p: Path) -> Any:
    name = _READERS.get(p.suffix.lower())
    cls = getattr(can, name, None) if name else None
    return cls(str(p)) if cls is not None else can.LogReader(str(p))


def open_can_log(path: str | Path, *, max_messages: int = MAX_MESSAGES, max_seconds: float = MAX_SECONDS,
                 max_bytes: int = MAX_FILE_BYTES, warnings_shown: int = WARNINGS_SHOWN) -> Iterator[can.Message]:
    """The frames of a raw CAN log, read with python-can's reader for its suffix, bounded.

    A generator: nothing is read before the first ``next``. Raises ``CanLogError`` naming the
    file for a missing or oversized file, a corrupt BLF (``check_blf``), any exception of the
    reader (``message N: cannot read CAN log: ...``, the reader's exception as ``__cause__``),
    more than ``max_messages`` frames, or reading beyond ``max_seconds``.
    """
    p = Path(path)
    try:
        if not p.is_file():
            raise CanLogError(f"{p}: no such CAN log" if not p.exists() else f"{p}: not a regular file")
        size = p.stat().st_size
    except OSError as e:
        raise CanLogError(f"{p}: cannot read CAN log: {e.strerror or type(e).__name__}") from None
    if size > max_bytes:
        raise CanLogError(f"{p}: {size} bytes, above the {max_bytes}-byte limit for a CAN log")
    deadline = time.monotonic() + max_seconds
    guard = _ReaderGuard(p, deadline, warnings_shown)
    loggers = _reader_loggers()
    n = 0
    reader = None
    try:
        # the guard is on python-can's loggers only while its reader runs, never across a yield
        with _guarded(loggers, guard):
            if p.suffix.lower() == ".blf":
                check_blf(p)
            reader = _open_reader(p)
            frames = iter(reader)
        while True:
            with _guarded(loggers, guard):
                m = next(frames, None)
            if m is None:
                break
            if n >= max_messages:
                raise CanLogError(f"{p}: more than {max_messages} messages (the limit for one CAN log)")
            if time.monotonic() > deadline:
                raise CanLogError(f"{p}: message {n}: reading the CAN log took longer than {max_seconds:g} s")
            n += 1
            yield m
    except CanLogError:
        raise
    except OSError as e:
        raise CanLogError(f"{p}: message {n}: cannot read CAN log: {e.strerror or type(e).__name__}") from e
    except Exception as e:  # python-can readers raise many types on corrupt input
        raise CanLogError(f"{p}: message {n}: cannot read CAN log: {type(e).__name__}: {_cut(str(e), 160)}") from e
    finally:
        stop = getattr(reader, "stop", None)
        if stop is not None:
            try:
                stop()
            except Exception:  # closing a half-read file: nothing left to report
                pass
        if guard.count > warnings_shown:
            log.warning("%s: %d more CAN log reader warnings not shown (%d in all)", p,
                        guard.count - warnings_shown, guard.count)


def _cut(text_: str, limit: int) -> str:
    text_ = " ".join(text_.split())
    return text_ if len(text_) <= limit else text_[:limit - 3] + "..."

__all__ = ["open_can_log", "check_blf", "CanLogError", "MAX_FILE_BYTES", "MAX_MESSAGES", "MAX_SECONDS",
           "BLF_MAX_CONTAINER_BYTES", "BLF_MAX_UNCOMPRESSED_BYTES", "BLF_MAX_OBJECT_BYTES"]


# ----------------------------------------------------------------------------------------------
# raw CAN logs
# ----------------------------------------------------------------------------------------------

CAN_SUFFIXES = (".blf", ".asc", ".log", ".trc", ".mf4")

# CANopen predefined connection set: function code (COB-ID bits 10..7) -> name (CiA 301)
_FUNCTION_NAMES = {0x0: "NMT", 0x1: "SYNC/EMCY", 0x2: "TIME", 0x3: "TPDO1", 0x4: "RPDO1", 0x5: "TPDO2",
                   0x6: "RPDO2", 0x7: "TPDO3", 0x8: "RPDO3", 0x9: "TPDO4", 0xA: "RPDO4", 0xB: "SDO tx",
                   0xC: "SDO rx", 0xE: "NMT error control"}


def canopen_kind(arbitration_id: int, is_extended_id: bool = False) -> str:
    """The CANopen service a standard COB-ID belongs to (``"SYNC"``, ``"TPDO1 node 5"``, ...)."""
    if is_extended_id:
        return "extended"
    fc, node = (arbitration_id >> 7) & 0xF, arbitration_id & 0x7F
    if arbitration_id == 0x000:
        return "NMT"
    if arbitration_id == 0x080:
        return "SYNC"
    name = _FUNCTION_NAMES.get(fc, f"fc{fc:x}")
    if fc == 0x1:
        name = "EMCY"
    if fc == 0xE:
        name = "heartbeat"
    return f"{name} node {node}"


@dataclass
class CanReplayStats:
    """What ``replay_can_log`` sent."""

    path: str
    channel: str
    messages: int = 0
    first_timestamp_s: float | None = None
    last_timestamp_s: float | None = None
    by_kind: dict = field(default_factory=dict)
    wall_s: float = 0.0
    reordered: int = 0          # frames logged out of time order, sorted back (read_can_log)

    def count(self, m: can.Message) -> None:
        """One frame sent: counts, time span, CANopen kind."""
        self.messages += 1
        if self.first_timestamp_s is None:
            self.first_timestamp_s = m.timestamp
        self.last_timestamp_s = m.timestamp
        kind = canopen_kind(m.arbitration_id, m.is_extended_id)
        self.by_kind[kind] = self.by_kind.get(kind, 0) + 1


#: A logger that writes sent and received frames from two threads (the CAN driver's raw log: sent
#: frames from the cycle, received ones from the notifier thread) may write a frame after a later
#: one; steps back in time up to this are put back in timestamp order, larger ones are refused.
REORDER_TOLERANCE_S = 0.1


def read_can_log(path: str | Path, reorder_tolerance_s: float = REORDER_TOLERANCE_S) -> list:
    """All messages of a raw CAN log (any ``can.LogReader`` format), checked, in time order (REQ RPL-006).

    Raises ``ReplayError`` naming the file and message index for an unreadable or corrupt file
    (the reader's exception is kept as ``__cause__``), an empty log, a non-finite timestamp, or a
    timestamp more than ``reorder_tolerance_s`` before the latest one so far (a reordered log
    cannot be played in time). Smaller steps back are sorted back into place (a stable sort by
    timestamp: frames with equal timestamps keep their logged order); ``read_can_log_counted``
    also says how many frames were moved.
    """
    return read_can_log_counted(path, reorder_tolerance_s)[0]


def read_can_log_counted(path: str | Path, reorder_tolerance_s: float = REORDER_TOLERANCE_S) -> tuple[list, int]:
    """``read_can_log`` -> (messages in time order, number of frames that were logged out of order)."""
    p = Path(path)
    if not p.exists():
        raise ReplayError(f"{p}: no such CAN log")
    try:
        msgs = list(open_can_log(p))    # bounded: a corrupt file is one CanLogError, never a hang
    except CanLogError as e:
        raise ReplayError(str(e)) from (e.__cause__ or e)
    if not msgs:
        raise ReplayError(f"{p}: the CAN log holds no messages")
    back = 0
    latest = -math.inf
    for k, m in enumerate(msgs):
        t = m.timestamp
        if not math.isfinite(t):
            raise ReplayError(f"{p}: message {k}: non-finite timestamp")
        if t < latest:
            if latest - t > reorder_tolerance_s:
                raise ReplayError(f"{p}: message {k}: timestamp {t!r} before the previous {latest!r} "
                                  f"(reordered log; steps back up to {reorder_tolerance_s:g} s are sorted)")
            back += 1
        else:
            latest = t
    if back:
        msgs.sort(key=lambda m: m.timestamp)
    return msgs, back


def _frame(m: Any, channel: str, timestamp: float) -> can.Message:
    """A copy of logged frame ``m`` to send: logged id, data, DLC and flags, the given timestamp."""
    return can.Message(timestamp=timestamp, arbitration_id=m.arbitration_id, is_extended_id=m.is_extended_id,
                       is_remote_frame=m.is_remote_frame, is_error_frame=m.is_error_frame, is_fd=m.is_fd,
                       bitrate_switch=m.bitrate_switch, dlc=m.dlc, data=bytes(m.data), channel=channel)


class CanLogPlayer:
    """A raw CAN log sent frame by frame onto a python-can bus on a mission timeline (REQ RPL-006).

    The log is read, checked and put in time order by ``read_can_log`` (a bad file raises
    ``ReplayError`` before anything is sent). Frame ``k`` is at mission time ``times_s[k] = logged_k - logged_0`` (the
    log's first frame is t = 0) and is sent stamped with that time, on ``bus`` or else a new
    ``virtual`` bus on ``channel`` opened with ``preserve_timestamps=True``, so a listener (a
    ``ListenOnlyCanWheel``) reads the logged timeline from ``msg.timestamp``. Frames are
    sent in logged order by ``send_until(t_s)`` (every frame at or before ``t_s``) and
    ``send_all()``; ``realtime`` paces each frame at its mission time after the first send
    (``MonotonicClock``), otherwise frames go out as fast as the bus takes them. ``stats``
    counts what was sent by CANopen service (``canopen_kind``). ``close()`` shuts an own bus.
    """

    def __init__(self, path: str | Path, channel: str, *, bus: Any = None, realtime: bool = False) -> None:
        self.path = str(path)
        self.channel = channel
        self.msgs, reordered = read_can_log_counted(path)
        t0 = self.msgs[0].timestamp
        self.logged_t0_s = float(t0)
        self.times_s = [float(m.timestamp - t0) for m in self.msgs]
        self._own = bus is None
        self.bus = bus if bus is not None else can.Bus(interface="virtual", channel=channel,
                                                       receive_own_messages=False, preserve_timestamps=True)
        self.realtime = realtime
        self._wall: Any = None          # a MonotonicClock, made at the first paced frame
        self.k = 0
        self.stats = CanReplayStats(self.path, channel, reordered=reordered)

    @property
    def n_frames(self) -> int:
        return len(self.msgs)

    @property
    def sent(self) -> int:
        return self.k

    def next_time_s(self) -> float | None:
        """Mission time of the next frame to send (None when all were sent)."""
        return self.times_s[self.k] if self.k < len(self.msgs) else None

    def send_until(self, t_s: float) -> int:
        """Send every frame at or before mission time ``t_s``; -> frames sent so far."""
        import time

        from rwdither.fsw.clock import MonotonicClock

        msgs, times, st = self.msgs, self.times_s, self.stats
        t0 = time.perf_counter()
        while self.k < len(msgs) and times[self.k] <= t_s:
            k = self.k
            m = msgs[k]
            if self.realtime:
                if self._wall is None:
                    self._wall = MonotonicClock()
                self._wall.sleep_until(times[k] - times[0])
            try:
                self.bus.send(_frame(m, self.channel, times[k]))
            except can.CanError as e:
                raise ReplayError(f"{self.path}: message {k}: send failed: {e}") from e
            self.k += 1
            st.count(m)
        st.wall_s += time.perf_counter() - t0
        return self.k

    def send_all(self) -> int:
        return self.send_until(math.inf)

    def close(self) -> None:
        if self._own and self.bus is not None:
            self.bus.shutdown()
        self.bus = None


def replay_can_log(path: str | Path, channel: str, realtime: bool = False, *, bus: Any = None,
                   on_message: Callable[[Any], None] | None = None, gap_s: float = 0.0) -> CanReplayStats:
    """Play a raw CAN log onto a python-can bus, for whatever listens there (REQ RPL-006).

    ``bus`` (any ``can.BusABC``) or else a new ``virtual`` bus on ``channel`` (closed on return).
    ``realtime`` keeps the logged spacing with ``can.MessageSync`` (long gaps capped at 60 s);
    otherwise frames go out as fast as possible (``gap_s`` apart). Frames are sent with their
    logged id, data, DLC, flags and timestamp (an own virtual bus preserves it);
    ``on_message`` sees each frame after it was sent. Errors of the log raise ``ReplayError``
    before anything is sent; a send error raises ``ReplayError`` naming the message index, with
    the bus error as cause. (``harness.replay`` uses ``CanLogPlayer`` and a
    ``ListenOnlyCanWheel`` instead, to run the flight code on the logged timeline.)
    """
    import time

    msgs = read_can_log(path)
    own = bus is None
    if own:
        bus = can.Bus(interface="virtual", channel=channel, receive_own_messages=False, preserve_timestamps=True)
    st = CanReplayStats(str(path), channel)
    t0 = time.perf_counter()
    try:
        src = can.MessageSync(msgs, timestamps=True, skip=60.0) if realtime else \
            (can.MessageSync(msgs, timestamps=False, gap=gap_s) if gap_s > 0 else msgs)
        for k, m in enumerate(src):
            out = _frame(m, channel, m.timestamp)
            try:
                bus.send(out)
            except can.CanError as e:
                raise ReplayError(f"{path}: message {k}: send failed: {e}") from e
            st.count(m)
            if on_message:
                on_message(out)
    finally:
        if own:
            bus.shutdown()
    st.wall_s = time.perf_counter() - t0
    return st
