"""The replay's diff (ground side): recomputed outputs against the logged ones, bit for bit, over
columns or records, the event logs' comparison and the what-if table (REQ RPL-004)."""
from __future__ import annotations

import re
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from rwdither.fsw.telemetry.channels import wheel_column as W

MAX_PRINTED = 20


@dataclass
class Diff:
    cycles: int
    fields: list
    differences: int
    per_field: dict
    first: list
    cycles_with_differences: int
    diff_cycles: np.ndarray          # sorted cycle indices with at least one difference


def _as_bits(a: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=np.float64).view(np.uint64)


def _diff(log_data, replayed: Mapping, fields: list[str], max_first: int, value) -> Diff:
    """The comparison behind ``diff_columns`` and ``diff_records``; ``value(field, k)`` is the
    replayed value shown in ``first``."""
    fields = list(fields)
    data = log_data.data
    lens = {f: len(replayed[f]) for f in fields}
    n = next(iter(lens.values()), 0)
    for f in fields:
        if lens[f] != n or len(data[f]) != n:
            raise ValueError(f"diff: field {f!r}: {len(data[f])} logged and {lens[f]} replayed values "
                             f"(expected {n})")
    if not fields:
        return Diff(0, [], 0, {}, [], 0, np.zeros(0, dtype=np.intp))
    mask = np.empty((len(fields), n), dtype=bool)        # mask[j, k]: field j differs in cycle k
    for j, f in enumerate(fields):
        np.not_equal(_as_bits(data[f]), _as_bits(replayed[f]), out=mask[j])
    counts = np.count_nonzero(mask, axis=1)
    per_field = {f: int(c) for f, c in zip(fields, counts, strict=False) if c}
    cyc = np.flatnonzero(mask.any(axis=0))
    first: list[dict] = []
    if max_first > 0 and cyc.size:
        head = cyc[:max_first]                  # each holds at least one difference
        kk, jj = np.nonzero(mask[:, head].T)    # (cycle, field) order
        cycle_col = data["cycle"] if "cycle" in data else None
        for a, j in zip(kk[:max_first].tolist(), jj[:max_first].tolist(), strict=False):
            k, f = int(head[a]), fields[j]
            first.append({"cycle": int(cycle_col[k]) if cycle_col is not None else k, "record": k,
                          "field": f, "logged": data[f][k].item(), "replayed": value(f, k)})
    return Diff(n, fields, int(counts.sum()), per_field, first, int(cyc.size), cyc)


_FAULT_NAME = (re.compile(r"drive fault .*; SAFE$"), re.compile(r"\(wheel (\d+): .*\)$"))


def _event_key(e: tuple) -> tuple:
    """An event row as compared. The record keeps whether a drive fault was reported, not the
    backend's name for it (a replay serves it as ``1``), so the fault's name is left out of the text
    of DRIVE_FAULT and of the MODE_CHANGE it causes; everything else is compared as logged."""
    cycle, t_s, eid, name, sev, text = e
    if name == "DRIVE_FAULT":
        text = _FAULT_NAME[0].sub("drive fault *; SAFE", text)
    elif name == "MODE_CHANGE":
        text = _FAULT_NAME[1].sub(r"(wheel \1: *)", text)
    return (cycle, _as_bits(np.array([t_s]))[0], eid, name, sev, text)


def diff_events(logged: list[tuple], replayed: list[tuple]) -> dict:
    """Compare an event log with the recomputed events, row by row (cycle, time bit for bit, id,
    name, severity, text: ``_event_key``). -> counts and the first difference."""
    first = None
    diffs = 0
    for k in range(max(len(logged), len(replayed))):
        a = logged[k] if k < len(logged) else None
        b = replayed[k] if k < len(replayed) else None
        same = a is not None and b is not None and _event_key(a) == _event_key(b)
        if not same:
            diffs += 1
            if first is None:
                first = {"index": k, "logged": list(a) if a else None, "replayed": list(b) if b else None}
    return {"differences": diffs, "logged": len(logged), "replayed": len(replayed), "first": first}


def diff_columns(log_data, replayed: Mapping[str, np.ndarray], fields, max_first: int = MAX_PRINTED) -> Diff:
    """Field-by-field, bit-for-bit comparison of logged and recomputed columns (REQ RPL-004).

    ``replayed[field]`` is an array (or sequence) of one value per cycle, as long as the log.
    Values are compared as IEEE-754 float64 bit patterns (integers are exact in float64), so
    ``0.0`` and ``-0.0`` differ, NaNs compare by their bit patterns, and nothing is compared with
    a tolerance. ``first`` lists the first ``max_first`` differences in (cycle, field) order as
    ``{cycle, record, field, logged, replayed}``. Columns of unequal length raise ``ValueError``.
    """
    def value(f: str, k: int):
        v = replayed[f][k]
        return v.item() if isinstance(v, np.generic) else v
    return _diff(log_data, replayed, list(fields), max_first, value)


def diff_records(log_data, records: list, fields: list[str], max_first: int = MAX_PRINTED) -> Diff:
    """``diff_columns`` over recomputed records (one dict per cycle); ``first`` shows each
    replayed value as the record holds it."""
    fields = list(fields)
    cols = {f: np.array([r[f] for r in records], dtype=np.float64) for f in fields}
    d = _diff(log_data, cols, fields, max_first, lambda f, k: records[k][f])
    d.cycles = len(records)
    return d


def _replayed_column(replayed, name: str) -> np.ndarray:
    """One field of the replayed outputs as float64: from a mapping of columns or a list of records."""
    if isinstance(replayed, Mapping):
        return np.asarray(replayed[name], dtype=np.float64)
    return np.array([r[name] for r in replayed], dtype=np.float64)


def whatif_table(log_data, replayed, n_wheels: int) -> list[dict]:
    """Per wheel: rms / max of the cmd_torque difference (replayed - logged) and on-times (s).

    ``replayed``: the recomputed outputs, as a mapping of columns or a list of records (one dict
    per cycle). Offset on-time: cycles with a nonzero ``offset_nm_i``; dither on-time: cycles with
    the electronics dither enabled or a nonzero flight-software dither term; each times the median
    logged cycle period.
    """
    t = log_data.data["t_s"].astype(np.float64)
    period = float(np.median(np.diff(t))) if len(t) > 1 else 0.0
    rows = []
    for i in range(n_wheels):
        col = lambda name, i=i: _replayed_column(replayed, W(name, i))  # noqa: E731
        lg = lambda name, i=i: log_data.data[W(name, i)].astype(np.float64)  # noqa: E731
        cmd_r, cmd_l = col("cmd_torque_nm"), lg("cmd_torque_nm")
        d = cmd_r - cmd_l
        dith_l = (lg("dither_enabled") != 0) | (lg("dither_fsw_nm") != 0)
        dith_r = (col("dither_enabled") != 0) | (col("dither_fsw_nm") != 0)
        rows.append({"wheel": i, "rms_diff_nm": float(np.sqrt(np.mean(d * d))),
                     "max_abs_diff_nm": float(np.max(np.abs(d))),
                     "cycles_differing": int(np.count_nonzero(_as_bits(cmd_r) != _as_bits(cmd_l))),
                     "offset_on_s_logged": float(np.count_nonzero(lg("offset_nm")) * period),
                     "offset_on_s_replayed": float(np.count_nonzero(col("offset_nm")) * period),
                     "dither_on_s_logged": float(np.count_nonzero(dith_l) * period),
                     "dither_on_s_replayed": float(np.count_nonzero(dith_r) * period)})
    return rows
