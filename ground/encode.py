"""Telemetry-log rows from column arrays: :func:`encode_rows`, byte for byte what
``fsw.telemetry.log.TelemetryLogWriter.encode_row`` writes for the same values, row by row.

A population flies the compiled flight code many cycles per call and gets its outputs back as
arrays (one value per cycle and column); encoding them one Python tuple at a time costs more than
the case itself. Here a whole block is encoded at once and handed to
``TelemetryLogWriter.write_encoded`` (one ``os.write``).

How it is fast and still exact:

- Most columns of a simulation log repeat few distinct values (counts, signs, statuses, flags,
  dither constants, zeros). A constant column is formatted once; a column of few distinct values is
  formatted once per distinct value (Arrow's ``dictionary_encode`` of the bit patterns, so ``-0.0``
  and ``0.0`` stay two strings), and a run of adjacent such columns once per distinct combination
  (``a,b,c``, one field of the row), mapped back with Arrow's ``take``.
- The other values are formatted by Arrow's cast to string (shortest round-trip digits, the same
  digits as Python's ``repr``) and brought to ``repr``'s layout class by class: Arrow writes
  positional notation for decimal exponents -6..9 and ``1e-7``-style exponents, ``repr`` writes
  positional for -4..15 (``.0`` after an integral value) and at least two exponent digits. The
  class of a value is told from the value itself (``|v| >= 1e-4`` as a float64 comparison: the
  shortest digits of ``v`` have a decimal exponent of at least -4 exactly then), so only the few
  values of a class that differs are rewritten; non-integral values of 1e10..1e16 are formatted by
  ``repr`` itself.
- The rows are joined by Arrow (``binary_join_element_wise``) and the body is the joined array's
  data buffer: no Python object per row.

On first use the Arrow path is checked against ``repr`` on probe values of every layout class (both
signs, every exponent from -324 to 308, the class edges, subnormals); if an Arrow build formats
differently, every value is formatted by ``repr``/``str`` instead (exact, slower).
"""
from __future__ import annotations

import functools
from collections.abc import Sequence

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

__all__ = ["encode_rows"]

_INT64_MIN = -(2 ** 63)
_INT64_MAX = 2 ** 63 - 1
#: a column with at most this many distinct values has them formatted by repr/str (cheaper than Arrow's calls)
_FEW_DISTINCT = 32
#: a column (or a run of columns) with more than 1/_GROUP_SHARE of its rows distinct is formatted row by row
_GROUP_SHARE = 8
#: rows of a column sampled first: more than 3/4 of them distinct -> the column is taken as mostly distinct
_SAMPLE = 64
_STR = pa.large_string()
_COMMA = pa.scalar(",", _STR)
_NEWLINE = pa.scalar("\n", _STR)
_EMPTY = pa.scalar("", _STR)
_POINT0 = pa.scalar(".0", _STR)


def _where(k: int, i: int) -> str:
    return f"encode_rows: column {k}, row {i}"


def _column(k: int, values: object, integer: bool, n: int) -> np.ndarray:
    """Column ``k`` checked: int64 for an integer column, float64 (finite) for a float column."""
    a = np.asarray(values)
    if a.ndim != 1:
        raise ValueError(f"encode_rows: column {k}: expected a 1-D array, got shape {a.shape}")
    if a.shape[0] != n:
        raise ValueError(f"encode_rows: column {k}: {a.shape[0]} rows, column 0 has {n} (ragged columns)")
    kind = a.dtype.kind
    if kind not in "biuf":
        raise ValueError(f"encode_rows: column {k}: unsupported dtype {a.dtype} (float64 or int64 expected)")
    if integer:
        if kind in "bi":
            return a.astype(np.int64, copy=False)
        if kind == "u":
            if n and int(a.max()) > _INT64_MAX:
                i = int(np.argmax(a > _INT64_MAX))
                raise ValueError(f"{_where(k, i)}: integer {int(a[i])} is out of int64 range")
            return a.astype(np.int64)
        f = a.astype(np.float64, copy=False)
        with np.errstate(invalid="ignore"):
            ok = np.isfinite(f) & (f == np.trunc(f)) & (f >= -(2.0 ** 63)) & (f < 2.0 ** 63)
        if not ok.all():
            i = int(np.argmin(ok))
            raise ValueError(f"{_where(k, i)}: integer column holds {float(f[i])!r}, "
                             f"not an integer within int64 range")
        return f.astype(np.int64)
    f = a.astype(np.float64, copy=False)  # an integer array in a float column: float(v) rounds the same way
    ok = np.isfinite(f)
    if not ok.all():
        i = int(np.argmin(ok))
        raise ValueError(f"{_where(k, i)}: not finite ({float(f[i])!r})")
    return f


# ------------------------------------------------------------------------------------------
# formatting many values at once

def _fix(t: pa.Array, mask: np.ndarray, fn: object) -> pa.Array:
    """``t`` with the entries under ``mask`` replaced by ``fn`` of them."""
    if not mask.any():
        return t
    if mask.all():
        return fn(t)  # type: ignore[operator]
    m = pa.array(mask)
    return pc.replace_with_mask(t, m, fn(t.filter(m)))  # type: ignore[operator]


def _arrow_repr(v: np.ndarray) -> pa.Array:
    """``[repr(x) for x in v]`` (finite float64) as an Arrow large_string array."""
    s = pc.cast(pa.array(v), _STR)
    a = np.abs(v)
    # the layout classes where Arrow and repr differ (decimal exponent e of the shortest digits:
    # e >= k exactly when |v| >= float(10**k), the double nearest 10**k)
    integral = (a < 1e10) & (v == np.trunc(v))      # Arrow "12", "-0"; repr "12.0", "-0.0"
    small = (a >= 1e-6) & (a < 1e-4)                # e -5, -6: Arrow "0.0000123"; repr "1.23e-05"
    one_digit = (a >= 1e-9) & (a < 1e-6)            # e -7..-9: Arrow "1e-7"; repr "1e-07"
    big = (a >= 1e10) & (a < 1e16)                  # e 10..15: Arrow "1.5e+10"; repr positional
    special = integral | small | one_digit | big
    if not special.any():
        return s
    every = bool(special.all())
    t = s if every else s.filter(pa.array(special))  # the special entries only; each class is rewritten there
    t = _fix(t, integral[special], lambda x: pc.binary_join_element_wise(x, _POINT0, _EMPTY))
    e5 = (a >= 1e-5) & (a < 1e-4)
    t = _fix(t, e5[special], lambda x: pc.replace_substring(pc.replace_substring_regex(
        x, r"^(-?)0\.0000([1-9])(\d*)$", r"\1\2.\3e-05"), ".e", "e"))
    e6 = (a >= 1e-6) & (a < 1e-5)
    t = _fix(t, e6[special], lambda x: pc.replace_substring(pc.replace_substring_regex(
        x, r"^(-?)0\.00000([1-9])(\d*)$", r"\1\2.\3e-06"), ".e", "e"))
    t = _fix(t, one_digit[special], lambda x: pc.replace_substring(x, "e-", "e-0"))
    if big.any():  # rare in a log: repr itself
        t = _fix(t, big[special], lambda x: pa.array([repr(y) for y in v[big].tolist()], _STR))
    if every:
        return t
    # put the rewritten entries back: a take from [s, t] (cheaper than replace_with_mask)
    index = np.arange(len(v))
    index[special] = len(v) + np.arange(len(t))
    return pc.take(pa.concat_arrays([s, t]), pa.array(index))


def _arrow_str(v: np.ndarray) -> pa.Array:
    return pc.cast(pa.array(v), _STR)


def _probe_values() -> np.ndarray:
    rng = np.random.default_rng(20240611)
    edges = [0.0, 5e-324, 2.2250738585072014e-308, 1.7976931348623157e308, 0.1 + 0.2, 1.0 / 3.0]
    for e in range(-324, 309):
        for m in (1.0, 1.5, 9.87654321, 9.999999999999999, 1.2345678901234567):
            with np.errstate(over="ignore"):
                x = m * 10.0 ** e if e > -300 else float(f"{m}e{e}")
            if np.isfinite(x):
                edges.append(float(x))
        if -320 < e < 300:
            p = 10.0 ** e
            edges += [p, float(np.nextafter(p, 0.0)), float(np.nextafter(p, np.inf))]
    edges += list(np.trunc(rng.uniform(-1e16, 1e16, 200))) + list(rng.uniform(-1e16, 1e16, 200))
    edges += list(rng.standard_normal(500) * 10.0 ** rng.integers(-12, 18, 500))
    v = np.array(edges, dtype=np.float64)
    return np.concatenate([v, -v])


@functools.lru_cache(maxsize=1)
def _arrow_exact() -> bool:
    """Whether this pyarrow's float and int casts give ``repr``/``str`` on the probe values."""
    try:
        v = _probe_values()
        if _arrow_repr(v).to_pylist() != [repr(x) for x in v.tolist()]:
            return False
        iv = np.array([0, 1, -1, 7, -42, 10 ** 18, _INT64_MIN, _INT64_MAX], dtype=np.int64)
        return _arrow_str(iv).to_pylist() == [str(x) for x in iv.tolist()]
    except (pa.ArrowException, ValueError, TypeError):  # an Arrow without one of these kernels
        return False


def _py_format(integer: bool):
    return str if integer else float.__repr__


def _unique_strings(vals: np.ndarray, integer: bool) -> list[str]:
    """The strings of a column's distinct values (repr/str for a few, Arrow for many)."""
    if len(vals) <= _FEW_DISTINCT:
        return list(map(_py_format(integer), vals.tolist()))
    return (_arrow_str if integer else _arrow_repr)(vals).to_pylist()


class _Group:
    """A run of adjacent columns of few distinct values, formatted as one field of ``a,b,c``: each
    distinct combination of their values is formatted once and mapped back with ``take``."""

    def __init__(self) -> None:
        self.members: list[tuple[np.ndarray | None, list[str]]] = []  # (codes or None: constant, strings)
        self.codes: np.ndarray | None = None  # dense codes of the combinations, in order of first row

    def try_add(self, codes: np.ndarray | None, strs: list[str], limit: int) -> bool:
        if codes is not None:
            if self.codes is None:
                combined = codes
            else:
                enc = pc.dictionary_encode(pa.array(self.codes * len(strs) + codes))
                if len(enc.dictionary) > limit:
                    return False
                combined = enc.indices.to_numpy().astype(np.int64)
            self.codes = combined
        self.members.append((codes, strs))
        return True

    def part(self, end: str = "") -> pa.Array | pa.Scalar:
        """The group's field of every row (``end`` appended: the row's line end, if it is last)."""
        if self.codes is None:
            return pa.scalar(",".join(strs[0] for _, strs in self.members) + end, _STR)
        peak = np.maximum.accumulate(self.codes)
        first = np.flatnonzero(np.concatenate(([True], peak[1:] > peak[:-1])))  # first row of each code
        fields = []
        for codes, strs in self.members:
            if codes is None:
                fields.append([strs[0]] * len(first))
            else:
                fields.append([strs[i] for i in codes[first].tolist()])
        combos = [",".join(t) + end for t in zip(*fields, strict=True)]
        return pc.take(pa.array(combos, _STR), pa.array(self.codes))


def _parts(cols: list[np.ndarray], kinds: list[bool]) -> tuple[list[pa.Array | pa.Scalar], bool]:
    """The fields of every row, in column order: an array per mostly-distinct column, one field
    (scalar or array) per run of adjacent columns of few distinct values; and whether the line end
    is still to be added (the last field is a mostly-distinct column's, else it holds the line end)."""
    n = len(cols[0])
    limit = max(_FEW_DISTINCT, n // _GROUP_SHARE)
    parts: list[pa.Array | pa.Scalar] = []
    group = _Group()
    # a mostly-distinct column the same, bit for bit, as one already formatted (a simulation log's
    # attitude and tach stamps, its seqs and cycle) reuses that column's strings
    formatted: dict[tuple[bool, bytes], pa.Array] = {}
    for col, integer in zip(cols, kinds, strict=True):
        keys = col if integer else col.view(np.int64)  # bit patterns: -0.0 and 0.0 stay apart
        codes: np.ndarray | None = None
        if (keys == keys[0]).all():
            strs = [_py_format(integer)(col[0].item())]
        else:
            distinct = n >= 4 * _SAMPLE and len(set(keys[:_SAMPLE].tolist())) > _SAMPLE * 3 // 4
            enc = None if distinct else pc.dictionary_encode(pa.array(keys))
            if enc is None or len(enc.dictionary) > limit:  # mostly distinct: format the column itself
                if group.members:
                    parts.append(group.part())
                    group = _Group()
                key = (integer, col.tobytes())
                done = formatted.get(key)
                if done is None:
                    done = formatted[key] = _arrow_str(col) if integer else _arrow_repr(col)
                parts.append(done)
                continue
            codes = enc.indices.to_numpy().astype(np.int64)
            uniq = enc.dictionary.to_numpy()
            strs = _unique_strings(uniq if integer else uniq.view(np.float64), integer)
        if not group.try_add(codes, strs, limit):
            parts.append(group.part())
            group = _Group()
            group.try_add(codes, strs, limit)
    if group.members:
        parts.append(group.part("\n"))
        return parts, False
    return parts, True


def _encode_python(cols: list[np.ndarray], kinds: list[bool]) -> bytes:
    """The rows formatted by repr/str one value at a time (exact everywhere, slow)."""
    fields = [list(map(_py_format(k), c.tolist())) for c, k in zip(cols, kinds, strict=True)]
    return "".join([",".join(r) + "\n" for r in zip(*fields, strict=True)]).encode()


def encode_rows(columns: Sequence[np.ndarray], integer: Sequence[bool]) -> bytes:
    """The log rows of column arrays: ``columns[k]`` holds column k's value for every row.

    ``integer[k]``: column k is an integer column (``str(int(v))``; a float array may hold its
    values, e.g. ``3.0`` -> ``3``), else a float column (``repr(float(v))``: ``0.0``, ``1e-05``,
    ``-0.0``). The result equals ``b"".join(writer.encode_row(row) for row in rows)`` with
    ``row[k] = int(v)`` / ``float(v)``; no rows give ``b""``. ``ValueError`` (naming the column
    index and the row) for a non-finite value in a float column, a non-integral or out-of-int64 value
    in an integer column, ragged or non-1-D columns, or a dtype that is not a number.
    """
    cols_in = list(columns)
    kinds = [bool(x) for x in integer]
    if not cols_in:
        raise ValueError("encode_rows: at least one column is required")
    if len(kinds) != len(cols_in):
        raise ValueError(f"encode_rows: {len(kinds)} integer flags for {len(cols_in)} columns")
    n = np.shape(cols_in[0])[0] if np.ndim(cols_in[0]) >= 1 else -1
    cols = [_column(k, c, kinds[k], n) for k, c in enumerate(cols_in)]
    if n == 0:
        return b""
    if not _arrow_exact():
        return _encode_python(cols, kinds)
    parts, add_newline = _parts(cols, kinds)
    if len(parts) == 1 and isinstance(parts[0], pa.Scalar):  # every column constant
        return parts[0].as_py().encode() * n
    rows = pc.binary_join_element_wise(*parts, _COMMA)
    if add_newline:
        rows = pc.binary_join_element_wise(rows, _EMPTY, _NEWLINE)  # row + "\n" + ""
    offsets = np.frombuffer(rows.buffers()[1], dtype=np.int64)[rows.offset:rows.offset + n + 1]
    start, stop = int(offsets[0]), int(offsets[-1])
    return rows.buffers()[2][start:stop].to_pybytes()
