"""Events declared as data (F Prime style): id, severity, format, throttle.

``EventLog.emit`` records an event unless its throttle (max per id) has been reached, in which case
it only counts it. Records are plain tuples so they go straight into telemetry.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from enum import IntEnum


class Severity(IntEnum):
    DIAGNOSTIC = 0
    ACTIVITY = 1
    WARNING_LO = 2
    WARNING_HI = 3
    FATAL = 4


@dataclass(frozen=True)
class EventDef:
    id: int
    name: str
    severity: Severity
    fmt: str
    throttle: int = 20


TACH_REJECTED = EventDef(1, "TACH_REJECTED", Severity.WARNING_HI, "wheel {wheel}: tach sample rejected ({reason}); torque zeroed")
TACH_RECOVERED = EventDef(2, "TACH_RECOVERED", Severity.ACTIVITY, "wheel {wheel}: tach valid again")
CMD_CLAMPED = EventDef(3, "CMD_CLAMPED", Severity.WARNING_LO, "wheel {wheel}: command clamped to {limit} N-m")
MODE_CHANGE = EventDef(4, "MODE_CHANGE", Severity.ACTIVITY, "mode {old} -> {new} ({why})")
WINDOW_ENTER = EventDef(5, "WINDOW_ENTER", Severity.DIAGNOSTIC, "wheel {wheel}: entered the zero-rate window, sign {sign}", throttle=200)
WINDOW_EXIT = EventDef(6, "WINDOW_EXIT", Severity.DIAGNOSTIC, "wheel {wheel}: left the zero-rate window", throttle=200)
ATT_REJECTED = EventDef(7, "ATT_REJECTED", Severity.WARNING_HI, "attitude sample rejected ({reason}); holding torque zero")
DRIVE_FAULT = EventDef(8, "DRIVE_FAULT", Severity.WARNING_HI, "wheel {wheel}: drive fault {fault}; SAFE")
INPUT_REJECTED = EventDef(9, "INPUT_REJECTED", Severity.WARNING_HI, "{what} rejected ({reason}); {action}")
# the in-flight friction estimator (fsw.control.adaptive)
ADAPT_START = EventDef(10, "ADAPT_START", Severity.ACTIVITY,
                       "wheel {wheel}: friction estimator {how} learning (beta2 {b2:.6g} N-m, D {d:.6g} N-m-s/rad)",
                       throttle=50)
ADAPT_CONVERGED = EventDef(11, "ADAPT_CONVERGED", Severity.ACTIVITY,
                           "wheel {wheel}: friction estimator converged: beta2 {b2:.6g} +/- {sb2:.2g} N-m, "
                           "D {d:.6g} +/- {sd:.2g} N-m-s/rad")
ADAPT_FROZEN = EventDef(12, "ADAPT_FROZEN", Severity.DIAGNOSTIC,
                        "wheel {wheel}: friction estimator frozen ({why}): beta2 {b2:.6g} N-m, D {d:.6g} N-m-s/rad held",
                        throttle=50)
ADAPT_BOUND = EventDef(13, "ADAPT_BOUND", Severity.WARNING_LO,
                       "wheel {wheel}: friction estimate clipped at a bound: beta2 {b2:.6g} N-m, D {d:.6g} N-m-s/rad")
ADAPT_FAULT = EventDef(14, "ADAPT_FAULT", Severity.WARNING_LO,
                       "wheel {wheel}: friction estimator: {what}")

ALL = [TACH_REJECTED, TACH_RECOVERED, CMD_CLAMPED, MODE_CHANGE, WINDOW_ENTER, WINDOW_EXIT, ATT_REJECTED, DRIVE_FAULT,
       INPUT_REJECTED, ADAPT_START, ADAPT_CONVERGED, ADAPT_FROZEN, ADAPT_BOUND, ADAPT_FAULT]


@dataclass
class EventLog:
    records: list = field(default_factory=list)       # (t_s, id, name, severity, text)
    counts: dict = field(default_factory=dict)        # id -> total emitted (incl. throttled)
    total: int = 0                                    # sum of counts

    def emit(self, t_s: float, ev: EventDef, **kw) -> None:
        n = self.counts.get(ev.id, 0) + 1
        self.counts[ev.id] = n
        self.total += 1
        if n <= ev.throttle:
            self.records.append((t_s, ev.id, ev.name, int(ev.severity), ev.fmt.format(**kw)))

    def drain(self) -> list:
        out, self.records = self.records, []
        return out
