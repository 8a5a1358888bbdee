"""The telemetry log's bulk reader (pyarrow) against the line reader (ground.logs).

``read_log`` parses a body of number characters with pyarrow's CSV reader and everything else
line by line. Exercised here (TLM-LOG-002, TLM-LOG-003):
  - values written by the writer read back bit for bit through the bulk reader (hypothesis floats
    including -0.0, subnormals, 17-digit values; ints up to the int64 limits and beyond);
  - the bulk reader is taken where it applies and gives exactly what the line reader gives
    (dtypes, bit patterns, record count, truncation warnings), also across pyarrow blocks;
  - on arbitrary bodies of number characters the two readers agree: same data or the same
    ``LogError`` (so every error is still named with file and line);
  - error cases deep in a multi-block file are named with file and line.
"""
from __future__ import annotations

import contextlib
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from rwdither.fsw.telemetry.log import LogError, TelemetryLogWriter
from rwdither.ground import logs as tlog
from rwdither.ground.logs import read_log

HEAD = '# rwdither-log v1\n# meta: {"purpose":"test"}\n'


def bits(a: np.ndarray) -> np.ndarray:
    return a.view(np.uint64) if a.dtype.kind == "f" else a


@contextlib.contextmanager
def bulk_only():
    """Fail if the line reader is called (the bulk reader must have taken the body)."""
    def refuse(*a, **k):
        raise AssertionError("the line reader was used")
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(tlog, "_read_body_lines", refuse)
        yield


@contextlib.contextmanager
def small_blocks(block: int = 4096, scan: int = 1024):
    """pyarrow blocks and scan pieces of a few lines: a small file spans many of each."""
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(tlog, "_BULK_BLOCK_BYTES", block)
        mp.setattr(tlog, "_BULK_SCAN_BYTES", scan)
        yield


def read_both(path: Path, **kw):
    """(bulk-enabled result or LogError, line-reader result or LogError)."""
    out = []
    for bulk in (True, False):
        with pytest.MonkeyPatch.context() as mp:
            mp.setattr(tlog, "_BULK", bulk)
            try:
                out.append(read_log(path, **kw))
            except LogError as e:
                out.append(e)
    return out


def assert_same(a, b) -> None:
    if isinstance(a, LogError) or isinstance(b, LogError):
        assert type(a) is type(b) and str(a) == str(b), (a, b)
        return
    assert (a.columns, a.n_records, a.truncated, a.warnings, a.meta) == \
           (b.columns, b.n_records, b.truncated, b.warnings, b.meta)
    for c in a.columns:
        assert a[c].dtype == b[c].dtype, c
        if a[c].dtype == object:
            assert a[c].tolist() == b[c].tolist(), c
        else:
            assert np.array_equal(bits(a[c]), bits(b[c])), c


finite = st.floats(allow_nan=False, allow_infinity=False)
special = st.sampled_from([0.0, -0.0, 5e-324, -5e-324, 2.225073858507201e-308, 2.2250738585072014e-308,
                           1.7976931348623157e308, -1.7976931348623157e308, 0.1, 1 / 3, 0.30000000000000004,
                           1e16, 1.2345678901234567e-300, 9007199254740993.0, 123456789012345.67])
int64 = st.integers(-2 ** 63, 2 ** 63 - 1)
big = st.sampled_from([2 ** 63 - 1, -2 ** 63, 2 ** 53 + 1, -(2 ** 53) - 1, 0, -1, 10 ** 18])


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(rows=st.lists(st.tuples(st.one_of(finite, special), st.one_of(int64, big), finite,
                               st.integers(-10 ** 30, 10 ** 30)), min_size=1, max_size=60))
def test_bulk_reader_round_trips_floats_and_ints_bit_exactly(tmp_path_factory, rows):
    p = tmp_path_factory.mktemp("rt") / "rt.log.csv"
    cols = ["t_s", "f", "i", "g", "huge"]
    with TelemetryLogWriter(p, {"purpose": "test"}, cols) as w:
        for k, (f, i, g, h) in enumerate(rows):
            w.write({"t_s": float(k), "f": f, "i": i, "g": g, "huge": h})
    with bulk_only(), small_blocks():
        d = read_log(p, allow_truncated=False)
    assert d.n_records == len(rows) and not d.truncated
    assert all(a.flags.writeable for a in d.data.values())     # writable arrays, like the line reader's
    fs = np.array([r[0] for r in rows], dtype=np.float64)
    assert d["f"].dtype == np.float64 and np.array_equal(d["f"].view(np.uint64), fs.view(np.uint64))
    assert d["i"].dtype == np.int64 and d["i"].tolist() == [r[1] for r in rows]
    gs = np.array([r[2] for r in rows], dtype=np.float64)
    assert np.array_equal(d["g"].view(np.uint64), gs.view(np.uint64))
    hs = [r[3] for r in rows]
    if all(-2 ** 63 <= h < 2 ** 63 for h in hs):
        assert d["huge"].dtype == np.int64 and d["huge"].tolist() == hs
    else:   # a value beyond int64: the column is float64, each value the nearest float
        assert d["huge"].dtype == np.float64 and d["huge"].tolist() == [float(h) for h in hs]
    assert_same(*read_both(p))


def big_log(path: Path, n: int = 3000, mixed_at: int | None = None) -> None:
    """A log of n records; column ``m`` holds integers, floats from record ``mixed_at`` on."""
    cols = ["t_s", "cycle", "x", "m"]
    with TelemetryLogWriter(path, {"purpose": "test"}, cols, fsync_every=1 << 30) as w:
        for k in range(n):
            m = k if mixed_at is None or k < mixed_at else k + 0.5
            w.write({"t_s": 0.2 * k, "cycle": k, "x": math.sin(k) * 10.0 ** (k % 40 - 20), "m": m})


@pytest.mark.parametrize("mixed_at", [None, 0, 1500, 2999])
def test_bulk_reader_across_blocks_matches_the_line_reader(tmp_path, mixed_at):
    p = tmp_path / "big.log.csv"
    big_log(p, mixed_at=mixed_at)
    with bulk_only(), small_blocks():
        d = read_log(p)
    assert d["cycle"].dtype == np.int64 and d["t_s"].dtype == np.float64
    assert d["m"].dtype == (np.int64 if mixed_at is None else np.float64)
    assert all(a.flags.writeable for a in d.data.values())
    with small_blocks():
        assert_same(d, read_both(p)[1])


def test_bulk_reader_drops_a_torn_line_and_a_nul_tail_like_the_line_reader(tmp_path):
    p = tmp_path / "t.log.csv"
    big_log(p, 500)
    whole = p.read_bytes()
    for tail in (b"1.5,3", b"\x00" * 300, b"\x00\x00\n\x00", b"99.0,1,2\x00\x00", b"\x00" * 70000):
        p.write_bytes(whole + tail)
        a, b = read_both(p)
        assert_same(a, b)
        assert a.truncated and a.n_records == 500 and a.warnings
        assert all(w.startswith(f"{p}:") for w in a.warnings)
        assert_same(*read_both(p, allow_truncated=False))
        with pytest.raises(LogError, match=rf"^{p}:\d+: "):
            read_log(p, allow_truncated=False)


def test_bulk_reader_is_skipped_for_text_with_letters_and_taken_for_numeric_text(tmp_path):
    p = tmp_path / "text.log.csv"
    with TelemetryLogWriter(p, {}, ["t_s", "fault", "x"], text_columns=["fault"]) as w:
        for k in range(50):
            w.write({"t_s": float(k), "fault": "0" if k % 7 else "12", "x": k * 0.5})
    with bulk_only():
        d = read_log(p)
    assert d["fault"].dtype == object and d["fault"][0] == "12" and d["fault"][1] == "0"
    assert_same(d, read_both(p)[1])
    q = tmp_path / "text2.log.csv"
    with TelemetryLogWriter(q, {}, ["t_s", "fault", "x"], text_columns=["fault"]) as w:
        for k in range(50):
            w.write({"t_s": float(k), "fault": "" if k % 7 else "overcurrent, latched", "x": k * 0.5})
    a, b = read_both(q)
    assert_same(a, b)
    assert a["fault"][0] == "overcurrent, latched" and a["fault"][1] == ""


# every one of these breaks line 4 + k of a 3000-record log; the message names that line
BREAKS = [
    ("1.0,5", "expected 4 fields, got 2"),
    ("1.0,5,1,2,3", "expected 4 fields, got 5"),
    ("", "empty line"),
    ("{t},{k},1.5e,0", "column 'x': not a number: '1.5e'"),
    ("{t},{k},1e400,0", "column 'x': non-finite value '1e400'"),
    ("{t},{k},-1e999,0", "column 'x': non-finite value '-1e999'"),
    ("{t},{k},nan,0", "column 'x': non-finite value 'nan'"),
    ("{t},{k},2024-01-01,0", "column 'x': not a number: '2024-01-01'"),
    ("{t},{k},,0", "column 'x': not a number: ''"),
    ("{t},{k},1-2,0", "column 'x': not a number: '1-2'"),
    ("{t},{k},0x10,0", "column 'x': not a number: '0x10'"),
    ("{tp},{k},1.0,0", "t_s not increasing"),     # the previous record's time again
]


@pytest.mark.parametrize("k", [0, 1777, 2999])
@pytest.mark.parametrize("line,msg", BREAKS)
def test_errors_deep_in_a_bulk_file_name_file_and_line(tmp_path, line, msg, k):
    p = tmp_path / "bad.log.csv"
    big_log(p)
    lines = p.read_text().split("\n")
    tp = repr(0.2 * (k - 1)) if k else "1e9"       # record 0: later than record 1
    lines[3 + k] = line.format(t=repr(0.2 * k), tp=tp, k=k)
    p.write_text("\n".join(lines))
    with small_blocks():
        with pytest.raises(LogError) as e:
            read_log(p)
        a, b = read_both(p)
    at = 4 + k + (1 if "not increasing" in msg and k == 0 else 0)
    assert str(e.value).startswith(f"{p}:{at}: "), str(e.value)
    assert msg in str(e.value), str(e.value)
    assert_same(a, b)


def test_plus_signs_only_as_exponent_signs_in_the_bulk_reader(tmp_path):
    """``+3`` is an integer to the line reader (numpy) and a float to pyarrow: such a body is read
    line by line; ``1e+16`` (what ``repr`` writes) stays in bulk."""
    p = tmp_path / "plus.log.csv"
    p.write_text(HEAD + "t_s,a,b\n" + "".join(f"{k}.0,+{k},1e+16\n" for k in range(20)))
    a, b = read_both(p)
    assert_same(a, b)
    assert a["a"].dtype == np.int64 and a["a"].tolist() == list(range(20))
    q = tmp_path / "exp.log.csv"
    q.write_text(HEAD + "t_s,a,b\n" + "".join(f"{k}.0,{k},1E+16\n" for k in range(20)))
    with bulk_only():
        d = read_log(q)
    assert d["b"].tolist() == [1e16] * 20 and d["a"].dtype == np.int64


junk = st.text(alphabet="0123456789-.eE+", max_size=6)
int_text = st.from_regex(r"[+-]?0*[0-9]{1,20}", fullmatch=True)
float_text = st.one_of(st.from_regex(r"[+-]?[0-9]*\.?[0-9]*([eE][+-]?[0-9]{1,3})?", fullmatch=True),
                       finite.map(repr))
column_kinds = st.sampled_from([int_text, float_text, st.one_of(int_text, float_text), junk])


@st.composite
def bodies(draw):
    """Rows of a log with columns t_s, a, b: each column mostly of one kind of number text."""
    kinds = [draw(column_kinds) for _ in range(2)]
    n = draw(st.integers(0, 12))
    rows = []
    for k in range(n):
        t = repr(float(k)) if draw(st.integers(0, 9)) else draw(float_text)
        fields = [t] + [draw(st.one_of(kind, junk) if draw(st.integers(0, 19)) == 0 else kind) for kind in kinds]
        if draw(st.integers(0, 29)) == 0:
            fields = fields[:draw(st.integers(0, 3))]       # a wrong field count
        rows.append(",".join(fields))
    return rows


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(rows=bodies(), tail=st.sampled_from(["", "\x00\x00", "1,", "\n", "\n\x00"]), strict=st.booleans())
def test_bulk_and_line_readers_agree_on_any_body_of_number_characters(tmp_path_factory, rows, tail, strict):
    """Same data or the same LogError (file and line) for bodies the bulk reader may take."""
    p = tmp_path_factory.mktemp("any") / "any.log.csv"
    p.write_text(HEAD + "t_s,a,b\n" + "".join(r + "\n" for r in rows) + tail)
    with small_blocks(block=64, scan=16):
        assert_same(*read_both(p, allow_truncated=not strict))
