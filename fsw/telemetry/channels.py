"""The channel dictionary: every column of the telemetry record, named once (REQ TLM-CH-001).

One record per control cycle holds, for each channel, one value. The record columns, the columns a
replay serves back as inputs and the columns it compares as outputs are all derived from this table;
no other module spells a column list.

Roles:

- ``input``: what the flight code was given in the cycle (a replay serves it back);
- ``output``: what the flight code computed (a replay compares it, bit for bit);
- ``info``: recorded for people and tools, neither served nor compared (``cycle``, ``events``: the
  event log beside the record log is compared instead).

Per-wheel channels are templates: column ``f"{name}_{i}"`` for wheel ``i``. ``request_nm`` is an
output of the attitude controller, and an input for logs without attitude control (bench torque
profiles, meta ``"attitude": false``). ``drive_fault`` is an optional input (older logs lack it).

Absent inputs are logged as status TIMEOUT with time -1 and value 0, never NaN, so a log always parses.
"""
from __future__ import annotations

from typing import NamedTuple

from rwdither.fsw.interfaces import SampleStatus


class Channel(NamedTuple):
    name: str
    unit: str          # SI unit, "-" for counts, flags and enumerations
    kind: type         # int or float: the value's Python type in a record
    role: str          # "input", "output" or "info"
    doc: str


def _c(name: str, unit: str, kind: type, role: str, doc: str) -> Channel:
    return Channel(name, unit, kind, role, doc)


#: vehicle-level channels, in record order
VEHICLE: tuple[Channel, ...] = (
    _c("cycle", "-", int, "info", "control cycle number since reset"),
    _c("t_s", "s", float, "input", "cycle time (mission time at which the cycle was due)"),
    _c("mode", "-", int, "output", "flight mode after the cycle (fsw.interfaces.Mode)"),
    _c("slips", "-", int, "input", "rate-group periods skipped so far (overruns)"),
    _c("lag_s", "s", float, "input", "how late the cycle started past its deadline"),
    _c("att_t_s", "s", float, "input", "attitude sample time (-1: absent)"),
    _c("att_seq", "-", int, "input", "attitude sample sequence number (-1: absent)"),
    _c("att_status", "-", int, "input", "attitude sample status (fsw.interfaces.SampleStatus)"),
    _c("q_x", "-", float, "input", "attitude quaternion B from LVLH, x"),
    _c("q_y", "-", float, "input", "attitude quaternion, y"),
    _c("q_z", "-", float, "input", "attitude quaternion, z"),
    _c("q_w", "-", float, "input", "attitude quaternion, scalar"),
    _c("rate_x_rad_s", "rad/s", float, "input", "body inertial rate, x"),
    _c("rate_y_rad_s", "rad/s", float, "input", "body inertial rate, y"),
    _c("rate_z_rad_s", "rad/s", float, "input", "body inertial rate, z"),
    _c("att_err_x_rad", "rad", float, "output", "attitude error the controller acted on, x"),
    _c("att_err_y_rad", "rad", float, "output", "attitude error, y (roll)"),
    _c("att_err_z_rad", "rad", float, "output", "attitude error, z"),
    _c("torque_sensor_t_s", "s", float, "input", "reaction-torque sample time (-1: absent)"),
    _c("torque_sensor_seq", "-", int, "input", "reaction-torque sample sequence number (-1: absent)"),
    _c("torque_sensor_nm", "N-m", float, "input", "measured reaction torque"),
    _c("torque_sensor_status", "-", int, "input", "reaction-torque sample status"),
    _c("tach_rejects", "-", int, "output", "tach samples rejected since reset"),
    _c("clamps", "-", int, "output", "torque commands clamped since reset"),
    _c("events", "-", int, "info", "events emitted since reset (throttled ones included)"),
)

#: per-wheel channels, in record order (column ``name_i``)
WHEEL: tuple[Channel, ...] = (
    _c("tach_t_s", "s", float, "input", "tach sample time (-1: absent)"),
    _c("tach_counts", "-", int, "input", "tach magnitude counts (-1: absent)"),
    _c("tach_sign", "-", int, "input", "tach sign bit (1 = negative)"),
    _c("tach_seq", "-", int, "input", "tach sample sequence number (-1: absent)"),
    _c("tach_status", "-", int, "input", "tach sample status"),
    _c("drive_fault", "-", int, "input", "backend supervision verdict: 1 = drive fault this cycle"),
    _c("tach_verdict", "-", int, "output", "validator verdict (fsw.health.validator.Verdict)"),
    _c("rate_meas_rad_s", "rad/s", float, "output", "decoded tach rate (0 when rejected)"),
    _c("rate_est_rad_s", "rad/s", float, "output", "rate estimate fed to the compensation"),
    _c("request_nm", "N-m", float, "output", "torque request from the attitude controller (or the bench profile)"),
    _c("viscous_nm", "N-m", float, "output", "viscous drag feed-forward"),
    _c("coulomb_nm", "N-m", float, "output", "coulomb feed-forward outside the window"),
    _c("offset_nm", "N-m", float, "output", "offset C1 inside the window"),
    _c("dither_fsw_nm", "N-m", float, "output", "flight-software dither term this cycle"),
    _c("in_window", "-", int, "output", "1 = tach within the zero-rate window"),
    _c("comp_sign", "-", int, "output", "sign of the offset (+1, -1, 0)"),
    _c("dither_enabled", "-", int, "output", "1 = electronics dither commanded"),
    _c("dither_amp_nm", "N-m", float, "output", "electronics dither amplitude C2"),
    _c("dither_freq_rad_s", "rad/s", float, "output", "electronics dither frequency gamma"),
    _c("dither_t0_s", "s", float, "output", "electronics dither phase reference time"),
    _c("cmd_torque_nm", "N-m", float, "output", "motor torque command (after the limiter)"),
    _c("enable", "-", int, "output", "1 = drive enabled (mode and validity gate)"),
    _c("adapt_coulomb_nm", "N-m", float, "output", "coulomb level the feed-forward and C1 use: the in-flight "
       "beta2 estimate (compensation.adaptive), else compensation.coulomb_nm"),
    _c("adapt_viscous_nm_s_rad", "N-m-s/rad", float, "output", "viscous coefficient the feed-forward uses: the "
       "in-flight D estimate, else compensation.viscous_nm_s_rad"),
    _c("adapt_coulomb_sd_nm", "N-m", float, "output", "1-sigma of the beta2 estimate (0 without adaptive)"),
    _c("adapt_viscous_sd_nm_s_rad", "N-m-s/rad", float, "output", "1-sigma of the D estimate (0 without adaptive)"),
    _c("adapt_status", "-", int, "output", "estimator: 0 idle, 1 learning, 2 frozen, 3 fault "
       "(fsw.control.adaptive)"),
)

#: the per-wheel channels that are the flight code's status (``fsw.interfaces.WheelStatus`` order)
WHEEL_STATUS: tuple[str, ...] = tuple(c.name for c in WHEEL[6:])

ABSENT_TACH = (-1.0, -1, 0, -1, int(SampleStatus.TIMEOUT))      # t_s, counts, sign, seq, status
ABSENT_ATTITUDE = (-1.0, -1, int(SampleStatus.TIMEOUT), 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0)
ABSENT_TORQUE = (-1.0, -1, 0.0, int(SampleStatus.TIMEOUT))

_BY_NAME = {c.name: c for c in VEHICLE + WHEEL}
assert len(_BY_NAME) == len(VEHICLE) + len(WHEEL), "channel names must be unique"


def channel(column: str) -> Channel:
    """The channel of a record column (``cmd_torque_nm_1`` -> the ``cmd_torque_nm`` channel)."""
    c = _BY_NAME.get(column)
    if c is not None:
        return c
    base, _, idx = column.rpartition("_")
    c = _BY_NAME.get(base)
    if c is None or not idx.isdigit() or c not in WHEEL:
        raise KeyError(f"{column!r} is not a telemetry channel")
    return c


def wheel_column(name: str, i: int) -> str:
    """Column of per-wheel channel ``name`` for wheel ``i`` (``name`` must be a wheel channel)."""
    if name not in WHEEL_NAMES:
        raise KeyError(f"{name!r} is not a per-wheel channel")
    return f"{name}_{i}"


WHEEL_NAMES = frozenset(c.name for c in WHEEL)


def record_columns(n_wheels: int) -> list[str]:
    """The telemetry record's columns, in order (the replay format)."""
    cols = [c.name for c in VEHICLE]
    for i in range(n_wheels):
        cols += [f"{c.name}_{i}" for c in WHEEL]
    return cols


def output_columns(n_wheels: int) -> list[str]:
    """The columns a replay compares: everything the flight code computes."""
    cols = [c.name for c in VEHICLE if c.role == "output"]
    for i in range(n_wheels):
        cols += [f"{c.name}_{i}" for c in WHEEL if c.role == "output"]
    return cols


def input_columns(n_wheels: int, request_inputs: bool = False) -> list[str]:
    """The columns a replay of an ``n_wheels`` log needs as inputs (``drive_fault_i`` is optional)."""
    cols = [c.name for c in VEHICLE if c.role == "input"]
    for i in range(n_wheels):
        cols += [f"{c.name}_{i}" for c in WHEEL if c.role == "input" and c.name != "drive_fault"]
        if request_inputs:
            cols.append(f"request_nm_{i}")
    return cols


#: vehicle-level input groups, as a replay serves them
ATTITUDE_COLUMNS = [c.name for c in VEHICLE[5:15]]
TORQUE_COLUMNS = [c.name for c in VEHICLE[18:22]]
TACH_FIELDS = [c.name for c in WHEEL[0:5]]
INTEGER_COLUMNS = frozenset(c.name for c in VEHICLE + WHEEL if c.kind is int)


def is_integer_column(column: str) -> bool:
    try:
        return channel(column).kind is int
    except KeyError:
        return False
