"""Property tests of the loaders (hypothesis): whatever the input, a loader gives its result or
its own one-line error, never another exception and never a hang.

  PRP-001 YAML config text (arbitrary, and mutations of configs/paper.yaml) -> Config or ConfigError
  PRP-002 config mappings with any value at any field, and arbitrary nested mappings -> Config
          or ConfigError, the message one short line
  PRP-003 ``parse_set``: any item -> a mapping or ConfigError; every finite float, in Python's
          and C's spellings, is read back exactly
  PRP-004 the bounded CAN-log reader on mutated BLF (compressed and not), ASC, candump and TRC
          logs written by python-can's own writers -> frames or CanLogError
  PRP-005 ``read_tach_csv`` on generated and mutated CSV -> LogData or LogError
  PRP-006 ``NspTable.load`` on mutated ``configs/nsp.yaml`` -> NspTable or ConfigError
  PRP-007 any float (huge, subnormal, negative) in any number field, or any combination of them ->
          Config or one ConfigError line naming a field; never an overflow
  PRP-008 any LSB in the NSP table -> NspTable or ConfigError; with an accepted table, any setpoint
          and limit pack and unpack to a finite value within the limit

Each example runs under a hang guard (``no_hang``: SIGALRM far above the example's need, so an
endless loop fails the test instead of stopping the suite; no speed is asserted).
"""
from __future__ import annotations

import copy
import math
import struct
import tempfile
from pathlib import Path

import can
import pytest
import yaml
from guards import Hang, no_hang  # noqa: F401,I001
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from rwdither.drivers.nsp import NspTable
from rwdither.fsw import config
from rwdither.fsw.config import ConfigError
from rwdither.fsw.telemetry.log import LogError
from rwdither.ground.can_logs import CanLogError, open_can_log
from rwdither.ground.logs import LogData, read_tach_csv

SETTINGS = dict(deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
MAX_MESSAGE = 600       # longest error message accepted (path + field + a short echo)




def one_line(e: Exception) -> None:
    msg = str(e)
    assert "\n" not in msg and 0 < len(msg) <= MAX_MESSAGE, msg[:2000]


PAPER_TEXT = config.default_text()
PAPER = yaml.safe_load(PAPER_TEXT)
BASE = config.load()
FIELDS = [(sec, key) for sec, table in PAPER.items() if sec != "cases" for key in table]


def loads_or_one_line(load) -> None:
    """``load()`` gives a Config (whose mapping hashes) or raises one ConfigError line, in bounded time."""
    try:
        with no_hang(10.0):
            cfg = load()
    except ConfigError as e:
        one_line(e)
    else:
        assert isinstance(cfg, config.Config)
        assert cfg.hash                               # the accepted mapping hashes


def load_text(text_: str) -> None:
    """A config file holding ``text_``: loads, or raises one ConfigError line."""
    with tempfile.TemporaryDirectory() as td:
        p = Path(td) / "c.yaml"
        p.write_text(text_, encoding="utf-8", errors="surrogatepass")
        loads_or_one_line(lambda: config.load(p))


# ----------------------------------------------------------------------------------------------
# PRP-001 / 002 config
# ----------------------------------------------------------------------------------------------

yaml_tokens = st.sampled_from(["", " ", "\n", "  ", "- ", ": ", "[", "]", "{", "}", ",", "&a ", "*a", "!!str ",
                               "!!python/object:os.system", "? ", "|", ">", "'", '"', "#", "~", "1e5", ".inf",
                               "-.nan", "0x1F", "0o7", "1_000", "2001-02-30", "2001-12-14t21:59:43.10-05:00",
                               "9" * 400, "base: paper\n", "base: x.yaml\n", "<<: ", "%YAML 1.1\n", "---\n",
                               "...\n", "\t", "\ufeff", "\x00", "\x85", "\ud800", "wheel:", "cases:", "1:", "~:"])


@settings(max_examples=150, **SETTINGS)
@given(st.lists(st.one_of(yaml_tokens, st.text(max_size=8)), max_size=30).map("".join))
def test_PRP_001_arbitrary_yaml_text(text_):
    load_text(text_)


@settings(max_examples=150, **SETTINGS)
@given(st.data())
def test_PRP_001_mutated_paper_yaml(data):
    lines = PAPER_TEXT.splitlines(keepends=True)
    for _ in range(data.draw(st.integers(1, 4))):
        i = data.draw(st.integers(0, len(lines) - 1))
        op = data.draw(st.sampled_from(["replace", "insert", "delete", "cut"]))
        if op == "delete":
            del lines[i]
        elif op == "cut":
            j = data.draw(st.integers(0, len(lines[i])))
            lines[i] = lines[i][:j] + data.draw(st.one_of(yaml_tokens, st.text(max_size=6)))
        else:
            tok = data.draw(st.lists(st.one_of(yaml_tokens, st.text(max_size=6)), max_size=6).map("".join))
            if op == "replace":
                j = data.draw(st.integers(0, len(lines[i])))
                lines[i] = lines[i][:j] + tok + lines[i][j:]
            else:
                lines.insert(i, tok + "\n")
        if not lines:
            break
    load_text("".join(lines))


scalars = st.one_of(
    st.none(), st.booleans(), st.integers(), st.integers(min_value=-(10 ** 500), max_value=10 ** 500),
    st.floats(), st.floats(allow_subnormal=True, min_value=-1e-300, max_value=1e-300),
    st.text(max_size=20), st.sampled_from(["rpm", "rad_s", "dahl", "coulomb", "command", "fsw", "none"]),
    st.binary(max_size=8), st.dates())
values = st.recursive(scalars, lambda kids: st.one_of(st.lists(kids, max_size=5),
                                                      st.dictionaries(st.one_of(st.text(max_size=8), st.integers()),
                                                                      kids, max_size=4)), max_leaves=20)


def check_mapping(d) -> None:
    loads_or_one_line(lambda: config.from_mapping(d))


@settings(max_examples=300, **SETTINGS)
@given(st.lists(st.tuples(st.sampled_from(FIELDS), values), min_size=1, max_size=3),
       st.booleans())
def test_PRP_002_any_value_at_any_field(changes, in_case):
    d = copy.deepcopy(PAPER)
    target = d
    if in_case:
        d["cases"]["probe"] = target = {}
    for (sec, key), v in changes:
        target.setdefault(sec, {})[key] = v
    check_mapping(d)


@settings(max_examples=150, **SETTINGS)
@given(st.dictionaries(st.one_of(st.sampled_from(list(PAPER)), st.text(max_size=6), st.integers(), st.none()),
                       values, max_size=6))
def test_PRP_002_arbitrary_nested_mappings(d):
    check_mapping(d)
    # the same keys merged onto the paper config
    check_mapping(config.deep_merge(copy.deepcopy(PAPER), d))


@settings(max_examples=100, **SETTINGS)
@given(st.sampled_from(FIELDS), st.floats(min_value=1e-6, max_value=1e6))
def test_PRP_002_in_range_numbers_accepted_or_refused_by_name(field_, x):
    """A number in a number field either loads with exactly that value or is refused naming the
    field (its own bound or a check between sections that names another field)."""
    sec, key = field_
    if not isinstance(PAPER[sec][key], float):
        return
    d = copy.deepcopy(PAPER)
    d[sec][key] = x
    try:
        cfg = config.from_mapping(d)
    except ConfigError as e:
        one_line(e)
        assert str(e).split(":")[0].count(".") >= 1
    else:
        assert getattr(getattr(cfg, sec), key) == x


# ----------------------------------------------------------------------------------------------
# PRP-003 parse_set
# ----------------------------------------------------------------------------------------------

@settings(max_examples=300, **SETTINGS)
@given(st.lists(st.text(max_size=30), max_size=4))
def test_PRP_003_parse_set_any_items(items):
    try:
        with no_hang(10.0):
            out = config.parse_set(items)
    except ConfigError as e:
        one_line(e)
        return
    assert isinstance(out, dict)
    try:
        BASE.with_overrides(out)
    except ConfigError as e:
        one_line(e)


@settings(max_examples=300, **SETTINGS)
@given(st.floats(allow_nan=False, allow_infinity=False),
       st.sampled_from(["{!r}", "{:e}", "{:E}", "{:.17g}", "{:.17G}", "{:+.17e}"]))
def test_PRP_003_parse_set_reads_floats_exactly(x, fmt):
    text_ = fmt.format(x)
    if "e" not in text_.lower() and fmt != "{!r}":
        return
    got = config.parse_set([f"scenario.duration_s={text_}"])["scenario"]["duration_s"]
    assert isinstance(got, (int, float)) and float(got) == float(text_), text_
    if text_.startswith("0.") or text_.startswith("-0."):
        got = config.parse_set([f"scenario.duration_s={text_.replace('0.', '.', 1)}"])["scenario"]["duration_s"]
        assert float(got) == float(text_)


# ----------------------------------------------------------------------------------------------
# PRP-004 CAN logs
# ----------------------------------------------------------------------------------------------

def _frames() -> list[can.Message]:
    out = []
    for k in range(12):
        t = 50.0 + 0.01 * k
        if k % 3 == 0:
            out.append(can.Message(timestamp=t, arbitration_id=0x080, is_extended_id=False, data=b""))
        elif k % 3 == 1:
            out.append(can.Message(timestamp=t, arbitration_id=0x185, is_extended_id=False,
                                   data=struct.pack("<Hi", 0x0637, -7 * k)))
        else:
            out.append(can.Message(timestamp=t, arbitration_id=0x1ABCDE, is_extended_id=True, data=bytes([k] * 3)))
    return out


def _write(fmt: str) -> bytes:
    suffix = ".blf" if fmt.startswith("blf") else f".{fmt}"
    with tempfile.TemporaryDirectory() as td:
        p = Path(td) / f"src{suffix}"
        w = can.BLFWriter(str(p), compression_level=0 if fmt == "blf0" else 6) if fmt.startswith("blf") \
            else can.Logger(str(p))
        with w:
            for m in _frames():
                w.on_message_received(m)
        return p.read_bytes()


LOGS = {fmt: _write(fmt) for fmt in ("blf0", "blf", "asc", "log", "trc")}


@st.composite
def mutated(draw, good: bytes) -> bytes:
    b = bytearray(good)
    for _ in range(draw(st.integers(1, 4))):
        if not b:
            break
        i = draw(st.integers(0, len(b) - 1))
        op = draw(st.sampled_from(["flip", "u32", "u16", "insert", "delete", "truncate"]))
        if op == "flip":
            b[i] ^= 1 << draw(st.integers(0, 7))
        elif op == "u32":
            j = i & ~3
            if j + 4 <= len(b):
                v = draw(st.one_of(st.sampled_from([0, 1, 2, 3, 16, 0xFFFF, 0x7FFFFFFF, 0xFFFFFFFF]),
                                   st.integers(0, 0xFFFFFFFF)))
                b[j:j + 4] = struct.pack("<L", v)
        elif op == "u16":
            j = i & ~1
            if j + 2 <= len(b):
                b[j:j + 2] = struct.pack("<H", draw(st.one_of(st.sampled_from([0, 1, 2, 3, 0xFFFF]),
                                                              st.integers(0, 0xFFFF))))
        elif op == "insert":
            b[i:i] = draw(st.binary(min_size=1, max_size=16))
        elif op == "delete":
            del b[i:i + draw(st.integers(1, 16))]
        else:
            del b[i:]
    return bytes(b)


@pytest.mark.parametrize("fmt", list(LOGS))
def test_PRP_004_mutated_can_logs_give_frames_or_one_error(fmt):
    good = LOGS[fmt]
    suffix = ".blf" if fmt.startswith("blf") else f".{fmt}"

    @settings(max_examples=120, **SETTINGS)
    @given(mutated(good))
    def check(data):
        with tempfile.TemporaryDirectory() as td:
            p = Path(td) / f"m{suffix}"
            p.write_bytes(data)
            try:
                with no_hang(10.0):
                    msgs = list(open_can_log(p))
            except CanLogError as e:
                one_line(e)
                assert str(p) in str(e)
            else:
                assert all(isinstance(m, can.Message) for m in msgs)

    with tempfile.TemporaryDirectory() as td:        # the unmutated log reads back whole
        p = Path(td) / f"good{suffix}"
        p.write_bytes(good)
        assert [(m.arbitration_id, bytes(m.data)) for m in open_can_log(p)] == \
            [(m.arbitration_id, bytes(m.data)) for m in _frames()]
    check()


# ----------------------------------------------------------------------------------------------
# PRP-005 tach CSV
# ----------------------------------------------------------------------------------------------

cells = st.one_of(st.integers(-5, 5000).map(str), st.floats().map(repr), st.sampled_from(
    ["", " ", "nan", "inf", "-0", "1e5", "1_0", "0x10", "9" * 400, "1" * 20_000, '"1"', '"', "a,b", "\r", "\x00"]),
    st.text(max_size=6))


@settings(max_examples=120, **SETTINGS)
@given(st.lists(st.sampled_from(["t_s", "tach_counts", "tach_sign", "rate_rad_s", "torque_nm", "x", "", "t_s"]),
                min_size=1, max_size=5),
       st.lists(st.lists(cells, min_size=0, max_size=6), max_size=8),
       st.sampled_from(["", "# comment\n", "\n\n", "\ufeff"]), st.sampled_from(["\n", "\r\n", ""]))
def test_PRP_005_tach_csv(header, rows, preamble, end):
    body = preamble + ",".join(header) + "\n" + "\n".join(",".join(r) for r in rows) + end
    with tempfile.TemporaryDirectory() as td:
        p = Path(td) / "t.csv"
        p.write_bytes(body.encode("utf-8", "surrogatepass"))
        try:
            with no_hang(10.0):
                out = read_tach_csv(p)
        except LogError as e:
            one_line(e)
        else:
            assert isinstance(out, LogData) and out.n_records == len(out.data["t_s"])
            assert all(math.isfinite(v) for v in out.data["t_s"].tolist())


@settings(max_examples=100, **SETTINGS)
@given(st.data())
def test_PRP_005_mutated_tach_csv(data):
    lines = ["t_s,tach_counts,tach_sign,torque_nm"] + [f"{0.01 * k!r},{k % 7},{k % 2},{0.001 * k!r}" for k in range(20)]
    good = ("\n".join(lines) + "\n").encode()
    b = data.draw(mutated(good))
    with tempfile.TemporaryDirectory() as td:
        p = Path(td) / "t.csv"
        p.write_bytes(b)
        try:
            with no_hang(10.0):
                read_tach_csv(p)
        except LogError as e:
            one_line(e)


# ----------------------------------------------------------------------------------------------
# PRP-006 NSP table
# ----------------------------------------------------------------------------------------------

NSP_TEXT = (Path(config.__file__).parent.parent / "configs" / "nsp.yaml").read_text()


@settings(max_examples=150, **SETTINGS)
@given(st.data())
def test_PRP_006_nsp_table_mutated(data):
    lines = NSP_TEXT.splitlines(keepends=True)
    for _ in range(data.draw(st.integers(1, 3))):
        i = data.draw(st.integers(0, len(lines) - 1))
        j = data.draw(st.integers(0, len(lines[i])))
        tok = data.draw(st.lists(st.one_of(yaml_tokens, st.text(max_size=6)), max_size=4).map("".join))
        lines[i] = lines[i][:j] + tok + lines[i][j + data.draw(st.integers(0, 4)):]
    with tempfile.TemporaryDirectory() as td:
        p = Path(td) / "nsp.yaml"
        p.write_text("".join(lines), encoding="utf-8", errors="surrogatepass")
        try:
            with no_hang(10.0):
                t = NspTable.load(p)
        except ConfigError as e:
            one_line(e)
        else:
            assert isinstance(t, NspTable)


# ----------------------------------------------------------------------------------------------
# PRP-007 / 008 bounds
# ----------------------------------------------------------------------------------------------

NUMBER_FIELDS = [(sec, key) for sec, key in FIELDS if isinstance(PAPER[sec][key], (float, list))
                 and all(isinstance(x, float) for x in (PAPER[sec][key] if isinstance(PAPER[sec][key], list)
                                                        else [PAPER[sec][key]]))]
any_float = st.one_of(st.floats(allow_nan=False, allow_infinity=False),
                      st.floats(allow_subnormal=True, min_value=-1e-300, max_value=1e-300),
                      st.sampled_from([1e300, -1e300, 1.7976931348623157e308, 5e-324, 1e-320, 0.0, -0.0]))


@settings(max_examples=400, **SETTINGS)
@given(st.lists(st.tuples(st.sampled_from(NUMBER_FIELDS), any_float, st.integers(0, 2)), min_size=1, max_size=4))
def test_PRP_007_any_float_in_any_number_field(changes):
    d = copy.deepcopy(PAPER)
    for (sec, key), x, i in changes:
        if isinstance(d[sec][key], list):
            d[sec][key][i] = x
        else:
            d[sec][key] = x
    try:
        with no_hang(10.0):
            cfg = config.from_mapping(d)
    except ConfigError as e:
        one_line(e)
        head = str(e).split(":")[0].split("[")[0]
        if head.startswith("cases."):
            # a case built over the changed base (e.g. the adaptive case's estimator bounds around the
            # base's viscous_nm_s_rad): its message names the base field it cannot take
            assert any(f"{s}.{k}" in str(e) for (s, k), _, _ in changes), str(e)
        else:
            assert head in {f"{s}.{k}" for s, k in FIELDS}, str(e)
    else:
        # what loads is usable: the derived quantities are finite numbers
        assert math.isfinite(cfg.wheel.rest_stiffness_nm_rad) and math.isfinite(cfg.wheel.rest_frequency_rad_s)
        assert math.isfinite(config.wheel_mode_rad_s(cfg.wheel)) and math.isfinite(cfg.tach_format().lsb_rad_s)


NSP_TABLE = yaml.safe_load(NSP_TEXT)


@settings(max_examples=300, **SETTINGS)
@given(st.sampled_from(["i32", "i16", "i8", "f32", "u16"]), any_float, any_float,
       st.floats(), st.one_of(st.none(), st.floats()))
def test_PRP_008_nsp_scaling(type_, lsb, field_lsb, setpoint, limit):
    d = copy.deepcopy(NSP_TABLE)
    d["setpoint"].update(type=type_, torque_nm_per_lsb=lsb)
    d["telemetry"]["fields"][2]["si_per_lsb"] = field_lsb
    try:
        t = NspTable.from_mapping(d)
    except ConfigError as e:
        one_line(e)
        return
    assert 1e-12 <= t.setpoint_lsb("torque") <= 1.0
    mode, v = t.unpack_mode(t.pack_mode("torque", setpoint, limit))
    assert mode == "torque" and math.isfinite(v)
    if limit is not None and math.isfinite(limit):
        assert abs(v) <= abs(limit)
    speed = t.unpack_telemetry(t.pack_telemetry({"speed": setpoint if math.isfinite(setpoint) else 0.0}))["speed"]
    assert math.isfinite(speed)


def test_PRP_008_an_f32_setpoint_never_rounds_past_its_limit():
    """float32 rounding of a large count (3e10 LSB -> 30000001024) stepped past the limit: the packed
    value is held at the nearest float32 within it (found by test_PRP_008_nsp_scaling)."""
    d = copy.deepcopy(NSP_TABLE)
    d["setpoint"].update(type="f32", torque_nm_per_lsb=1e-10)
    t = NspTable.from_mapping(d)
    mode, v = t.unpack_mode(t.pack_mode("torque", 3.0, 3.0))
    assert mode == "torque" and abs(v) <= 3.0 and v > 3.0 * (1 - 1e-6)
