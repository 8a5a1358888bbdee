"""The project's telemetry log format: crash-safe CSV with a JSON metadata header.

File layout (UTF-8, ``\\n`` line ends)::

    # rwdither-log v1
    # meta: {"config": {...}, "code_version": "0.1.0+src.1a2b3c4d5e6f", "config_hash": "...", ...}
    t_s,tach_counts,tach_sign,reaction_torque_nm,...
    0.0,195,0,0.284,...
    0.01,195,0,0.2838,...

Line 1 is the magic/version line, line 2 one line of JSON (the caller's metadata: config mapping,
code version, config hash, anything else), line 3 the CSV column header, then one row per record.
The code version is the package version plus a hash of the project's source (``source_hash``), so
two builds of one version tell apart.
Any CSV tool reads the file by skipping the two ``#`` comment lines.

Values (TLM-LOG-002): ints as ints, bools as ``0``/``1``, floats as ``repr(float)`` -- Python's
shortest string that parses back to the *same* float64, so a write/read round trip is bit-exact
(no hex floats needed; ``repr`` is also what a spreadsheet reads). Strings are written unquoted
when safe and CSV-quoted otherwise; only columns named in ``text_columns`` may hold strings, every
other column is numeric. Non-finite floats are refused by the writer and by the reader.

Crash safety (TLM-LOG-001): each row is encoded completely in memory and handed to the kernel with
one ``os.write`` call, so after the writing process is killed (even by SIGKILL) the file holds
every row whose write returned plus at most one torn last line (the write in progress). A block
of rows encoded beforehand (``write_encoded``, e.g. from ``ground.encode.encode_rows``) goes with
one ``os.write`` too, so a kill leaves every block whose write returned plus at most one torn last
line (the block in progress may have reached the file in part). The
kernel keeps written data across a process kill; ``fsync`` every ``fsync_every`` rows and on
close bounds what a power loss can take. ``ground.logs.read_log`` returns every complete record and
reports the torn last line (``truncated``, ``warnings``) instead of failing.

This module is the flight side (format, meta, writer, the sidecars' paths and bounded reading): it
lives in ``fsw/``, reads no clock and imports the standard library only. The reader
(:func:`read_log`, numpy arrays) is ``ground.logs``.
"""
from __future__ import annotations

import functools
import hashlib
import json
import logging
import math
import numbers
import os
import re
import stat
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

from rwdither.fsw.errors import ExitCode, RwditherError

log = logging.getLogger(__name__)

MAGIC = "# rwdither-log v1"
MAGIC_PREFIX = "# rwdither-log v"
META_PREFIX = "# meta: "
HEADER_LINES = 3            # magic, meta, column header
_NAME_RE = re.compile(r"^[A-Za-z_][A-Za-z0-9_.]*$")


class LogError(RwditherError, ValueError):
    """A log file that cannot be read; the message names the file and the line (1-based)."""

    exit_code = ExitCode.BAD_INPUT


# ------------------------------------------------------------------------------------------
# writing
# ------------------------------------------------------------------------------------------

#: the packages whose source identifies a build (hashed by :func:`source_hash`)
SOURCE_PACKAGES = ("fsw", "sim", "drivers", "harness", "tools", "backends", "analysis", "ground")


def _package_version() -> str:
    try:
        from importlib.metadata import version
        return version("rwdither")
    except Exception:  # not installed as a distribution (source checkout)
        return "unknown"


@functools.lru_cache(maxsize=1)
def source_hash() -> str | None:
    """First 12 hex digits of a SHA-256 over the project's source, or None if it cannot be read.

    The ``.py`` files of ``SOURCE_PACKAGES``, found beside this package (the directory that holds
    ``fsw/``, whether a checkout or site-packages), in sorted order of their relative paths; each
    contributes its path and its bytes, so an edit, an added or a renamed file changes the hash.
    Computed once per process. It reads no clock and runs no external program (no git).
    """
    try:
        root = Path(__file__).resolve().parents[2]
        files = sorted((f.relative_to(root).as_posix(), f)
                       for pkg in SOURCE_PACKAGES if (root / pkg).is_dir()
                       for f in (root / pkg).rglob("*.py") if f.is_file())
        if not files:
            return None
        h = hashlib.sha256()
        for rel, f in files:
            data = f.read_bytes()
            h.update(f"{rel}\0{len(data)}\0".encode())
            h.update(data)
        return h.hexdigest()[:12]
    except (OSError, ValueError):  # a file vanished or cannot be read: no hash
        return None


def _code_version() -> str:
    """Package version plus the source hash as a local version label: ``0.1.0+src.1a2b3c4d5e6f``
    (the version alone when the source cannot be read)."""
    v = _package_version()
    h = source_hash()
    return v if h is None else f"{v}+src.{h}"


def make_meta(config: Any = None, **extra: Any) -> dict:
    """Standard metadata: code version, and (given a ``fsw.config.Config``) its mapping and hash."""
    meta: dict = {"code_version": _code_version()}
    if config is not None:
        meta["config"] = config.raw
        meta["config_hash"] = config.hash
    meta.update(extra)
    return meta


def _unsafe_text(s: str) -> bool:
    return s == "" or s != s.strip() or s[0] == "#" or "," in s or '"' in s


def _quote(s: str) -> str:
    return '"' + s.replace('"', '""') + '"'


def _numpy_kind(v: Any) -> str | None:
    """``"bool"``, ``"int"`` or ``"float"`` for a numpy scalar (``np.bool_``, ``np.integer``,
    ``np.floating``), else None: numpy registers its integers and floats with ``numbers``, and its
    bool is the one scalar type named ``bool``/``bool_`` in module ``numpy``."""
    t = type(v)
    if t.__module__ != "numpy":
        return None
    if t.__name__ in ("bool", "bool_"):
        return "bool"
    if isinstance(v, numbers.Integral):
        return "int"
    if isinstance(v, numbers.Real):
        return "float"
    return None


class TelemetryLogWriter:
    """Append-only writer of one log file (TLM-LOG-001, TLM-LOG-002).

    ``columns`` fixes the field order; ``write(record)`` takes a mapping with exactly those keys
    (a missing or an extra key raises ``ValueError`` naming it, and nothing is written). Each row
    goes to the file with one ``os.write`` call (no user-space buffer can hold records back);
    ``fsync`` runs after the header, every ``fsync_every`` rows and on ``close``.

    ``text_columns`` names the columns that may hold strings (recorded in the metadata as
    ``"text_columns"``); all others must hold ints, bools or finite floats. An existing file is
    refused unless ``overwrite=True`` (a log is never clobbered by accident).

    ``counters``: ``records``, ``bytes``, ``fsyncs``, ``write_errors``, ``rejected`` (records
    refused by validation). An ``OSError`` from the file system is counted, logged and re-raised
    with its cause; the caller decides whether the loop continues without a log.
    """

    def __init__(self, path: str | os.PathLike, meta: Mapping[str, Any], columns: Sequence[str],
                 fsync_every: int = 50, *, text_columns: Iterable[str] = (),
                 overwrite: bool = False) -> None:
        self.path = Path(path)
        cols = list(columns)
        if not cols:
            raise ValueError("log columns: at least one column is required")
        seen: set[str] = set()
        for c in cols:
            if not isinstance(c, str) or not _NAME_RE.match(c):
                raise ValueError(f"log column {c!r}: must match {_NAME_RE.pattern}")
            if c in seen:
                raise ValueError(f"log column {c!r}: duplicate")
            seen.add(c)
        text = list(text_columns)
        for c in text:
            if c not in seen:
                raise ValueError(f"text column {c!r}: not among the columns")
        if isinstance(fsync_every, bool) or not isinstance(fsync_every, int) or fsync_every < 1:
            raise ValueError(f"fsync_every: must be an integer >= 1, got {fsync_every!r}")
        self.columns = cols
        self.text_columns = frozenset(text)
        self.fsync_every = fsync_every
        self.counters = {"records": 0, "bytes": 0, "fsyncs": 0, "write_errors": 0, "rejected": 0}
        m = dict(meta)
        if text:
            m["text_columns"] = sorted(text)
        try:
            meta_json = json.dumps(m, separators=(",", ":"), allow_nan=False, default=str)
        except ValueError as e:
            raise ValueError(f"log meta: not serializable as JSON ({e})") from e
        self.meta = json.loads(meta_json)
        self._since_sync = 0
        flags = os.O_WRONLY | os.O_CREAT | (os.O_TRUNC if overwrite else os.O_EXCL)
        try:
            self._fd: int | None = os.open(self.path, flags, 0o644)
        except FileExistsError as e:
            raise ValueError(f"{self.path}: log file exists (pass overwrite=True to replace it)") from e
        header = f"{MAGIC}\n{META_PREFIX}{meta_json}\n{','.join(cols)}\n".encode()
        self._write_bytes(header)
        self._fsync()

    # -- low level -------------------------------------------------------------------------
    def _write_bytes(self, b: bytes) -> None:
        assert self._fd is not None
        try:
            n = os.write(self._fd, b)
            while n < len(b):  # a short write on a regular file (disk nearly full): finish it
                n += os.write(self._fd, b[n:])
        except OSError as e:
            self.counters["write_errors"] += 1
            log.error("telemetry log %s: write failed: %s", self.path, e)
            raise
        self.counters["bytes"] += len(b)

    def _fsync(self) -> None:
        assert self._fd is not None
        try:
            os.fsync(self._fd)
        except OSError as e:
            self.counters["write_errors"] += 1
            log.error("telemetry log %s: fsync failed: %s", self.path, e)
            raise
        self.counters["fsyncs"] += 1
        self._since_sync = 0

    def _format(self, name: str, v: Any) -> str:
        # bool before int: bool is an int subclass; numpy's scalars (np.bool_, np.integer, np.floating:
        # np.float64 is a float) are told by _numpy_kind, without importing numpy here
        k = None if isinstance(v, (bool, int, float, str)) else _numpy_kind(v)
        if isinstance(v, bool) or k == "bool":
            return "1" if v else "0"
        if isinstance(v, int) or k == "int":
            return str(int(v))
        if isinstance(v, float) or k == "float":
            f = float(v)
            if not math.isfinite(f):
                raise ValueError(f"log record: column {name!r} is not finite ({f!r})")
            return repr(f)
        if isinstance(v, str):
            if name not in self.text_columns:
                raise ValueError(f"log record: column {name!r} is numeric, got string {v!r}")
            if "\n" in v or "\r" in v:
                # one record is one line: a line end inside a value would split it
                raise ValueError(f"log record: column {name!r}: line end inside a string")
            return _quote(v) if _unsafe_text(v) else v
        raise ValueError(f"log record: column {name!r}: unsupported value type {type(v).__name__}")

    def encode(self, record: Mapping[str, Any]) -> bytes:
        """The row for ``record`` (validated), without writing it."""
        if len(record) != len(self.columns) or any(k not in record for k in self.columns):
            for k in self.columns:
                if k not in record:
                    raise ValueError(f"log record: missing key {k!r}")
            cols = set(self.columns)
            for k in record:
                if k not in cols:
                    raise ValueError(f"log record: unknown key {k!r}")
        return self.encode_row([record[c] for c in self.columns])

    def encode_row(self, values: Sequence[Any]) -> bytes:
        """The row for ``values`` given in column order (validated), without writing it."""
        if len(values) != len(self.columns):
            raise ValueError(f"log record: {len(values)} values for {len(self.columns)} columns")
        out = []
        for c, v in zip(self.columns, values, strict=False):
            t = type(v)
            if t is float and v - v == 0.0:
                out.append(repr(v))
            elif t is int:
                out.append(str(v))
            elif t is bool:
                out.append("1" if v else "0")
            else:
                out.append(self._format(c, v))
        return (",".join(out) + "\n").encode()

    # -- public ----------------------------------------------------------------------------
    def write_row(self, values: Sequence[Any]) -> None:
        """Validate and append one record given as values in column order (whole row, one write)."""
        self._append(self.encode_row, values)

    def write(self, record: Mapping[str, Any]) -> None:
        """Validate and append one record (whole row, one write call)."""
        self._append(self.encode, record)

    def write_encoded(self, data: bytes, n_rows: int) -> None:
        """Append ``n_rows`` complete rows already encoded (``ground.encode.encode_rows``, or
        ``encode_row`` joined) with one write: ``records`` grows by ``n_rows``; one ``fsync`` (at
        most) when the rows since the last reach ``fsync_every``.

        ``data`` must end with ``\\n`` and hold exactly ``n_rows`` lines (and, in a log without
        text columns, its first and last rows ``columns - 1`` commas: a block of another log's
        columns), else ``ValueError``, counted as ``rejected``, and nothing is written. ``b""`` with
        ``n_rows == 0`` writes nothing.
        """
        if self._fd is None:
            raise ValueError(f"{self.path}: log is closed")
        problem = None
        if not isinstance(data, (bytes, bytearray)):
            problem = f"data must be bytes, got {type(data).__name__}"
        elif isinstance(n_rows, bool) or not isinstance(n_rows, int) or n_rows < 0:
            problem = f"n_rows must be an integer >= 0, got {n_rows!r}"
        elif not data:
            problem = None if n_rows == 0 else f"no data for {n_rows} rows"
        elif not data.endswith(b"\n"):
            problem = "the block does not end with a line end (a torn last row)"
        elif (lines := data.count(b"\n")) != n_rows:
            problem = f"the block holds {lines} lines, not the {n_rows} rows given"
        elif not self.text_columns and not self._fields_ok(data):
            problem = f"the block's rows do not hold {len(self.columns)} fields each"
        if problem is not None:
            self.counters["rejected"] += 1
            raise ValueError(f"log block: {problem}")
        if n_rows == 0:
            return
        self._write_bytes(bytes(data))
        self.counters["records"] += n_rows
        self._since_sync += n_rows
        if self._since_sync >= self.fsync_every:
            self._fsync()

    def _fields_ok(self, data: bytes) -> bool:
        """The first and the last row of a block hold one field per column (counting every comma of
        a block of megabytes would cost a tenth of writing it)."""
        want = len(self.columns) - 1
        first = data[:data.index(b"\n")]
        last = data[data.rfind(b"\n", 0, len(data) - 1) + 1:]
        return first.count(b",") == want and last.count(b",") == want

    def _append(self, encode: Any, values: Any) -> None:
        if self._fd is None:
            raise ValueError(f"{self.path}: log is closed")
        try:
            row = encode(values)
        except ValueError:
            self.counters["rejected"] += 1
            raise
        self._write_bytes(row)
        self.counters["records"] += 1
        self._since_sync += 1
        if self._since_sync >= self.fsync_every:
            self._fsync()

    def flush(self) -> None:
        """Force the rows written so far to stable storage (fsync)."""
        if self._fd is not None:
            self._fsync()

    def close(self) -> None:
        """fsync and close; idempotent."""
        if self._fd is None:
            return
        try:
            self._fsync()
        finally:
            os.close(self._fd)
            self._fd = None

    @property
    def closed(self) -> bool:
        return self._fd is None

    def __enter__(self) -> TelemetryLogWriter:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


# ------------------------------------------------------------------------------------------
# reading
def sidecar_path(log_path: str | os.PathLike, suffix: str) -> Path:
    """A file beside a telemetry log (its event log, its checkpoints): ``run.log.csv`` or
    ``run.csv`` -> ``run<suffix>``."""
    p = Path(log_path)
    name = p.name
    stem = name[:-len(".log.csv")] if name.lower().endswith(".log.csv") else p.stem
    return p.with_name(stem + suffix)


#: Largest sidecar file read (bytes): a day's checkpoints are ~70 kB and its event log less than a
#: few MB, so a file beyond this is not one the project wrote (a link to /dev/zero, a stray dump).
MAX_SIDECAR_BYTES = 1 << 28


def read_sidecar_text(path: str | os.PathLike, what: str, error: type[LogError] = LogError,
                      max_bytes: int = MAX_SIDECAR_BYTES) -> str:
    """A sidecar file's text (UTF-8); ``error`` naming the file when it cannot be read or decoded.

    Only a regular file is read (a link is followed): the file is opened without blocking and
    checked with ``fstat``, so a FIFO, a device (``/dev/zero``), a socket or a directory is one
    ``error`` at once, never a read that waits or never ends. More than ``max_bytes`` is ``error``
    too (at most ``max_bytes + 1`` bytes are ever read, whatever the file grows to meanwhile).
    """
    p = Path(path)
    try:
        fd = os.open(p, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_CLOEXEC", 0))
    except OSError as e:
        raise error(f"{p}: cannot read {what}: {e}") from e
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise error(f"{p}: cannot read {what}: not a regular file ({_file_kind(st.st_mode)})")
        if st.st_size > max_bytes:
            raise error(f"{p}: cannot read {what}: {st.st_size} bytes, more than the {max_bytes} a "
                        f"{what} may hold")
        with os.fdopen(fd, "rb", closefd=False) as f:
            raw = f.read(max_bytes + 1)
    except OSError as e:
        raise error(f"{p}: cannot read {what}: {e}") from e
    finally:
        os.close(fd)
    if len(raw) > max_bytes:
        raise error(f"{p}: cannot read {what}: more than the {max_bytes} bytes a {what} may hold")
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError as e:
        raise error(f"{p}: not UTF-8 text (byte {e.start})") from None


def _file_kind(mode: int) -> str:
    for test, name in ((stat.S_ISFIFO, "a FIFO"), (stat.S_ISCHR, "a character device"),
                       (stat.S_ISBLK, "a block device"), (stat.S_ISSOCK, "a socket"), (stat.S_ISDIR, "a directory")):
        if test(mode):
            return name
    return "not a file"


__all__ = ["LogError", "TelemetryLogWriter", "make_meta", "MAGIC", "MAGIC_PREFIX", "META_PREFIX", "HEADER_LINES",
           "SOURCE_PACKAGES", "source_hash", "sidecar_path", "read_sidecar_text"]
