"""The simulated truth of a run, per control period (for metrics and figures; never seen by the flight code)."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np


@dataclass
class RunResult:
    config: Any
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
    """Per-cycle truth of N vehicles, appended each control period (for metrics and figures; the
    composition fills ``RunResult.metrics`` with ``analysis.metrics.crossing_metrics``)."""

    FIELDS = ("att", "attmax", "brate", "wrate", "wmean", "trm", "modal", "cmd")

    def __init__(self) -> None:
        self.t: list[float] = []
        self.data: dict[str, Any] = {f: [] for f in self.FIELDS}

    def add(self, t_s: float, **rows) -> None:
        self.t.append(t_s)
        for f in self.FIELDS:
            self.data[f].append(rows[f])

    def result(self, i: int, config: Any, records=None, events=None) -> RunResult:
        a = {f: np.asarray(v)[:, i] for f, v in self.data.items()}
        r = RunResult(config, np.asarray(self.t), a["att"], a["attmax"], a["brate"], a["wrate"], a["wmean"],
                      a["trm"], a["modal"], a["cmd"], records or [], events or [])
        return r
