"""In-flight friction estimation: the coulomb level beta2 and the viscous coefficient D of each wheel,
learned from the commanded torque and the tach while the wheel slides (REQ ADP-001..008).

While a wheel slides one way, ``J dw/dt = T_motor - beta2 sign(w) - D w`` holds; the flight code
knows ``J`` (config), ``T_motor`` (its own command, held over the period) and reads ``w`` from the
tach. A 12-bit tach at 5 Hz gives one count per ~5 s on the paper's 0.028 rad/s^2 ramp, so one
cycle's difference says nothing; the estimator uses the integrated form over a block of cycles
spanning at least ``block_s``::

    z   = sum(T_k dt_k) - J (w_end - w_start)                [N-m-s]
    phi = (s sum(dt_k), sum(w_mid,k dt_k))                   (s = sign(w), constant in a block)
    z   = phi . (beta2, D) + J (e_end - e_start)             (e: the tach's quantization error)

and a Kalman update per block, each parameter a random walk (``drift_sd_rel_per_hour``: the
estimator's forgetting, docs/adaptive.md). Consecutive blocks share their end samples, so the quantization errors of the
blocks telescope: over a memory of M seconds the estimate's error is ~J LSB / M, not J LSB /
sqrt(M / block_s) / block_s.

Learning is gated (REQ ADP-002): a cycle enters a block only when its tach sample and the previous
one are valid, both read at least ``min_rate_rad_s`` with the same sign (sliding, away from the
zero-rate window, the sign known), the command held over the interval was enabled, not clamped,
and without electronics dither, and the interval is 0 < dt <= 4 control periods. Anything else
ends the block unused (frozen: the estimates are held). A tach rejection or a disabled drive
(SAFE) is a fault: ``on_fault: hold`` keeps the estimates, ``reset`` returns them to the
configured values (REQ ADP-004). Estimates are clipped into the configured bounds and a
covariance that is not positive definite or not finite rejects the update (REQ ADP-003): the
estimates are always finite and within bounds, whatever the inputs.

Pure step functions on ``AdaptState`` (a NamedTuple of plain numbers: snapshot/restore and replay
carry it bit for bit); no clock, no randomness (REQ ADP-005).
"""
from __future__ import annotations

import math
from typing import Any, NamedTuple

_tn: Any = tuple.__new__

# status codes (telemetry channel adapt_status)
IDLE, LEARNING, FROZEN, FAULT = 0, 1, 2, 3
STATUS_NAMES = ("idle", "learning", "frozen", "fault")
#: most control periods an interval may span and still be learned (slips included)
MAX_INTERVAL_PERIODS = 4.0


class AdaptState(NamedTuple):
    coulomb_nm: float             # beta2 estimate
    viscous_nm_s_rad: float       # D estimate
    p11: float                    # covariance of (beta2, D) [N-m^2, N-m^2 s/rad, (N-m s/rad)^2]
    p12: float
    p22: float
    status: int = IDLE
    converged: int = 0            # 1 once both 1-sigma are below converged_sd_rel (until a reset)
    updates: int = 0              # blocks learned
    bound_hits: int = 0           # updates clipped at a bound
    chain: int = 0                # 1: the last sample was learnable (an interval may end at the next)
    last_t_s: float = 0.0         # time of the last learnable sample
    last_rate_rad_s: float = 0.0  # its reading
    block: int = 0                # 1: a block has started (at a count edge)
    start_t_s: float = 0.0        # the block's first edge: time and rate
    start_rate_rad_s: float = 0.0
    edge_t_s: float = 0.0         # the block's last edge
    model_rate_rad_s: float = 0.0  # the model's rate at the last sample (anchored at the last edge)
    model_int_rad: float = 0.0    # integral of the model's rate from the last edge to the last sample
    acc_w_rad: float = 0.0        # integral of w dt from the first edge to the last
    acc_tq_nm_s: float = 0.0      # integral of T dt from the first edge to the last sample
    cmd_nm: float = 0.0           # the command of the last cycle (held until this one)
    cmd_ok: int = 0               # 1: that command was enabled, unclamped, without electronics dither
    cmd2_nm: float = 0.0          # the command before it (for controller.command_delay one_cycle)
    cmd2_ok: int = 0


class Prior(NamedTuple):
    """What the estimator starts from and is reset to, and the constants of its update."""

    coulomb_nm: float
    viscous_nm_s_rad: float
    p11: float
    p22: float
    q11: float                    # random-walk rates of the two parameters' variances [per s]
    q22: float
    inertia_kg_m2: float
    lsb_rad_s: float
    bias_rad_s: float             # half an LSB for a truncating tach (an edge lies half an LSB above the
    max_dt_s: float               # mean of the two readings around it), else 0


def make_prior(p, comp, inertia_kg_m2: float, lsb_rad_s: float, truncating: bool, period_s: float) -> Prior:
    """``p``: the ``AdaptiveParams`` table; ``comp``: the compensation table (its coulomb and viscous
    values are the starting estimates)."""
    b2, d = comp.coulomb_nm, comp.viscous_nm_s_rad
    s = p.prior_sd_rel
    q = p.drift_sd_rel_per_hour ** 2 / 3600.0
    return Prior(b2, d, max((s * b2) ** 2, 1e-30), max((s * d) ** 2, 1e-30), q * b2 * b2, q * d * d,
                 inertia_kg_m2, lsb_rad_s,
                 0.5 * lsb_rad_s if truncating else 0.0, MAX_INTERVAL_PERIODS * period_s)


def initial_state(pr: Prior) -> AdaptState:
    return AdaptState(pr.coulomb_nm, pr.viscous_nm_s_rad, pr.p11, 0.0, pr.p22)


def _reset(st: AdaptState, pr: Prior, status: int) -> AdaptState:
    return st._replace(coulomb_nm=pr.coulomb_nm, viscous_nm_s_rad=pr.viscous_nm_s_rad, p11=pr.p11, p12=0.0,
                       p22=pr.p22, status=status, converged=0, updates=0, chain=0, block=0, acc_tq_nm_s=0.0)


def sd(st: AdaptState) -> tuple[float, float]:
    """1-sigma of the two estimates (the covariance's diagonal)."""
    return math.sqrt(st.p11) if st.p11 > 0.0 else 0.0, math.sqrt(st.p22) if st.p22 > 0.0 else 0.0


def noise_var(pr: Prior, d_est: float, accel_rad_s2: float, dt_s: float) -> float:
    """Variance of one block's ``z`` [(N-m-s)^2]: each end's edge time is known to a sample interval
    (uniform, +-dt/2), which moves ``J w`` by ``J a dt``; the integral of ``w`` between edges is a
    straight line through them, within ``LSB dt`` of the path: ``((J a dt)^2 + (D LSB dt)^2) / 6``."""
    return ((pr.inertia_kg_m2 * accel_rad_s2 * dt_s) ** 2 + (d_est * pr.lsb_rad_s * dt_s) ** 2) / 6.0 + 1e-30


def _rls(st: AdaptState, p, pr: Prior, s: int, t_s: float, w_s: float, tq_s: float, dw: float, dt_s: float
         ) -> tuple[AdaptState, str]:
    """One block's update -> (state, what happened: "" | "bound" | "rejected")."""
    # drift: each parameter a random walk (sd drift_sd_rel_per_hour of its configured value per sqrt(hour))
    a11, a12, a22 = st.p11 + pr.q11 * t_s, st.p12, st.p22 + pr.q22 * t_s
    # the covariance never grows past the prior's (a direction the data do not excite keeps the
    # prior's uncertainty instead of winding up)
    over = max(a11 / pr.p11, a22 / pr.p22)
    if over > 1.0:
        a11, a12, a22 = a11 / over, a12 / over, a22 / over
    f1, f2 = s * t_s, w_s
    z = tq_s - pr.inertia_kg_m2 * dw
    pf1 = a11 * f1 + a12 * f2
    pf2 = a12 * f1 + a22 * f2
    den = noise_var(pr, st.viscous_nm_s_rad, dw / t_s, dt_s) + f1 * pf1 + f2 * pf2
    e = z - (f1 * st.coulomb_nm + f2 * st.viscous_nm_s_rad)
    k1, k2 = pf1 / den, pf2 / den
    b2 = st.coulomb_nm + k1 * e
    d = st.viscous_nm_s_rad + k2 * e
    n11 = a11 - k1 * pf1
    n12 = a12 - k1 * pf2
    n22 = a22 - k2 * pf2
    if not (n11 > 0.0 and n22 > 0.0 and n11 * n22 - n12 * n12 > 0.0 and b2 - b2 == 0.0 and d - d == 0.0
            and n11 - n11 == 0.0 and n22 - n22 == 0.0 and n12 - n12 == 0.0):
        return st, "rejected"
    what = ""
    if b2 < p.coulomb_min_nm or b2 > p.coulomb_max_nm or d < p.viscous_min_nm_s_rad or d > p.viscous_max_nm_s_rad:
        b2 = min(max(b2, p.coulomb_min_nm), p.coulomb_max_nm)
        d = min(max(d, p.viscous_min_nm_s_rad), p.viscous_max_nm_s_rad)
        what = "bound"
    return st._replace(coulomb_nm=b2, viscous_nm_s_rad=d, p11=n11, p12=n12, p22=n22, updates=st.updates + 1,
                       bound_hits=st.bound_hits + (1 if what else 0)), what


def adapt_step(st: AdaptState, p, pr: Prior, rate_meas_rad_s: float, valid: bool, enabled: bool, t_s: float,
               delay: bool) -> tuple[AdaptState, str]:
    """Learn from the interval that ends at this cycle's tach sample, before this cycle's command is
    computed. ``valid``: the tach sample passed the validator; ``enabled``: the flight code may drive
    the wheel (CONTROL); ``delay``: the command computed at a cycle acts one cycle later.

    -> (state, event): "" or one of "start", "resume", "converged", "frozen:rate" (|tach| below
    min_rate_rad_s), "frozen:interval" (an interval not learnable), "bound", "fault", "reset",
    "rejected" (what the caller reports as an event)."""
    if not (valid and enabled):
        if st.status == FAULT:
            return st, ""
        if p.on_fault == "reset":
            return _reset(st, pr, FAULT), "reset"
        return st._replace(status=FAULT, chain=0, block=0, acc_tq_nm_s=0.0), "fault"
    w = rate_meas_rad_s
    s = 1 if w > 0.0 else -1
    held = st.status if st.status != FAULT else (FROZEN if st.updates else IDLE)   # a fault cleared
    if not ((w >= p.min_rate_rad_s or w <= -p.min_rate_rad_s) and w - w == 0.0):
        # not learnable (near zero rate, or not a number): the estimates are held
        if st.status == LEARNING:
            return st._replace(status=FROZEN, chain=0, block=0, acc_tq_nm_s=0.0), "frozen:rate"
        if st.chain or held != st.status:
            return st._replace(status=held, chain=0, block=0, acc_tq_nm_s=0.0), ""
        return st, ""
    dt = t_s - st.last_t_s
    tq, ok = (st.cmd2_nm, st.cmd2_ok) if delay else (st.cmd_nm, st.cmd_ok)
    lw = st.last_rate_rad_s
    if not (st.chain and ok and (lw > 0.0) == (w > 0.0) and 0.0 < dt <= pr.max_dt_s and tq - tq == 0.0):
        # the interval before this sample is not learned: a block may start at the next edge
        ev = ""
        if held == LEARNING and st.chain:
            held, ev = FROZEN, "frozen:interval"
        return st._replace(status=held, chain=1, last_t_s=t_s, last_rate_rad_s=w, block=0, acc_tq_nm_s=0.0), ev
    acc_tq = st.acc_tq_nm_s + tq * dt
    j = pr.inertia_kg_m2
    if st.block:
        # the model's rate over the interval: J dw/dt = T - beta2 s - D w with the current estimates
        wm0 = st.model_rate_rad_s
        wm1 = wm0 + (tq - s * st.coulomb_nm - st.viscous_nm_s_rad * wm0) * dt / j
        model_int = st.model_int_rad + 0.5 * (wm0 + wm1) * dt
        x = acc_tq + wm1 + model_int
        if not x - x == 0.0:    # sums beyond float range (absurd torques or times): the block is dropped
            return st._replace(chain=1, last_t_s=t_s, last_rate_rad_s=w, block=0, acc_tq_nm_s=0.0), ""
    if w == lw:                 # no count edge in this interval
        if not st.block:
            return _tn(AdaptState, st[:10] + (t_s, w) + st[12:]), ""
        return _tn(AdaptState, st[:10] + (t_s, w) + st[12:16] + (wm1, model_int, st.acc_w_rad, acc_tq) + st[20:]), ""
    # a count edge: the rate crossed (mean of the readings + the bias) at the interval's midpoint
    xt = t_s - 0.5 * dt
    xw = 0.5 * (lw + w) + pr.bias_rad_s * s
    half = 0.5 * tq * dt        # the torque after the edge, within this interval
    b2, d = st.coulomb_nm, st.viscous_nm_s_rad
    was, what, st2 = held, "", st
    if st.block:
        wmx = 0.5 * (wm0 + wm1)     # the model at the edge
        acc_w = st.acc_w_rad + model_int - 0.5 * (wmx + wm1) * 0.5 * dt + (xw - wmx) * _shape(d / j, xt - st.edge_t_s)
        span = xt - st.start_t_s
        wm = xw + (tq - s * b2 - d * xw) * 0.5 * dt / j     # the model anchored at this edge
        if span < p.block_s:
            return st._replace(chain=1, last_t_s=t_s, last_rate_rad_s=w, edge_t_s=xt, model_rate_rad_s=wm,
                               model_int_rad=0.5 * (xw + wm) * 0.5 * dt, acc_w_rad=acc_w, acc_tq_nm_s=acc_tq), ""
        st2, what = _rls(st, p, pr, s, span, acc_w, acc_tq - half, xw - st.start_rate_rad_s, dt)
        b2, d = st2.coulomb_nm, st2.viscous_nm_s_rad
    # a block starts at this edge (the model anchored to it)
    wm = xw + (tq - s * b2 - d * xw) * 0.5 * dt / j
    st3 = st2._replace(chain=1, last_t_s=t_s, last_rate_rad_s=w, block=1, start_t_s=xt, start_rate_rad_s=xw,
                       edge_t_s=xt, model_rate_rad_s=wm, model_int_rad=0.5 * (xw + wm) * 0.5 * dt, acc_w_rad=0.0,
                       acc_tq_nm_s=half)
    if not st.block or what == "rejected":
        return st3, what
    st3 = st3._replace(status=LEARNING)
    ev = what
    if not st3.converged:
        s1, s2 = sd(st3)
        if s1 <= p.converged_sd_rel * st3.coulomb_nm and s2 <= p.converged_sd_rel * st3.viscous_nm_s_rad:
            st3 = st3._replace(converged=1)
            ev = ev or "converged"
    if was != LEARNING:
        ev = "start" if was == IDLE else "resume"
    return st3, ev


def _shape(a: float, span_s: float) -> float:
    """Integral over an edge interval of the model's error, per unit of its value at the end: the
    error obeys d(delta)/dt = -a delta + c (a = D/J; c from the estimates' error, constant over the
    interval) from 0 at the first edge, so delta(t) is delta_end (1 - e^(-a t)) / (1 - e^(-a T))."""
    x = a * span_s
    if not x > 1e-6:
        return 0.5 * span_s
    e = math.exp(-x) if x < 700.0 else 0.0
    return (span_s - (1.0 - e) / a) / (1.0 - e)


def record_command(st: AdaptState, torque_nm: float, usable: bool) -> AdaptState:
    """The command this cycle sent (held until the next cycle): what the next ``adapt_step`` learns
    from. ``usable``: enabled, not clamped, no electronics dither."""
    return _tn(AdaptState, st[:20] + (torque_nm, 1 if usable else 0, st.cmd_nm, st.cmd_ok))
