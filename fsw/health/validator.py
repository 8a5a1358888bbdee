"""Input sample validation (REQ HLT-001..004): a sample is usable only if it is fresh, new and in range.

Checks, in order: the device's own status; age ``t_now - sample.t_s`` within the timeout (a
non-finite sample or cycle time is never fresh); sequence number an integer that advanced since the
last accepted sample, modulo the source's wrap (``seq_wrap``: a repeated or older seq is stale,
an advance of half the wrap or more counts as older); a value that decodes (tach magnitude an
integer within the format, sign bit 0 or 1; a bool or a float is not a count). A rejected sample is
reported with its reason so the failsafe can zero the wheel and the telemetry can count it.

Every check is total: any value of any field gives a verdict, never an exception.
"""
from __future__ import annotations

from enum import IntEnum
from typing import Any, NamedTuple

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

#: default wrap of a source's sequence counter: 32 bits (an unbounded counter compares the same way)
SEQ_WRAP = 1 << 32
#: largest sequence number taken at all (it must fit the log's 64-bit integer columns)
SEQ_MAX = (1 << 63) - 1


# The per-cycle NamedTuples built in C (``tuple.__new__`` with every field), not by the generated
# ``__new__``, a Python-level call that costs more than the arithmetic around it.
_tn: Any = tuple.__new__

class ValidatorState(NamedTuple):
    last_seq: int | None = None


def as_int(v) -> int | None:
    """``v`` as an int when it is an integer (Python or numpy, never a bool or a float), else None."""
    t = type(v)
    if t is int:
        return v
    if t is bool or not hasattr(t, "__index__") or isinstance(v, bool):
        return None
    try:
        return int(v.__index__())
    except (TypeError, ValueError, OverflowError):
        return None


def as_finite_float(v) -> float | None:
    """``v`` as a finite float, or None (NaN, infinities, ints beyond a float, non-numbers)."""
    if type(v) is float:
        return v if v - v == 0.0 else None
    if isinstance(v, (str, bytes)) or v is None:
        return None
    try:
        f = float(v)
    except (TypeError, ValueError, OverflowError):
        return None
    return f if f - f == 0.0 else None


def seq_advanced(seq, last_seq: int | None, wrap: int = SEQ_WRAP) -> int | None:
    """``seq`` as an int when it is a sequence number (0..SEQ_MAX) that advanced past ``last_seq``
    modulo ``wrap`` (by less than half the wrap), else None. Any seq advances from ``None``."""
    s = seq if type(seq) is int else as_int(seq)
    if s is None or s < 0 or s > SEQ_MAX:
        return None
    if last_seq is None:
        return s
    d = (s - last_seq) % wrap
    return s if 0 < d < (wrap >> 1) else None


def validate_tach(state: ValidatorState, sample: TachSample | None, t_now_s: float, timeout_s: float,
                  fmt: TachFormat, seq_wrap: int = SEQ_WRAP) -> tuple[ValidatorState, Verdict, float]:
    """-> (state, verdict, decoded rate rad/s or 0.0 when rejected)."""
    if sample is None:
        return state, Verdict.MISSING, 0.0
    t_s, counts, sign, seq, status = sample
    if status != _OK:
        return state, Verdict.DEVICE_STATUS, 0.0
    try:
        fresh = t_now_s - t_s <= timeout_s and t_s <= t_now_s + 1e-9     # False for NaN anywhere
    except (TypeError, OverflowError):      # not a number at all, or an int beyond any float
        fresh = False
    if not fresh:
        return state, Verdict.TIMEOUT, 0.0
    last = state.last_seq
    if type(seq) is int and last is not None and 0 < seq - last < (seq_wrap >> 1) and seq <= SEQ_MAX:
        s = seq                                         # the common case: a small advance
    else:
        if seq == last and last is not None:
            return state, Verdict.STALE_SEQ, 0.0
        s2 = as_int(seq)
        if s2 is None or s2 < 0 or s2 > SEQ_MAX:
            return state, Verdict.RANGE, 0.0            # not a sequence number: nothing to advance to
        s3 = seq_advanced(s2, last, seq_wrap)
        if s3 is None:
            return state, Verdict.STALE_SEQ, 0.0
        s = s3
    c = counts if type(counts) is int else as_int(counts)
    if c is None or not (0 <= c <= fmt.max_counts) or type(sign) is not int and as_int(sign) is None \
            or (sign != 0 and sign != 1):
        return _tn(ValidatorState, (s,)), Verdict.RANGE, 0.0
    rate = c * fmt.lsb_rad_s                            # fmt.decode, range already checked
    return _tn(ValidatorState, (s,)), _V_OK, (-rate if sign else rate)
