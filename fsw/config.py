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
import hashlib
import json
import math
from dataclasses import dataclass, field, fields, asdict
from importlib import resources
from pathlib import Path
from typing import Any, Mapping

import yaml

from rwdither.fsw.errors import ExitCode, RwditherError


class ConfigError(RwditherError, ValueError):
    """An invalid configuration; the message names the offending field."""

    exit_code = ExitCode.BAD_INPUT


def _spec(**kw: Any) -> dict[str, Any]:
    return {"spec": kw}


def num(*, gt: float | None = None, ge: float | None = None, lt: float | None = None,
        le: float | None = None, doc: str = "") -> Any:
    return field(metadata=_spec(kind="num", gt=gt, ge=ge, lt=lt, le=le, doc=doc))


def integer(*, ge: int | None = None, le: int | None = None, doc: str = "") -> Any:
    return field(metadata=_spec(kind="int", ge=ge, le=le, doc=doc))


def flag(doc: str = "") -> Any:
    return field(metadata=_spec(kind="bool", doc=doc))


def choice(*options: str, doc: str = "") -> Any:
    return field(metadata=_spec(kind="choice", options=options, doc=doc))


def vec(n: int, *, gt: float | None = None, ge: float | None = None, doc: str = "") -> Any:
    return field(metadata=_spec(kind="vec", n=n, gt=gt, ge=ge, doc=doc))


def flags(n: int, doc: str = "") -> Any:
    return field(metadata=_spec(kind="flags", n=n, doc=doc))


def text(doc: str = "") -> Any:
    return field(metadata=_spec(kind="str", doc=doc))


def _check_num(path: str, v: Any, s: Mapping[str, Any]) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ConfigError(f"{path}: must be a number, got {v!r}")
    v = float(v)
    if not math.isfinite(v):
        raise ConfigError(f"{path}: must be finite, got {v!r}")
    if s.get("gt") is not None and not v > s["gt"]:
        raise ConfigError(f"{path}: must be > {s['gt']}, got {v:g}")
    if s.get("ge") is not None and not v >= s["ge"]:
        raise ConfigError(f"{path}: must be >= {s['ge']}, got {v:g}")
    if s.get("lt") is not None and not v < s["lt"]:
        raise ConfigError(f"{path}: must be < {s['lt']}, got {v:g}")
    if s.get("le") is not None and not v <= s["le"]:
        raise ConfigError(f"{path}: must be <= {s['le']}, got {v:g}")
    return v


def _check(path: str, v: Any, s: Mapping[str, Any]) -> Any:
    kind = s["kind"]
    if kind == "num":
        return _check_num(path, v, s)
    if kind == "int":
        if isinstance(v, bool) or not isinstance(v, int):
            raise ConfigError(f"{path}: must be an integer, got {v!r}")
        if s.get("ge") is not None and v < s["ge"]:
            raise ConfigError(f"{path}: must be >= {s['ge']}, got {v}")
        if s.get("le") is not None and v > s["le"]:
            raise ConfigError(f"{path}: must be <= {s['le']}, got {v}")
        return v
    if kind == "bool":
        if not isinstance(v, bool):
            raise ConfigError(f"{path}: must be true or false, got {v!r}")
        return v
    if kind == "choice":
        if v not in s["options"]:
            raise ConfigError(f"{path}: must be one of {', '.join(s['options'])}; got {v!r}")
        return v
    if kind == "str":
        if not isinstance(v, str):
            raise ConfigError(f"{path}: must be a string, got {v!r}")
        return v
    if kind in ("vec", "flags"):
        n = s["n"]
        if not isinstance(v, (list, tuple)) or len(v) != n:
            raise ConfigError(f"{path}: must be a list of {n} values, got {v!r}")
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
            raise ConfigError(f"{path}.{k}: unknown key (known: {', '.join(sorted(known))})")
    kwargs = {}
    for name, f in known.items():
        if name not in data:
            raise ConfigError(f"{path}.{name}: missing")
        kwargs[name] = _check(f"{path}.{name}", data[name], f.metadata["spec"])
    obj = cls(**kwargs)
    post = getattr(obj, "validate", None)
    if post is not None:
        post(path)
    return obj


# --------------------------------------------------------------------------------------------
# Tables
# --------------------------------------------------------------------------------------------

from rwdither.fsw.units import RAD_S_PER_RPM as RPM  # noqa: E402  (rpm -> rad/s)


@dataclass(frozen=True)
class WheelParams:
    """Reaction wheel plant (paper Table 1) and its drive electronics limits."""

    inertia_kg_m2: float = num(gt=0, doc="rotor inertia J")
    viscous_nm_s_rad: float = num(ge=0, doc="bearing viscous friction D")
    beta1_per_nm_rad: float = num(gt=0, doc="Dahl rest-slope parameter beta1")
    beta2_nm: float = num(gt=0, doc="coulomb friction beta2")
    alpha: float = num(ge=0, lt=1, doc="tanh smoothing: sgn(w) ~ tanh(w/(1-alpha))")
    signum_rate_unit: str = choice("rad_s", "rpm", doc="unit of w inside tanh(w/(1-alpha))")
    friction_model: str = choice("dahl", "dahl_literal", "coulomb",
                                 doc="dahl: sign-preserving Dahl; dahl_literal: Eq. 3 as printed; "
                                     "coulomb: beta2*tanh(w/coulomb_smoothing_rad_s) + viscous")
    coulomb_smoothing_rad_s: float = num(gt=0, doc=(
        "rate scale w_s of the coulomb model's beta2*tanh(w/w_s) (unused by the Dahl models). "
        "1e-4 rad/s (configs/paper.yaml) puts the zero-crossing times within 0.5 % of Basilisk's "
        "Coulomb wheel and within 1.5 % of the sharp-sign limit; 1e-3 leaves zero 6-15 % early "
        "(docs/physics.md, 'Coulomb option'). The plant sub-steps the stiff tanh itself."))
    motor_torque_limit_nm: float = num(gt=0, doc="motor torque capacity")
    max_speed_rpm: float = num(gt=0, doc="speed limit; the drive removes torque that would exceed it")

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
    full_scale_rpm: float = num(gt=0)
    quantization: str = choice("truncate", "round")


@dataclass(frozen=True)
class VehicleParams:
    """Spacecraft (paper Table 2)."""

    inertia_kg_m2: tuple = vec(3, gt=0, doc="principal inertias x (yaw), y (roll), z (pitch)")
    orbit_rate_rad_s: float = num(ge=0)
    mode_frequency_rad_s: float = num(gt=0, doc="flexible mode frequency")
    mode_frequency_basis: str = choice("free", "fixed_base",
                                       doc="free: the coupled vehicle oscillates at mode_frequency; "
                                           "fixed_base: it is the cantilever frequency in the modal equation")
    mode_damping: float = num(ge=0, lt=1)
    mode_coupling_sqrt_kg_m2: tuple = vec(3, doc="hybrid-coordinate coupling delta (x, y, z)")
    gravity_gradient: bool = flag()

    def validate(self, path: str) -> None:
        inertia = self.inertia_kg_m2
        d = self.mode_coupling_sqrt_kg_m2
        s = sum(di * di / ii for di, ii in zip(d, inertia))
        if s >= 1.0:
            raise ConfigError(f"{path}.mode_coupling_sqrt_kg_m2: coupling too large for the inertias "
                              f"(sum delta^2/I = {s:.3f} must be < 1)")


@dataclass(frozen=True)
class ControllerParams:
    """Three-axis attitude controller and flight-software limits."""

    rate_hz: float = num(ge=2, le=5, doc="control rate group frequency")
    bandwidth_rad_s: float = num(gt=0, doc="closed-loop natural frequency of each axis")
    damping_ratio: float = num(gt=0)
    integral_time_s: float = num(gt=0, doc="ki = kp / integral_time_s")
    gyroscopic_ff: bool = flag(doc="feed forward w x (I w + h)")
    torque_limit_nm: float = num(gt=0, doc="flight-software command limit per wheel")
    tach_timeout_s: float = num(gt=0, doc="a tach sample older than this is stale -> zero torque")
    command_delay: str = choice("none", "one_cycle",
                                doc="none: command computed from the t_k sample acts from t_k; "
                                    "one_cycle: it acts from t_(k+1)")


@dataclass(frozen=True)
class CompensationParams:
    """Friction compensation (the paper's offset + dither, plus feed-forwards)."""

    wheels: tuple = flags(3, doc="per wheel: compensation on")
    viscous_ff: bool = flag(doc="add D_est * w_meas at every rate")
    viscous_nm_s_rad: float = num(ge=0)
    coulomb_ff: bool = flag(doc="add coulomb_nm*sign(w_meas) outside the window")
    coulomb_nm: float = num(ge=0)
    offset: bool = flag(doc="add offset_nm * sign inside the window (C1)")
    offset_nm: float = num(ge=0)
    window_rad_s: float = num(gt=0, doc="window half-width: active while |w_meas| < window")
    rate_estimator: bool = flag(doc="estimate the rate inside the window for the viscous feed-forward")
    sign_rule: str = choice("command", "last_nonzero", "sign_bit", "estimate",
                            doc="sign of the offset while the tach reads within the window")
    dither: bool = flag(doc="add C2 sin(gamma t) inside the window")
    dither_amplitude_nm: float = num(ge=0)
    dither_freq_rad_s: float = num(gt=0)
    dither_placement: str = choice("electronics", "fsw")


@dataclass(frozen=True)
class PlantParams:
    dt_s: float = num(gt=0, le=0.05, doc="fixed RK4 step of the plant")


@dataclass(frozen=True)
class SensorParams:
    attitude_noise_rad: float = num(ge=0)
    rate_noise_rad_s: float = num(ge=0)
    attitude_quantum_rad: float = num(ge=0, doc="0 = no quantization")
    tach_noise_rad_s: float = num(ge=0, doc="Gaussian rate noise before the tach quantizes (0 = off)")
    seed: int = integer(ge=0)


@dataclass(frozen=True)
class ScenarioParams:
    duration_s: float = num(gt=0)
    t0_s: float = num(ge=0, doc="mission time of the first cycle")
    wheel_speed_rpm: tuple = vec(3, doc="initial wheel speeds (yaw, roll, pitch)")
    initial_attitude_error_rad: tuple = vec(3)
    initial_rate_error_rad_s: tuple = vec(3)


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

    def with_case(self, name: str) -> "Config":
        """The config with case ``name``'s overrides applied (any section may be overridden)."""
        if name not in self.cases:
            raise ConfigError(f"case {name!r}: unknown (known: {', '.join(self.cases)})")
        raw = copy.deepcopy(self.raw)
        raw.pop("cases", None)
        merged = deep_merge(raw, self.cases[name])
        merged["cases"] = self.raw.get("cases", {})
        return from_mapping(merged)

    def with_overrides(self, overrides: Mapping[str, Any]) -> "Config":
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


def from_mapping(data: Any) -> Config:
    if not isinstance(data, Mapping):
        raise ConfigError("config: top level must be a mapping of sections")
    for k in data:
        if k not in SECTIONS and k != "cases":
            raise ConfigError(f"{k}: unknown section (known: {', '.join(list(SECTIONS) + ['cases'])})")
    tables = {}
    for name, cls in SECTIONS.items():
        if name not in data:
            raise ConfigError(f"{name}: missing section")
        tables[name] = build_table(cls, data[name], name)
    cases = data.get("cases", {}) or {}
    if not isinstance(cases, Mapping):
        raise ConfigError("cases: must be a mapping of case name -> overrides")
    base = {k: v for k, v in data.items() if k != "cases"}
    for cname, over in cases.items():
        if not isinstance(over, Mapping):
            raise ConfigError(f"cases.{cname}: must be a mapping of section overrides")
        merged = deep_merge(copy.deepcopy(base), over)
        for sec in over:
            if sec not in SECTIONS:
                raise ConfigError(f"cases.{cname}.{sec}: unknown section")
            try:
                build_table(SECTIONS[sec], merged[sec], sec)
            except ConfigError as e:
                raise ConfigError(f"cases.{cname}.{e}") from None
    return Config(**tables, cases=dict(cases), raw=copy.deepcopy(dict(data)))


def load_yaml_text(text_: str, source: str = "<string>") -> Any:
    try:
        return yaml.safe_load(text_)
    except yaml.YAMLError as e:
        raise ConfigError(f"{source}: not valid YAML: {e}") from None


def default_text() -> str:
    return resources.files("rwdither.configs").joinpath("paper.yaml").read_text()


def load(path: str | Path | None = None) -> Config:
    """Load and validate a config file; ``None`` loads the embedded paper scenario."""
    if path is None:
        return from_mapping(load_yaml_text(default_text(), "configs/paper.yaml"))
    p = Path(path)
    if not p.exists():
        raise ConfigError(f"{p}: no such config file")
    data = load_yaml_text(p.read_text(), str(p))
    if isinstance(data, Mapping) and "base" in data:
        # A config may name a base ("base: paper" or a path) and override parts of it.
        base_name = data["base"]
        rest = {k: v for k, v in data.items() if k != "base"}
        if base_name == "paper":
            base = load_yaml_text(default_text(), "configs/paper.yaml")
        else:
            bp = (p.parent / str(base_name))
            if not bp.is_file():
                raise ConfigError(f"{p}: base: {base_name!r}: no such config file ({bp})")
            base = load_yaml_text(bp.read_text(), str(bp))
            if isinstance(base, Mapping) and "base" in base:
                raise ConfigError(f"{p}: base: {base_name!r} names a base itself (one level only)")
        if not isinstance(base, Mapping):
            raise ConfigError(f"{p}: base: {base_name!r} is not a mapping of sections")
        data = deep_merge(dict(base), rest)
    try:
        return from_mapping(data)
    except ConfigError as e:
        raise ConfigError(f"{p}: {e}") from None


def parse_set(items: list[str]) -> dict:
    """``["wheel.alpha=0.9", ...]`` -> nested override mapping (values parsed as YAML scalars)."""
    out: dict = {}
    for item in items:
        if "=" not in item:
            raise ConfigError(f"--set {item!r}: expected section.key=value")
        key, val = item.split("=", 1)
        parts = key.strip().split(".")
        d = out
        for part in parts[:-1]:
            d = d.setdefault(part, {})
        d[parts[-1]] = load_yaml_text(val, f"--set {key}")
    return out


def to_dict(obj: Any) -> dict:
    return asdict(obj)
