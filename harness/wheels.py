"""Wheel profiles: one per real product family, each naming the bus it speaks on.

A profile is selected in the bench config (``serial_wheel.profile``, ``can.profile``) and on the
command line (``--wheel PROFILE`` for ``rwdither emulate`` and ``rwdither bench --emulated``). The
profile names the driver the bench builds and the emulator that speaks the same dialect byte for
byte around the Dahl wheel model (docs/wheels.md has one section per profile).

This module is the table of names. A serial profile's driver and emulator are reached through its
module ``harness/wheel_<profile>.py`` (``serial_module``; the functions every such module offers are
listed in ``harness/wheel_rwdither_nsp.py``); the CAN profiles are built by the CAN rigs themselves.
"""
from __future__ import annotations

import importlib
import importlib.util
from dataclasses import dataclass
from types import ModuleType

from rwdither.fsw.config import ConfigError


@dataclass(frozen=True)
class WheelProfile:
    name: str
    bus: str            # "serial" | "can"
    summary: str


PROFILES: dict[str, WheelProfile] = {p.name: p for p in (
    WheelProfile("rw4-12", "serial", "Rocket Lab (Sinclair) RW4-12, NSP per Software ICD E400281"),
    WheelProfile("nrwa-t6", "serial", "NewSpace Systems NRWA-T6, NSP per its ICD"),
    WheelProfile("rwdither-nsp", "serial", "this project's own NSP dialect (configs/nsp.yaml), for existing logs"),
    WheelProfile("cia402", "can", "a CiA 402 drive described by its EDS"),
    WheelProfile("oresat", "can", "the OreSat reaction wheel (CANopen, manufacturer objects 0x4000..)"),
)}

# the profile a bus gets when neither the config nor the command line names one
DEFAULT_PROFILE = {"serial": "rw4-12", "can": "cia402"}


def names(bus: str | None = None) -> list[str]:
    return [n for n, p in PROFILES.items() if bus is None or p.bus == bus]


def profile(name: str | None, bus: str, where: str = "--wheel") -> str:
    """``name`` checked for ``bus`` (None: the bus's default) -> the profile name; a ConfigError in
    one line naming the choices otherwise."""
    if name is None or name == "":
        return DEFAULT_PROFILE[bus]
    if not isinstance(name, str) or name not in PROFILES:
        raise ConfigError(f"{where}: unknown wheel profile {name!r} (known: {', '.join(PROFILES)})")
    p = PROFILES[name]
    if p.bus != bus:
        raise ConfigError(f"{where}: wheel profile {name!r} speaks {p.bus}, not {bus} "
                          f"({bus} profiles: {', '.join(names(bus))})")
    return name


def bus_of(name: str) -> str:
    """The bus the profile speaks on (``name`` must be a profile)."""
    return PROFILES[name].bus


def help_text() -> str:
    return "; ".join(f"{p.name} ({p.bus}): {p.summary}" for p in PROFILES.values())


def module_name(name: str) -> str:
    return "rwdither.harness.wheel_" + name.replace("-", "_")


def has_module(name: str) -> bool:
    return importlib.util.find_spec(module_name(name)) is not None


def serial_module(name: str) -> ModuleType:
    """The module of serial profile ``name`` (a ConfigError in one line when this build has none)."""
    if bus_of(name) != "serial":
        raise ConfigError(f"wheel profile {name}: not a serial profile")
    if not has_module(name):
        raise ConfigError(f"wheel profile {name}: no driver for it in this build")
    return importlib.import_module(module_name(name))


def plant_config(cfg, items: list[str]):
    """``--plant-set wheel.KEY=VALUE ...`` over the flight config ``cfg`` -> the plant's config (a
    ``fsw.config.Config``; the flight code keeps ``cfg``); a ConfigError in one line naming the option
    for a bad item or a section other than ``wheel``."""
    from rwdither.fsw.config import ConfigError, parse_set
    if not items:
        return cfg
    try:
        over = parse_set(items)
    except ConfigError as e:
        raise ConfigError("--plant-set" + str(e)[len("--set"):] if str(e).startswith("--set") else str(e)) from None
    other = sorted(k for k in over if k != "wheel")
    if other:
        raise ConfigError(f"--plant-set: only the emulated wheel's table (wheel.KEY) can differ, not {other[0]}.*")
    try:
        return cfg.with_overrides(over)
    except ConfigError as e:
        raise ConfigError(f"--plant-set: {e}") from None
