"""The bench's params tables declare their defaults on their fields (``num(..., default=...)``):
the defaults each table fills in, the keys it still requires, and ``fsw.config.field_default``."""
import dataclasses

import pytest
from rwdither.drivers import ascii_sensor, cia404_sensor, modbus_sensor, nrwa_t6, rw4_12, serial_sensor
from rwdither.drivers.nsp_wheel import SerialWheelParams
from rwdither.fsw.config import ConfigError, field_default

WHEEL_REQUIRED = {"port": "loop://", "torque_limit_nm": 0.1}

#: (loader, the keys it requires, defaults it fills in: the values the tables have always had)
TABLES = {
    "rwdither-nsp": (SerialWheelParams.from_mapping, WHEEL_REQUIRED, {
        "profile": "rwdither-nsp", "baudrate": 115200, "address": 0x20, "poll_hz": 50.0, "reply_timeout_s": 0.008,
        "max_consecutive_errors": 5, "silent_timeout_s": 0.1}),
    "rw4-12": (rw4_12.Rw412Params.from_mapping, WHEEL_REQUIRED, {
        "profile": "rw4-12", "baudrate": 115200, "address": 0x20, "host_address": 0x11, "init_address": 0x20050000,
        "poll_hz": 50.0, "reply_timeout_s": 0.006, "torque_per_amp_nm_a": 0.05, "max_consecutive_errors": 5,
        "silent_timeout_s": 0.1}),
    "nrwa-t6": (nrwa_t6.params, WHEEL_REQUIRED, {
        "profile": "nrwa-t6", "baudrate": 460800, "address": 0x01, "poll_hz": 50.0, "reply_timeout_s": 0.008,
        "max_consecutive_errors": 5, "silent_timeout_s": 0.1}),
    "serial": (serial_sensor.load_params, {"port": "loop://"}, {
        "baudrate": 115200, "timeout_s": 0.05, "stale_after_s": 0.1, "scale": 1.0, "offset_nm": 0.0}),
    "ascii": (ascii_sensor.load_params, {"port": "loop://"}, {
        "baudrate": 115200, "pattern": ascii_sensor.DEFAULT_PATTERN, "terminator": "crlf", "unit": "",
        "ok_status": "OK", "max_line_bytes": 64, "scale": 1.0, "offset_nm": 0.0, "timeout_s": 0.05,
        "stale_after_s": 0.1, "rate_hz": 100.0, "rate_tolerance": 0.2, "rate_window_s": 1.0}),
    "modbus": (modbus_sensor.load_params, {"port": "loop://"}, {
        "baudrate": 115200, "parity": "N", "stopbits": 1, "unit_id": 1, "function": "holding", "register": 0,
        "data_type": "float32", "word_order": "big", "byte_order": "big", "scale": 1.0, "offset_nm": 0.0,
        "status_register": -1, "status_mask": 0xFFFF, "saturation_is_overrange": True, "poll_hz": 100.0,
        "timeout_s": 0.05, "stale_after_s": 0.1, "turnaround_s": 0.002}),
    "cia404": (cia404_sensor.load_params, {}, {
        "kind": "cia404", "node_id": 6, "pv_object": 0x9130, "channel": 1, "status": True, "scale": 0.0,
        "offset_nm": 0.0, "heartbeat_period_s": 0.1, "heartbeat_timeout_s": 0.35, "stale_cycles": 3}),
}


@pytest.mark.parametrize("name", sorted(TABLES))
def test_a_table_fills_its_declared_defaults_and_requires_the_rest(name):
    load, required, defaults = TABLES[name]
    p = load(dict(required))
    got = dataclasses.asdict(p)
    assert got == {**required, **defaults}
    for k, v in defaults.items():
        assert field_default(type(p), k) == v and type(field_default(type(p), k)) is type(v), k
    for k in required:
        with pytest.raises(ConfigError, match=rf"\.{k}: missing$"):
            load({q: v for q, v in required.items() if q != k})
        with pytest.raises(KeyError, match=k):
            field_default(type(p), k)


def test_nrwa_t6_params_are_serial_wheel_params_with_the_wheels_own_defaults():
    p = nrwa_t6.params(WHEEL_REQUIRED)
    assert isinstance(p, SerialWheelParams)
    assert field_default(SerialWheelParams, "baudrate") == 115200 and p.baudrate == 460800
    assert nrwa_t6.params({**WHEEL_REQUIRED, "baudrate": 115200, "address": 0x82}).baudrate == 115200
    with pytest.raises(ConfigError, match=r"serial_wheel\.address: 0x08 is no NRWA-T6 address"):
        nrwa_t6.params({**WHEEL_REQUIRED, "address": 0x08})


def test_a_given_key_is_validated_and_an_unknown_one_refused_as_before():
    with pytest.raises(ConfigError, match=r"^torque_sensor\.baudrate: "):
        serial_sensor.load_params({"port": "x", "baudrate": 9})
    with pytest.raises(ConfigError, match=r"^serial_wheel\.bogus: unknown key"):
        SerialWheelParams.from_mapping({**WHEEL_REQUIRED, "bogus": 1})
    with pytest.raises(ConfigError, match=r"^serial_wheel: must be a mapping"):
        rw4_12.Rw412Params.from_mapping([])  # type: ignore[arg-type]
