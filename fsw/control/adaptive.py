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


# the AdaptState fields of a wheel, at S[o + k]
(A_B2, A_D, A_P11, A_P12, A_P22, A_STATUS, A_CONVERGED, A_UPDATES, A_BOUND_HITS, A_CHAIN, A_LAST_T, A_LAST_RATE,
 A_BLOCK, A_START_T, A_START_RATE, A_EDGE_T, A_MODEL_RATE, A_MODEL_INT, A_ACC_W, A_ACC_TQ, A_CMD, A_CMD_OK, A_CMD2,
 A_CMD2_OK) = range(24)
N_AS = 24
# the estimator's block of a flight instance's parameter list (``adapt_params``), at P[r + k]
(AP_RESET, AP_MIN_RATE, AP_BLOCK, AP_CONV, AP_CMIN, AP_CMAX, AP_VMIN, AP_VMAX, PR_B2, PR_D, PR_P11, PR_P22, PR_Q11,
 PR_Q22, PR_J, PR_LSB, PR_BIAS, PR_MAX_DT) = range(18)
N_ADP = 18
#: what ``adapt_core`` returns (its index) as ``adapt_step`` names it
WHATS = ("", "start", "resume", "converged", "frozen:rate", "frozen:interval", "bound", "fault", "reset",
         "rejected")
(W_NONE, W_START, W_RESUME, W_CONVERGED, W_FROZEN_RATE, W_FROZEN_INTERVAL, W_BOUND, W_FAULT, W_RESET,
 W_REJECTED) = range(10)


def adapt_params(p, pr: Prior) -> list:
    """The ``AdaptiveParams`` table and the ``Prior`` as the numbers ``adapt_core`` reads."""
    return [p.on_fault == "reset", p.min_rate_rad_s, p.block_s, p.converged_sd_rel, p.coulomb_min_nm, p.coulomb_max_nm,
            p.viscous_min_nm_s_rad, p.viscous_max_nm_s_rad, *pr]


def sd(st: AdaptState) -> tuple[float, float]:
    """1-sigma of the two estimates (the covariance's diagonal)."""
    return math.sqrt(st.p11) if st.p11 > 0.0 else 0.0, math.sqrt(st.p22) if st.p22 > 0.0 else 0.0


def sd_core(S, o):
    """``sd`` of the wheel's estimator state at ``S[o:]``."""
    p11, p22 = S[o + A_P11], S[o + A_P22]
    return math.sqrt(p11) if p11 > 0.0 else 0.0, math.sqrt(p22) if p22 > 0.0 else 0.0


def noise_var(pr: Prior, d_est: float, accel_rad_s2: float, dt_s: float) -> float:
    """Variance of one block's ``z`` [(N-m-s)^2]: each end's edge time is known to a sample interval
    (uniform, +-dt/2), which moves ``J w`` by ``J a dt``; the integral of ``w`` between edges is a
    straight line through them, within ``LSB dt`` of the path: ``((J a dt)^2 + (D LSB dt)^2) / 6``."""
    return noise_var_core(pr.inertia_kg_m2, pr.lsb_rad_s, d_est, accel_rad_s2, dt_s)


def noise_var_core(inertia_kg_m2, lsb_rad_s, d_est, accel_rad_s2, dt_s):
    a = inertia_kg_m2 * accel_rad_s2 * dt_s
    b = d_est * lsb_rad_s * dt_s
    return (a * a + b * b) / 6.0 + 1e-30


def adapt_step(st: AdaptState, p, pr: Prior, rate_meas_rad_s: float, valid: bool, enabled: bool, t_s: float,
               delay: bool) -> tuple[AdaptState, str]:
    """Learn from the interval that ends at this cycle's tach sample, before this cycle's command is
    computed. ``valid``: the tach sample passed the validator; ``enabled``: the flight code may drive
    the wheel (CONTROL); ``delay``: the command computed at a cycle acts one cycle later.

    -> (state, event): "" or one of "start", "resume", "converged", "frozen:rate" (|tach| below
    min_rate_rad_s), "frozen:interval" (an interval not learnable), "bound", "fault", "reset",
    "rejected" (what the caller reports as an event). The arithmetic is ``adapt_core``'s."""
    s = list(st)
    what = adapt_core(s, 0, adapt_params(p, pr), 0, rate_meas_rad_s, valid, enabled, t_s, delay)
    return _tn(AdaptState, s), WHATS[what]


def record_command(st: AdaptState, torque_nm: float, usable: bool) -> AdaptState:
    """The command this cycle sent (held until the next cycle): what the next ``adapt_step`` learns
    from. ``usable``: enabled, not clamped, no electronics dither."""
    s = list(st)
    record_command_core(s, 0, torque_nm, usable)
    return _tn(AdaptState, s)


def record_command_core(S, o, torque_nm, usable):
    S[o + A_CMD2] = S[o + A_CMD]
    S[o + A_CMD2_OK] = S[o + A_CMD_OK]
    S[o + A_CMD] = torque_nm
    S[o + A_CMD_OK] = 1 if usable else 0


def _reset_core(S, o, P, r, status):
    S[o + A_B2] = P[r + PR_B2]
    S[o + A_D] = P[r + PR_D]
    S[o + A_P11] = P[r + PR_P11]
    S[o + A_P12] = 0.0
    S[o + A_P22] = P[r + PR_P22]
    S[o + A_STATUS] = status
    S[o + A_CONVERGED] = 0
    S[o + A_UPDATES] = 0
    S[o + A_CHAIN] = 0
    S[o + A_BLOCK] = 0
    S[o + A_ACC_TQ] = 0.0


def _rls_core(S, o, P, r, s, t_s, w_s, tq_s, dw, dt_s):
    """One block's update, in place unless rejected -> W_NONE, W_BOUND or W_REJECTED."""
    # drift: each parameter a random walk (sd drift_sd_rel_per_hour of its configured value per sqrt(hour))
    a11, a12, a22 = S[o + A_P11] + P[r + PR_Q11] * t_s, S[o + A_P12], S[o + A_P22] + P[r + PR_Q22] * t_s
    # the covariance never grows past the prior's (a direction the data do not excite keeps the
    # prior's uncertainty instead of winding up)
    o1, o2 = a11 / P[r + PR_P11], a22 / P[r + PR_P22]
    over = o2 if o2 > o1 else o1
    if over > 1.0:
        a11, a12, a22 = a11 / over, a12 / over, a22 / over
    b2_0, d_0 = S[o + A_B2], S[o + A_D]
    f1, f2 = s * t_s, w_s
    j = P[r + PR_J]
    z = tq_s - j * dw
    pf1 = a11 * f1 + a12 * f2
    pf2 = a12 * f1 + a22 * f2
    den = noise_var_core(j, P[r + PR_LSB], d_0, dw / t_s, dt_s) + f1 * pf1 + f2 * pf2
    e = z - (f1 * b2_0 + f2 * d_0)
    k1, k2 = pf1 / den, pf2 / den
    b2 = b2_0 + k1 * e
    d = d_0 + k2 * e
    n11 = a11 - k1 * pf1
    n12 = a12 - k1 * pf2
    n22 = a22 - k2 * pf2
    if not (n11 > 0.0 and n22 > 0.0 and n11 * n22 - n12 * n12 > 0.0 and b2 - b2 == 0.0 and d - d == 0.0
            and n11 - n11 == 0.0 and n22 - n22 == 0.0 and n12 - n12 == 0.0):
        return W_REJECTED
    what = W_NONE
    cmin, cmax, vmin, vmax = P[r + AP_CMIN], P[r + AP_CMAX], P[r + AP_VMIN], P[r + AP_VMAX]
    if b2 < cmin or b2 > cmax or d < vmin or d > vmax:
        b2 = cmin if cmin > b2 else b2          # min(max(b2, cmin), cmax)
        b2 = cmax if cmax < b2 else b2
        d = vmin if vmin > d else d
        d = vmax if vmax < d else d
        what = W_BOUND
    S[o + A_B2] = b2
    S[o + A_D] = d
    S[o + A_P11] = n11
    S[o + A_P12] = n12
    S[o + A_P22] = n22
    S[o + A_UPDATES] = S[o + A_UPDATES] + 1
    S[o + A_BOUND_HITS] = S[o + A_BOUND_HITS] + (1 if what else 0)
    return what


def _chain_anew(S, o, t_s, w):
    """This sample (``t_s``, reading ``w``) starts the chain of learnable samples again, no block open."""
    S[o + A_CHAIN] = 1
    S[o + A_LAST_T] = t_s
    S[o + A_LAST_RATE] = w
    S[o + A_BLOCK] = 0
    S[o + A_ACC_TQ] = 0.0


def adapt_core(S, o, P, r, rate_meas_rad_s, valid, enabled, t_s, delay):
    """``adapt_step`` on plain numbers: the wheel's ``AdaptState`` at ``S[o:o + 24]`` (updated in
    place), the ``adapt_params`` block at ``P[r:]``; -> what happened (an index into ``WHATS``).
    Written in the subset of Python that numba compiles (the compiled populations run it)."""
    status = S[o + A_STATUS]
    if not (valid and enabled):
        if status == FAULT:
            return W_NONE
        if P[r + AP_RESET]:
            _reset_core(S, o, P, r, FAULT)
            return W_RESET
        S[o + A_STATUS] = FAULT
        S[o + A_CHAIN] = 0
        S[o + A_BLOCK] = 0
        S[o + A_ACC_TQ] = 0.0
        return W_FAULT
    w = rate_meas_rad_s
    s = 1 if w > 0.0 else -1
    held = status if status != FAULT else (FROZEN if S[o + A_UPDATES] else IDLE)   # a fault cleared
    min_rate = P[r + AP_MIN_RATE]
    chain = S[o + A_CHAIN]
    if not ((w >= min_rate or w <= -min_rate) and w - w == 0.0):
        # not learnable (near zero rate, or not a number): the estimates are held
        if status == LEARNING:
            S[o + A_STATUS] = FROZEN
            S[o + A_CHAIN] = 0
            S[o + A_BLOCK] = 0
            S[o + A_ACC_TQ] = 0.0
            return W_FROZEN_RATE
        if chain or held != status:
            S[o + A_STATUS] = held
            S[o + A_CHAIN] = 0
            S[o + A_BLOCK] = 0
            S[o + A_ACC_TQ] = 0.0
        return W_NONE
    dt = t_s - S[o + A_LAST_T]
    if delay:
        tq, ok = S[o + A_CMD2], S[o + A_CMD2_OK]
    else:
        tq, ok = S[o + A_CMD], S[o + A_CMD_OK]
    lw = S[o + A_LAST_RATE]
    if not (chain and ok and (lw > 0.0) == (w > 0.0) and 0.0 < dt <= P[r + PR_MAX_DT] and tq - tq == 0.0):
        # the interval before this sample is not learned: a block may start at the next edge
        ev = W_NONE
        if held == LEARNING and chain:
            held, ev = FROZEN, W_FROZEN_INTERVAL
        S[o + A_STATUS] = held
        _chain_anew(S, o, t_s, w)
        return ev
    acc_tq = S[o + A_ACC_TQ] + tq * dt
    j = P[r + PR_J]
    block = S[o + A_BLOCK]
    b2, d = S[o + A_B2], S[o + A_D]
    wm0 = wm1 = model_int = 0.0
    if block:
        # the model's rate over the interval: J dw/dt = T - beta2 s - D w with the current estimates
        wm0 = S[o + A_MODEL_RATE]
        wm1 = wm0 + (tq - s * b2 - d * wm0) * dt / j
        model_int = S[o + A_MODEL_INT] + 0.5 * (wm0 + wm1) * dt
        x = acc_tq + wm1 + model_int
        if not x - x == 0.0:    # sums beyond float range (absurd torques or times): the block is dropped
            _chain_anew(S, o, t_s, w)
            return W_NONE
    if w == lw:                 # no count edge in this interval
        S[o + A_LAST_T] = t_s
        S[o + A_LAST_RATE] = w
        if block:
            S[o + A_MODEL_RATE] = wm1
            S[o + A_MODEL_INT] = model_int
            S[o + A_ACC_TQ] = acc_tq
        return W_NONE
    # a count edge: the rate crossed (mean of the readings + the bias) at the interval's midpoint
    xt = t_s - 0.5 * dt
    xw = 0.5 * (lw + w) + P[r + PR_BIAS] * s
    half = 0.5 * tq * dt        # the torque after the edge, within this interval
    was, what = held, W_NONE
    if block:
        wmx = 0.5 * (wm0 + wm1)     # the model at the edge
        acc_w = S[o + A_ACC_W] + model_int - 0.5 * (wmx + wm1) * 0.5 * dt \
            + (xw - wmx) * _shape(d / j, xt - S[o + A_EDGE_T])
        span = xt - S[o + A_START_T]
        if span < P[r + AP_BLOCK]:
            wm = xw + (tq - s * b2 - d * xw) * 0.5 * dt / j     # the model anchored at this edge
            S[o + A_CHAIN] = 1
            S[o + A_LAST_T] = t_s
            S[o + A_LAST_RATE] = w
            S[o + A_EDGE_T] = xt
            S[o + A_MODEL_RATE] = wm
            S[o + A_MODEL_INT] = 0.5 * (xw + wm) * 0.5 * dt
            S[o + A_ACC_W] = acc_w
            S[o + A_ACC_TQ] = acc_tq
            return W_NONE
        what = _rls_core(S, o, P, r, s, span, acc_w, acc_tq - half, xw - S[o + A_START_RATE], dt)
        b2, d = S[o + A_B2], S[o + A_D]
    # a block starts at this edge (the model anchored to it)
    wm = xw + (tq - s * b2 - d * xw) * 0.5 * dt / j
    S[o + A_CHAIN] = 1
    S[o + A_LAST_T] = t_s
    S[o + A_LAST_RATE] = w
    S[o + A_BLOCK] = 1
    S[o + A_START_T] = xt
    S[o + A_START_RATE] = xw
    S[o + A_EDGE_T] = xt
    S[o + A_MODEL_RATE] = wm
    S[o + A_MODEL_INT] = 0.5 * (xw + wm) * 0.5 * dt
    S[o + A_ACC_W] = 0.0
    S[o + A_ACC_TQ] = half
    if not block or what == W_REJECTED:
        return what
    S[o + A_STATUS] = LEARNING
    ev = what
    if not S[o + A_CONVERGED]:
        s1, s2 = sd_core(S, o)
        conv = P[r + AP_CONV]
        if s1 <= conv * S[o + A_B2] and s2 <= conv * S[o + A_D]:
            S[o + A_CONVERGED] = 1
            if ev == W_NONE:
                ev = W_CONVERGED
    if was != LEARNING:
        ev = W_START if was == IDLE else W_RESUME
    return ev


def _shape(a: float, span_s: float) -> float:
    """Integral over an edge interval of the model's error, per unit of its value at the end: the
    error obeys d(delta)/dt = -a delta + c (a = D/J; c from the estimates' error, constant over the
    interval) from 0 at the first edge, so delta(t) is delta_end (1 - e^(-a t)) / (1 - e^(-a T))."""
    x = a * span_s
    if not x > 1e-6:
        return 0.5 * span_s
    e = math.exp(-x) if x < 700.0 else 0.0
    return (span_s - (1.0 - e) / a) / (1.0 - e)

