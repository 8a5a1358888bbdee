"""``rwdither export``: a telemetry log as MCAP and Parquet, every record's values read back exactly
(REQ EXP-001..006; docs/viewing.md, "Export to MCAP and Parquet")."""
from __future__ import annotations

import json
import math
import tempfile
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader
from rwdither.fsw.telemetry.channels import VEHICLE, WHEEL, channel, record_columns
from rwdither.fsw.telemetry.events_log import EventLogWriter, events_path_for, read_events
from rwdither.fsw.telemetry.log import TelemetryLogWriter, make_meta
from rwdither.ground import export as ge
from rwdither.ground.logs import LogData, read_log
from rwdither.tools.cli import main


def same(a: np.ndarray, b: np.ndarray, what: str = "") -> None:
    """Equal dtypes and values, floats bit for bit (-0.0 is not 0.0)."""
    assert a.dtype == b.dtype, (what, a.dtype, b.dtype)
    assert a.shape == b.shape, (what, a.shape, b.shape)
    if a.dtype.kind == "f":
        assert np.array_equal(a.view(np.uint64), b.view(np.uint64)), what
    else:
        assert a.tolist() == b.tolist(), what


def mcap_messages(path: Path) -> dict[str, list]:
    """topic -> [(log_time, decoded JSON)] with the mcap package's own reader."""
    out: dict[str, list] = {}
    with open(path, "rb") as f:
        for sch, ch, msg in make_reader(f).iter_messages(log_time_order=False):
            assert ch.message_encoding == "json" and sch is not None and sch.encoding == "jsonschema"
            out.setdefault(ch.topic, []).append((msg.log_time, json.loads(msg.data)))
    return out


@pytest.fixture(scope="module")
def sim_log(tmp_path_factory):
    d = tmp_path_factory.mktemp("sim")
    log = d / "run.log.csv"
    assert main(["sim", "--case", "offset", "--set", "scenario.duration_s=20", "--log", str(log),
                 "--out", str(d / "out"), "--no-plots"]) == 0
    return log


@pytest.fixture(scope="module")
def bench_log(tmp_path_factory):
    """A short emulated hardware-in-the-loop run: the HIL phase's log (three wheels) and its high-rate
    stream beside it."""
    d = tmp_path_factory.mktemp("bench")
    log = d / "hil.log.csv"
    assert main(["bench", "--emulated", "can", "--experiment", "zero-crossing", "--duration", "10",
                 "--no-calibration", "--out", str(d / "out"), "--log", str(log), "--json"]) == 0
    assert (d / "hil.hr.csv").exists()
    return log


def check_mcap(path: Path, log: LogData, events: list | None, hr: LogData | None) -> None:
    back = ge.read_mcap(path)
    assert back.columns == log.columns
    for c in log.columns:
        same(log.data[c], back.data[c], c)
    assert back.events == events
    if hr is not None:
        assert back.high_rate is not None
        for c in hr.columns:
            same(hr.data[c], back.high_rate[c], f"hr {c}")
    else:
        assert back.high_rate is None


def check_parquet(path: Path, log: LogData) -> None:
    meta, cols, data = ge.read_parquet(path)
    assert cols == log.columns and meta == log.meta
    for c in log.columns:
        same(log.data[c], data[c], c)


def test_EXP_001_a_sim_log_as_mcap_every_record_exact(sim_log, tmp_path, capsys):
    """Every record of a `rwdither sim` log is in the MCAP export, on /vehicle and /wheel/<i> (91
    columns, three wheels), each value as the log reads it (floats bit for bit), with the events, the
    config and code version as metadata, and log times the records' t_s in ns."""
    out = tmp_path / "run.mcap"
    assert main(["export", str(sim_log), "--format", "mcap", "--out", str(out)]) == 0
    assert str(out) in capsys.readouterr().out
    log = read_log(sim_log)
    events = read_events(events_path_for(sim_log))
    assert log.n_records == 100 and len(log.columns) == len(record_columns(3)) and events
    msgs = mcap_messages(out)
    assert set(msgs) == {"/vehicle", "/wheel/0", "/wheel/1", "/wheel/2", "/events"}
    for topic in ("/vehicle", "/wheel/0", "/wheel/1", "/wheel/2"):
        assert len(msgs[topic]) == log.n_records
        assert [t for t, _ in msgs[topic]] == [round(t * 1e9) for t in log.data["t_s"].tolist()]
    assert [m["cmd_torque_nm"] for _, m in msgs["/wheel/1"]] == log.data["cmd_torque_nm_1"].tolist()
    assert [m["cycle"] for _, m in msgs["/wheel/2"]] == log.data["cycle"].tolist()
    assert len(msgs["/events"]) == len(events)
    check_mcap(out, log, events, None)
    with open(out, "rb") as f:
        md = {m.name: m.metadata for m in make_reader(f).iter_metadata()}
    assert md["rwdither"]["code_version"] == log.meta["code_version"]
    assert json.loads(md["rwdither"]["config"]) == log.meta["config"]
    assert json.loads(md["rwdither"]["meta"]) == log.meta
    # the schema says each field's type and unit
    with open(out, "rb") as f:
        summary = make_reader(f).get_summary()
    schemas = {summary.channels[i].topic: json.loads(summary.schemas[summary.channels[i].schema_id].data)
               for i in summary.channels}
    props = schemas["/wheel/0"]["properties"]
    assert props["tach_counts"]["type"] == "integer" and props["cmd_torque_nm"]["type"] == "number"
    assert "[N-m]" in props["cmd_torque_nm"]["description"]
    assert schemas["/events"]["properties"]["text"]["type"] == "string"


def test_EXP_002_a_sim_log_as_parquet_typed_with_units_and_config(sim_log, tmp_path):
    """The Parquet export: one typed table (int64 for integer channels, float64, nothing nullable),
    each field's unit in its metadata, the meta, config and units in the schema metadata, and the
    events as a table beside it."""
    out = tmp_path / "run.parquet"
    assert main(["export", str(sim_log), "--format", "parquet", "--out", str(out)]) == 0
    log = read_log(sim_log)
    t = pq.read_table(out)
    assert t.num_rows == log.n_records and t.column_names == log.columns
    assert str(t.schema.field("cycle").type) == "int64" and str(t.schema.field("tach_counts_1").type) == "int64"
    assert str(t.schema.field("cmd_torque_nm_1").type) == "double"
    assert t.schema.field("cmd_torque_nm_1").metadata[b"unit"] == b"N-m"
    assert t.schema.field("rate_meas_rad_s_0").metadata[b"unit"] == b"rad/s"
    md = t.schema.metadata
    assert json.loads(md[b"rwdither.config"]) == log.meta["config"]
    assert json.loads(md[b"rwdither.units"])["t_s"] == "s"
    check_parquet(out, log)
    ev = pq.read_table(tmp_path / "run.events.parquet")
    events = read_events(events_path_for(sim_log))
    assert [tuple(r.values()) for r in ev.to_pylist()] == events
    assert str(ev.schema.field("text").type) == "string"


def test_EXP_003_a_bench_hil_log_with_its_high_rate_stream(bench_log, tmp_path):
    """An emulated bench HIL log: the record (three wheels), its events and the high-rate stream
    beside it, exact in both formats; a high-rate log exported on its own is /bench/high_rate."""
    log = read_log(bench_log)
    hr = read_log(bench_log.with_name("hil.hr.csv"))
    events = read_events(events_path_for(bench_log))
    assert log.meta["kind"] == "bench" and hr.meta["kind"] == "bench-high-rate" and hr.n_records > log.n_records
    out = tmp_path / "hil.mcap"
    assert main(["export", str(bench_log), "--format", "mcap", "--out", str(out)]) == 0
    msgs = mcap_messages(out)
    assert len(msgs["/bench/high_rate"]) == hr.n_records and len(msgs["/wheel/1"]) == log.n_records
    check_mcap(out, log, events, hr)
    # the messages are in log-time order across the channels (what a player streams)
    with open(out, "rb") as f:
        times = [m.log_time for _, _, m in make_reader(f).iter_messages(log_time_order=False)]
    assert times == sorted(times)
    pout = tmp_path / "hil.parquet"
    assert main(["export", str(bench_log), "--format", "parquet", "--out", str(pout)]) == 0
    check_parquet(pout, log)
    check_parquet(tmp_path / "hil.hr.parquet", hr)
    # the high-rate log alone
    hout = tmp_path / "hr_only.mcap"
    assert main(["export", str(bench_log.with_name("hil.hr.csv")), "--format", "mcap", "--out", str(hout)]) == 0
    assert set(mcap_messages(hout)) == {"/bench/high_rate"}
    back = ge.read_mcap(hout)
    for c in hr.columns:
        same(hr.data[c], back.data[c], c)


def test_EXP_004_default_output_beside_the_log_and_never_clobbered(sim_log, tmp_path, capsys):
    """Default --out: beside the log with the format's suffix; an existing output is refused unless
    --overwrite; the log itself never; a torn or corrupt log is one line, exit 2, and no output."""
    log = tmp_path / "a.log.csv"
    log.write_bytes(sim_log.read_bytes())
    events_path_for(log).write_bytes(events_path_for(sim_log).read_bytes())
    assert main(["export", str(log), "--format", "mcap"]) == 0
    assert (tmp_path / "a.mcap").exists()
    assert main(["export", str(log), "--format", "mcap"]) == 2
    assert "exists (pass --overwrite" in capsys.readouterr().err
    assert main(["export", str(log), "--format", "mcap", "--overwrite"]) == 0
    assert main(["export", str(log), "--format", "parquet", "--out", str(log), "--overwrite"]) == 2
    assert "own input" in capsys.readouterr().err
    # a Parquet export's events file is checked too
    (tmp_path / "b.events.parquet").write_bytes(b"x")
    assert main(["export", str(log), "--format", "parquet", "--out", str(tmp_path / "b.parquet")]) == 2
    assert "b.events.parquet exists" in capsys.readouterr().err and not (tmp_path / "b.parquet").exists()
    # torn: the last record without its line end
    torn = tmp_path / "torn.log.csv"
    torn.write_bytes(sim_log.read_bytes()[:-5])
    capsys.readouterr()
    assert main(["export", str(torn), "--format", "parquet"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "torn last line" in err and "Traceback" not in err
    assert not (tmp_path / "torn.parquet").exists()
    corrupt = tmp_path / "bad.log.csv"
    lines = sim_log.read_text().splitlines(keepends=True)
    lines[10] = lines[10].replace(",", ",x", 1)
    corrupt.write_text("".join(lines))
    assert main(["export", str(corrupt), "--format", "mcap"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "bad.log.csv:11:" in err
    assert not list(tmp_path.glob("bad.mcap")) and not list(tmp_path.glob(".*.tmp"))


def test_EXP_006_nan_negative_and_huge_times_and_an_empty_log(tmp_path):
    """NaN (which a log never holds, but an exported LogData may) reads back as NaN in both formats;
    a negative t_s shifts the log-time origin (recorded); a t_s past MCAP's 64 bits is clamped,
    its exact value in the message; a log without records exports its channels and no message."""
    t = np.array([-2.5, 0.0, 1e300])
    x = np.array([math.nan, -0.0, 5e-324])
    log = LogData("mem", {"kind": "test"}, ["t_s", "x", "n"], {"t_s": t, "x": x, "n": np.array([1, -2, 3])}, 3)
    ex = ge.Export(log)
    ge.write_mcap(ex, tmp_path / "n.mcap")
    back = ge.read_mcap(tmp_path / "n.mcap")
    assert math.isnan(back.data["x"][0]) and back.data["x"][1:].tobytes() == x[1:].tobytes()
    same(t, back.data["t_s"])
    assert back.metadata["log_time_origin_s"] == "-2.5"
    assert back.log_times_ns["/log"] == [0, 2_500_000_000, 2 ** 64 - 2048]
    ge.write_parquet(ex, tmp_path / "n.parquet")
    _, _, d = ge.read_parquet(tmp_path / "n.parquet")
    assert math.isnan(d["x"][0]) and d["x"][1:].tobytes() == x[1:].tobytes()
    # no records
    p = tmp_path / "empty.log.csv"
    TelemetryLogWriter(p, make_meta(None, kind="sim"), record_columns(1)).close()
    e = ge.load(p)
    assert e.log.n_records == 0
    ge.write_mcap(e, tmp_path / "e.mcap")
    back = ge.read_mcap(tmp_path / "e.mcap")
    assert set(back.topics) == {"/vehicle", "/wheel/0"}
    for c in e.log.columns:
        same(e.log.data[c], back.data[c], c)
    ge.write_parquet(e, tmp_path / "e.parquet")
    check_parquet(tmp_path / "e.parquet", e.log)


# -- any log the writer can write ---------------------------------------------------------------------------
_floats = st.floats(allow_nan=False, allow_infinity=False)
_ints = st.integers(min_value=-(1 << 63), max_value=(1 << 63) - 1)
_text = st.text(st.characters(blacklist_categories=("Cs",), blacklist_characters="\r\n"), max_size=12)
_name = st.from_regex(r"\A[A-Za-z_][A-Za-z0-9_.]{0,10}\Z").filter(lambda s: _not_a_channel(s))


def _not_a_channel(name: str) -> bool:
    try:
        channel(name)
    except KeyError:
        return True
    return False


@st.composite
def _times(draw, n: int) -> list[float]:
    ts = draw(st.lists(_floats, min_size=n, max_size=n, unique=True))
    return sorted(ts)


@st.composite
def free_logs(draw):
    """Any columns (numeric, mixed int/float, text), any values, with or without t_s."""
    names = draw(st.lists(_name, min_size=1, max_size=6, unique=True))
    kinds = draw(st.lists(st.sampled_from(["int", "float", "mixed", "text"]), min_size=len(names),
                          max_size=len(names)))
    n = draw(st.integers(0, 6))
    cols: dict[str, list] = {}
    for c, k in zip(names, kinds, strict=True):
        strat = {"int": _ints, "float": _floats, "mixed": st.one_of(_ints, _floats), "text": _text}[k]
        cols[c] = draw(st.lists(strat, min_size=n, max_size=n))
    if draw(st.booleans()):
        names = ["t_s"] + names
        cols["t_s"] = draw(_times(n))
    text = [c for c, k in zip(names[-len(kinds):], kinds, strict=True) if k == "text"]
    return names, cols, n, text, draw(st.sampled_from(["sim", "coastdown", "bench-high-rate", "bench"]))


@st.composite
def record_logs(draw):
    """The flight record of 0..3 wheels, any value of each channel's type."""
    nw = draw(st.integers(0, 3))
    names = record_columns(nw)
    n = draw(st.integers(0, 5))
    by = {c.name: c for c in VEHICLE + WHEEL}
    cols = {}
    for c in names:
        ch = by.get(c) or channel(c)
        cols[c] = draw(st.lists(_ints if ch.kind is int else _floats, min_size=n, max_size=n))
    cols["t_s"] = draw(_times(n))
    return names, cols, n, [], draw(st.sampled_from(["sim", "bench"]))


_events = st.lists(st.tuples(st.integers(0, 1 << 40), _floats, st.integers(0, 99),
                             st.from_regex(r"\A[A-Z_]{1,12}\Z"), st.integers(0, 4), _text), max_size=4)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(spec=st.one_of(free_logs(), record_logs()), events=st.one_of(st.none(), _events))
def test_EXP_005_any_log_the_writer_writes_exports_and_round_trips(spec, events):
    names, cols, n, text, kind = spec
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "x.log.csv"
        with TelemetryLogWriter(p, make_meta(None, kind=kind), names, text_columns=text) as w:
            for k in range(n):
                w.write({c: cols[c][k] for c in names})
        if events is not None:
            ew = EventLogWriter(events_path_for(p))
            for cyc, t, i, name, sev, txt in events:
                ew.write_events(cyc, [(t, i, name, sev, txt)])
            ew.close()
        ex = ge.load(p)
        log = ex.log
        ev = ex.events
        assert (ev is None) == (events is None or kind == "bench-high-rate")   # a high-rate log has none
        ge.write_mcap(ex, Path(d) / "x.mcap")
        check_mcap(Path(d) / "x.mcap", log, ev, None)
        ge.write_parquet(ex, Path(d) / "x.parquet")
        check_parquet(Path(d) / "x.parquet", log)
        if ev is not None:
            t = pq.read_table(Path(d) / "x.events.parquet")
            assert [tuple(r.values()) for r in t.to_pylist()] == ev
