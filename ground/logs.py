"""The telemetry log's reader (ground side): a log written by ``fsw.telemetry.log.TelemetryLogWriter``
read into numpy arrays, every value checked, and a plain tach CSV import.

The format is ``fsw.telemetry.log``'s (docs/telemetry_log.md). :func:`read_log` returns every
complete record and reports a torn last line (``truncated``, ``warnings``) instead of failing; a
log it refuses is one ``LogError`` naming the file and the line. Large bodies are read by pyarrow
(the bulk reader) once checked to be plain numbers, else by the line reader.
"""
from __future__ import annotations

import csv
import json
import logging
import math
import os
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from rwdither.fsw.config import short_repr
from rwdither.fsw.telemetry.log import HEADER_LINES, MAGIC, MAGIC_PREFIX, META_PREFIX, LogError

log = logging.getLogger(__name__)

_CHUNK_LINES = 20000        # rows parsed per chunk (bounds the memory of Python string objects)


class ReplayError(LogError):
    """A log that cannot be replayed; the message names the file and the record / line."""


@dataclass
class LogData:
    """The content of one log.

    ``data[column]`` is an ``int64`` array when every value of the column is an integer literal,
    ``float64`` otherwise, and an object array of ``str`` for the log's text columns.
    ``truncated`` is True when a torn last line (an interrupted write) was dropped; ``warnings``
    says where.
    """

    path: str
    meta: dict
    columns: list[str]
    data: dict[str, np.ndarray]
    n_records: int
    truncated: bool = False
    warnings: list[str] = field(default_factory=list)

    def __getitem__(self, column: str) -> np.ndarray:
        return self.data[column]


# ------------------------------------------------------------------------------------------

#: Longest message a reader error carries after the ``path:line:`` (a value it echoes is cut).
_MSG_LIMIT = 240


def _err(path: Any, lineno: int, msg: str) -> LogError:
    return LogError(f"{path}:{lineno}: {msg if len(msg) <= _MSG_LIMIT else msg[:_MSG_LIMIT - 3] + '...'}")


def _split_lines(raw: bytes, path: Any) -> tuple[list[str], bool]:
    """Decode and split; returns (lines without '\\n', last_line_complete)."""
    try:
        text_ = raw.decode("utf-8")
    except UnicodeDecodeError as e:
        lineno = raw[: e.start].count(b"\n") + 1
        raise _err(path, lineno, f"not UTF-8 text ({e.reason})") from None
    lines = text_.split("\n")
    complete = lines[-1] == ""
    if complete:
        lines.pop()
    return lines, complete


def _strict_number(s: str) -> bool:
    try:
        return math.isfinite(float(s))
    except ValueError:
        return False


def _parse_numeric(path: Any, name: str, vals: Sequence[str], first_lineno: int) -> np.ndarray:
    """Strings of one numeric column -> int64 (all integer literals) or float64 array."""
    try:
        return np.array(vals, dtype=np.int64)
    except (ValueError, OverflowError):
        pass
    try:
        arr = np.array(vals, dtype=np.float64)
    except ValueError:
        for i, s in enumerate(vals):
            if not _strict_number(s):
                raise _err(path, first_lineno + i,
                           f"column {short_repr(name, 60)}: not a number: {short_repr(s)}") from None
        raise AssertionError("unreachable") from None  # pragma: no cover
    bad = ~np.isfinite(arr)
    if bad.any():
        i = int(np.argmax(bad))
        raise _err(path, first_lineno + i, f"column {short_repr(name, 60)}: non-finite value {short_repr(vals[i])}")
    return arr


def _parse_chunk(path: Any, lines: list[str], lineno0: int, columns: list[str],
                 text_cols: frozenset[str], parts: dict[str, list[np.ndarray]]) -> None:
    """Parse body lines starting at file line ``lineno0``; append one array per column to parts."""
    ncol = len(columns)
    try:
        rows = list(csv.reader(lines, strict=True))
    except csv.Error as e:
        raise _err(path, lineno0, f"malformed CSV in rows from here on: {e}") from None
    if len(rows) != len(lines):  # a quoted field swallowed a line end: corrupt
        raise _err(path, lineno0, "malformed CSV (unbalanced quote) in rows from here on")
    for i, r in enumerate(rows):
        if len(r) != ncol:
            if not lines[i]:
                raise _err(path, lineno0 + i, "empty line")
            raise _err(path, lineno0 + i, f"expected {ncol} fields, got {len(r)}")
    cols = list(zip(*rows, strict=False)) if rows else [()] * ncol
    for c, vals in zip(columns, cols, strict=False):
        if c in text_cols:
            parts[c].append(np.array(vals, dtype=object))
        else:
            parts[c].append(_parse_numeric(path, c, vals, lineno0))


def _merge(columns: list[str], text_cols: frozenset[str],
           parts: dict[str, list[np.ndarray]]) -> dict[str, np.ndarray]:
    out: dict[str, np.ndarray] = {}
    for c in columns:
        ps = [q for q in parts[c] if q.size] or parts[c][:1]
        if not ps:
            out[c] = np.array([], dtype=object if c in text_cols else np.float64)
        elif len(ps) == 1:
            out[c] = ps[0]
        elif {q.dtype.kind for q in ps} == {"i", "f"}:  # ints in one chunk, floats in another
            out[c] = np.concatenate([q.astype(np.float64) for q in ps])
        else:
            out[c] = np.concatenate(ps)
    return out


def _parse_rows(path: Any, lines: list[str], first_lineno: int, columns: list[str],
                text_cols: frozenset[str]) -> dict[str, np.ndarray]:
    """Parse body lines (chunked) into column arrays; every error names its line."""
    parts: dict[str, list[np.ndarray]] = {c: [] for c in columns}
    for start in range(0, len(lines), _CHUNK_LINES):
        _parse_chunk(path, lines[start:start + _CHUNK_LINES], first_lineno + start, columns,
                     text_cols, parts)
    return _merge(columns, text_cols, parts)


def _check_time(path: Any, data: Mapping[str, np.ndarray], first_lineno: int) -> None:
    if "t_s" not in data or data["t_s"].size < 2:
        return
    t = data["t_s"]
    if t.dtype == object:
        raise _err(path, first_lineno, "column 't_s' must be numeric")
    d = np.diff(t)
    bad = ~(d > 0)
    if bad.any():
        i = int(np.argmax(bad)) + 1
        raise _err(path, first_lineno + i,
                   f"t_s not increasing (record {i}: {t[i].item()!r} after {t[i - 1].item()!r})")


def _check_header(path: Any, lineno: int, line: str) -> list[str]:
    try:
        cols = next(csv.reader([line], strict=True))
    except (csv.Error, StopIteration):
        raise _err(path, lineno, "missing or malformed column header") from None
    cols = [c.strip() for c in cols]
    if not cols or any(c == "" for c in cols):
        raise _err(path, lineno, "column header has an empty column name")
    seen: set[str] = set()
    for c in cols:
        if c in seen:
            raise _err(path, lineno, f"duplicate column {short_repr(c, 60)}")
        seen.add(c)
    return cols


def _decode(path: Any, raw: bytes, lineno0: int) -> str:
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError as e:
        raise _err(path, lineno0 + raw[: e.start].count(b"\n"), f"not UTF-8 text ({e.reason})") from None


def _drop_tail(p: Any, lines: list[str], complete: bool, lineno: int, allow_truncated: bool,
               warnings: list[str]) -> bool:
    """End of file: drop a NUL-only tail (allocated, never written) and a torn last line from
    ``lines`` (the file's last lines, the first on file line ``lineno``), in place; -> truncated."""
    truncated = False
    while lines and lines[-1] and lines[-1].strip("\x00") == "":
        at = lineno + len(lines) - 1
        if not allow_truncated:
            raise _err(p, at, "NUL-filled tail (interrupted write)")
        warnings.append(f"{p}:{at}: NUL-filled tail dropped (interrupted write)")
        truncated = True
        lines.pop()
        complete = True
    if lines and not complete:
        at = lineno + len(lines) - 1
        if not allow_truncated:
            raise _err(p, at, "torn last line (no line end: interrupted write)")
        warnings.append(f"{p}:{at}: torn last line dropped ({len(lines[-1])} chars, "
                        f"no line end: interrupted write)")
        truncated = True
        lines.pop()
    return truncated


# -- the bulk reader ----------------------------------------------------------------------------
# A body made only of these bytes holds no quote, no blank, no CR, no letter but the exponent's
# and no non-ASCII byte: every field is what the writer's ``repr``/``str(int)`` can produce or a
# malformed number. Such a body is parsed with pyarrow's multi-threaded CSV reader (floats with a
# correctly rounded parser, so a value is the float64 Python's ``float`` gives, bit for bit);
# anything else, and every body the bulk reader does not take as it is, goes to the line reader
# below, whose messages name the line.
_BULK_BYTES = b"0123456789-.eE,\n"   # and "+" as an exponent's sign
_BULK_SCAN_BYTES = 1 << 22       # the body is checked in pieces of about this size
_BULK_BLOCK_BYTES = 1 << 24      # pyarrow's block size (one block per thread at a time)
_BULK_TAIL_BYTES = 1 << 16       # a NUL/line-end tail longer than this goes to the line reader


def _bulk_ok(b: bytes) -> bool:
    """Only ``_BULK_BYTES`` and a ``+`` only as an exponent's sign (``+3`` is an integer to numpy
    but not to pyarrow, so such a field is left to the line reader); ``b`` ends at a line end."""
    rest = b.translate(None, _BULK_BYTES)
    if not rest:
        return True
    return not rest.strip(b"+") and len(rest) == b.count(b"e+") + b.count(b"E+")


def _read_body_bulk(p: Path, f: Any, body_start: int, first_lineno: int, columns: list[str],
                    text_cols: frozenset[str], allow_truncated: bool
                    ) -> tuple[dict[str, np.ndarray], int, bool, list[str]] | None:
    """The body of an open log with pyarrow -> (data, n_records, truncated, warnings), or None
    when the body is not one the bulk reader takes (then the line reader reads it).

    It raises nothing of its own: a body with a problem returns None, and the line reader finds
    and names the problem. What it returns is what the line reader returns for the same file:
    the same dtypes (int64 for a column of integer literals only, float64 otherwise, str objects
    for text columns), the same values bit for bit, the same tail handling and warnings.
    """
    try:
        import mmap

        import pyarrow as pa
        import pyarrow.csv as pcsv
    except ImportError:  # pragma: no cover - pyarrow is a dependency
        return None
    size = os.fstat(f.fileno()).st_size
    if size <= body_start:  # no body: the line reader returns the empty columns
        return None
    with mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as mm:
        # the tail: the last line with text, and any NULs / line ends after it
        a = max(body_start, size - _BULK_TAIL_BYTES)
        q = a + len(mm[a:size].rstrip(b"\x00\n"))
        if q == a and a > body_start:
            return None
        r = mm.rfind(b"\n", body_start, q)
        ls = r + 1 if r >= 0 else body_start
        # the complete lines before it, checked piece by piece (pieces end at a line end)
        n_before = 0
        a = body_start
        while a < ls:
            b = ls if ls - a <= _BULK_SCAN_BYTES else mm.rfind(b"\n", a, a + _BULK_SCAN_BYTES) + 1
            if b <= a:
                b = mm.find(b"\n", a + _BULK_SCAN_BYTES, ls) + 1
            piece = mm[a:b]
            if not _bulk_ok(piece):
                return None
            n_before += piece.count(b"\n")
            a = b
        tail_raw = mm[ls:size]
    try:
        tail = tail_raw.decode("utf-8")
    except UnicodeDecodeError:
        return None
    lines = tail.split("\n")
    complete = lines[-1] == ""
    if complete:
        lines.pop()
    warnings: list[str] = []
    try:
        truncated = _drop_tail(p, lines, complete, first_lineno + n_before, allow_truncated, warnings)
    except LogError:
        return None
    kept = "".join(ln + "\n" for ln in lines).encode("utf-8")
    if not _bulk_ok(kept):
        return None
    n_rows = n_before + len(lines)
    if n_rows == 0:
        return None
    end = ls + len(kept)
    text = {c: pa.string() for c in columns if c in text_cols}
    try:
        with pa.memory_map(str(p), "r") as src:
            buf = src.read_at(end - body_start, body_start)
            table = pcsv.read_csv(
                pa.BufferReader(buf),
                read_options=pcsv.ReadOptions(column_names=columns, use_threads=True,
                                              block_size=_BULK_BLOCK_BYTES),
                parse_options=pcsv.ParseOptions(quote_char=False, double_quote=False, escape_char=False,
                                                newlines_in_values=False, ignore_empty_lines=False),
                convert_options=pcsv.ConvertOptions(column_types=text, null_values=[], true_values=[],
                                                    false_values=[], strings_can_be_null=False,
                                                    quoted_strings_can_be_null=False))
    except (pa.ArrowException, OSError, ValueError):
        return None
    if table.num_rows != n_rows or table.num_columns != len(columns):
        return None
    data: dict[str, np.ndarray] = {}
    for c in columns:
        col = table.column(c)
        if col.null_count:
            return None
        t = col.type
        if c in text_cols:
            if not pa.types.is_string(t):
                return None
            data[c] = np.array(col.to_pylist(), dtype=object)
        elif pa.types.is_int64(t) or pa.types.is_float64(t):
            arr = col.to_numpy()
            if not arr.flags.writeable:     # a view of pyarrow's buffer: own, writable, like the line reader's
                arr = arr.copy()
            if arr.dtype.kind == "f" and not np.isfinite(arr).all():
                return None
            data[c] = arr
        else:  # a date, a string, ...: not numbers; the line reader names the field
            return None
    del table
    return data, n_rows, truncated, warnings


def read_log(path: str | os.PathLike, *, allow_truncated: bool = True) -> LogData:
    """Read a log written by :class:`TelemetryLogWriter` (TLM-LOG-001, TLM-LOG-003).

    Raises ``LogError`` (naming file and line) for: a missing or garbled magic or meta line, a
    missing/duplicate column header, a row with the wrong field count, a non-numeric or non-finite
    value in a numeric column (named), a ``t_s`` column that is not strictly increasing.
    A last line without its ``\n`` (or a tail of NUL bytes left by a power loss) is a torn write:
    with ``allow_truncated`` it is dropped and reported in ``truncated``/``warnings``, otherwise
    it raises.

    A body that holds only number characters (what the writer writes for numeric columns) is
    parsed in bulk by pyarrow's CSV reader from a memory map of the file (bit-exact floats; see
    ``_read_body_bulk``); any other body (text columns with text, quotes, CR line ends), and
    every body the bulk reader finds a problem in, is read line by line in chunks of
    ``_CHUNK_LINES`` rows, and that reader names the problem. Either way memory stays near the
    size of the resulting arrays.
    """
    p = Path(path)
    try:
        f = p.open("rb")
    except OSError as e:
        raise LogError(f"{p}: cannot read log: {e}") from e
    with f:
        head = [f.readline(MAX_HEADER_LINE_BYTES + 1) for _ in range(HEADER_LINES)]
        for i, h in enumerate(head):
            if len(h) > MAX_HEADER_LINE_BYTES:
                raise _err(p, i + 1, f"header line longer than {MAX_HEADER_LINE_BYTES} bytes")
            if not h.endswith(b"\n"):
                break
        first = _decode(p, head[0], 1).rstrip("\n").rstrip("\r")
        if not head[0]:
            raise _err(p, 1, f"empty file (expected {MAGIC!r})")
        if first != MAGIC:
            if first.startswith(MAGIC_PREFIX):
                raise _err(p, 1, f"unsupported log version {first!r} (this reader: {MAGIC!r})")
            raise _err(p, 1, f"missing or garbled magic line (expected {MAGIC!r}, got {first[:40]!r})")
        meta_line = _decode(p, head[1], 2)
        if not meta_line.startswith(META_PREFIX) or not meta_line.endswith("\n"):
            raise _err(p, 2, f"missing or garbled meta line (expected '{META_PREFIX}{{...}}')")
        try:
            meta = json.loads(meta_line[len(META_PREFIX):])
        except json.JSONDecodeError as e:
            raise _err(p, 2, f"meta line is not valid JSON ({e.msg} at column {e.colno})") from None
        except RecursionError:
            raise _err(p, 2, "meta line is not usable JSON (nested too deeply)") from None
        if not isinstance(meta, dict):
            raise _err(p, 2, "meta line must hold a JSON object")
        bad = _meta_problem(meta, MAX_META_DEPTH)
        if bad is not None:
            raise _err(p, 2, f"meta line {bad}")
        header = _decode(p, head[2], 3)
        if not header.endswith("\n"):
            raise _err(p, 3, "missing column header")
        columns = _check_header(p, 3, header.rstrip("\n").rstrip("\r"))
        text_cols = _text_columns(p, meta, columns)
        first_lineno = HEADER_LINES + 1
        bulk = _read_body_bulk(p, f, f.tell(), first_lineno, columns, text_cols, allow_truncated) \
            if _BULK else None
        if bulk is not None:
            data, n, truncated, warnings = bulk
        else:
            data, n, truncated, warnings = _read_body_lines(p, f, first_lineno, columns, text_cols,
                                                            allow_truncated)
    _check_integer_columns(p, data, text_cols, first_lineno, _tach_counts_range(meta))
    _check_time(p, data, first_lineno)
    for w in warnings:
        log.warning("%s", w)
    return LogData(str(p), meta, columns, data, n, truncated, warnings)


#: Deepest nesting of the meta line's JSON (the config and a hand-over state are 4 levels deep): a
#: meta nested deeper is refused, so no code that walks it (a copy, a rewrite) runs out of stack.
MAX_META_DEPTH = 64


#: per-wheel output channels added after the record's first layout, with the value the flight code
#: records for each while its feature is off (the in-flight friction estimator: fsw.app, channels.py)
LATER_WHEEL_CHANNELS = {
    "adapt_coulomb_nm": lambda cfg: cfg.compensation.coulomb_nm,
    "adapt_viscous_nm_s_rad": lambda cfg: cfg.compensation.viscous_nm_s_rad,
    "adapt_coulomb_sd_nm": lambda cfg: 0.0,
    "adapt_viscous_sd_nm_s_rad": lambda cfg: 0.0,
    "adapt_status": lambda cfg: 0,
}


def fill_later_columns(log_data: LogData, cfg: Any, n_wheels: int) -> list[str]:
    """A log written before the adaptive estimator's channels existed: its ``adapt_*`` columns are
    what the flight code records with ``compensation.adaptive`` off (a function of the config), so
    they are filled in from ``cfg`` (the logged config) and the log replays as it did. Only when
    every one of them is missing and the estimator is off in ``cfg``; -> the names filled (none
    otherwise, and a partial set stays missing: that log was edited, not old)."""
    names = [f"{c}_{i}" for i in range(n_wheels) for c in LATER_WHEEL_CHANNELS]
    if any(nm in log_data.data for nm in names) or cfg.compensation.adaptive.enabled:
        return []
    n = log_data.n_records
    for i in range(n_wheels):
        for c, value in LATER_WHEEL_CHANNELS.items():
            v = value(cfg)
            log_data.data[f"{c}_{i}"] = np.full(n, v, dtype=np.int64 if isinstance(v, int) else np.float64)
    log_data.columns = list(log_data.columns) + names
    return names


def _key_name(k: str) -> str:
    return k if k.isprintable() and 0 < len(k) <= 40 and "." not in k else short_repr(k, 40)


def _meta_problem(obj: dict, limit: int) -> str | None:
    """What makes a parsed meta object one the writer cannot have written, or None: nesting
    deeper than ``limit`` (named by its top-level key) or a non-finite number (``NaN``,
    ``Infinity``, ``1e999``: named by its path, ``initial_state.comp[0][4]``)."""
    for key, top in obj.items():
        stack: list[tuple[Any, int, str]] = [(top, 2, _key_name(key))]
        while stack:
            v, depth, where = stack.pop()
            if isinstance(v, float) and not math.isfinite(v):
                return f"holds a non-finite number ({v!r}) at {where}"
            if isinstance(v, (dict, list)):
                if depth > limit:
                    return f"nested deeper than {limit} levels (under key {short_repr(key, 60)})"
                items = v.items() if isinstance(v, dict) else enumerate(v)
                stack.extend((x, depth + 1, f"{where}.{_key_name(k)}" if isinstance(v, dict) else f"{where}[{k}]")
                             for k, x in reversed(list(items)))
    return None


#: Longest header line (magic, meta, column header) read, in bytes: a meta line is a few kB (the
#: config and a hand-over state); past this the file is not a log (``/dev/zero``, a binary file).
MAX_HEADER_LINE_BYTES = 1 << 24

INT64_MIN, INT64_MAX = -(1 << 63), (1 << 63) - 1


def _text_columns(p: Path, meta: dict, columns: list[str]) -> frozenset[str]:
    """The meta's ``text_columns``: a list of names of the log's columns (what the writer records)."""
    tc = meta.get("text_columns", [])
    if not isinstance(tc, list) or not all(isinstance(c, str) for c in tc):
        raise _err(p, 2, f"meta 'text_columns' must be a list of column names, got {short_repr(tc, 60)}")
    unknown = [c for c in tc if c not in columns]
    if unknown:
        raise _err(p, 2, f"meta 'text_columns' names {short_repr(unknown[0], 60)}, which is not a column "
                         f"of the header (line 3)")
    return frozenset(tc)


def _tach_counts_range(meta: dict) -> tuple[int, int, str] | None:
    """``(lo, hi, why)`` of a tach-count column when the meta's config says the tach word
    (``config.tach.magnitude_bits``): -1 (a logged absence) .. the largest code; else None."""
    cfg = meta.get("config")
    tach = cfg.get("tach") if isinstance(cfg, dict) else None
    bits = tach.get("magnitude_bits") if isinstance(tach, dict) else None
    if type(bits) is not int or not 1 <= bits <= 62:
        return None
    return -1, (1 << bits) - 1, f"the tach word of meta config tach.magnitude_bits = {bits}"


def _check_integer_columns(p: Path, data: dict[str, np.ndarray], text_cols: frozenset[str], first_lineno: int,
                           tach_range: tuple[int, int, str] | None) -> None:
    """The columns of integer telemetry channels (``fsw.telemetry.channels``) hold integers of
    int64 (a tach count: of the tach word, where the meta says it); a column read as float64
    (written ``3.0``) becomes int64. Else ``LogError`` naming the line and the column."""
    from rwdither.fsw.telemetry.channels import channel, is_integer_column

    for c, a in data.items():
        if c in text_cols or a.dtype.kind not in "if" or not is_integer_column(c):
            continue
        lo, hi, why = INT64_MIN, INT64_MAX, "int64"
        if tach_range is not None and channel(c).name == "tach_counts":
            lo, hi, why = tach_range
        if a.dtype.kind == "i":
            if lo == INT64_MIN and hi == INT64_MAX:
                continue
            bad = (a < lo) | (a > hi)
        else:
            # float(INT64_MAX) is 2**63, itself out of range; every other bound is exact in a float
            upper = 2.0 ** 63 if hi == INT64_MAX else float(hi) + 1.0
            bad = ~((a >= float(lo)) & (a < upper) & (a == np.floor(a)))
        if bad.any():
            k = int(np.argmax(bad))
            v = a[k].item()
            what = "not an integer" if v != math.floor(v) else "out of range"
            raise _err(p, first_lineno + k, f"column {short_repr(c, 60)}: {v!r} is {what} "
                                            f"(must be an integer in {lo}..{hi}: {why})")
        if a.dtype.kind == "f":
            data[c] = a.astype(np.int64)


#: the bulk reader is used where it applies (tests switch it off to compare the two readers)
_BULK = True


def _read_body_lines(p: Path, f: Any, first_lineno: int, columns: list[str], text_cols: frozenset[str],
                     allow_truncated: bool) -> tuple[dict[str, np.ndarray], int, bool, list[str]]:
    """The body of an open log (``f`` just past the header), streamed line by line in chunks
    -> (data, n_records, truncated, warnings); every problem raises ``LogError`` naming its line."""
    parts: dict[str, list[np.ndarray]] = {c: [] for c in columns}
    warnings: list[str] = []
    truncated = False
    lineno = first_lineno
    hint = 1 << 22
    chunk = f.readlines(hint)
    while chunk:
        nxt = f.readlines(hint)
        text_ = _decode(p, b"".join(chunk), lineno)
        lines = text_.split("\n")
        complete = lines[-1] == ""
        if complete:
            lines.pop()
        if not nxt:
            truncated = _drop_tail(p, lines, complete, lineno, allow_truncated, warnings)
        lines = [ln[:-1] if ln.endswith("\r") else ln for ln in lines]
        for start in range(0, len(lines), _CHUNK_LINES):
            _parse_chunk(p, lines[start:start + _CHUNK_LINES], lineno + start, columns,
                         text_cols, parts)
        lineno += len(lines)
        chunk = nxt
    return _merge(columns, text_cols, parts), lineno - first_lineno, truncated, warnings


def check_columns(log_data: LogData, required: Iterable[str]) -> None:
    """Raise ``LogError`` naming every required column the log lacks."""
    missing = [c for c in required if c not in log_data.data]
    if missing:
        raise LogError(f"{log_data.path}: missing column(s) {', '.join(missing)} "
                       f"(has: {', '.join(log_data.columns)})")


# ------------------------------------------------------------------------------------------
# plain tach CSV import
# ------------------------------------------------------------------------------------------

TACH_CSV_DOC = """\
Plain tach CSV (data recorded by other tools): optional leading '#' comment lines, then a header
row, then one row per sample. Required: 't_s' (strictly increasing, seconds) and either
'tach_counts' (integer magnitude >= 0) + 'tach_sign' (0 or 1, 1 = negative rate) or 'rate_rad_s'.
Optional: 'torque_nm' (reaction torque, N-m: what the vehicle feels, T_r = -J dw/dt, positive
while a wheel at positive rate slows down), 'motor_torque_nm' (N-m, positive accelerates toward
positive rate). Other columns are read as numbers too. A UTF-8 byte-order mark is skipped; a last
line without a line end is accepted when it parses."""


def read_tach_csv(path: str | os.PathLike) -> LogData:
    """Import a plain CSV of tach data (format: ``TACH_CSV_DOC``), with the log's error rules.

    Returns a ``LogData`` with ``meta = {"source": "tach_csv"}``. Raises ``LogError`` naming file
    and line for a missing header or required column, a wrong field count, a non-numeric or
    non-finite value (column named), a negative or non-integer ``tach_counts``, a ``tach_sign``
    other than 0/1, and a ``t_s`` that is not strictly increasing.
    """
    p = Path(path)
    try:
        raw = p.read_bytes()
    except OSError as e:
        raise LogError(f"{p}: cannot read tach CSV: {e}") from e
    if raw.startswith(b"\xef\xbb\xbf"):     # a UTF-8 byte-order mark (spreadsheet export)
        raw = raw[3:]
    lines, _ = _split_lines(raw, p)
    i = 0
    while i < len(lines) and (lines[i].startswith("#") or lines[i].strip() == ""):
        i += 1
    if i >= len(lines):
        raise _err(p, i + 1, "missing header row")
    columns = _check_header(p, i + 1, lines[i].rstrip("\r"))
    if "t_s" not in columns:
        raise _err(p, i + 1, f"missing column t_s (has: {', '.join(columns)})")
    has_tach = "tach_counts" in columns or "tach_sign" in columns
    if has_tach and not ("tach_counts" in columns and "tach_sign" in columns):
        missing = "tach_sign" if "tach_counts" in columns else "tach_counts"
        raise _err(p, i + 1, f"missing column {missing} (tach data needs tach_counts and tach_sign)")
    if not has_tach and "rate_rad_s" not in columns:
        raise _err(p, i + 1, "missing columns: need tach_counts + tach_sign or rate_rad_s")
    body = [b[:-1] if b.endswith("\r") else b for b in lines[i + 1:]]
    while body and body[-1].strip() == "":  # trailing blank lines of an edited file
        body.pop()
    first = i + 2
    data = _parse_rows(p, body, first, columns, frozenset())
    if has_tach:
        # a float beyond int64 (1e300) would wrap in the cast: refused like a negative count
        for name, ok, what in (("tach_counts", lambda a: (a >= 0) & ((a < 2.0 ** 63) if a.dtype.kind == "f" else True),
                                "a non-negative integer of int64"),
                               ("tach_sign", lambda a: (a == 0) | (a == 1), "0 or 1")):
            a = data[name]
            good = ok(a) & (a == np.round(a))
            if not good.all():
                k = int(np.argmax(~good))
                raise _err(p, first + k, f"column {name!r}: must be {what}, got {a[k].item()!r}")
            data[name] = a.astype(np.int64)
    _check_time(p, data, first)
    return LogData(str(p), {"source": "tach_csv"}, columns, data, len(body))


__all__ = ["LogData", "ReplayError", "read_log", "check_columns", "read_tach_csv", "TACH_CSV_DOC"]
