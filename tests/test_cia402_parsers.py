"""Property tests of the CiA 402 helpers that read configuration and drive data: the EMCY code
patterns of ``can.emcy_informational`` and the SI unit velocity 0x60A9."""
from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st
from rwdither.drivers import cia402 as C
from rwdither.drivers.canopen_wheel import can_params
from rwdither.fsw.config import ConfigError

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
