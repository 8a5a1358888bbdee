"""``rwdither emulate``: the bench hardware, emulated, for trying the bench without hardware.

The command line; the emulators and their composition are in ``rwdither.harness.emulate``.
"""
from __future__ import annotations

import argparse

from rwdither.harness import sensors, wheels
from rwdither.harness.emulate import (  # noqa: F401
    SERIAL_BAUDRATE,
    SlcanBridge,
    baudrate_value,
    bench_config,
    describe_fault,
    fault_spec,
    run,
    serial_link_settings,
)
from rwdither.tools.cliutil import PLANT_SET_HELP, sensor_kind_arg


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "emulate", help="emulate the bench hardware (CAN wheel drive behind an SLCAN pty, torque sensor pty)",
        description="Emulate the bench: a CiA 402 wheel drive behind an SLCAN adapter on a pty "
                    "(or an NSP serial wheel) and a reaction-torque sensor on a second pty.")
    p.add_argument("--wheel-bus", choices=("can", "serial"), default=None,
                   help="the wheel's bus (default: the bus of --wheel, else can)")
    p.add_argument("--wheel", default=None, metavar="PROFILE",
                   help=f"the wheel product to emulate (default: rw4-12 on serial, cia402 on can): "
                        f"{wheels.help_text()}")
    p.add_argument("--node-id", type=int, default=None,
                   help="CANopen node id of the drive (default 5; oresat: 0x3C = 60)")
    p.add_argument("--cycle-hz", type=float, default=100.0, help="drive period until the master sets 0x1006")
    p.add_argument("--rate-rpm", type=float, default=0.0, help="initial wheel speed")
    p.add_argument("--config", default=None, help="config file for the wheel table (default: embedded paper)")
    p.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                   help="override a config value, e.g. --set wheel.alpha=0.9")
    p.add_argument("--plant-set", action="append", default=[], metavar="wheel.KEY=VALUE", help=PLANT_SET_HELP)
    p.add_argument("--baudrate", type=parse_baudrate, default=None, metavar="N",
                   help=f"serial wheel: link rate for the reply timing and the written config "
                        f"(default {SERIAL_BAUDRATE})")
    p.add_argument("--fault", type=parse_fault, action="append", default=[], metavar="KIND[:NAME=VALUE...]",
                   help="serial wheel: inject a fault (repeatable). KIND: drop, corrupt_crc, delay, nack, stuck; "
                        "NAME: start_s, end_s (s since start), count, delay_s, commands (comma separated), "
                        "e.g. --fault delay:0.03 --fault nack:start_s=5:count=3 --fault stuck:start_s=10")
    p.add_argument("--eds", default=None, metavar="FILE",
                   help="CAN wheel: the drive's EDS; the emulated drive presents it with its defaults")
    p.add_argument("--sensor", type=sensor_kind_arg, default=sensors.DEFAULT_KIND, metavar="KIND",
                   help=f"the torque sensor's kind: {', '.join(sensors.names())} (default {sensors.DEFAULT_KIND})")
    p.add_argument("--write-config", default=None, metavar="FILE", help="write a bench config that connects here")
    p.add_argument("--duration", type=float, default=0.0,
                   help="stop after this many seconds (0 = until Ctrl-C or SIGTERM; the ptys close with it)")
    p.add_argument("-v", "--verbose", action="store_true")
    p.set_defaults(func=main)


def main(args) -> int:
    """Check the arguments before anything starts (one line and exit 2), then emulate."""
    from rwdither.tools.cliutil import UsageError, input_file, number, output_file
    resolve_wheel(args)
    if args.node_id is None:
        args.node_id = 0x3C if args.wheel == "oresat" else 5
    number(args.cycle_hz, "--cycle-hz", lo=0.0, lo_open=True, hi=10000.0)
    number(args.rate_rpm, "--rate-rpm", lo=-20000.0, hi=20000.0)
    number(args.duration, "--duration", lo=0.0, hi=1e7)
    if not 1 <= args.node_id <= 127:
        raise UsageError(f"--node-id: a CANopen node id is 1..127, got {args.node_id}")
    input_file(args.config, "--config")
    input_file(getattr(args, "eds", None), "--eds")
    if getattr(args, "eds", None) and args.wheel == "oresat":
        from rwdither.drivers.oresat_wheel import load_oresat_eds
        load_oresat_eds(args.eds, args.node_id)   # EdsError: one line naming the file, exit 2
    elif getattr(args, "eds", None) and args.wheel_bus == "can":
        from rwdither.drivers.cia402 import load_eds
        load_eds(args.eds, args.node_id)          # EdsError: one line naming the file, exit 2
    if args.write_config:
        # the bench config of the previous emulator run is replaced: its pty paths are stale
        output_file(args.write_config, "--write-config", overwrite=True, protect=[args.config])
    return run(args)


def parse_baudrate(text: str) -> int:
    """argparse ``type=`` for ``--baudrate`` (``harness.emulate.baudrate_value``)."""
    try:
        return baudrate_value(text)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def parse_fault(token: str):
    """argparse ``type=`` for ``--fault KIND[:NAME=VALUE...]`` (``harness.emulate.fault_spec``)."""
    try:
        return fault_spec(token)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def resolve_wheel(args) -> None:
    """``--wheel`` and ``--wheel-bus`` made one choice: ``args.wheel_bus`` the bus, ``args.wheel``
    the profile on it (a profile of the other bus than ``--wheel-bus`` names: one line, exit 2)."""
    name = getattr(args, "wheel", None)
    if args.wheel_bus is None:
        args.wheel_bus = wheels.bus_of(name) if name in wheels.PROFILES else "can"
    args.wheel = wheels.profile(name, args.wheel_bus, "--wheel")
