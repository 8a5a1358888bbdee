"""Telemetry log format (fsw.telemetry.log).

Requirements exercised (spec: docs/telemetry_log.md):
  TLM-LOG-001 crash safety: one write call per row; after SIGKILL every complete record reads
              back and a torn last line is reported, not fatal
  TLM-LOG-002 values round-trip bit-exact (float64 via repr), ints as ints, bools as 0/1
  TLM-LOG-003 bad input gives a LogError naming file and line (and the column where one applies)
  TLM-LOG-004 plain tach CSV import with the same error rules
  TLM-LOG-005 the module is flight code: no clock, no drivers/ or sim/ imports
"""
from __future__ import annotations

import ast
import math
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
from rwdither.fsw.telemetry import log as tlog
from rwdither.fsw.telemetry.log import LogError, TelemetryLogWriter, make_meta
from rwdither.ground import logs as glogs
from rwdither.ground.logs import check_columns, read_log, read_tach_csv

COLS = ["t_s", "count", "flag", "x", "y"]


def rec(k: int) -> dict:
    """Record k: every field a known function of k (so a test can check any row read back)."""
    return {"t_s": k * 0.01, "count": k, "flag": bool(k % 2), "x": k / 3.0, "y": -math.pi * k}


def write_log(path: Path, n: int, **kw) -> None:
    with TelemetryLogWriter(path, {"purpose": "test"}, COLS, **kw) as w:
        for k in range(n):
            w.write(rec(k))


def lines_of(path: Path) -> list[str]:
    return path.read_text().split("\n")


def put(path: Path, lines: list[str]) -> None:
    path.write_text("\n".join(lines))


# --- TLM-LOG-002 round trip -------------------------------------------------------------------

def test_TLM_LOG_002_round_trip_bit_exact(tmp_path):
    rng = np.random.default_rng(7)
    floats = np.r_[rng.normal(0, 1e3, 300), rng.uniform(-1, 1, 300) * 10.0 ** rng.integers(-300, 300, 300),
                   [0.0, -0.0, 5e-324, 2.2250738585072014e-308, 1.7976931348623157e308, 0.1, 1 / 3]]
    ints = rng.integers(-2 ** 62, 2 ** 62, floats.size)
    cols = ["t_s", "v", "i", "b", "s"]
    p = tmp_path / "rt.csv"
    meta = {"config": {"wheel": {"alpha": 0.98}}, "note": "quote \" and , comma", "n": [1, 2.5]}
    texts = ["plain", "with,comma", 'with "quote"', "", " padded ", "#hash", "naïve µ"]
    with TelemetryLogWriter(p, meta, cols, text_columns=["s"]) as w:
        for k, (f, i) in enumerate(zip(floats, ints, strict=False)):
            w.write({"t_s": float(k), "v": np.float64(f), "i": int(i), "b": k % 3 == 0,
                     "s": texts[k % len(texts)]})
    d = read_log(p, allow_truncated=False)
    assert d.n_records == floats.size and not d.truncated and d.warnings == []
    assert d.columns == cols
    assert d.meta["config"] == meta["config"] and d.meta["note"] == meta["note"]
    assert d.meta["n"] == [1, 2.5] and d.meta["text_columns"] == ["s"]
    assert d["v"].dtype == np.float64
    # bit-exact: compare the raw 64-bit patterns, so -0.0 and subnormals count too
    assert np.array_equal(d["v"].view(np.uint64), floats.view(np.uint64))
    assert d["i"].dtype == np.int64 and np.array_equal(d["i"], ints)
    assert np.array_equal(d["b"], (np.arange(floats.size) % 3 == 0).astype(np.int64))
    assert list(d["s"]) == [texts[k % len(texts)] for k in range(floats.size)]


def test_TLM_LOG_002_numpy_scalars_written_like_python_numbers(tmp_path):
    """The writer (stdlib only) takes numpy's scalars as the numbers they are: np.bool_ as 0/1, every
    np.integer as its int, every np.floating as the float64 it widens to; other types are refused."""
    w = TelemetryLogWriter(tmp_path / "n.csv", {}, ["t_s", "b", "i", "f"])
    try:
        row = {"t_s": 0.0, "b": np.True_, "i": np.uint8(200), "f": np.float32(0.1)}
        assert w.encode(row) == b"0.0,1,200," + repr(float(np.float32(0.1))).encode() + b"\n"
        assert w.encode({**row, "b": np.False_, "i": np.int64(-2 ** 62), "f": np.float16(-0.0)}) == \
            f"0.0,0,{-2 ** 62},-0.0\n".encode()
        for bad in (np.complex128(1), np.array([1.0]), np.datetime64(0, "s")):
            with pytest.raises(ValueError, match="unsupported value type"):
                w.encode({**row, "f": bad})
        with pytest.raises(ValueError, match="not finite"):
            w.encode({**row, "f": np.float32("nan")})
    finally:
        w.close()


def test_TLM_LOG_002_file_layout(tmp_path):
    p = tmp_path / "layout.csv"
    write_log(p, 2)
    lines = lines_of(p)
    assert lines[0] == "# rwdither-log v1"
    assert lines[1].startswith("# meta: {") and lines[1].endswith("}")
    assert lines[2] == "t_s,count,flag,x,y"
    assert lines[3] == "0.0,0,0,0.0,-0.0"
    assert lines[4] == f"0.01,1,1,{1 / 3.0!r},{-math.pi!r}"
    assert lines[5] == ""           # every row ends in a line end


def test_make_meta_records_config_and_code_version():
    from rwdither.fsw import config
    cfg = config.load()
    m = make_meta(cfg, run="x")
    assert m["config"] == cfg.raw and m["config_hash"] == cfg.hash and m["run"] == "x"
    assert isinstance(m["code_version"], str) and m["code_version"]


def test_code_version_is_package_version_plus_source_hash():
    import re
    v = tlog._code_version()
    assert re.fullmatch(r"(\d+(\.\d+)*|unknown)\+src\.[0-9a-f]{12}", v), v
    assert v.split("+src.")[0] == tlog._package_version()
    assert tlog._code_version() == v and make_meta()["code_version"] == v      # stable, cached


def test_source_hash_follows_the_source_and_falls_back(tmp_path, monkeypatch):
    """Over a stand-in tree: an edit or a rename changes the hash, other files do not count, and
    without any source the code version is the package version alone."""
    root = tmp_path / "site"
    (root / "fsw" / "telemetry").mkdir(parents=True)
    (root / "sim").mkdir()
    (root / "fsw" / "telemetry" / "log.py").write_text("# log\n")
    (root / "sim" / "wheel.py").write_text("J = 1\n")
    monkeypatch.setattr(tlog, "__file__", str(root / "fsw" / "telemetry" / "log.py"))
    h = tlog.source_hash.__wrapped__
    h1 = h()
    assert re_hex12(h1) and h() == h1
    (root / "sim" / "notes.txt").write_text("not source")
    assert h() == h1
    (root / "sim" / "wheel.py").write_text("J = 2\n")
    h2 = h()
    assert re_hex12(h2) and h2 != h1
    (root / "sim" / "wheel.py").rename(root / "sim" / "wheel2.py")
    assert h() not in (h1, h2)
    for f in root.rglob("*.py"):
        f.unlink()
    assert h() is None
    monkeypatch.setattr(tlog, "source_hash", lambda: None)
    assert tlog._code_version() == tlog._package_version()


def re_hex12(s) -> bool:
    import re
    return isinstance(s, str) and re.fullmatch(r"[0-9a-f]{12}", s) is not None


# --- writer contract ----------------------------------------------------------------------------

def test_writer_rejects_missing_and_extra_keys_naming_them(tmp_path):
    p = tmp_path / "keys.csv"
    with TelemetryLogWriter(p, {}, COLS) as w:
        r = rec(0)
        del r["x"]
        with pytest.raises(ValueError, match="missing key 'x'"):
            w.write(r)
        with pytest.raises(ValueError, match="unknown key 'z'"):
            w.write({**rec(0), "z": 1.0})
        with pytest.raises(ValueError, match="column 'y' is not finite"):
            w.write({**rec(0), "y": float("nan")})
        with pytest.raises(ValueError, match="column 'x' is numeric"):
            w.write({**rec(0), "x": "1.0"})
        w.write(rec(0))
        assert w.counters["rejected"] == 4 and w.counters["records"] == 1
    assert read_log(p).n_records == 1        # nothing of a rejected record reached the file


def test_writer_validates_columns_and_refuses_to_clobber(tmp_path):
    p = tmp_path / "c.csv"
    with pytest.raises(ValueError, match="duplicate"):
        TelemetryLogWriter(p, {}, ["t_s", "a", "a"])
    with pytest.raises(ValueError, match="must match"):
        TelemetryLogWriter(p, {}, ["t_s", "a,b"])
    with pytest.raises(ValueError, match="fsync_every"):
        TelemetryLogWriter(p, {}, ["t_s"], fsync_every=0)
    write_log(p, 3)
    with pytest.raises(ValueError, match="exists"):
        TelemetryLogWriter(p, {}, COLS)
    assert read_log(p).n_records == 3
    write_log(p, 1, overwrite=True)
    assert read_log(p).n_records == 1
    w = TelemetryLogWriter(tmp_path / "closed.csv", {}, COLS)
    w.close()
    w.close()                                   # idempotent
    with pytest.raises(ValueError, match="closed"):
        w.write(rec(0))


def test_TLM_LOG_001_one_write_call_per_row_and_fsync_cadence(tmp_path, monkeypatch):
    calls: list[int] = []
    syncs: list[int] = []
    real_write, real_fsync = os.write, os.fsync
    monkeypatch.setattr(tlog.os, "write", lambda fd, b: calls.append(len(b)) or real_write(fd, b))
    monkeypatch.setattr(tlog.os, "fsync", lambda fd: syncs.append(fd) or real_fsync(fd))
    w = TelemetryLogWriter(tmp_path / "w.csv", {}, COLS, fsync_every=3)
    assert len(calls) == 1 and len(syncs) == 1          # header: one write, then fsync
    for k in range(7):
        w.write(rec(k))
        assert len(calls) == 2 + k                      # exactly one write per row
    assert len(syncs) == 1 + 2                          # after rows 3 and 6
    w.close()
    assert len(syncs) == 4                              # and on close
    assert w.counters == {"records": 7, "bytes": sum(calls), "fsyncs": 4, "write_errors": 0,
                          "rejected": 0}


def test_writer_counts_and_reraises_os_errors(tmp_path, monkeypatch):
    w = TelemetryLogWriter(tmp_path / "e.csv", {}, COLS)

    def boom(fd, b):
        raise OSError(28, "No space left on device")
    monkeypatch.setattr(tlog.os, "write", boom)
    with pytest.raises(OSError, match="No space"):
        w.write(rec(0))
    assert w.counters["write_errors"] == 1 and w.counters["records"] == 0
    monkeypatch.undo()
    w.close()


# --- TLM-LOG-001 crash safety -------------------------------------------------------------------

CHILD = textwrap.dedent("""
    import math, sys
    from rwdither.fsw.telemetry.log import TelemetryLogWriter
    cols = ["t_s", "count", "flag", "x", "y"]
    w = TelemetryLogWriter(sys.argv[1], {"purpose": "kill test"}, cols, fsync_every=50)
    k = 0
    while True:
        w.write({"t_s": k * 0.01, "count": k, "flag": bool(k % 2), "x": k / 3.0, "y": -math.pi * k})
        k += 1
""")


def test_TLM_LOG_001_sigkill_mid_run_keeps_every_complete_record(tmp_path):
    p = tmp_path / "killed.csv"
    proc = subprocess.Popen([sys.executable, "-c", CHILD, str(p)], cwd=Path(__file__).parents[1])
    try:
        deadline = time.monotonic() + 20.0
        # let it run well past a few fsync periods, then kill without warning
        while time.monotonic() < deadline and (not p.exists() or p.stat().st_size < 200_000):
            time.sleep(0.02)
        seen_before_kill = p.read_bytes().count(b"\n") - 3
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == -signal.SIGKILL
    d = read_log(p)
    assert d.n_records >= seen_before_kill > 1000
    k = np.arange(d.n_records)
    # every record is whole and in order: each field equals its generating function of k
    assert np.array_equal(d["count"], k)
    assert np.array_equal(d["t_s"], k * 0.01)
    assert np.array_equal(d["x"], k / 3.0)
    assert np.array_equal(d["y"], -math.pi * k)
    assert np.array_equal(d["flag"], k % 2)
    raw = p.read_bytes()
    if d.truncated:                                    # a torn line is reported with its line number
        assert d.warnings and f":{d.n_records + 4}:" in d.warnings[0]
    else:
        assert raw.endswith(b"\n") and d.warnings == []


def test_TLM_LOG_001_torn_last_line_is_reported_not_fatal(tmp_path):
    p = tmp_path / "torn.csv"
    write_log(p, 10)
    with open(p, "ab") as f:
        f.write(b"0.1,10,0,3.33")                  # a row cut off mid-write: no line end
    d = read_log(p)
    assert d.n_records == 10 and d.truncated
    assert len(d.warnings) == 1 and f"{p}:14: torn last line" in d.warnings[0]
    with pytest.raises(LogError, match=r":14: torn last line"):
        read_log(p, allow_truncated=False)


def test_TLM_LOG_001_nul_tail_after_power_loss_is_dropped(tmp_path):
    p = tmp_path / "nul.csv"
    write_log(p, 5)
    with open(p, "ab") as f:
        f.write(b"\x00" * 300)
    d = read_log(p)
    assert d.n_records == 5 and d.truncated and "NUL" in d.warnings[0]


def test_header_only_log_has_no_records(tmp_path):
    p = tmp_path / "empty.csv"
    write_log(p, 0)
    d = read_log(p)
    assert d.n_records == 0 and all(v.size == 0 for v in d.data.values())


# --- TLM-LOG-003 bad input ----------------------------------------------------------------------

@pytest.fixture
def good(tmp_path) -> Path:
    p = tmp_path / "good.csv"
    write_log(p, 10)
    return p


def edit(p: Path, lineno: int, new: str | None) -> None:
    ls = lines_of(p)
    if new is None:
        del ls[lineno - 1]
    else:
        ls[lineno - 1] = new
    put(p, ls)


@pytest.mark.parametrize("lineno,new,pattern", [
    (1, "# rwdither log v1", r":1: missing or garbled magic line"),
    (1, "t_s,count", r":1: missing or garbled magic line"),
    (1, "# rwdither-log v2", r":1: unsupported log version"),
    (2, "# meta: {not json", r":2: meta line is not valid JSON"),
    (2, "# meta: [1, 2]", r":2: meta line must hold a JSON object"),
    (2, "t_s,count,flag,x,y", r":2: missing or garbled meta line"),
    (3, "t_s,count,flag,x,x", r":3: duplicate column 'x'"),
    (3, "t_s,,flag,x,y", r":3: column header has an empty column name"),
    (7, "0.03,3,1,1.0", r":7: expected 5 fields, got 4"),
    (7, "0.03,3,1,1.0,2.0,9", r":7: expected 5 fields, got 6"),
    (8, "0.04,4,0,abc,1.0", r":8: column 'x': not a number: 'abc'"),
    (8, "0.04,4,0,nan,1.0", r":8: column 'x': non-finite value 'nan'"),
    (9, "0.05,5,1,1.0,-inf", r":9: column 'y': non-finite value '-inf'"),
    (10, "", r":10: empty line"),
    (11, "0.02,8,0,1.0,1.0", r":11: t_s not increasing \(record 7: 0.02 after 0.06"),
    (12, "0.07,9,0,\"1.0,2.0", r"malformed CSV"),
    (2, "# meta: " + "[" * 100000 + "]" * 100000, r":2: meta line is not usable JSON \(nested too deeply\)"),
    (2, "# meta: " + '{"a":' * 50000 + "1" + "}" * 50000, r":2: meta line is not usable JSON \(nested too deeply\)"),
    (2, '# meta: {"purpose": "test", "case": ' + "[" * 65 + "]" * 65 + "}",
     r":2: meta line nested deeper than 64 levels \(under key 'case'\)"),
    (2, '# meta: {"purpose": "test", "x": [1, NaN]}', r":2: meta line holds a non-finite number \(nan\) at x\[1\]"),
    (2, '# meta: {"a": {"b": -1e999}}', r":2: meta line holds a non-finite number \(-inf\) at a.b"),
    (2, '# meta: {"text_columns": [["x"]]}', r":2: meta 'text_columns' must be a list of column names"),
    (2, '# meta: {"text_columns": [1]}', r":2: meta 'text_columns' must be a list of column names"),
    (2, '# meta: {"text_columns": "x"}', r":2: meta 'text_columns' must be a list of column names"),
    (2, '# meta: {"text_columns": {"x": 1}}', r":2: meta 'text_columns' must be a list of column names"),
    (2, '# meta: {"text_columns": ["x", "z"]}', r":2: meta 'text_columns' names 'z', which is not a column"),
])
def test_TLM_LOG_003_bad_input_names_file_and_line(good, lineno, new, pattern):
    edit(good, lineno, new)
    with pytest.raises(LogError, match=pattern) as e:
        read_log(good)
    assert str(good) in str(e.value)


def test_TLM_LOG_003_a_meta_nested_to_the_limit_is_read(good):
    ls = lines_of(good)
    ls[1] = '# meta: {"case": ' + "[" * 63 + "]" * 63 + "}"
    put(good, ls)
    assert read_log(good).n_records == 10


def test_TLM_LOG_003_a_header_line_beyond_the_cap_is_refused_not_read_on(tmp_path, monkeypatch):
    monkeypatch.setattr(glogs, "MAX_HEADER_LINE_BYTES", 1000)
    p = tmp_path / "long.csv"
    write_log(p, 3)
    ls = lines_of(p)
    ls[1] = '# meta: {"pad": "' + "x" * 2000 + '"}'
    put(p, ls)
    with pytest.raises(LogError, match=r":2: header line longer than 1000 bytes"):
        read_log(p)
    with pytest.raises(LogError, match=r"/dev/zero:1: header line longer than 1000 bytes"):
        read_log("/dev/zero")                 # refused after 1001 bytes, not read until memory runs out


def int_log(path: Path, counts: list[str], bits: int | None = 12, seq: str = "7") -> Path:
    """A log of integer telemetry channels (``cycle``, ``tach_counts_0``, ``tach_seq_0``) with
    ``counts`` as written, and (``bits``) the tach word in its meta config."""
    meta = {"config": {"tach": {"magnitude_bits": bits}}} if bits is not None else {}
    with TelemetryLogWriter(path, meta, ["t_s", "cycle", "tach_counts_0", "tach_seq_0", "x"], overwrite=True) as w:
        for k in range(len(counts)):
            w.write_row([0.2 * k, k, 0, 7, 1.0])
    ls = lines_of(path)
    for k, c in enumerate(counts):
        row = ls[3 + k].split(",")
        row[2], row[3] = c, seq
        ls[3 + k] = ",".join(row)
    put(path, ls)
    return path


@pytest.mark.parametrize("bulk", [True, False])
@pytest.mark.parametrize("bits,counts,pattern", [
    (12, ["3", "1e300"], r":5: column 'tach_counts_0': 1e\+300 is out of range \(must be an integer in -1..4095: "
                         r"the tach word of meta config tach.magnitude_bits = 12\)"),
    (12, ["3", "4096"], r":5: column 'tach_counts_0': 4096 is out of range \(must be an integer in -1..4095"),
    (12, ["-2", "3"], r":4: column 'tach_counts_0': -2 is out of range"),
    (12, ["3", "2.5"], r":5: column 'tach_counts_0': 2.5 is not an integer"),
    (None, ["3", "1e300"], r":5: column 'tach_counts_0': 1e\+300 is out of range \(must be an integer in "
                           r"-9223372036854775808..9223372036854775807: int64\)"),
    (None, ["9223372036854775808", "3"], r":4: column 'tach_counts_0': 9.223372036854776e\+18 is out of range"),
    (None, ["-1e19", "3"], r":4: column 'tach_counts_0': -1e\+19 is out of range"),
])
def test_TLM_LOG_003_integer_channels_refuse_what_an_int_cannot_hold(tmp_path, monkeypatch, bulk, bits, counts,
                                                                     pattern):
    """A value of an integer channel that is not integral or not in range (the tach word the meta
    config says, else int64) names its line and column; it is never wrapped to -2**63 by a cast."""
    monkeypatch.setattr(glogs, "_BULK", bulk)
    p = int_log(tmp_path / "ints.log.csv", counts, bits)
    with pytest.raises(LogError, match=pattern):
        read_log(p)


def test_TLM_LOG_003_integer_channels_take_integral_floats_and_the_int64_ends(tmp_path):
    d = read_log(int_log(tmp_path / "a.log.csv", ["3.0", "-1", "4095"]))
    assert d["tach_counts_0"].dtype == np.int64 and d["tach_counts_0"].tolist() == [3, -1, 4095]
    d = read_log(int_log(tmp_path / "b.log.csv", ["9223372036854775807", "-9223372036854775808"], None,
                         seq="9223372036854775807"))
    assert d["tach_counts_0"].tolist() == [2 ** 63 - 1, -2 ** 63]
    assert d["tach_seq_0"].tolist() == [2 ** 63 - 1] * 2
    with pytest.raises(LogError, match=r":4: column 'tach_seq_0': 1e\+19 is out of range"):
        read_log(int_log(tmp_path / "c.log.csv", ["1", "2"], seq="1e19"))
    d = read_log(int_log(tmp_path / "d.log.csv", ["1", "2"], seq="1.0e3"))
    assert d["tach_seq_0"].dtype == np.int64 and d["tach_seq_0"].tolist() == [1000, 1000]


def test_TLM_LOG_003_missing_meta_line_entirely(good):
    edit(good, 2, None)
    with pytest.raises(LogError, match=r":2: missing or garbled meta line"):
        read_log(good)


def test_TLM_LOG_003_reordered_records(good):
    ls = lines_of(good)
    ls[5], ls[6] = ls[6], ls[5]                 # records 2 and 3 swapped (file lines 6, 7)
    put(good, ls)
    with pytest.raises(LogError, match=r":7: t_s not increasing"):
        read_log(good)


def test_TLM_LOG_003_duplicated_timestamp(good):
    ls = lines_of(good)
    ls.insert(6, ls[5])
    put(good, ls)
    with pytest.raises(LogError, match=r":7: t_s not increasing"):
        read_log(good)


def test_TLM_LOG_003_truncated_header_and_empty_file(tmp_path):
    p = tmp_path / "h.csv"
    p.write_bytes(b"")
    with pytest.raises(LogError, match=r":1: empty file"):
        read_log(p)
    p.write_bytes(b"# rwdither-log v1\n# meta: {\"a\"")
    with pytest.raises(LogError, match=r":2: "):
        read_log(p)
    p.write_bytes(b"# rwdither-log v1\n# meta: {}\nt_s,a")
    with pytest.raises(LogError, match=r":3: missing column header"):
        read_log(p)


def test_TLM_LOG_003_non_utf8_names_line(good):
    raw = good.read_bytes().split(b"\n")
    raw[5] = b"0.02,2,0,\xff\xfe,1.0"
    good.write_bytes(b"\n".join(raw))
    with pytest.raises(LogError, match=r":6: not UTF-8"):
        read_log(good)


def test_TLM_LOG_003_error_in_a_later_chunk_names_the_right_line(tmp_path, monkeypatch):
    monkeypatch.setattr(glogs, "_CHUNK_LINES", 7)
    p = tmp_path / "chunks.csv"
    write_log(p, 40)
    d = read_log(p)
    assert np.array_equal(d["count"], np.arange(40)) and d["x"].dtype == np.float64
    edit(p, 3 + 30, "0.29,29,1,oops,1.0")
    with pytest.raises(LogError, match=r":33: column 'x': not a number: 'oops'"):
        read_log(p)


def test_check_columns_names_every_missing_column(good):
    d = read_log(good)
    check_columns(d, ["t_s", "x"])
    with pytest.raises(LogError, match=r"missing column\(s\) tach_counts, rate_rad_s"):
        check_columns(d, ["t_s", "tach_counts", "x", "rate_rad_s"])


# --- TLM-LOG-004 plain tach CSV -----------------------------------------------------------------

def test_TLM_LOG_004_tach_csv_import(tmp_path):
    p = tmp_path / "tach.csv"
    p.write_bytes(b"# exported by a bench tool\r\nt_s,tach_counts,tach_sign,torque_nm,extra\r\n"
                  b"0.0,195,0,0.284,7\r\n0.01,194,0,0.2834,7\r\n0.02,3,1,-0.01,7")  # no final line end
    d = read_tach_csv(p)
    assert d.meta == {"source": "tach_csv"} and d.n_records == 3
    assert d["tach_counts"].dtype == np.int64 and list(d["tach_counts"]) == [195, 194, 3]
    assert list(d["tach_sign"]) == [0, 0, 1]
    assert np.array_equal(d["torque_nm"], [0.284, 0.2834, -0.01])
    q = tmp_path / "rate.csv"
    q.write_text("t_s,rate_rad_s\n0.0,1.5\n0.2,1.25\n")
    d = read_tach_csv(q)
    assert np.array_equal(d["rate_rad_s"], [1.5, 1.25]) and d["rate_rad_s"].dtype == np.float64


@pytest.mark.parametrize("text,pattern", [
    ("", r":1: missing header row"),
    ("time,tach_counts,tach_sign\n0,1,0\n", r":1: missing column t_s"),
    ("t_s,tach_counts\n0,1\n", r":1: missing column tach_sign"),
    ("t_s,torque_nm\n0,1\n", r":1: missing columns: need tach_counts \+ tach_sign or rate_rad_s"),
    ("t_s,tach_counts,tach_sign\n0,1,0\n0.1,-2,0\n", r":3: column 'tach_counts': must be a non-negative"),
    ("t_s,tach_counts,tach_sign\n0,1.5,0\n", r":2: column 'tach_counts': must be a non-negative integer"),
    ("t_s,tach_counts,tach_sign\n0,1,0\n0.1,1e300,0\n", r":3: column 'tach_counts': must be a non-negative "
                                                         r"integer of int64, got 1e\+300"),
    ("t_s,tach_counts,tach_sign\n0,9223372036854775808,0\n", r":2: column 'tach_counts': must be a non-negative"),
    ("t_s,tach_counts,tach_sign\n0,1,0\n0.1,1,2\n", r":3: column 'tach_sign': must be 0 or 1"),
    ("t_s,rate_rad_s\n0,1\n0.1,x\n", r":3: column 'rate_rad_s': not a number"),
    ("t_s,rate_rad_s\n0,1\n0.1,nan\n", r":3: column 'rate_rad_s': non-finite"),
    ("t_s,rate_rad_s\n0,1\n0.2,1\n0.1,1\n", r":4: t_s not increasing"),
    ("t_s,rate_rad_s\n0,1\n0.1\n", r":3: expected 2 fields, got 1"),
    ("t_s,t_s,rate_rad_s\n0,0,1\n", r":1: duplicate column 't_s'"),
])
def test_TLM_LOG_004_tach_csv_errors(tmp_path, text, pattern):
    p = tmp_path / "bad_tach.csv"
    p.write_text(text)
    with pytest.raises(LogError, match=pattern):
        read_tach_csv(p)


# --- TLM-LOG-005 flight-code rules --------------------------------------------------------------

def test_TLM_LOG_005_no_clock_no_drivers_no_sim():
    src = Path(tlog.__file__).read_text()
    tree = ast.parse(src)
    mods = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            mods |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            mods.add((node.module or "").split(".")[0])
    assert not mods & {"drivers", "sim", "time", "datetime"}, mods
