"""``rwdither`` command-line front end.

Each subcommand lives in its own module ``tools/<name>.py`` exposing ``register(subparsers)``,
which adds its parser and sets ``func`` (called with the parsed args, returns an exit code).
"""
from __future__ import annotations

import argparse
import importlib
import sys

COMMANDS = ["sim", "sweep", "coastdown", "dither_map", "bench", "emulate", "replay", "identify"]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="rwdither",
        description="Reaction wheel low-speed friction compensation with offset and dither "
                    "(Stetson 1993): simulation, bench, replay.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMANDS:
        try:
            mod = importlib.import_module(f"rwdither.tools.{name}")
        except ModuleNotFoundError as e:
            if e.name == f"rwdither.tools.{name}":
                continue
            raise
        mod.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    from rwdither.fsw.config import ConfigError
    try:
        return int(args.func(args) or 0)
    except ConfigError as e:
        print(f"rwdither {args.command}: config error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"rwdither {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
