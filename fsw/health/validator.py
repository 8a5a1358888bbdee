"""Input sample validation (REQ HLT-001..003): a sample is usable only if it is fresh, new and in range.

Checks, in order: the device's own status; age ``t_now - sample.t_s`` within the timeout;
sequence number advanced since the last accepted sample (a repeated seq is stale); a value that
decodes (tach magnitude within the format). A rejected sample is reported with its reason so the
failsafe can zero the wheel and the telemetry can count it.
"""
from __future__ import annotations

from typing import NamedTuple
from enum import IntEnum

from rwdither.fsw.interfaces import SampleStatus, TachFormat, TachSample


class Verdict(IntEnum):
    OK = 0
    DEVICE_STATUS = 1
    TIMEOUT = 2
    STALE_SEQ = 3
    RANGE = 4
    MISSING = 5


_OK = SampleStatus.OK
_V_OK = Verdict.OK


class ValidatorState(NamedTuple):
    last_seq: int | None = None


def validate_tach(state: ValidatorState, sample: TachSample | None, t_now_s: float, timeout_s: float,
                  fmt: TachFormat) -> tuple[ValidatorState, Verdict, float]:
    """-> (state, verdict, decoded rate rad/s or 0.0 when rejected)."""
    if sample is None:
        return state, Verdict.MISSING, 0.0
    t_s, counts, sign, seq, status = sample
    if status != _OK:
        return state, Verdict.DEVICE_STATUS, 0.0
    if t_now_s - t_s > timeout_s or t_s > t_now_s + 1e-9:
        return state, Verdict.TIMEOUT, 0.0
    if seq == state.last_seq:
        return state, Verdict.STALE_SEQ, 0.0
    if not (0 <= counts <= fmt.max_counts) or (sign != 0 and sign != 1):
        return ValidatorState(seq), Verdict.RANGE, 0.0
    rate = counts * fmt.lsb_rad_s                       # fmt.decode, range already checked
    return ValidatorState(seq), _V_OK, (-rate if sign else rate)
