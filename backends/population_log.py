"""A compiled population's telemetry rows: the columns ``fsw.telemetry.recorder.record_row`` writes,
built from the flight cycle's plain input and output arrays (``fsw.cycle`` layout) of many ticks."""
from __future__ import annotations

import numpy as np
from rwdither.fsw import cycle as cy
from rwdither.fsw.telemetry.channels import ABSENT_TORQUE, is_integer_column, record_columns


def columns(rin: np.ndarray, rout: np.ndarray, rtot: np.ndarray, rlag: np.ndarray) -> list[np.ndarray]:
    """The ``record_columns(3)`` of ``len(rin)`` ticks of one simulated vehicle (its attitude and
    tach samples always present, no torque sensor, no drive fault), each an array over the ticks."""
    k = len(rin)
    zero = np.zeros(k)
    cols = [rout[:, cy.O_CYCLE], rin[:, cy.I_T], rout[:, cy.O_MODE], zero, rlag,
            rin[:, cy.I_ATT_T], rin[:, cy.I_ATT_SEQ], zero]
    cols += [rin[:, cy.I_Q + j] for j in range(4)] + [rin[:, cy.I_W + j] for j in range(3)]
    cols += [rout[:, cy.O_ERR + j] for j in range(3)]
    cols += [np.full(k, float(v)) for v in ABSENT_TORQUE]
    cols += [rout[:, cy.O_TACH_REJECTS], rout[:, cy.O_CLAMPS], rtot.astype(float)]
    for i in range(3):
        b = cy.I_WHEELS + i * cy.IW_LEN
        st = cy.O_WHEELS + i * cy.OW_LEN + cy.OW_STATUS
        cols += [rin[:, b + cy.IW_T], rin[:, b + cy.IW_COUNTS], rin[:, b + cy.IW_SIGN], rin[:, b + cy.IW_SEQ], zero,
                 zero]
        cols += [rout[:, st + j] for j in range(cy.N_STATUS)]
    return cols


_INTEGER = [is_integer_column(c) for c in record_columns(3)]


def write_rows(sink, rin: np.ndarray, rout: np.ndarray, rtot: np.ndarray, rlag: np.ndarray) -> None:
    """Append the ticks' rows to ``sink`` (a ``LogSink``): its telemetry writer gets them as one
    block, byte for byte the rows ``LogSink.on_cycle`` writes."""
    from rwdither.ground.encode import encode_rows
    cols = columns(rin, rout, rtot, rlag)
    sink.writer.write_encoded(encode_rows(cols, _INTEGER), len(rin))
