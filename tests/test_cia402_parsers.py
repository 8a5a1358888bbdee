"""Property tests of the CiA 402 helpers that read configuration and drive data: the EMCY code
patterns of ``can.emcy_informational`` and the SI unit velocity 0x60A9."""
from __future__ import annotations

import math
import re
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from rwdither.drivers import cia402 as C
from rwdither.drivers.canopen_wheel import can_params
from rwdither.fsw.config import ConfigError
from rwdither.fsw.errors import ExitCode

REPO = Path(__file__).resolve().parents[1]

codes = st.integers(0, 0xFFFF)


@given(st.lists(codes, min_size=1, max_size=6), codes)
def test_exact_codes_match_themselves_only(listed, other):
    pats = C.parse_emcy_patterns(", ".join(f"0x{c:04X}" for c in listed))
    assert all(C.emcy_matches(c, pats) for c in listed)
    assert C.emcy_matches(other, pats) == (other in listed)


@given(codes, st.sets(st.integers(0, 3), min_size=1), codes)
def test_wildcard_digits_match_any_digit(code, wild, other):
    text = "".join("x" if i in wild else f"{code:04X}"[i] for i in range(4))
    pats = C.parse_emcy_patterns(text)
    same = all(f"{other:04X}"[i] == f"{code:04X}"[i] for i in range(4) if i not in wild)
    assert C.emcy_matches(other, pats) == same


@given(st.text(max_size=40))
def test_any_text_parses_or_raises_value_error(text):
    try:
        pats = C.parse_emcy_patterns(text)
    except ValueError as e:
        assert "EMCY code pattern" in str(e)
        return
    assert all(0 <= m <= 0xFFFF and v & ~m == 0 for m, v in pats)


def test_bad_pattern_in_the_config_names_the_key():
    with pytest.raises(ConfigError, match="can.emcy_informational"):
        can_params({"emcy_informational": "0x812"})
    assert can_params({"emcy_informational": ""}).emcy_informational == ""


@given(st.integers(0, 0xFFFFFFFF))
def test_si_velocity_decodes_to_a_unit_or_none(code):
    got = C.velocity_unit_from_si(code)
    if got is not None:
        unit, scale = got
        assert unit in ("rpm", "rad_s") and math.isfinite(scale) and scale > 0.0


@given(st.integers(-6, 6), st.sampled_from([(0xB4, 0x47, "rpm", 1.0), (0xB4, 0x03, "rpm", 1 / 60.0),
                                            (0x10, 0x03, "rad_s", 1.0)]),
       st.floats(-500.0, 500.0, allow_nan=False))
def test_si_velocity_prefix_is_the_power_of_ten_of_one_increment(prefix, units, rate):
    num, den, unit, per = units
    code = ((prefix & 0xFF) << 24) | (num << 16) | (den << 8)
    assert C.velocity_unit_from_si(code) == (unit, pytest.approx(per * 10.0 ** -prefix))
    u, scale = C.velocity_unit_from_si(code)
    raw = C.encode_velocity(rate, u, scale)
    if abs(raw) < C.INT32_MAX:
        step = 1.0 / C.velocity_raw_per_rad_s(u, scale)
        assert abs(C.decode_velocity(raw, u, scale) - rate) <= 0.5 * step + 1e-9


def test_nanotec_default_is_one_rpm():
    assert C.velocity_unit_from_si(0x00B44700) == ("rpm", 1.0)


@given(st.integers(0, 0xFFFFFFFF), st.sampled_from(sorted(C.MODES)))
def test_offered_torque_mode_is_one_the_drive_offers_preferring_the_asked(modes, preferred):
    name = C.offered_torque_mode(modes, preferred)
    offers = {n for n, m in C.MODES.items() if modes >> C.MODE_SUPPORT_BIT[m] & 1}
    assert name in C.MODES
    if preferred in offers or not offers:
        assert name == preferred
    else:
        assert name in offers and name != preferred


def test_offered_torque_mode_examples_and_refusal():
    assert C.offered_torque_mode(0x3EF) == "cst" and C.offered_torque_mode(0x3EF, "tq") == "tq"
    assert C.offered_torque_mode(0x225) == "cst" and C.offered_torque_mode(0x225, "tq") == "cst"
    assert C.offered_torque_mode(0x0C) == "tq" and C.offered_torque_mode(0x25) == "cst"
    with pytest.raises(ValueError, match="not a torque mode"):
        C.offered_torque_mode(0x3EF, "csv")


# ------------------------------------------------------------------------------------------------
# EDS: the one loader (drivers.cia402.load_eds) over mutated EDS text
# ------------------------------------------------------------------------------------------------
_EDS_TEXT = Path(C.default_eds_path()).read_text()
_EDS_LINES = _EDS_TEXT.splitlines(keepends=True)
_edit = st.one_of(
    st.tuples(st.just("delete"), st.integers(0, len(_EDS_LINES) - 1), st.integers(1, 5)),
    st.tuples(st.just("duplicate"), st.integers(0, len(_EDS_LINES) - 1), st.integers(1, 12)),
    st.tuples(st.just("value"), st.integers(0, len(_EDS_LINES) - 1),
              st.sampled_from(["", "x", "-1", "0x", "0xFFFFFFFFFF", "1e999", "$NODEID+", "0x0009", "0x00A0",
                               "const", "wo", "999", "0x7F"])),
    st.tuples(st.just("truncate"), st.integers(0, len(_EDS_TEXT)), st.just(0)),
    st.tuples(st.just("byte"), st.integers(0, len(_EDS_TEXT) - 1), st.characters()),
)


def _apply(edits) -> str:
    lines = list(_EDS_LINES)
    text = None
    for kind, i, arg in edits:
        if kind == "truncate":
            text = "".join(lines)[:i]
            lines = text.splitlines(keepends=True)
        elif kind == "byte":
            t = "".join(lines)
            i = min(i, max(0, len(t) - 1))
            lines = (t[:i] + arg + t[i + 1:]).splitlines(keepends=True)
        elif not lines:
            continue
        elif kind == "delete":
            del lines[i % len(lines):i % len(lines) + arg]
        elif kind == "duplicate":
            i %= len(lines)
            lines[i:i] = lines[i:i + arg]
        else:
            i %= len(lines)
            if "=" in lines[i]:
                lines[i] = lines[i].split("=", 1)[0] + "=" + arg + "\n"
    return "".join(lines) if text is None or lines else text


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.lists(_edit, min_size=1, max_size=4))
def test_mutated_eds_is_refused_in_one_line_or_has_every_object_the_drive_path_uses(tmp_path, edits):
    p = tmp_path / "m.eds"
    p.write_text(_apply(edits), encoding="utf-8", errors="replace")
    try:
        od = C.load_eds(p, 5)
    except C.EdsError as e:
        msg = str(e)
        assert msg.startswith(f"EDS {p}: ") and "\n" not in msg and len(msg) < 400
        assert e.exit_code == ExitCode.BAD_INPUT
        return
    for index, sub, _name, _types, _access, required in C.EDS_OBJECTS:
        if required:
            assert index in od and (sub is None or sub in od[index])


def test_the_project_and_vendor_eds_files_load():
    for f in sorted((REPO / "tests" / "data" / "eds").glob("*.eds")):
        if not f.name.startswith("faulhaber"):
            assert C.TARGET_TORQUE in C.load_eds(f, 5)
    assert C.CONTROLWORD in C.load_eds(C.default_eds_path(), 5)


@pytest.mark.parametrize("edit,expect", [
    (lambda t: "", "the file is empty"),
    (lambda t: " \n\t\n", "the file is empty"),
    (lambda t: t + "\n[6040]\nParameterName=x\n", "section [6040] appears twice"),
    (lambda t: t.replace("[6040]\n", "[6040]\nDataType=0x0006\n", 1), "[6040] DataType appears twice"),
    (lambda t: re.sub(r"\[6077\][^\[]*", "", t), "lacks 0x6077 (torque actual value)"),
    (lambda t: re.sub(r"(\[6040\][^\[]*?DataType=)0x0006", r"\g<1>0x0009", t),
     "0x6040 (controlword) has DataType"),
    (lambda t: re.sub(r"(\[6041\][^\[]*?)DataType=\S+\n", r"\g<1>", t), "[6041] lacks DataType"),
    (lambda t: re.sub(r"(\[6071\][^\[]*?AccessType=)\w+", r"\g<1>ro", t),
     "0x6071 (target torque) has AccessType"),
    (lambda t: "just some text\n", "before any [section]"),
    (lambda t: re.sub(r"(\[1A00sub1\][^\[]*?DefaultValue=)\S+", r"\g<1>0x60990010", t),
     "0x6099:00, which the EDS lacks"),
])
def test_bad_eds_is_refused_naming_what_is_wrong(tmp_path, edit, expect):
    p = tmp_path / "bad.eds"
    p.write_text(edit(_EDS_TEXT))
    with pytest.raises(C.EdsError) as e:
        C.load_eds(p, 5)
    assert str(e.value).startswith(f"EDS {p}: ") and expect in str(e.value), str(e.value)
