"""Log rows from column arrays (ground.encode.encode_rows) and block writes
(TelemetryLogWriter.write_encoded): the bytes are those ``encode_row`` writes, row by row, and a log
written in blocks reads back exactly."""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from rwdither.fsw.telemetry.log import TelemetryLogWriter
from rwdither.ground import encode
from rwdither.ground.encode import encode_rows
from rwdither.ground.logs import read_log

INT64_MIN, INT64_MAX = -(2 ** 63), 2 ** 63 - 1
HAND_FLOATS = [0.0, -0.0, 1e-5, 1e16, 1.5e300, 5e-324, 0.1 + 0.2, -1e-5, 1e-4, 9.99e-5, 1.5e-6, 2.5e-7,
               1e-9, 1.2e-10, 1e10, 123456789012.5, 9999999999999998.0, 1.0, -3.0, 1e22, -2.2250738585072014e-308,
               1.7976931348623157e308, 0.2, 1e15, 123.456]
HAND_INTS = [0, -1, -42, 7, INT64_MAX, INT64_MIN, 10 ** 18, -(10 ** 15), 3, 195, 1, 2, 60, -7, 99, 4095,
             1 << 40, 5, 6, 8, 9, 11, 12, 13, 14]


@pytest.fixture(scope="module")
def writers(tmp_path_factory):
    """A writer per column count (encode_row depends on the columns only)."""
    d = tmp_path_factory.mktemp("enc")
    made: dict[int, TelemetryLogWriter] = {}

    def get(m: int) -> TelemetryLogWriter:
        if m not in made:
            made[m] = TelemetryLogWriter(d / f"w{m}.log.csv", {}, [f"c{k}" for k in range(m)])
        return made[m]

    yield get
    for w in made.values():
        w.close()


def reference(writer: TelemetryLogWriter, columns, integer) -> bytes:
    """What encode_row writes: row[k] is int(v) for an integer column, float(v) for a float column."""
    n = len(columns[0]) if columns else 0
    rows = ([int(c[i]) if integer[k] else float(c[i]) for k, c in enumerate(columns)] for i in range(n))
    return b"".join(writer.encode_row(r) for r in rows)


def both_paths(columns, integer) -> bytes:
    """encode_rows through the Arrow path and the repr path; they must agree."""
    fast = encode_rows(columns, integer)
    saved = encode._arrow_exact
    encode._arrow_exact = lambda: False
    try:
        slow = encode_rows(columns, integer)
    finally:
        encode._arrow_exact = saved
    assert fast == slow
    return fast


def test_installed_pyarrow_takes_the_fast_path():
    # the probe values cover every layout class; a pyarrow formatting otherwise would fall back to repr
    assert encode._arrow_exact()


def test_hand_picked_values_match_encode_row(writers):
    floats = np.array(HAND_FLOATS)
    ints = np.array(HAND_INTS, dtype=np.int64)
    cols = [floats, ints, floats[::-1].copy(), ints[::-1].copy(),
            ints.copy(),                                  # a float column given as int64: float(v)
            (ints % 1000).astype(np.float64) - 500.0,     # an integer column held in float64: 3.0 -> "3"
            np.full(len(floats), -0.0), np.full(len(floats), 1e-5)]
    integer = [False, True, False, True, False, True, False, False]
    out = both_paths(cols, integer)
    assert out == reference(writers(len(cols)), cols, integer)
    first = out.split(b"\n")[0].split(b",")
    assert first[0] == b"0.0" and first[1] == b"0" and first[4] == b"0.0" and first[6] == b"-0.0"
    assert out.split(b"\n")[1].split(b",")[0] == b"-0.0"
    assert out.split(b"\n")[2].split(b",")[0] == b"1e-05"
    assert b"9223372036854775807" in out and b"-9223372036854775808" in out


def test_every_layout_class_and_column_shape_match_encode_row(writers):
    """The probe values (every decimal exponent, both signs, class edges, subnormals) as a
    mostly-distinct column, a column of values all in one class Arrow writes otherwise, and columns
    of 1, 2, 32, 33, 64 and 600 distinct values (repr'd uniques, Arrow-formatted uniques, a run of
    columns whose combinations overflow a group)."""
    v = encode._probe_values()
    rng = np.random.default_rng(7)
    n = len(v)
    pool = rng.permutation(v)
    cols: list[np.ndarray] = [v, rng.uniform(1e-9, 9.9e-7, n) * rng.choice([-1.0, 1.0], n)]  # every value rewritten
    integer = [False, False]
    for k in (1, 2, 32, 33, 64, 600):
        cols.append(pool[rng.integers(0, k, n)])
        integer.append(False)
        cols.append(rng.integers(-5 * k, 5 * k + 1, k)[rng.integers(0, k, n)])
        integer.append(True)
    cols.append(np.arange(n, dtype=np.int64) * 7919)  # a distinct integer column last (line end added)
    integer.append(True)
    assert both_paths(cols, integer) == reference(writers(len(cols)), cols, integer)


def _column(integer: bool, values: list) -> np.ndarray:
    return np.array(values, dtype=np.int64 if integer else np.float64)


finite = st.floats(allow_nan=False, allow_infinity=False)   # subnormals and -0.0 included
int64s = st.integers(INT64_MIN, INT64_MAX)


@st.composite
def tables(draw):
    n = draw(st.integers(0, 12))
    m = draw(st.integers(1, 5))
    cols, integer = [], []
    for _ in range(m):
        is_int = draw(st.booleans())
        elem = int64s if is_int else finite
        if draw(st.booleans()):  # few distinct values, repeated: the grouped path
            pool = draw(st.lists(elem, min_size=1, max_size=3))
            values = draw(st.lists(st.sampled_from(pool), min_size=n, max_size=n))
        else:
            values = draw(st.lists(elem, min_size=n, max_size=n))
        cols.append(_column(is_int, values))
        integer.append(is_int)
    return cols, integer


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(tables())
def test_drawn_arrays_match_encode_row(writers, table):
    cols, integer = table
    assert both_paths(cols, integer) == reference(writers(len(cols)), cols, integer)


@pytest.mark.parametrize("bad, where", [(np.nan, "column 1, row 2"), (np.inf, "column 1, row 2"),
                                         (-np.inf, "column 1, row 2")])
def test_non_finite_float_is_refused_naming_column_and_row(bad, where):
    f = np.array([0.0, 1.0, bad, 3.0])
    with pytest.raises(ValueError, match=where):
        encode_rows([np.arange(4), f], [True, False])


@pytest.mark.parametrize("bad", [0.5, np.nan, 2.0 ** 63, -(2.0 ** 64), np.inf])
def test_integer_column_with_a_non_integer_is_refused(bad):
    col = np.array([1.0, 2.0, 3.0, bad, 5.0])
    with pytest.raises(ValueError, match="column 0, row 3"):
        encode_rows([col], [True])


def test_uint64_beyond_int64_is_refused():
    with pytest.raises(ValueError, match="column 0, row 1"):
        encode_rows([np.array([1, 2 ** 63], dtype=np.uint64)], [True])


@pytest.mark.parametrize("cols, integer, match", [
    ([np.zeros(3), np.zeros(4)], [False, False], "ragged"),
    ([np.zeros((2, 2))], [False], "1-D"),
    ([np.array(["a", "b"])], [False], "dtype"),
    ([np.zeros(3)], [False, True], "integer flags"),
    ([], [], "at least one column"),
])
def test_malformed_columns_are_refused(cols, integer, match):
    with pytest.raises(ValueError, match=match):
        encode_rows(cols, integer)


@pytest.mark.parametrize("n", [2, 40, 3000])
def test_zero_and_negative_zero_stay_apart(writers, n):
    zeros = np.where(np.arange(n) % 2 == 1, -0.0, 0.0)
    cols = [zeros, np.arange(n, dtype=np.int64), zeros * 1.0, np.full(n, 2, dtype=np.int64)]
    integer = [False, True, False, True]
    out = both_paths(cols, integer)
    assert out == reference(writers(4), cols, integer)
    assert out.startswith(b"0.0,0,0.0,2\n-0.0,1,-0.0,2\n")


def test_identical_distinct_columns_are_formatted_once_and_still_exact(writers):
    """A mostly-distinct column the same bit for bit as an earlier one reuses its strings; the same
    numbers as an integer column, or differing in one bit, are formatted on their own."""
    n = 600
    t = np.arange(n) * 0.2
    other = t.copy()
    other[-1] = np.nextafter(other[-1], 1e9)
    cols = [t, np.arange(n, dtype=np.int64), t.copy(), other, np.arange(n, dtype=np.int64), np.arange(n) * 1.0]
    integer = [False, True, False, False, True, False]
    out = both_paths(cols, integer)
    assert out == reference(writers(6), cols, integer)
    last = out.splitlines()[-1].split(b",")
    assert last[0] == last[2] != last[3] and last[1] == last[4] == b"599" and last[5] == b"599.0"


def test_no_rows_give_no_bytes():
    assert encode_rows([np.zeros(0), np.zeros(0, dtype=np.int64)], [False, True]) == b""


def test_all_constant_columns(writers):
    cols = [np.full(5, -0.0), np.full(5, 7, dtype=np.int64)]
    assert encode_rows(cols, [False, True]) == b"-0.0,7\n" * 5 == reference(writers(2), cols, [False, True])


# ------------------------------------------------------------------------------------------
# write_encoded

COLS = ["t_s", "count", "x", "y"]
INTEGER = [False, True, False, False]


def table(n: int, start: int = 0) -> list[np.ndarray]:
    k = np.arange(start, start + n)
    return [k * 0.2, k * 3 - 50, np.where(k % 3 == 0, -0.0, k / 7.0), (k % 4) * 1e-5]


def test_blocks_count_records_and_bytes(tmp_path):
    with TelemetryLogWriter(tmp_path / "a.log.csv", {}, COLS, fsync_every=1000) as w:
        header = w.counters["bytes"]
        b1, b2 = encode_rows(table(5), INTEGER), encode_rows(table(3, 5), INTEGER)
        w.write_encoded(b1, 5)
        w.write_encoded(b2, 3)
        assert w.counters["records"] == 8
        assert w.counters["bytes"] == header + len(b1) + len(b2)
        assert w.counters["rejected"] == 0
    assert os.path.getsize(tmp_path / "a.log.csv") == header + len(b1) + len(b2)


def test_fsync_cadence_counts_rows_one_fsync_per_block_at_most(tmp_path):
    with TelemetryLogWriter(tmp_path / "a.log.csv", {}, COLS, fsync_every=10) as w:
        base = w.counters["fsyncs"]  # the header's
        seen = []
        for i in range(4):  # 4 rows a block: fsync when 12 and then 8 + 4 = 12 rows since the last
            w.write_encoded(encode_rows(table(4, 4 * i), INTEGER), 4)
            seen.append(w.counters["fsyncs"] - base)
        assert seen == [0, 0, 1, 1]
        w.write_encoded(encode_rows(table(35, 16), INTEGER), 35)  # 39 rows since the last: one fsync
        assert w.counters["fsyncs"] - base == 2
        w.write_encoded(encode_rows(table(9, 51), INTEGER), 9)  # the count restarted at 0
        assert w.counters["fsyncs"] - base == 2


@pytest.mark.parametrize("data, n_rows, why", [
    (b"0.0,1,0.0,0.0\n0.2,2,0.1,0.0", 2, "line end"),
    (b"0.0,1,0.0,0.0\n", 2, "1 lines"),
    (b"0.0,1,0.0,0.0\n0.2,2,0.1,0.0\n", 1, "2 lines"),
    (b"0.0,1,0.0\n", 1, "4 fields"),
    (b"0.0,1,0.0,0.0\n0.2,2,0.1\n", 2, "4 fields"),
    (b"", 1, "no data"),
    (b"0.0,1,0.0,0.0\n", True, "n_rows"),
    ("0.0,1,0.0,0.0\n", 1, "bytes"),
])
def test_bad_block_is_refused_counted_and_not_written(tmp_path, data, n_rows, why):
    p = tmp_path / "a.log.csv"
    with TelemetryLogWriter(p, {}, COLS) as w:
        w.write_encoded(encode_rows(table(2), INTEGER), 2)
        size, before = os.path.getsize(p), dict(w.counters)
        with pytest.raises(ValueError, match=why):
            w.write_encoded(data, n_rows)
        assert os.path.getsize(p) == size
        assert w.counters["rejected"] == before["rejected"] + 1
        assert w.counters["records"] == before["records"] == 2
    assert read_log(p).n_records == 2


def test_closed_writer_refuses_a_block(tmp_path):
    w = TelemetryLogWriter(tmp_path / "a.log.csv", {}, COLS)
    w.close()
    with pytest.raises(ValueError, match="closed"):
        w.write_encoded(encode_rows(table(1), INTEGER), 1)


def test_empty_block_writes_nothing(tmp_path):
    with TelemetryLogWriter(tmp_path / "a.log.csv", {}, COLS) as w:
        before = dict(w.counters)
        w.write_encoded(encode_rows(table(0), INTEGER), 0)
        assert w.counters == before


def test_log_written_in_blocks_reads_back_exactly_and_equals_the_row_log(tmp_path: Path):
    cols = table(500)
    blocks, rows = tmp_path / "blocks.log.csv", tmp_path / "rows.log.csv"
    with TelemetryLogWriter(blocks, {"k": 1}, COLS, fsync_every=64) as w:
        for a, b in ((0, 1), (1, 120), (120, 121), (121, 500)):
            w.write_encoded(encode_rows([c[a:b] for c in cols], INTEGER), b - a)
        assert w.counters["records"] == 500
    with TelemetryLogWriter(rows, {"k": 1}, COLS, fsync_every=64) as w:
        for i in range(500):
            w.write_row([int(c[i]) if integer else float(c[i]) for c, integer in zip(cols, INTEGER, strict=True)])
    assert blocks.read_bytes() == rows.read_bytes()
    got = read_log(blocks)
    assert got.n_records == 500 and not got.truncated
    for name, c, integer in zip(COLS, cols, INTEGER, strict=True):
        a = got[name]
        assert a.dtype == (np.int64 if integer else np.float64)
        assert np.array_equal(a.view(np.int64), c.astype(a.dtype).view(np.int64))  # bit for bit (-0.0)
