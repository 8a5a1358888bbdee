"""A table field's default lives in its field helper (REQ CFG-015)."""
from __future__ import annotations

from dataclasses import dataclass

import pytest
from rwdither.fsw.config import ConfigError, build_table, choice, num


@dataclass(frozen=True)
class _Table:
    rate_hz: float = num(gt=0, le=1000, doc="a required rate")
    mode: str = choice("a", "b", doc="with a default", default="a")
    gain: float = num(ge=0, le=1, doc="a default out of its own range is refused too", default=0.5)


def test_CFG_015_a_field_default_is_filled_in_and_validated_and_a_required_field_stays_required():
    t = build_table(_Table, {"rate_hz": 5}, "t")
    assert (t.rate_hz, t.mode, t.gain) == (5.0, "a", 0.5)
    assert build_table(_Table, {"rate_hz": 5, "mode": "b"}, "t").mode == "b"
    with pytest.raises(ConfigError, match=r"t\.rate_hz: missing"):
        build_table(_Table, {"mode": "a"}, "t")
    with pytest.raises(ConfigError, match=r"t\.gain"):
        build_table(_Table, {"rate_hz": 5, "gain": 2.0}, "t")


def test_CFG_015_the_bench_section_takes_its_defaults_from_its_fields():
    from rwdither.harness.bench import BenchParams
    b = build_table(BenchParams, {}, "bench")
    assert (b.wheel_bus, b.flight_config, b.hil_torque_source, b.can_log) == ("can", "paper", "sensor", "")
