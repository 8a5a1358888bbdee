"""The replay diff over columns (ground.diff.diff_columns) and its record wrapper (REQ RPL-004).

``diff_columns`` compares logged and replayed column arrays bit for bit; ``diff_records`` builds
the columns from the recomputed records and must give the same ``Diff`` (counts, per field, the
first differences in (cycle, field) order, the cycles). ``whatif_table`` takes either form.
"""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from rwdither.ground.diff import diff_columns, diff_records, whatif_table
from rwdither.ground.logs import LogData

NAN_A = np.array([0x7FF8000000000000], dtype=np.uint64).view(np.float64)[0]
NAN_B = np.array([0x7FF8000000000001], dtype=np.uint64).view(np.float64)[0]     # another payload
NAN_NEG = np.array([0xFFF8000000000000], dtype=np.uint64).view(np.float64)[0]


def bits_of(v) -> int:
    return int(np.array([v], dtype=np.float64).view(np.uint64)[0])


def same_value(a, b) -> bool:
    return type(a) is type(b) and bits_of(a) == bits_of(b)


def assert_same_diff(a, b) -> None:
    assert (a.cycles, a.fields, a.differences, a.per_field, a.cycles_with_differences) == \
           (b.cycles, b.fields, b.differences, b.per_field, b.cycles_with_differences)
    assert np.array_equal(a.diff_cycles, b.diff_cycles)
    assert len(a.first) == len(b.first)
    for x, y in zip(a.first, b.first, strict=False):
        assert {k: x[k] for k in ("cycle", "record", "field")} == {k: y[k] for k in ("cycle", "record", "field")}
        assert same_value(x["logged"], y["logged"]) and same_value(x["replayed"], y["replayed"]), (x, y)


values = st.sampled_from([0.0, -0.0, 1.0, -1.0, 5e-324, 0.1, 1e300, NAN_A, NAN_B, NAN_NEG, 2.0 ** 60])


@st.composite
def logs(draw):
    """A log (float and int columns, a ``cycle`` column from some start) and a replayed copy with
    some values changed (to other values, to -0.0 for 0.0, to another NaN payload)."""
    n = draw(st.integers(0, 40))
    n_fields = draw(st.integers(1, 5))
    fields = [f"f{j}" for j in range(n_fields)]
    data, replayed = {}, {}
    for f in fields:
        if draw(st.booleans()):
            lg = np.array(draw(st.lists(values, min_size=n, max_size=n)), dtype=np.float64)
        else:
            lg = np.array(draw(st.lists(st.integers(-2 ** 62, 2 ** 62), min_size=n, max_size=n)),
                          dtype=np.int64)
        rp = lg.astype(np.float64).copy()
        for k in draw(st.lists(st.integers(0, max(n - 1, 0)), max_size=n)) if n else []:
            rp[k] = draw(values)
        data[f] = lg
        replayed[f] = rp
    if draw(st.booleans()):
        data["cycle"] = np.arange(n, dtype=np.int64) + draw(st.integers(0, 10 ** 6))
    return LogData("<mem>", {}, list(data), data, n), replayed, fields, draw(st.integers(1, 30))


@settings(max_examples=300, deadline=None)
@given(case=logs())
def test_diff_columns_matches_diff_records_on_random_data(case):
    log_data, replayed, fields, max_first = case
    n = log_data.n_records
    records = [{f: float(replayed[f][k]) for f in fields} for k in range(n)]
    a = diff_columns(log_data, replayed, fields, max_first=max_first)
    b = diff_records(log_data, records, fields, max_first=max_first)
    assert_same_diff(a, b)
    # and against the definition, differences counted one by one
    expect = {f: sum(bits_of(log_data.data[f][k]) != bits_of(replayed[f][k]) for k in range(n)) for f in fields}
    assert a.per_field == {f: c for f, c in expect.items() if c}
    assert a.differences == sum(expect.values()) and a.cycles == n
    pairs = [(k, f) for k in range(n) for f in fields if bits_of(log_data.data[f][k]) != bits_of(replayed[f][k])]
    assert [(x["record"], x["field"]) for x in a.first] == pairs[:max_first]
    assert a.diff_cycles.tolist() == sorted({k for k, _ in pairs})


def test_diff_columns_compares_bit_patterns():
    lg = np.array([0.0, -0.0, NAN_A, NAN_A, 1.0, 3.0])
    rp = np.array([-0.0, -0.0, NAN_A, NAN_B, 1.0, 3.0000000000000004])
    data = {"x": lg, "cycle": np.arange(100, 106)}
    d = diff_columns(LogData("<mem>", {}, ["cycle", "x"], data, 6), {"x": rp}, ["x"])
    assert d.differences == 3 and d.per_field == {"x": 3} and d.diff_cycles.tolist() == [0, 3, 5]
    assert [(x["cycle"], x["record"]) for x in d.first] == [(100, 0), (103, 3), (105, 5)]
    assert math.copysign(1.0, d.first[0]["replayed"]) == -1.0 and type(d.first[0]["replayed"]) is float
    # integers logged as int64 compare by their float64 value; the logged value stays an int
    di = diff_columns(LogData("<mem>", {}, ["i"], {"i": np.array([1, 2, 3])}, 3),
                      {"i": np.array([1.0, 2.5, 3.0])}, ["i"])
    assert di.per_field == {"i": 1} and di.first[0]["logged"] == 2 and type(di.first[0]["logged"]) is int


def test_diff_columns_takes_sequences_and_refuses_unequal_lengths():
    ld = LogData("<mem>", {}, ["x"], {"x": np.array([1.0, 2.0])}, 2)
    d = diff_columns(ld, {"x": [1.0, 2.5]}, ["x"])
    assert d.differences == 1 and d.first[0]["replayed"] == 2.5
    with pytest.raises(ValueError, match="'x'"):
        diff_columns(ld, {"x": np.array([1.0])}, ["x"])
    assert diff_records(ld, [{"x": 1.0}, {"x": 2.0}], []).cycles == 2


def test_whatif_table_takes_columns_or_records():
    rng = np.random.default_rng(3)
    n, cols = 200, {}
    data = {"t_s": np.arange(n) * 0.2}
    for i in range(2):
        for name in ("cmd_torque_nm", "offset_nm", "dither_fsw_nm"):
            data[f"{name}_{i}"] = np.where(rng.random(n) < 0.5, 0.0, rng.normal(0, 0.01, n))
            cols[f"{name}_{i}"] = np.where(rng.random(n) < 0.3, data[f"{name}_{i}"], rng.normal(0, 0.01, n))
        data[f"dither_enabled_{i}"] = (rng.random(n) < 0.2).astype(np.int64)
        cols[f"dither_enabled_{i}"] = (rng.random(n) < 0.4).astype(np.int64)
    ld = LogData("<mem>", {}, list(data), data, n)
    records = [{c: v[k].item() for c, v in cols.items()} for k in range(n)]
    a, b = whatif_table(ld, cols, 2), whatif_table(ld, records, 2)
    assert a == b
    assert a[0]["cycles_differing"] == int(np.count_nonzero(cols["cmd_torque_nm_0"] != data["cmd_torque_nm_0"]))
    assert a[1]["dither_on_s_replayed"] == pytest.approx(
        0.2 * np.count_nonzero((cols["dither_enabled_1"] != 0) | (cols["dither_fsw_nm_1"] != 0)))


# --- ReplayBackend input preparation (backends.replay), vectorized ---------------------------------

def test_status_check_names_the_first_bad_record_for_arrays_and_lists():
    from rwdither.backends.replay import _check_status
    from rwdither.fsw.interfaces import SampleStatus
    from rwdither.ground.logs import ReplayError
    good = [int(s) for s in SampleStatus]
    vals = np.array(good * 50 + [99] + good + [-3], dtype=np.int64)
    for v in (vals, vals.tolist(), vals.astype(np.float64)):
        with pytest.raises(ReplayError, match=rf"record {len(good) * 50} \(line {len(good) * 50 + 4}\): "
                                              r"column 'st': 99 is not a sample status"):
            _check_status("x.log.csv", "st", v)
    _check_status("x.log.csv", "st", np.array(good * 3))


@settings(max_examples=100, deadline=None)
@given(vals=st.lists(st.integers(-3, 3), max_size=30), kind=st.sampled_from(["i", "f", "O"]))
def test_fault_column_served_as_before(vals, kind):
    from rwdither.backends.replay import _fault_list
    if kind == "i":
        col = np.array(vals, dtype=np.int64)
    elif kind == "f":
        col = np.array(vals, dtype=np.float64)
    else:
        col = np.array([["", "0", "overcurrent"][v % 3] for v in vals], dtype=object)
    expect = [None if (v is None or str(v) in ("", "0")) else str(v) for v in col.tolist()]
    assert _fault_list(col) == expect
