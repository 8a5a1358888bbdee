"""Lockstep simulation runner: flight code + simulated spacecraft, and the paper's metrics.

The composition root for simulation (fsw may not import sim, so they meet here): for each of N
vehicles a ``FlightSoftware`` instance talks to its devices in ``SimSpacecraft`` through the HAL
adapters; one rate group on a ``SimClock`` drives all of them; the plant is advanced as one batch.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from rwdither.fsw.app import FlightSoftware, FlightTables
from rwdither.fsw.clock import SimClock
from rwdither.fsw.config import Config
from rwdither.fsw.scheduler import RateGroup
from rwdither.sim import kernels as K
from rwdither.sim.backend import SimAttitudeSensor, SimSpacecraft, SimTach, SimWheelDrive

ARCSEC = 180.0 / math.pi * 3600.0
ROLL = 1   # body y axis / wheel index of the roll wheel


@dataclass
class RunResult:
    config: Config
    t_s: np.ndarray                 # (K,) start time of each control period
    att_err_rad: np.ndarray         # (K, 3) truth at the tick
    att_err_max_rad: np.ndarray     # (K, 3) max |err| over the period that starts at the tick
    body_rate_rad_s: np.ndarray     # (K, 3)
    wheel_rate_rad_s: np.ndarray    # (K, 3) truth at the tick
    wheel_rate_mean_rad_s: np.ndarray  # (K, 3) mean over the period
    reaction_torque_mean_nm: np.ndarray  # (K, 3)
    modal: np.ndarray               # (K,)
    cmd_torque_nm: np.ndarray       # (K, 3)
    records: list = field(default_factory=list)   # telemetry records (if kept)
    events: list = field(default_factory=list)
    metrics: dict = field(default_factory=dict)


class Recorder:
    """Per-cycle truth of N vehicles, appended each control period (for metrics and figures)."""

    FIELDS = ("att", "attmax", "brate", "wrate", "wmean", "trm", "modal", "cmd")

    def __init__(self) -> None:
        self.t: list[float] = []
        self.data: dict[str, list] = {f: [] for f in self.FIELDS}

    def add(self, t_s: float, **rows) -> None:
        self.t.append(t_s)
        for f in self.FIELDS:
            self.data[f].append(rows[f])

    def result(self, i: int, config: Config, records=None, events=None) -> RunResult:
        a = {f: np.asarray(v)[:, i] for f, v in self.data.items()}
        r = RunResult(config, np.asarray(self.t), a["att"], a["attmax"], a["brate"], a["wrate"], a["wmean"],
                      a["trm"], a["modal"], a["cmd"], records or [], events or [])
        r.metrics = crossing_metrics(r)
        return r


class SimLoop:
    """N vehicles, each flown by its own FlightSoftware through the HAL, on one SimClock rate group."""

    def __init__(self, configs: Config | list[Config]) -> None:
        cl = configs if isinstance(configs, list) else [configs]
        c0 = cl[0]
        for c in cl:
            if (c.controller.rate_hz, c.scenario.duration_s, c.scenario.t0_s) != \
                    (c0.controller.rate_hz, c0.scenario.duration_s, c0.scenario.t0_s):
                raise ValueError("a batch must share controller.rate_hz and scenario duration/t0")
        self.configs = cl
        self.n = n = len(cl)
        self.sc = SimSpacecraft(cl)
        self.fsws = [FlightSoftware(FlightTables.from_config(c), 3) for c in cl]
        self.tachs = [[SimTach(self.sc, i, j) for j in range(3)] for i in range(n)]
        self.atts = [SimAttitudeSensor(self.sc, i) for i in range(n)]
        self.drives = [[SimWheelDrive(self.sc, i, j) for j in range(3)] for i in range(n)]
        self.clock = SimClock(c0.scenario.t0_s)
        self.rg = RateGroup(self.clock, c0.controller.rate_hz, t0_s=c0.scenario.t0_s)
        self.period_s = self.rg.period_s
        self.ncyc = int(round(c0.scenario.duration_s / self.period_s))
        self.records: list[list] = [[] for _ in range(n)]
        # truth, appended per cycle and turned into arrays once in recorder()
        self._t: list[float] = []
        self._x: list[np.ndarray] = []       # (n, 15) plant state at each tick
        self._st: list[np.ndarray] = []      # (n, 12) interval statistics of each period
        self._cmd: list[list[float]] = []    # (n * 3) flight-code torque commands

    def step(self, keep_records: bool = False, record_sink=None) -> float:
        """One control cycle for every vehicle, then the plant over one period; -> t_k."""
        sc = self.sc
        _, t_k = self.rg.wait_next()
        self._t.append(t_k)
        self._x.append(sc.plant.x.copy())
        cmdt: list[float] = []
        slips, lag_s = self.rg.slips, self.rg.lag_s
        for i in range(self.n):
            # the bulk forms of the HAL adapters self.tachs[i][j].read_tach() / self.drives[i][j].write_command()
            cmds, rec = self.fsws[i].step(t_k, sc.read_tachs(i), sc.read_attitude(i), None, slips=slips,
                                          lag_s=lag_s)
            sc.write_commands(i, cmds)
            cmdt += (cmds[0].torque_nm, cmds[1].torque_nm, cmds[2].torque_nm)
            if keep_records:
                self.records[i].append(rec)
            if record_sink:
                record_sink[i](rec)
        self._st.append(sc.advance(self.period_s).copy())
        self._cmd.append(cmdt)
        self.clock.advance(self.period_s)
        return t_k

    def recorder(self) -> Recorder:
        """The truth so far as a ``Recorder`` (for metrics and figures; its data are arrays)."""
        rec = Recorder()
        if not self._t:
            return rec
        x = np.stack(self._x)                        # (K, n, 15)
        st = np.stack(self._st)                      # (K, n, 12)
        sgn = np.where(x[:, :, K.QW] >= 0.0, 1.0, -1.0)
        rec.t = list(self._t)
        rec.data = {"att": 2.0 * sgn[:, :, None] * x[:, :, K.QX:K.QZ + 1], "attmax": st[:, :, 3:6],
                    "brate": x[:, :, K.WX:K.WZ + 1], "wrate": x[:, :, K.RW0:K.RW2 + 1], "wmean": st[:, :, 0:3],
                    "trm": st[:, :, 6:9], "modal": x[:, :, K.ETA],
                    "cmd": np.asarray(self._cmd).reshape(len(self._t), self.n, 3)}
        return rec

    def results(self) -> list[RunResult]:
        rec = self.recorder()
        return [rec.result(i, self.configs[i], self.records[i], self.fsws[i].events.drain())
                for i in range(self.n)]


def run(configs: Config | list[Config], *, keep_records: bool = False,
        progress: Callable[[float, float], None] | None = None,
        record_sink: list[Callable[[dict], None]] | None = None) -> list[RunResult]:
    """Run N scenarios in lockstep (all must share rate, duration and plant step)."""
    loop = SimLoop(configs)
    c0 = loop.configs[0]
    every = max(1, loop.ncyc // 50)
    for k in range(loop.ncyc):
        t_k = loop.step(keep_records, record_sink)
        if progress and (k % every == 0 or k == loop.ncyc - 1):
            progress(t_k + loop.period_s - c0.scenario.t0_s, c0.scenario.duration_s)
    return loop.results()


def moving_average(x: np.ndarray, n: int) -> np.ndarray:
    """Centered moving average over n samples (edges use the available samples)."""
    if n <= 1:
        return x.copy()
    c = np.cumsum(np.concatenate([[0.0], x]))
    lo = np.clip(np.arange(len(x)) - n // 2, 0, len(x))
    hi = np.clip(lo + n, 0, len(x))
    return (c[hi] - c[lo]) / (hi - lo)


def crossing_metrics(r: RunResult, wheel: int = ROLL, stuck_band_rad_s: float = 0.01,
                     window_s: float = 2.0) -> dict:
    """The paper's zero-crossing metrics for one run (REQ MET-001..003).

    - ``crossing_t_s``: first time the 2 s moving average of the roll wheel's true rate changes sign
      (the middle of the stuck interval when it dwells at zero);
    - ``stuck_s``: length of the contiguous interval around the crossing where that moving average
      stays within 0.01 rad/s of zero;
    - ``peak_roll_error_arcsec``: largest |roll error| from 60 s before the crossing to the end.
    """
    period = r.t_s[1] - r.t_s[0] if len(r.t_s) > 1 else 1.0
    w = moving_average(r.wheel_rate_mean_rad_s[:, wheel], max(1, int(round(window_s / period))))
    inband = np.abs(w) < stuck_band_rad_s
    s = np.sign(w)
    idx = np.nonzero((s[:-1] * s[1:] < 0) | ((s[:-1] != 0) & (s[1:] == 0)))[0]
    if len(idx) == 0:
        k0 = int(np.argmin(np.abs(w)))
        crossed = False
    else:
        k0 = int(idx[0])
        crossed = True
    a = b = k0
    if inband[k0]:
        while a > 0 and inband[a - 1]:
            a -= 1
        while b < len(w) - 1 and inband[b + 1]:
            b += 1
        stuck = (b - a + 1) * period
        crossing_t = 0.5 * (r.t_s[a] + r.t_s[b] + period)
    else:
        stuck = 0.0
        # interpolate the sign change
        if crossed and k0 + 1 < len(w):
            f = w[k0] / (w[k0] - w[k0 + 1])
            crossing_t = r.t_s[k0] + (0.5 + f) * period
        else:
            crossing_t = r.t_s[k0] + 0.5 * period
    k_from = int(np.searchsorted(r.t_s, crossing_t - 60.0))
    peak = float(np.max(r.att_err_max_rad[k_from:, wheel])) if k_from < len(r.t_s) else 0.0
    return {"peak_roll_error_arcsec": peak * ARCSEC, "stuck_s": float(stuck), "crossing_t_s": float(crossing_t),
            "crossed": bool(crossed)}
