"""Validated configuration tables (cFS style: a table that fails validation is never loaded).

A configuration is a YAML mapping of sections; each section is a frozen dataclass whose fields
carry their own bounds. Loading checks, for every section, that no key is unknown, none is
missing and every value is of the right type and inside its range, and stops with one
``ConfigError`` naming the field (``wheel.alpha: must be < 1, got 1.2``). YAML is read with
``yaml.safe_load`` only.

Partial overrides (scenario cases, ``--set key=value``) are merged onto a complete base before
validation, so the result is always a complete, validated table.
"""
from __future__ import annotations

import copy
import dataclasses
import functools
import hashlib
import json
import math
import re
import reprlib
from collections.abc import Mapping
from dataclasses import MISSING, asdict, dataclass, field, fields
from importlib import resources
from pathlib import Path
from typing import Any

import yaml
from rwdither.fsw.errors import ExitCode, RwditherError


class ConfigError(RwditherError, ValueError):
    """An invalid configuration; the message names the offending field."""

    exit_code = ExitCode.BAD_INPUT


#: Longest text a config file (or a ``--set`` value) may have: the tables are a few kB, so a
#: larger file is a wrong file, and the limit keeps a hostile one from costing time or memory.
MAX_YAML_BYTES = 1 << 20
#: Deepest nesting of YAML collections accepted (a config needs 5: cases.name.section.key[i]).
MAX_YAML_DEPTH = 32

_REPR = reprlib.Repr()
_REPR.maxlevel, _REPR.maxlist, _REPR.maxtuple, _REPR.maxdict = 2, 6, 6, 4
_REPR.maxset = _REPR.maxfrozenset = _REPR.maxdeque = _REPR.maxarray = 6
_REPR.maxstring, _REPR.maxlong, _REPR.maxother = 60, 40, 60


def short_repr(v: Any, limit: int = 80) -> str:
    """``repr(v)`` cut to at most ``limit`` characters, in time bounded whatever ``v`` holds.

    Every config error message echoes values through this, so a long string, a huge integer or a
    deeply shared structure gives a one-line message, never megabytes.
    """
    try:
        r = _REPR.repr(v)
    except Exception:  # a repr that raises (e.g. an int over the str-conversion limit)
        r = f"<{type(v).__name__}>"
    if len(r) > limit:
        r = r[:max(limit - 3, 1)] + "..."
    return r


_PLAIN_KEY = re.compile(r"[A-Za-z0-9_.\-]{1,60}")


def key_text(k: Any) -> str:
    """A mapping key as it appears in a ``section.key`` path: plain names as is, others quoted."""
    if isinstance(k, str) and _PLAIN_KEY.fullmatch(k):
        return k
    return short_repr(k, 40)


def _spec(**kw: Any) -> dict[str, Any]:
    return {"spec": kw}


def _field(default: Any, **spec: Any) -> Any:
    """A table field: required (``default`` MISSING: the flight tables, every field stated) or with a
    ``default`` that ``build_table`` fills in, validated like a given value (the bench's sections)."""
    if default is MISSING:
        return field(metadata=_spec(**spec))
    return field(default=default, metadata=_spec(**spec))


def num(*, gt: float | None = None, ge: float | None = None, lt: float | None = None,
        le: float | None = None, doc: str = "", default: Any = MISSING) -> Any:
    return _field(default, kind="num", gt=gt, ge=ge, lt=lt, le=le, doc=doc)


def integer(*, ge: int | None = None, le: int | None = None, doc: str = "", default: Any = MISSING) -> Any:
    return _field(default, kind="int", ge=ge, le=le, doc=doc)


def flag(doc: str = "", default: Any = MISSING) -> Any:
    return _field(default, kind="bool", doc=doc)


def choice(*options: str, doc: str = "", default: Any = MISSING) -> Any:
    return _field(default, kind="choice", options=options, doc=doc)


def vec(n: int, *, gt: float | None = None, ge: float | None = None, le: float | None = None,
        doc: str = "", default: Any = MISSING) -> Any:
    return _field(default, kind="vec", n=n, gt=gt, ge=ge, le=le, doc=doc)


def table(cls: type, doc: str = "") -> Any:
    """A nested table (a section inside a section), optional: absent, it is ``cls()`` (every field of
    ``cls`` has its default); given, it is validated as a table of its own (``section.sub.key``)."""
    return field(default_factory=cls, metadata=_spec(kind="table", cls=cls, doc=doc))


def flags(n: int, doc: str = "", default: Any = MISSING) -> Any:
    return _field(default, kind="flags", n=n, doc=doc)


def text(doc: str = "", default: Any = MISSING) -> Any:
    return _field(default, kind="str", doc=doc)


def range_text(s: Mapping[str, Any]) -> str:
    """A field's range in interval notation (``[1e-06, 1000]``, ``[0, 1)``), "" unless bounded both ways."""
    lo = max((b for b in (s.get("gt"), s.get("ge")) if b is not None), default=None)
    hi = min((b for b in (s.get("lt"), s.get("le")) if b is not None), default=None)
    if lo is None or hi is None:
        return ""
    left = "(" if s.get("ge") is None or (s.get("gt") is not None and s["gt"] >= s["ge"]) else "["
    right = ")" if s.get("le") is None or (s.get("lt") is not None and s["lt"] <= s["le"]) else "]"
    return f"{left}{lo:g}, {hi:g}{right}"


def _out_of_range(path: str, rule: str, v: Any, s: Mapping[str, Any]) -> ConfigError:
    rng = range_text(s)
    return ConfigError(f"{path}: must be {rule}, got {v:g}" + (f" (range {rng})" if rng else ""))


def _check_num(path: str, v: Any, s: Mapping[str, Any]) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ConfigError(f"{path}: must be a number, got {short_repr(v)}")
    try:
        v = float(v)
    except OverflowError:   # an integer beyond float range
        raise ConfigError(f"{path}: must be finite (|x| < 1.8e308), got {short_repr(v)}") from None
    if not math.isfinite(v):
        rng = range_text(s)
        raise ConfigError(f"{path}: must be finite, got {v!r}" + (f" (range {rng})" if rng else ""))
    if s.get("gt") is not None and not v > s["gt"]:
        raise _out_of_range(path, f"> {s['gt']:g}", v, s)
    if s.get("ge") is not None and not v >= s["ge"]:
        raise _out_of_range(path, f">= {s['ge']:g}", v, s)
    if s.get("lt") is not None and not v < s["lt"]:
        raise _out_of_range(path, f"< {s['lt']:g}", v, s)
    if s.get("le") is not None and not v <= s["le"]:
        raise _out_of_range(path, f"<= {s['le']:g}", v, s)
    return v


def _check(path: str, v: Any, s: Mapping[str, Any]) -> Any:
    kind = s["kind"]
    if kind == "num":
        return _check_num(path, v, s)
    if kind == "int":
        if isinstance(v, bool) or not isinstance(v, int):
            raise ConfigError(f"{path}: must be an integer, got {short_repr(v)}")
        rng = f" (range {s['ge']}..{s['le']})" if s.get("ge") is not None and s.get("le") is not None else ""
        if s.get("ge") is not None and v < s["ge"]:
            raise ConfigError(f"{path}: must be >= {s['ge']}, got {short_repr(v)}{rng}")
        if s.get("le") is not None and v > s["le"]:
            raise ConfigError(f"{path}: must be <= {s['le']}, got {short_repr(v)}{rng}")
        return v
    if kind == "bool":
        if not isinstance(v, bool):
            raise ConfigError(f"{path}: must be true or false, got {short_repr(v)}")
        return v
    if kind == "choice":
        if v not in s["options"]:
            raise ConfigError(f"{path}: must be one of {', '.join(s['options'])}; got {short_repr(v)}")
        return v
    if kind == "str":
        if not isinstance(v, str):
            raise ConfigError(f"{path}: must be a string, got {short_repr(v)}")
        return v
    if kind == "table":
        cls = s["cls"]
        return v if isinstance(v, cls) else build_table(cls, v, path)
    if kind in ("vec", "flags"):
        n = s["n"]
        if not isinstance(v, (list, tuple)) or len(v) != n:
            raise ConfigError(f"{path}: must be a list of {n} values, got {short_repr(v)}")
        if kind == "flags":
            return tuple(_check(f"{path}[{i}]", x, {"kind": "bool"}) for i, x in enumerate(v))
        return tuple(_check_num(f"{path}[{i}]", x, s) for i, x in enumerate(v))
    raise AssertionError(kind)


def build_table(cls: type, data: Any, path: str) -> Any:
    """Validate ``data`` against dataclass ``cls``; raise ConfigError naming the field."""
    if not isinstance(data, Mapping):
        raise ConfigError(f"{path}: must be a mapping, got {type(data).__name__}")
    known = {f.name: f for f in fields(cls)}
    for k in data:
        if k not in known:
            raise ConfigError(f"{path}.{key_text(k)}: unknown key (known: {', '.join(sorted(known))})")
    kwargs = {}
    for name, f in known.items():
        if name in data:
            v = data[name]
        elif f.default is not MISSING:
            v = f.default                 # the field's own default (``default=`` of its helper)
        elif f.default_factory is not MISSING:
            v = f.default_factory()       # a nested table left out: its defaults
        else:
            raise ConfigError(f"{path}.{name}: missing")
        kwargs[name] = _check(f"{path}.{name}", v, f.metadata["spec"])
    obj = cls(**kwargs)
    post = getattr(obj, "validate", None)
    if post is not None:
        post(path)
    return obj


def field_spec(cls: type, name: str) -> Mapping[str, Any] | None:
    """The spec (kind and bounds) of field ``name`` of table ``cls``, None if it has none."""
    for f in fields(cls):
        if f.name == name:
            return f.metadata.get("spec")
    return None


def field_default(cls: type, name: str) -> Any:
    """The default of field ``name`` of table ``cls`` (``default=`` of its helper); KeyError if it has none."""
    for f in fields(cls):
        if f.name == name and f.default is not MISSING:
            return f.default
    raise KeyError(f"{cls.__name__}.{name} has no default")


def check_value(path: str, v: Any, spec: Mapping[str, Any]) -> Any:
    """``v`` as a field of ``spec`` loads it (a number as float, a list as tuple), or ConfigError naming ``path``."""
    return _check(path, v, spec)


# --------------------------------------------------------------------------------------------
# Tables
# --------------------------------------------------------------------------------------------

from rwdither.fsw.units import RAD_S_PER_RPM as RPM  # noqa: E402  (rpm -> rad/s)


@dataclass(frozen=True)
class WheelParams:
    """Reaction wheel plant (paper Table 1) and its drive electronics limits."""

    inertia_kg_m2: float = num(gt=0, ge=1e-6, le=1e3, doc="rotor inertia J; >= 1e-6 kg m^2, below the smallest "
                                                         "CubeSat wheels (~1e-5), so a typo or a subnormal "
                                                         "value is refused instead of dividing by ~0; <= 1e3 "
                                                         "(a hundred times a large CMG rotor)")
    viscous_nm_s_rad: float = num(ge=0, le=10.0, doc="bearing viscous friction D (<= 10 N-m-s/rad: 1000 times "
                                                     "Table 1's)")
    beta1_per_nm_rad: float = num(gt=0, ge=1e-3, doc="Dahl rest-slope parameter beta1 (>= 1e-3); its upper "
                                                     "bound is the plant step's RK4 stability (plant.dt_s)")
    beta2_nm: float = num(gt=0, ge=1e-9, le=10.0, doc="coulomb friction beta2, 1 nN-m to 10 N-m")
    alpha: float = num(ge=0, lt=1, doc="tanh smoothing: sgn(w) ~ tanh(w/(1-alpha))")
    signum_rate_unit: str = choice("rad_s", "rpm", doc="unit of w inside tanh(w/(1-alpha))")
    friction_model: str = choice("dahl", "dahl_literal", "coulomb",
                                 doc="dahl: sign-preserving Dahl; dahl_literal: Eq. 3 as printed; "
                                     "coulomb: beta2*tanh(w/coulomb_smoothing_rad_s) + viscous")
    coulomb_smoothing_rad_s: float = num(gt=0, ge=1e-9, le=1e3, doc=(
        "rate scale w_s of the coulomb model's beta2*tanh(w/w_s) (unused by the Dahl models). "
        "1e-4 rad/s (configs/paper.yaml) puts the zero-crossing times within 0.5 % of Basilisk's "
        "Coulomb wheel and within 1.5 % of the sharp-sign limit; 1e-3 leaves zero 6-15 % early "
        "(docs/physics.md, 'Coulomb option'). The plant sub-steps the stiff tanh itself. 1e-9 to 1e3."))
    motor_torque_limit_nm: float = num(gt=0, ge=1e-6, le=100.0, doc="motor torque capacity, 1 uN-m to 100 N-m")
    max_speed_rpm: float = num(gt=0, ge=1.0, le=1e5, doc="speed limit, 1 to 1e5 rpm; the drive removes torque "
                                                        "that would exceed it")
    beta2_drift: float = num(ge=-0.9, le=1.0, default=0.0, doc=(
        "ageing of the simulated vehicle's wheels (sim.vehicle): beta2 changes linearly over the run, by this "
        "fraction of beta2_nm from scenario.t0_s to the end of scenario.duration_s (0.3: 30 % higher at the "
        "end); -0.9 to 1. The bench emulators' wheels keep beta2_nm"))
    viscous_drift: float = num(ge=-0.9, le=1.0, default=0.0, doc=(
        "the same for D (viscous_nm_s_rad), -0.9 to 1"))

    @property
    def signum_scale(self) -> float:
        """Factor k in tanh(k*w) with w in rad/s."""
        unit = 1.0 / RPM if self.signum_rate_unit == "rpm" else 1.0
        return unit / (1.0 - self.alpha)

    @property
    def max_speed_rad_s(self) -> float:
        return self.max_speed_rpm * RPM

    @property
    def rest_stiffness_nm_rad(self) -> float:
        """Pre-sliding spring sigma = beta1*beta2^2 (2.39 N-m/rad for Table 1)."""
        return self.beta1_per_nm_rad * self.beta2_nm ** 2

    @property
    def rest_frequency_rad_s(self) -> float:
        """Undamped natural frequency of the pre-sliding spring, sqrt(sigma/J)."""
        return math.sqrt(self.rest_stiffness_nm_rad / self.inertia_kg_m2)


@dataclass(frozen=True)
class TachParams:
    magnitude_bits: int = integer(ge=1, le=24)
    full_scale_rpm: float = num(gt=0, ge=1.0, le=1e5, doc="rate of the largest code, 1 to 1e5 rpm")
    quantization: str = choice("truncate", "round")


@dataclass(frozen=True)
class VehicleParams:
    """Spacecraft (paper Table 2)."""

    inertia_kg_m2: tuple = vec(3, gt=0, ge=1e-4, le=1e9,
                               doc="principal inertias x (yaw), y (roll), z (pitch); 1e-4 kg m^2 (under a "
                                   "1U CubeSat's ~2e-3) to 1e9 (ten times the ISS's ~1e8)")
    orbit_rate_rad_s: float = num(ge=0, le=0.01, doc="orbit rate; <= 0.01 rad/s (a 10-minute orbit; low Earth "
                                                    "orbit is 1.1e-3)")
    mode_frequency_rad_s: float = num(gt=0, ge=1e-3, le=1e3, doc="flexible mode frequency, 1e-3 to 1e3 rad/s")
    mode_frequency_basis: str = choice("free", "fixed_base",
                                       doc="free: the coupled vehicle oscillates at mode_frequency; "
                                           "fixed_base: it is the cantilever frequency in the modal equation")
    mode_damping: float = num(ge=0, lt=1)
    mode_coupling_sqrt_kg_m2: tuple = vec(3, ge=-1e5, le=1e5,
                                          doc="hybrid-coordinate coupling delta (x, y, z), |delta| <= 1e5 "
                                              "(delta^2 must stay below the inertia, at most 1e9)")
    gravity_gradient: bool = flag()

    def validate(self, path: str) -> None:
        inertia = self.inertia_kg_m2
        d = self.mode_coupling_sqrt_kg_m2
        s = sum(di * di / ii for di, ii in zip(d, inertia, strict=False))
        if s >= 1.0:
            raise ConfigError(f"{path}.mode_coupling_sqrt_kg_m2: coupling too large for the inertias "
                              f"(sum delta^2/I = {s:.3f} must be < 1)")


@dataclass(frozen=True)
class ControllerParams:
    """Three-axis attitude controller and flight-software limits."""

    rate_hz: float = num(ge=2, le=5, doc="control rate group frequency")
    bandwidth_rad_s: float = num(gt=0, ge=1e-6, doc="closed-loop natural frequency of each axis (>= 1e-6); "
                                                    "must be below the "
                                           "control rate's Nyquist frequency pi*rate_hz (a sampled loop "
                                           "cannot have a higher one)")
    damping_ratio: float = num(gt=0, le=10.0, doc="closed-loop damping ratio, (0, 10]")
    integral_time_s: float = num(gt=0, le=1e9, doc="ki = kp / integral_time_s; at least one control period "
                                                   "(1/rate_hz): a shorter one makes the discrete integrator "
                                                   "overshoot every cycle; at most 1e9 s")
    gyroscopic_ff: bool = flag(doc="feed forward w x (I w + h)")
    torque_limit_nm: float = num(gt=0, ge=1e-6, le=100.0, doc="flight-software command limit per wheel, "
                                                              "1 uN-m to 100 N-m")
    tach_timeout_s: float = num(gt=0, ge=1e-3, le=3600.0, doc="a tach sample older than this is stale -> zero "
                                                              "torque; 1 ms to 1 h")
    command_delay: str = choice("none", "one_cycle",
                                doc="none: command computed from the t_k sample acts from t_k; "
                                    "one_cycle: it acts from t_(k+1)")

    def validate(self, path: str) -> None:
        nyquist = math.pi * self.rate_hz
        if not self.bandwidth_rad_s < nyquist:
            raise ConfigError(f"{path}.bandwidth_rad_s: must be < pi*rate_hz = {nyquist:.4g} rad/s "
                              f"(the control rate's Nyquist frequency), got {self.bandwidth_rad_s:g}")
        period = 1.0 / self.rate_hz
        if not self.integral_time_s >= period:
            raise ConfigError(f"{path}.integral_time_s: must be >= one control period 1/rate_hz = "
                              f"{period:g} s, got {self.integral_time_s:g}")


@dataclass(frozen=True)
class AdaptiveParams:
    """In-flight friction estimation (``compensation.adaptive``; fsw.control.adaptive, docs/adaptive.md).
    Optional: a config without it flies the fixed feed-forwards (``enabled: false``)."""

    enabled: bool = flag(default=False, doc="learn beta2 and D in flight and feed them to the coulomb "
                                             "feed-forward, the offset C1 (same ratio to beta2 as designed) and "
                                             "the viscous feed-forward")
    block_s: float = num(ge=0.5, le=3600.0, default=10.0,
                         doc="one measurement integrates J dw = (T - beta2 sign(w) - D w) dt over at least "
                             "this long (the 12-bit tach's count steps are seconds apart); 0.5 s to 1 h")
    drift_sd_rel_per_hour: float = num(ge=0.0, le=100.0, default=0.25,
                                       doc="forgetting: each estimate is taken as a random walk of this 1-sigma "
                                           "per sqrt(hour), relative to its configured value (0: constant "
                                           "friction, no forgetting); 0 to 100")
    prior_sd_rel: float = num(gt=0, le=10.0, default=0.3,
                              doc="1-sigma of the configured coulomb_nm and viscous_nm_s_rad, relative: the "
                                  "starting covariance, and the largest it may grow to")
    min_rate_rad_s: float = num(gt=0, le=1e4, default=0.46,
                                doc="minimum excitation: learn only while |tach| >= this (sliding, the sign of "
                                    "w known); at least compensation.window_rad_s")
    coulomb_min_nm: float = num(ge=0, le=10.0, default=0.0, doc="lower bound of the beta2 estimate")
    coulomb_max_nm: float = num(ge=0, le=10.0, default=10.0, doc="upper bound of the beta2 estimate")
    viscous_min_nm_s_rad: float = num(ge=0, le=10.0, default=0.0, doc="lower bound of the D estimate")
    viscous_max_nm_s_rad: float = num(ge=0, le=10.0, default=10.0, doc="upper bound of the D estimate")
    converged_sd_rel: float = num(gt=0, le=1.0, default=0.05,
                                  doc="converged (event ADAPT_CONVERGED) once both 1-sigma are below this "
                                      "fraction of their estimates")
    on_fault: str = choice("hold", "reset", default="hold",
                           doc="a tach rejection or a disabled drive: hold the estimates, or reset them to "
                               "the configured values")

    def validate(self, path: str) -> None:
        if not self.coulomb_min_nm <= self.coulomb_max_nm:
            raise ConfigError(f"{path}.coulomb_min_nm: must be <= coulomb_max_nm = {self.coulomb_max_nm:g}, "
                              f"got {self.coulomb_min_nm:g}")
        if not self.viscous_min_nm_s_rad <= self.viscous_max_nm_s_rad:
            raise ConfigError(f"{path}.viscous_min_nm_s_rad: must be <= viscous_max_nm_s_rad = "
                              f"{self.viscous_max_nm_s_rad:g}, got {self.viscous_min_nm_s_rad:g}")


@dataclass(frozen=True)
class CompensationParams:
    """Friction compensation (the paper's offset + dither, plus feed-forwards)."""

    wheels: tuple = flags(3, doc="per wheel: compensation on")
    viscous_ff: bool = flag(doc="add D_est * w_meas at every rate")
    viscous_nm_s_rad: float = num(ge=0, le=10.0, doc="D_est, as wheel.viscous_nm_s_rad")
    coulomb_ff: bool = flag(doc="add coulomb_nm*sign(w_meas) outside the window")
    coulomb_nm: float = num(ge=0, le=10.0, doc="beta2_est, at most 10 N-m as wheel.beta2_nm")
    offset: bool = flag(doc="add offset_nm * sign inside the window (C1)")
    offset_nm: float = num(ge=0, le=10.0, doc="C1, at most 10 N-m")
    window_rad_s: float = num(gt=0, ge=1e-9, le=1e4, doc="window half-width: active while |w_meas| < window; "
                                                         "1e-9 to 1e4 rad/s")
    rate_estimator: bool = flag(doc="estimate the rate inside the window for the viscous feed-forward")
    sign_rule: str = choice("command", "last_nonzero", "sign_bit", "estimate",
                            doc="sign of the offset while the tach reads within the window")
    dither: bool = flag(doc="add C2 sin(gamma t) inside the window")
    dither_amplitude_nm: float = num(ge=0, le=10.0, doc="C2, at most 10 N-m")
    dither_freq_rad_s: float = num(gt=0, ge=1e-3, le=1e5, doc="gamma, 1e-3 to 1e5 rad/s")
    dither_placement: str = choice("electronics", "fsw")
    adaptive: AdaptiveParams = table(AdaptiveParams, doc="in-flight friction estimation (optional)")

    def validate(self, path: str) -> None:
        a = self.adaptive
        if not a.enabled:
            return
        where = f"{path}.adaptive"
        if not self.coulomb_nm > 0.0:
            raise ConfigError(f"{where}.enabled: needs {path}.coulomb_nm > 0 (the starting beta2 estimate, and "
                              f"the offset's ratio offset_nm / coulomb_nm), got {self.coulomb_nm:g}")
        if not a.coulomb_min_nm <= self.coulomb_nm <= a.coulomb_max_nm:
            raise ConfigError(f"{where}: {path}.coulomb_nm = {self.coulomb_nm:g} must be within coulomb_min_nm.."
                              f"coulomb_max_nm = [{a.coulomb_min_nm:g}, {a.coulomb_max_nm:g}]")
        if not a.viscous_min_nm_s_rad <= self.viscous_nm_s_rad <= a.viscous_max_nm_s_rad:
            raise ConfigError(f"{where}: {path}.viscous_nm_s_rad = {self.viscous_nm_s_rad:g} must be within "
                              f"viscous_min_nm_s_rad..viscous_max_nm_s_rad = [{a.viscous_min_nm_s_rad:g}, "
                              f"{a.viscous_max_nm_s_rad:g}]")
        if not a.min_rate_rad_s >= self.window_rad_s:
            raise ConfigError(f"{where}.min_rate_rad_s: must be >= {path}.window_rad_s = {self.window_rad_s:g} "
                              f"(never learn inside the zero-rate window), got {a.min_rate_rad_s:g}")


@dataclass(frozen=True)
class PlantParams:
    dt_s: float = num(gt=0, ge=1e-6, le=0.05,
                      doc="fixed RK4 step of the plant; >= 1 us (no modelled dynamics is that fast, and "
                          "a shorter step only makes a run take days); also bounded by the wheel's "
                          "stiffness (check_plant_step)")


@dataclass(frozen=True)
class SensorParams:
    attitude_noise_rad: float = num(ge=0, le=1.0, doc="1-sigma attitude sensor noise, at most 1 rad")
    rate_noise_rad_s: float = num(ge=0, le=1.0, doc="1-sigma rate sensor noise, at most 1 rad/s")
    attitude_quantum_rad: float = num(ge=0, le=1.0, doc="0 = no quantization; at most 1 rad")
    tach_noise_rad_s: float = num(ge=0, le=1e3, doc="Gaussian rate noise before the tach quantizes (0 = off); "
                                                    "at most 1e3 rad/s")
    seed: int = integer(ge=0, le=2 ** 63 - 1)


@dataclass(frozen=True)
class ScenarioParams:
    duration_s: float = num(gt=0, le=1e7, doc="run length; at least one control cycle (1/controller.rate_hz), "
                                              "at most 1e7 s (116 days of simulated flight)")
    t0_s: float = num(ge=0, le=1e9, doc="mission time of the first cycle (<= 1e9 s, 32 years, so a "
                                        "cycle's time keeps sub-microsecond resolution)")
    wheel_speed_rpm: tuple = vec(3, doc="initial wheel speeds (yaw, roll, pitch); within +/- wheel.max_speed_rpm")
    initial_attitude_error_rad: tuple = vec(3, ge=-math.pi, le=math.pi, doc="per axis, within +/- pi rad")
    initial_rate_error_rad_s: tuple = vec(3, ge=-10.0, le=10.0, doc="per axis, within +/- 10 rad/s")


SECTIONS: dict[str, type] = {
    "wheel": WheelParams,
    "tach": TachParams,
    "vehicle": VehicleParams,
    "controller": ControllerParams,
    "compensation": CompensationParams,
    "plant": PlantParams,
    "sensors": SensorParams,
    "scenario": ScenarioParams,
}


@dataclass(frozen=True)
class Config:
    wheel: WheelParams
    tach: TachParams
    vehicle: VehicleParams
    controller: ControllerParams
    compensation: CompensationParams
    plant: PlantParams
    sensors: SensorParams
    scenario: ScenarioParams
    cases: dict          # name -> compensation overrides (validated: each yields a valid table)
    raw: dict            # the merged mapping this was built from (for logging and hashing)

    @property
    def hash(self) -> str:
        return config_hash(self.raw)

    def tach_format(self):
        from rwdither.fsw.interfaces import TachFormat
        return TachFormat(self.tach.magnitude_bits, self.tach.full_scale_rpm * RPM, self.tach.quantization)

    def with_case(self, name: str) -> Config:
        """The config with case ``name``'s overrides applied (any section may be overridden)."""
        if name not in self.cases:
            raise ConfigError(f"case {name!r}: unknown (known: {', '.join(self.cases)})")
        raw = copy.deepcopy(self.raw)
        raw.pop("cases", None)
        merged = deep_merge(raw, self.cases[name])
        merged["cases"] = self.raw.get("cases", {})
        return from_mapping(merged)

    def with_overrides(self, overrides: Mapping[str, Any]) -> Config:
        return from_mapping(deep_merge(copy.deepcopy(self.raw), overrides))


def deep_merge(base: dict, over: Mapping[str, Any]) -> dict:
    for k, v in over.items():
        if isinstance(v, Mapping) and isinstance(base.get(k), dict):
            deep_merge(base[k], v)
        else:
            base[k] = copy.deepcopy(v)
    return base


def config_hash(raw: Mapping[str, Any]) -> str:
    blob = json.dumps(raw, sort_keys=True, default=str).encode()
    return hashlib.sha256(blob).hexdigest()[:16]


#: RK4 is stable for a linear mode while |lambda| dt stays inside its stability region, which
#: reaches 2*sqrt(2) = 2.83 on the imaginary axis and 2.79 on the real one.
RK4_STABLE_LAMBDA_DT = 2.78
#: The plant's sub-step rule for the coulomb model (sim.kernels.COULOMB_H_LAMBDA: h * lambda <= 0.5)
#: and the most sub-steps per plant step a config may ask of it (a run then takes hours, not years).
COULOMB_H_LAMBDA = 0.5
MAX_COULOMB_SUBSTEPS = 10_000


def wheel_mode_rad_s(w: WheelParams) -> float:
    """Fastest linear rate of the wheel's friction dynamics, |lambda| max (rad/s).

    Dahl models: the roots of J l^2 + D l + k = 0 with the pre-sliding slope at its largest,
    k = beta1 (2 beta2)^2 = 4 sigma (a rest after a full reversal, y = -beta2 sgn w); the coulomb
    model has no spring, only the viscous pole D/J.
    """
    a = w.viscous_nm_s_rad / w.inertia_kg_m2
    if w.friction_model == "coulomb":
        return a
    b = 4.0 * w.rest_stiffness_nm_rad / w.inertia_kg_m2
    disc = a * a - 4.0 * b
    return math.sqrt(b) if disc < 0 else 0.5 * (a + math.sqrt(disc))


def _check_tables(t: Mapping[str, Any]) -> None:
    """Checks between sections (each message names the field that has to change)."""
    period = 1.0 / t["controller"].rate_hz
    if not t["scenario"].duration_s >= period:
        raise ConfigError(f"scenario.duration_s: must be at least one control cycle (1/controller.rate_hz "
                          f"= {period:g} s), got {t['scenario'].duration_s:g}")
    vmax = t["wheel"].max_speed_rpm
    for i, v in enumerate(t["scenario"].wheel_speed_rpm):
        if not abs(v) <= vmax:
            raise ConfigError(f"scenario.wheel_speed_rpm[{i}]: must be within +/- wheel.max_speed_rpm "
                              f"= {vmax:g}, got {v:g}")
    w = t["wheel"]
    if w.beta2_drift > 0.0 or w.viscous_drift > 0.0:
        # an ageing wheel's stiffest point is its end: check the plant step there
        w = dataclasses.replace(w, beta2_nm=w.beta2_nm * (1.0 + max(w.beta2_drift, 0.0)),
                                viscous_nm_s_rad=w.viscous_nm_s_rad * (1.0 + max(w.viscous_drift, 0.0)))
    lam = wheel_mode_rad_s(w)
    dt = t["plant"].dt_s
    if not lam * dt < RK4_STABLE_LAMBDA_DT:
        raise ConfigError(f"plant.dt_s: too long for the wheel's friction dynamics: dt * |lambda| = "
                          f"{dt:g} s * {lam:.4g} rad/s = {lam * dt:.3g} must be < {RK4_STABLE_LAMBDA_DT} "
                          f"(RK4 stability); use dt_s < {RK4_STABLE_LAMBDA_DT / lam:.3g}")
    v = t["vehicle"]
    mode = v.mode_frequency_rad_s
    if v.mode_frequency_basis == "fixed_base":      # the free vehicle's mode is faster: Om / sqrt(1 - sum d^2/I)
        s = sum(di * di / ii for di, ii in zip(v.mode_coupling_sqrt_kg_m2, v.inertia_kg_m2, strict=True))
        mode /= math.sqrt(1.0 - s)
    if not mode * dt < RK4_STABLE_LAMBDA_DT:
        raise ConfigError(f"plant.dt_s: too long for the vehicle's flexible mode: dt * w_mode = {dt:g} s * "
                          f"{mode:.4g} rad/s = {mode * dt:.3g} must be < {RK4_STABLE_LAMBDA_DT} (RK4 stability); "
                          f"use dt_s < {RK4_STABLE_LAMBDA_DT / mode:.3g} or a lower vehicle.mode_frequency_rad_s")
    if w.friction_model == "coulomb":
        # the plant sub-steps the coulomb model's stiff tanh (sim.kernels.substeps: h * lambda <= 0.5)
        stiff = (w.beta2_nm / w.coulomb_smoothing_rad_s + w.viscous_nm_s_rad) / w.inertia_kg_m2
        n_sub = dt * stiff / COULOMB_H_LAMBDA
        if not n_sub <= MAX_COULOMB_SUBSTEPS:
            room = MAX_COULOMB_SUBSTEPS * COULOMB_H_LAMBDA * w.inertia_kg_m2 / dt - w.viscous_nm_s_rad
            hint = f"use coulomb_smoothing_rad_s >= {w.beta2_nm / room:.3g}" if room > 0 else "use a shorter dt_s"
            raise ConfigError(f"wheel.coulomb_smoothing_rad_s: the coulomb model's tanh would take {n_sub:.3g} RK4 "
                              f"sub-steps per plant step (plant.dt_s {dt:g} s; at most {MAX_COULOMB_SUBSTEPS}); "
                              f"{hint}")


_CASE_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.\-]{0,63}")


def from_mapping(data: Any) -> Config:
    if not isinstance(data, Mapping):
        raise ConfigError("config: top level must be a mapping of sections")
    for k in data:
        if k not in SECTIONS and k != "cases":
            raise ConfigError(f"{key_text(k)}: unknown section (known: {', '.join(list(SECTIONS) + ['cases'])})")
    tables = {}
    for name, cls in SECTIONS.items():
        if name not in data:
            raise ConfigError(f"{name}: missing section")
        tables[name] = build_table(cls, data[name], name)
    _check_tables(tables)
    cases = data.get("cases", {}) or {}
    if not isinstance(cases, Mapping):
        raise ConfigError("cases: must be a mapping of case name -> overrides")
    base = {k: v for k, v in data.items() if k != "cases"}
    for cname, over in cases.items():
        if not isinstance(cname, str) or not _CASE_NAME.fullmatch(cname):
            raise ConfigError(f"cases.{key_text(cname)}: a case name must be a string of letters, digits, "
                              f"'_', '.', '-' (1-64, starting with a letter or digit), got {short_repr(cname)}")
        if not isinstance(over, Mapping):
            raise ConfigError(f"cases.{cname}: must be a mapping of section overrides")
        for sec in over:
            if sec not in SECTIONS:
                raise ConfigError(f"cases.{cname}.{key_text(sec)}: unknown section")
        merged = deep_merge(copy.deepcopy(base), over)
        try:
            case_tables = {sec: (build_table(SECTIONS[sec], merged[sec], sec) if sec in over else tables[sec])
                           for sec in SECTIONS}
            _check_tables(case_tables)
        except ConfigError as e:
            raise ConfigError(f"cases.{cname}.{e}") from None
    return Config(**tables, cases=dict(cases), raw=copy.deepcopy(dict(data)))


# --------------------------------------------------------------------------------------------
# YAML text
# --------------------------------------------------------------------------------------------

class _ConfigLoader(yaml.SafeLoader):
    """``yaml.SafeLoader`` that refuses anchors and aliases and deep nesting, and reads floats
    in the usual spellings (``1e-9``, ``1E5``, ``1.0e300``: YAML 1.1 wants ``1.0e-9``).

    An alias makes one node stand for a whole subtree, so nine levels of them are a few hundred
    bytes that expand to 10^9 values (an "alias bomb"); configs have no use for them. The depth
    limit keeps the recursive composer far from Python's recursion limit.
    """

    def __init__(self, stream: str) -> None:
        super().__init__(stream)
        self._depth = 0

    def compose_node(self, parent: Any, index: Any) -> Any:
        ev = self.peek_event()
        if isinstance(ev, yaml.AliasEvent) or getattr(ev, "anchor", None) is not None:
            raise yaml.MarkedYAMLError(problem="anchors and aliases (&name, *name) are not allowed in a config",
                                       problem_mark=ev.start_mark)
        self._depth += 1
        try:
            if self._depth > MAX_YAML_DEPTH:
                raise yaml.MarkedYAMLError(problem=f"nested deeper than {MAX_YAML_DEPTH} levels",
                                           problem_mark=ev.start_mark)
            return super().compose_node(parent, index)
        finally:
            self._depth -= 1


_FLOAT_RE = re.compile(r"""^[-+]?(?:[0-9][0-9_]*(?:\.[0-9_]*)?|\.[0-9][0-9_]*)[eE][-+]?[0-9]+$""")
_ConfigLoader.add_implicit_resolver("tag:yaml.org,2002:float", _FLOAT_RE, list("-+0123456789."))


def _yaml_error_text(e: Exception) -> str:
    if isinstance(e, yaml.MarkedYAMLError):
        what = " ".join(x for x in (e.context, e.problem) if x) or "syntax error"
        mark = e.problem_mark or e.context_mark
        where_ = f" (line {mark.line + 1}, column {mark.column + 1})" if mark is not None else ""
        return f"{_cut(what, 160)}{where_}"
    return _cut(f"{type(e).__name__}: {e}", 160)


def _cut(text_: str, limit: int) -> str:
    text_ = " ".join(str(text_).split())
    return text_ if len(text_) <= limit else text_[:limit - 3] + "..."


def load_yaml_text(text_: str, source: str = "<string>") -> Any:
    """Parse YAML text safely (``yaml.SafeLoader``, no anchors/aliases, at most
    ``MAX_YAML_BYTES`` and ``MAX_YAML_DEPTH``); any problem is one ``ConfigError`` line."""
    if len(text_) > MAX_YAML_BYTES or len(text_.encode("utf-8", "surrogatepass")) > MAX_YAML_BYTES:
        raise ConfigError(f"{source}: larger than {MAX_YAML_BYTES} bytes; not a config")
    loader = None
    try:
        loader = _ConfigLoader(text_)
        return loader.get_single_data()
    except yaml.YAMLError as e:
        raise ConfigError(f"{source}: not valid YAML: {_yaml_error_text(e)}") from None
    except (ValueError, OverflowError, TypeError, RecursionError) as e:
        # the safe constructor's own failures: a date like 2001-02-30, an int over Python's
        # str-conversion limit, ...
        raise ConfigError(f"{source}: not valid YAML: {_yaml_error_text(e)}") from None
    finally:
        if loader is not None:
            loader.dispose()


def read_text_file(path: str | Path, what: str = "config") -> str:
    """The UTF-8 text of a config-like file, or one ``ConfigError`` naming the file: missing, a
    directory, unreadable, over ``MAX_YAML_BYTES``, or not UTF-8 (naming the line)."""
    p = Path(path)
    try:
        if not p.exists():
            raise ConfigError(f"{p}: no such {what} file")
        if p.is_dir():
            raise ConfigError(f"{p}: is a directory, not a {what} file")
        with p.open("rb") as f:
            raw = f.read(MAX_YAML_BYTES + 1)
    except OSError as e:
        raise ConfigError(f"{p}: cannot read {what} file: {e.strerror or type(e).__name__}") from None
    if len(raw) > MAX_YAML_BYTES:
        raise ConfigError(f"{p}: larger than {MAX_YAML_BYTES} bytes; not a {what} file")
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError as e:
        line = raw[:e.start].count(b"\n") + 1
        raise ConfigError(f"{p}: line {line}: not UTF-8 text (byte {e.start}: {e.reason})") from None


def default_text() -> str:
    return resources.files("rwdither.configs").joinpath("paper.yaml").read_text()


@functools.lru_cache(maxsize=1)
def _paper_mapping_cached() -> Any:
    return load_yaml_text(default_text(), "configs/paper.yaml")


def paper_mapping() -> Any:
    """The embedded paper config as parsed YAML (a fresh copy: callers may change it)."""
    return copy.deepcopy(_paper_mapping_cached())


def load_yaml_file(path: str | Path, what: str = "config") -> Any:
    """The parsed YAML of a config-like file, or one ``ConfigError`` naming the file: missing,
    unreadable, binary (not UTF-8 text), too large or not valid YAML."""
    p = Path(path)
    return load_yaml_text(read_text_file(p, what), str(p))


def merge_base(data: Any, path: str | Path) -> Any:
    """A config file's mapping over the base it names (``base: paper`` or a file beside it, one
    level only); ``data`` as is when it names none."""
    p = Path(path)
    if not (isinstance(data, Mapping) and "base" in data):
        return data
    base_name = data["base"]
    rest = {k: v for k, v in data.items() if k != "base"}
    if base_name == "paper":
        base = paper_mapping()
    else:
        if not isinstance(base_name, str) or not base_name:
            raise ConfigError(f"{p}: base: must be 'paper' or a file name, got {short_repr(base_name)}")
        bp = (p.parent / base_name)
        try:
            found = bp.is_file()
        except (OSError, ValueError) as e:      # a name too long for the file system, a NUL byte
            why = getattr(e, "strerror", None) or type(e).__name__
            raise ConfigError(f"{p}: base: {short_repr(base_name)}: cannot be a config file ({why})") from None
        if not found:
            raise ConfigError(f"{p}: base: {short_repr(base_name)}: no such config file "
                              f"({short_repr(str(bp), 200)})")
        base = load_yaml_file(bp)
        if isinstance(base, Mapping) and "base" in base:
            raise ConfigError(f"{p}: base: {short_repr(base_name)} names a base itself (one level only)")
    if not isinstance(base, Mapping):
        raise ConfigError(f"{p}: base: {short_repr(base_name)} is not a mapping of sections")
    return deep_merge(dict(base), rest)


def load(path: str | Path | None = None) -> Config:
    """Load and validate a config file; ``None`` loads the embedded paper scenario."""
    if path is None:
        return from_mapping(paper_mapping())
    p = Path(path)
    # A config may name a base ("base: paper" or a path) and override parts of it.
    data = merge_base(load_yaml_file(p), p)
    try:
        return from_mapping(data)
    except ConfigError as e:
        raise ConfigError(f"{p}: {e}") from None


#: Float spellings a shell user types that YAML 1.1 reads as text ("1e-9", "inf"): on the
#: command line they are numbers (a field that wants finite values then says so).
_CLI_FLOAT = re.compile(r"[-+]?(?:(?:[0-9]+(?:\.[0-9]*)?|\.[0-9]+)(?:[eE][-+]?[0-9]+)?|inf|infinity|nan)",
                        re.IGNORECASE)


def _cli_scalar(val: str, source: str) -> Any:
    v = load_yaml_text(val, source)
    if isinstance(v, str) and _CLI_FLOAT.fullmatch(val.strip()):
        return float(val.strip())
    return v


def parse_set(items: list[str]) -> dict:
    """``["wheel.alpha=0.9", ...]`` -> nested override mapping (values parsed as YAML scalars;
    numbers also in the spellings ``1e-9``, ``1E5``, ``.5``, ``inf``)."""
    out: dict = {}
    for item in items:
        if "=" not in item:
            raise ConfigError(f"--set {short_repr(item)}: expected section.key=value")
        key, val = item.split("=", 1)
        parts = key.strip().split(".")
        if len(parts) < 2 or any(not p.strip() for p in parts):
            raise ConfigError(f"--set {short_repr(item)}: expected section.key=value")
        parts = [p.strip() for p in parts]
        d = out
        for i, part in enumerate(parts[:-1]):
            nxt = d.setdefault(part, {})
            if not isinstance(nxt, dict):
                raise ConfigError(f"--set {short_repr(key)}: {'.'.join(parts[:i + 1])} was already set to a value")
            d = nxt
        d[parts[-1]] = _cli_scalar(val, f"--set {short_repr(key.strip(), 60)}")
    return out


def to_dict(obj: Any) -> dict:
    return asdict(obj)
