"""``rwdither identify --plot``: the measured rate and reaction torque against the identified model,
and the residuals (``analysis.identification.IdentResult``)."""
from __future__ import annotations

import numpy as np
from rwdither.analysis.identification import IdentResult


def plot(res: IdentResult, path: str, title: str) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    m = res.model
    t = m["t_s"]
    has_t = "torque_nm" in res.residuals
    fig, ax = plt.subplots(4 if has_t else 2, 1, figsize=(9, 10 if has_t else 5.5), sharex=True)
    ax = np.atleast_1d(ax)
    ax[0].plot(t, m["rate_meas_rad_s"], ".", ms=2, label="measured")
    ax[0].plot(t, m["rate_rad_s"], "-", lw=1, label="model")
    ax[0].set_ylabel("rate [rad/s]")
    ax[0].legend(loc="upper right")
    i = 1
    if has_t:
        meas = m["reaction_torque_nm"] + res.residuals["torque_nm"]
        ax[1].plot(t, meas, ".", ms=2, label="measured")
        ax[1].plot(t, m["reaction_torque_nm"], "-", lw=1, label="model")
        ax[1].set_ylabel("reaction torque [N-m]")
        ax[1].legend(loc="upper right")
        ax[2].plot(t, res.residuals["torque_nm"], ".", ms=2)
        ax[2].set_ylabel("torque residual [N-m]")
        i = 3
    ax[i].plot(t, res.residuals["rate_rad_s"], ".", ms=2)
    ax[i].set_ylabel("rate residual [rad/s]")
    ax[-1].set_xlabel("t [s] from the first sample")
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
