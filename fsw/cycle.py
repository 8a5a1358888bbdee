"""The flight cycle on plain numbers: one source for ``FlightSoftware.step`` and the compiled populations.

``vehicle_cycle(S, P, IN, OUT, E)`` is one control cycle of one vehicle's flight code after its inputs
have been made plain numbers (``FlightSoftware.step`` does that, and the messages around it):
validate and decode the tachs, the attitude controller or an external request, and per wheel the
friction estimator, the compensation, the limiter and the failsafe gate. It reads and writes only
indexable sequences of numbers:

- ``S``, the state carried between cycles (layout ``S_*`` / ``W_*`` below; a flight code's
  ``snapshot()`` is this list with names),
- ``P``, the constant tables (``params``),
- ``IN``, this cycle's inputs (``I_*``), ``OUT``, its outputs (``O_*``), and ``E``, the events it
  emitted as ``EV_LEN`` numbers each (``EV_*``; the caller formats them, in order).

It is written in the subset of Python that numba compiles (numbers, indexing, calls of functions
of the same kind, no objects, no exceptions): CPython runs it for the bench, HIL and replay, cycle
by cycle through ``fsw.loop.FlightLoop``; ``rwdither.backends.population`` compiles these same
functions (``CORE``) and flies every vehicle of a simulation batch for many cycles per call. In
CPython the sequences are lists, and every value keeps the type the message field has (ints, bools,
floats); compiled, they are float64 arrays (integers exact below 2**53).
"""
from __future__ import annotations

import math

from rwdither.fsw.control import adaptive as adp
from rwdither.fsw.control.adaptive import (
    A_B2,
    A_D,
    A_STATUS,
    N_ADP,
    N_AS,
    adapt_core,
    adapt_params,
    record_command_core,
    sd_core,
)
from rwdither.fsw.control.attitude import N_AP, attitude_core, attitude_params
from rwdither.fsw.control.compensation import CP_COULOMB, CP_OFFSET_NM, CP_VISCOUS, N_CP, comp_core, comp_params
from rwdither.fsw.control.limiter import limit_torque
from rwdither.fsw.health.validator import SEQ_MAX, SEQ_WRAP, validate_core

MODE_CONTROL = 2                   # fsw.interfaces.Mode.CONTROL
ATT_Q_MAX = 1.0 + 1e-6             # |quaternion component| of a usable attitude sample
ATT_RATE_MAX_RAD_S = 100.0         # |body rate| of a usable attitude sample (far beyond any slew)

# --- state S ------------------------------------------------------------------------------------
S_MODE, S_CYCLE, S_TACH_REJECTS, S_CLAMPS, S_LAST_ATT_SEQ, S_LAST_T, S_INT = range(7)   # S_INT: 3 values
S_WHEELS = 9
# per wheel, at S[S_WHEELS + i * W_LEN + k]: CompState (7), the validator's last seq (-1: none), the
# last verdict, AdaptState (24; present whether or not the estimator flies)
W_COMP, W_VAL_SEQ, W_VERDICT, W_ADAPT = 0, 7, 8, 9
W_LEN = 9 + N_AS

# --- parameters P -------------------------------------------------------------------------------
(P_N, P_LIMIT, P_TIMEOUT, P_HAS_VEHICLE, P_JW, P_MAX_COUNTS, P_LSB, P_BIAS, P_DELAY, P_ADAPT, P_WRAP,
 P_ON) = range(12)                 # P_ON: compensation on, wheels 0..2
P_ATT = P_ON + 3
P_COMP = P_ATT + N_AP
P_ADP = P_COMP + N_CP
P_LEN = P_ADP + N_ADP
_P_COULOMB, _P_VISCOUS, _P_OFFSET_NM = P_COMP + CP_COULOMB, P_COMP + CP_VISCOUS, P_COMP + CP_OFFSET_NM

# --- inputs IN ----------------------------------------------------------------------------------
(I_T, I_TIME_OK, I_ATT, I_ATT_OK, I_ATT_T, I_ATT_SEQ, I_ATT_SHAPE, I_Q, _, _, _, I_W, _, _, I_REQ) = range(15)
I_WHEELS = 15
# per wheel, at IN[I_WHEELS + i * IW_LEN + k]: sample present, status (0 OK), stamp, counts, sign bit, seq
# (validator.plain_tach), the external torque request and whether it was usable
IW_PRESENT, IW_STATUS, IW_T, IW_COUNTS, IW_SIGN, IW_SEQ, IW_REQ, IW_REQ_OK = range(8)
IW_LEN = 8

# --- outputs OUT ---------------------------------------------------------------------------------
O_CYCLE, O_MODE, O_ERR, _, _, O_TACH_REJECTS, O_CLAMPS = range(7)
O_WHEELS = 7
# per wheel, at OUT[O_WHEELS + i * OW_LEN + k]: the WheelCommand (8 fields) then the WheelStatus (21)
OW_CMD, OW_STATUS = 0, 8
N_CMD, N_STATUS = 8, 21
OW_LEN = N_CMD + N_STATUS
# WheelStatus fields used while the cycle runs
ST_VERDICT, ST_RATE, ST_REQ = 0, 1, 3

# --- events E -----------------------------------------------------------------------------------
EV_LEN = 7                         # code, wheel, then up to five values
(EV_TACH_REJECTED, EV_TACH_RECOVERED, EV_ATT_REJECTED, EV_REQUEST_REJECTED, EV_ATT_TORQUE, EV_ADAPT, EV_WINDOW_ENTER,
 EV_WINDOW_EXIT, EV_CLAMPED) = range(1, 10)


def state_kinds(n_wheels: int) -> str:
    """Per entry of ``S``, the type its value has in CPython: ``i`` int, ``b`` bool, ``f`` float (a
    compiled population's float64 state becomes a flight code's list again with these)."""
    return "iiiiif" + "fff" + ("iibffff" + "ii" + "fffff" + "iiiii" + "ff" + "i" + "fffffff" + "fifi") * n_wheels


def state_len(n_wheels: int) -> int:
    return S_WHEELS + n_wheels * W_LEN


def input_len(n_wheels: int) -> int:
    return I_WHEELS + n_wheels * IW_LEN


def output_len(n_wheels: int) -> int:
    return O_WHEELS + n_wheels * OW_LEN


def event_capacity(n_wheels: int) -> int:
    """The most events one cycle emits: per wheel a tach verdict, a request, the estimator, the
    window and a clamp; an attitude rejection and a torque the controller could not compute."""
    return 5 * n_wheels + 2


def params(tables, n_wheels: int, gains=None) -> list:
    """A flight instance's constant tables (``fsw.app.FlightTables``) as the list ``vehicle_cycle`` reads;
    ``gains``: the attitude controller's (``AttitudeGains``), None without attitude control."""
    c, comp, fmt, v = tables.controller, tables.compensation, tables.tach, tables.vehicle
    period_s = 1.0 / c.rate_hz
    a = comp.adaptive
    on = tuple(comp.wheels[:3]) + (True,) * (3 - len(comp.wheels[:3]))
    p = [n_wheels, c.torque_limit_nm, c.tach_timeout_s, v is not None, tables.wheel_inertia_kg_m2, fmt.max_counts,
         fmt.lsb_rad_s, 0.5 * fmt.lsb_rad_s if fmt.quantization == "truncate" else 0.0, c.command_delay == "one_cycle",
         a.enabled, SEQ_WRAP, *on]
    if v is not None and gains is not None:
        p += attitude_params(period_s, gains, v.inertia_kg_m2, v.orbit_rate_rad_s, c.gyroscopic_ff, c.torque_limit_nm)
    else:
        p += [period_s] + [0.0] * (N_AP - 1)
    p += comp_params(comp)
    prior = adp.make_prior(a, comp, tables.wheel_inertia_kg_m2, fmt.lsb_rad_s, fmt.quantization == "truncate",
                           period_s)
    p += adapt_params(a, prior)
    assert len(p) == P_LEN
    return p


def _emit(E, ne, code, wheel, a, b, c, d, e):
    k = ne * EV_LEN
    E[k] = code
    E[k + 1] = wheel
    E[k + 2] = a
    E[k + 3] = b
    E[k + 4] = c
    E[k + 5] = d
    E[k + 6] = e
    return ne + 1


def seq_advanced_core(seq, last_seq, wrap):
    """``validator.seq_advanced`` on plain numbers (-1: none) -> the seq, or -1."""
    if seq < 0 or seq > SEQ_MAX:
        return -1
    if last_seq < 0:
        return seq
    d = (seq - last_seq) % wrap
    return seq if 0 < d < wrap // 2 else -1


def vehicle_cycle(S, P, IN, OUT, E):
    """One cycle (see the module doc); -> the number of events written to ``E``."""
    # the layout's bases as locals (CPython reads a local faster than a module constant; compiled,
    # they are constants either way)
    sw, wl, iw, il, ow, ol = S_WHEELS, W_LEN, I_WHEELS, IW_LEN, O_WHEELS, OW_LEN
    n = int(P[P_N])
    t_s = IN[I_T]
    time_ok = IN[I_TIME_OK]
    timeout_s = P[P_TIMEOUT]
    ne = 0
    S[S_LAST_T] = t_s
    # --- tachs: validate and decode
    for i in range(n):
        o = sw + i * wl
        b = iw + i * il
        st = ow + i * ol + OW_STATUS
        if not IN[b + IW_PRESENT]:
            v, rate = 5, 0.0                                            # MISSING
        elif time_ok:
            v, rate = validate_core(S, o + W_VAL_SEQ, IN[b + IW_STATUS], IN[b + IW_T], IN[b + IW_COUNTS],
                                    IN[b + IW_SIGN], IN[b + IW_SEQ], t_s, timeout_s, P[P_MAX_COUNTS], P[P_LSB],
                                    P[P_WRAP])
        else:
            v, rate = 2, 0.0                                            # TIMEOUT: no usable cycle time
        OUT[st + ST_VERDICT] = v
        OUT[st + ST_RATE] = rate
        if v != 0:
            S[S_TACH_REJECTS] = S[S_TACH_REJECTS] + 1
            ne = _emit(E, ne, EV_TACH_REJECTED, i, v, 0.0, 0.0, 0.0, 0.0)
        elif S[o + W_VERDICT] != 0:
            ne = _emit(E, ne, EV_TACH_RECOVERED, i, 0.0, 0.0, 0.0, 0.0, 0.0)
        S[o + W_VERDICT] = v
    # --- attitude: the controller's torque requests, or an external request
    att_ok = False
    e0 = e1 = e2 = 0.0
    if IN[I_ATT]:
        seq = seq_advanced_core(IN[I_ATT_SEQ], S[S_LAST_ATT_SEQ], P[P_WRAP])
        fresh = bool(time_ok) and t_s - IN[I_ATT_T] <= timeout_s              # False for NaN
        qm = ATT_Q_MAX
        wm = ATT_RATE_MAX_RAD_S
        att_ok = (bool(IN[I_ATT_OK]) and fresh and seq >= 0 and bool(IN[I_ATT_SHAPE]) and abs(IN[I_Q]) <= qm
                  and abs(IN[I_Q + 1]) <= qm and abs(IN[I_Q + 2]) <= qm and abs(IN[I_Q + 3]) <= qm
                  and abs(IN[I_W]) <= wm and abs(IN[I_W + 1]) <= wm and abs(IN[I_W + 2]) <= wm)
        if not att_ok:
            ne = _emit(E, ne, EV_ATT_REJECTED, 0, 0.0, 0.0, 0.0, 0.0, 0.0)
        if seq >= 0:
            S[S_LAST_ATT_SEQ] = seq
    if IN[I_REQ]:
        for i in range(n):
            b = iw + i * il
            if not IN[b + IW_REQ_OK]:
                ne = _emit(E, ne, EV_REQUEST_REJECTED, i, 0.0, 0.0, 0.0, 0.0, 0.0)
            OUT[ow + i * ol + OW_STATUS + ST_REQ] = IN[b + IW_REQ]
    elif att_ok and P[P_HAS_VEHICLE]:
        jw = P[P_JW]
        rb = ow + OW_STATUS + ST_RATE
        h0 = jw * OUT[rb] if n > 0 else 0.0
        h1 = jw * OUT[rb + ol] if n > 1 else 0.0
        h2 = jw * OUT[rb + 2 * ol] if n > 2 else 0.0
        t0, t1, t2, e0, e1, e2 = attitude_core(S, S_INT, P, P_ATT, IN[I_Q], IN[I_Q + 1], IN[I_Q + 2], IN[I_Q + 3],
                                               IN[I_W], IN[I_W + 1], IN[I_W + 2], h0, h1, h2)
        r0, r1, r2 = -t0, -t1, -t2                                      # attitude.allocate
        tot = r0 if n > 0 else 0.0
        if n > 1:
            tot += r1
        if n > 2:
            tot += r2
        if not math.isfinite(tot + e0 + e1 + e2):
            # cannot happen for inputs in range; a controller that overflows commands nothing
            ne = _emit(E, ne, EV_ATT_TORQUE, 0, 0.0, 0.0, 0.0, 0.0, 0.0)
            r0 = r0 if math.isfinite(r0) else 0.0
            r1 = r1 if math.isfinite(r1) else 0.0
            r2 = r2 if math.isfinite(r2) else 0.0
            e0 = e0 if math.isfinite(e0) else 0.0
            e1 = e1 if math.isfinite(e1) else 0.0
            e2 = e2 if math.isfinite(e2) else 0.0
        for i in range(n):
            r = r0 if i == 0 else (r1 if i == 1 else (r2 if i == 2 else 0.0))
            OUT[ow + i * ol + OW_STATUS + ST_REQ] = r
    else:
        for i in range(n):
            OUT[ow + i * ol + OW_STATUS + ST_REQ] = 0.0
    # --- wheels: estimator, compensation, limiter and failsafe gate
    gate_mode = S[S_MODE] == MODE_CONTROL
    limit = P[P_LIMIT]
    cycle = S[S_CYCLE]
    adapt_on = P[P_ADAPT]
    for i in range(n):
        o = sw + i * wl
        b = iw + i * il
        oc = ow + i * ol
        st = oc + OW_STATUS
        v = OUT[st + ST_VERDICT]
        rate = OUT[st + ST_RATE]
        req = OUT[st + ST_REQ]
        valid = v == 0
        was_in = S[o + W_COMP + 2]
        on = P[P_ON + i] if i < 3 else True
        learned = False
        lb2 = ld = loff = 0.0
        ab2, ad, as1, as2, ast = P[_P_COULOMB], P[_P_VISCOUS], 0.0, 0.0, 0
        if adapt_on and on:
            oa = o + W_ADAPT
            what = adapt_core(S, oa, P, P_ADP, rate, valid, gate_mode, t_s, P[P_DELAY])
            lb2, ld = S[oa + A_B2], S[oa + A_D]
            as1, as2 = sd_core(S, oa)
            if what:
                ne = _emit(E, ne, EV_ADAPT, i, what, lb2, ld, as1, as2)
            learned = True
            loff = P[_P_OFFSET_NM] * (lb2 / P[_P_COULOMB])
            ab2, ad, ast = lb2, ld, S[oa + A_STATUS]
        visc, coul, off, dfsw, in_win, sgn, d_req, d_amp, d_freq, d_t0, est = comp_core(
            S, o + W_COMP, P, P_COMP, on, rate, IN[b + IW_SIGN] if valid else 0, req, t_s, P[P_BIAS], learned, lb2, ld,
            loff)
        if in_win != was_in:
            if in_win:
                ne = _emit(E, ne, EV_WINDOW_ENTER, i, sgn, 0.0, 0.0, 0.0, 0.0)
            else:
                ne = _emit(E, ne, EV_WINDOW_EXIT, i, 0.0, 0.0, 0.0, 0.0, 0.0)
        gate = valid and gate_mode
        tq, amp, clamped = limit_torque(req + (visc + coul + off + dfsw), d_amp, limit, gate)
        if clamped:
            S[S_CLAMPS] = S[S_CLAMPS] + 1
            ne = _emit(E, ne, EV_CLAMPED, i, limit, 0.0, 0.0, 0.0, 0.0)
        d_on = 0
        if gate and d_req and amp > 0.0:
            d_on = 1
        else:
            amp, d_freq, d_t0 = 0.0, 0.0, 0.0
        OUT[oc] = t_s
        OUT[oc + 1] = tq
        OUT[oc + 2] = cycle
        OUT[oc + 3] = gate
        OUT[oc + 4] = d_on == 1
        OUT[oc + 5] = amp
        OUT[oc + 6] = d_freq
        OUT[oc + 7] = d_t0
        if learned:
            # what the drive holds until the next cycle: the torque the estimator learns from next
            record_command_core(S, o + W_ADAPT, tq, gate and not clamped and not d_on)
        OUT[st + 2] = est
        OUT[st + 4] = visc
        OUT[st + 5] = coul
        OUT[st + 6] = off
        OUT[st + 7] = dfsw
        OUT[st + 8] = 1 if in_win else 0
        OUT[st + 9] = sgn
        OUT[st + 10] = d_on
        OUT[st + 11] = amp
        OUT[st + 12] = d_freq
        OUT[st + 13] = d_t0
        OUT[st + 14] = tq
        OUT[st + 15] = 1 if gate else 0
        OUT[st + 16] = ab2
        OUT[st + 17] = ad
        OUT[st + 18] = as1
        OUT[st + 19] = as2
        OUT[st + 20] = ast
    OUT[O_CYCLE] = cycle
    OUT[O_MODE] = S[S_MODE]
    OUT[O_ERR] = e0
    OUT[O_ERR + 1] = e1
    OUT[O_ERR + 2] = e2
    OUT[O_TACH_REJECTS] = S[S_TACH_REJECTS]
    OUT[O_CLAMPS] = S[S_CLAMPS]
    S[S_CYCLE] = cycle + 1
    return ne


#: every function ``vehicle_cycle`` runs: what a compiler of the flight cycle compiles
CORE = (vehicle_cycle, _emit, seq_advanced_core, validate_core, attitude_core, comp_core, limit_torque, adapt_core,
        adp._rls_core, adp._reset_core, adp._chain_anew, adp._shape, adp.noise_var_core, adp.sd_core,
        record_command_core)
