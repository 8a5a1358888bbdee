"""Test harness for calling the flight step directly (F Prime style: components called by tests, no loop)."""
from __future__ import annotations

from rwdither.fsw.interfaces import CycleInputs
from rwdither.fsw.telemetry.recorder import record_dict


def fsw_step(fs, t_s, tachs, att=None, torque=None, request_nm=None, drive_faults=None, slips=0, lag_s=0.0):
    """One ``FlightSoftware.step`` from loose arguments -> (commands, record dict)."""
    inp = CycleInputs(t_s, tachs, att, torque, request_nm, drive_faults)
    out = fs.step(inp)
    return list(out.commands), record_dict(inp, out, fs.n, slips=slips, lag=lag_s)
