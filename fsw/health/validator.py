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

import math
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


_VERDICTS = tuple(Verdict)


def _fresh(t_s: Any, t_now_s: float, timeout_s: float) -> bool:
    """Whether a stamp that is not a float is fresh (False for NaN, non-numbers and ints beyond a float)."""
    try:
        return bool(t_now_s - t_s <= timeout_s and t_s <= t_now_s + 1e-9)
    except (TypeError, OverflowError):
        return False


def plain_tach(sample: TachSample, last_seq: int | None, t_now_s: float, timeout_s: float) -> tuple:
    """A tach sample's fields as the plain numbers ``validate_core`` judges, with the verdict any
    value would get: (status 0/1, stamp, counts, sign bit, seq). A value that is not what its field
    holds becomes one that fails the same check: a stamp that is not a float is ``t_now_s`` when it is
    fresh and NaN when not; counts, a sign or a seq that is not an integer (or a sign not 0/1) are -1,
    2 and -1 (RANGE), and a seq equal to the last one is the last one (STALE)."""
    t_s, counts, sign, seq, status = sample
    if type(t_s) is not float:
        t_s = t_now_s if _fresh(t_s, t_now_s, timeout_s) else math.nan
    if type(seq) is not int:
        if seq == last_seq and last_seq is not None:
            seq = last_seq
        else:
            s = as_int(seq)
            seq = -1 if s is None else s
    c = counts if type(counts) is int else as_int(counts)
    if type(sign) is not int:
        s = as_int(sign)
        sign = 2 if s is None else s
    return (0 if status == _OK else 1), t_s, (-1 if c is None else c), sign, seq


def validate_tach(state: ValidatorState, sample: TachSample | None, t_now_s: float, timeout_s: float,
                  fmt: TachFormat, seq_wrap: int = SEQ_WRAP) -> tuple[ValidatorState, Verdict, float]:
    """-> (state, verdict, decoded rate rad/s or 0.0 when rejected); ``validate_core`` on the
    sample's ``plain_tach`` numbers."""
    if sample is None:
        return state, Verdict.MISSING, 0.0
    last = state.last_seq
    s = [-1 if last is None else last]
    st, t, c, sg, q = plain_tach(sample, last, t_now_s, timeout_s)
    v, rate = validate_core(s, 0, st, t, c, sg, q, t_now_s, timeout_s, fmt.max_counts, fmt.lsb_rad_s, seq_wrap)
    return (state if s[0] == (-1 if last is None else last) else _tn(ValidatorState, (s[0],))), _VERDICTS[v], rate


def validate_core(S, o, status, t_s, counts, sign, seq, t_now_s, timeout_s, max_counts, lsb_rad_s, seq_wrap):
    """The checks of one plain tach sample (``plain_tach``) against the wheel's last accepted seq at
    ``S[o]`` (-1: none yet; updated in place when the seq advanced); -> (``Verdict`` value, rate).
    Written in the subset of Python that numba compiles (the compiled populations run it)."""
    if status != 0:
        return 1, 0.0                                   # DEVICE_STATUS
    if not (t_now_s - t_s <= timeout_s and t_s <= t_now_s + 1e-9):     # False for NaN anywhere
        return 2, 0.0                                   # TIMEOUT
    last = S[o]
    if last >= 0 and seq == last:
        return 3, 0.0                                   # STALE_SEQ
    if seq < 0 or seq > SEQ_MAX:
        return 4, 0.0                                   # RANGE: not a sequence number
    if last >= 0:
        d = (seq - last) % seq_wrap
        if not (0 < d < seq_wrap // 2):
            return 3, 0.0                               # STALE_SEQ: older, or too far ahead
    S[o] = seq
    if not (0 <= counts <= max_counts) or (sign != 0 and sign != 1):
        return 4, 0.0                                   # RANGE
    rate = counts * lsb_rad_s                           # fmt.decode, range already checked
    return 0, (-rate if sign else rate)
