"""``rwdither`` command-line front end.

Each subcommand lives in its own module ``tools/<name>.py`` exposing ``register(subparsers)``,
which adds its parser and sets ``func`` (called with the parsed args, returns an exit code).
An error derived from ``RwditherError`` that a command raises ends it with one line on stderr,
``rwdither <command>: <message>``, and the error's ``exit_code`` (``rwdither.fsw.errors.ExitCode``).
A command whose parser sets ``quick_exit`` (``sim``), run from the command line, ends its process as
soon as it returns (``_quick_exit``).
"""
from __future__ import annotations

import argparse
import importlib
import sys
import time
from typing import NoReturn

from rwdither.fsw.config import ConfigError
from rwdither.fsw.errors import ExitCode, RwditherError

STARTED_S = time.monotonic()      # the command's wall time is reported from here (imports included)
if __name__ == "__main__":
    # ``python -m rwdither.tools.cli``: the commands' ``from rwdither.tools import cli`` finds this
    # module (its STARTED_S) rather than importing a second copy when the command starts
    sys.modules.setdefault("rwdither.tools.cli", sys.modules[__name__])

COMMANDS = ["sim", "sweep", "coastdown", "dither_map", "bench", "emulate", "replay", "identify", "montecarlo",
            "design", "export", "view"]


def _chosen_module(argv: list[str] | None) -> str | None:
    """The module of the command ``argv`` names (its first argument), None when it names none."""
    if not argv:
        return None
    return {m.replace("_", "-"): m for m in COMMANDS}.get(argv[0])


def package_version() -> str:
    """The installed package's version (pyproject.toml's ``version``)."""
    from importlib.metadata import PackageNotFoundError, version
    try:
        return version("rwdither")
    except PackageNotFoundError:          # pragma: no cover - run from a tree that was never installed
        return "unknown (not installed)"


def build_parser(argv: list[str] | None = None) -> argparse.ArgumentParser:
    """The ``rwdither`` parser. With ``argv`` naming a command, only that command's module is
    imported and registered (a replay does not pay for the simulation's JIT compiler, the bench
    drivers or the plotting); otherwise (``--help``, no command, an unknown one) all of them."""
    parser = argparse.ArgumentParser(
        prog="rwdither",
        description="Reaction wheel low-speed friction compensation with offset and dither "
                    "(Stetson 1993): simulation, bench, replay.")
    parser.add_argument("--version", action="version", version=f"rwdither {package_version()}",
                        help="print the package version and exit")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    chosen = _chosen_module(argv)
    for name in ([chosen] if chosen else COMMANDS):
        try:
            mod = importlib.import_module(f"rwdither.tools.{name}")
        except ModuleNotFoundError as e:
            if e.name == f"rwdither.tools.{name}":
                continue
            raise
        mod.register(sub)
    return parser


def _one_line(e: BaseException) -> str:
    text = " ".join(str(e).split("\n")).strip()
    return text or type(e).__name__


def _quick_exit(code: int) -> NoReturn:
    """End this process with ``code`` now: the atexit handlers run and stdout and stderr are
    flushed, the interpreter's own teardown is skipped (freeing every object and module one by one,
    the JIT compiler's and the plotting library's C++ state: ~0.5 s after a ``rwdither sim``, whose
    files are all written and closed by the time it returns)."""
    import atexit
    import os
    atexit._run_exitfuncs()
    for f in (sys.stdout, sys.stderr):
        try:
            f.flush()
        except (OSError, ValueError):     # a closed pipe, a closed stream: nothing more to say there
            pass
    os._exit(code)


def main(argv: list[str] | None = None) -> int:
    """Run one command; its return value, or the exit code of the error it raised (see ExitCode).
    ``argv`` None: this process's command line; a command that sets ``quick_exit`` then ends the
    process when it returns, with that code (``_quick_exit``), unless threads of its own still run."""
    parser = build_parser(sys.argv[1:] if argv is None else argv)
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return ExitCode.BAD_INPUT
    code = _run(args)
    if argv is None and getattr(args, "quick_exit", False) and not _other_threads():
        _quick_exit(code)
    return code


def _other_threads() -> bool:
    """Whether a thread other than this one, not a daemon, is running (the interpreter waits for it)."""
    import threading
    return any(t is not threading.current_thread() and not t.daemon and t.is_alive() for t in threading.enumerate())


def _run(args) -> int:
    try:
        return int(args.func(args) or ExitCode.SUCCESS)
    except ConfigError as e:
        print(f"rwdither {args.command}: config error: {_one_line(e)}", file=sys.stderr)
        return int(e.exit_code)
    except RwditherError as e:
        print(f"rwdither {args.command}: {_one_line(e)}", file=sys.stderr)
        return int(e.exit_code)
    except OSError as e:          # the file system said no (a full disk, a vanished directory, ...)
        where = f"{e.filename}: " if getattr(e, "filename", None) else ""
        print(f"rwdither {args.command}: {where}{e.strerror or _one_line(e)}", file=sys.stderr)
        return ExitCode.BAD_INPUT
    except KeyboardInterrupt:
        print(f"rwdither {args.command}: interrupted", file=sys.stderr)
        return ExitCode.INTERRUPTED


if __name__ == "__main__":
    sys.exit(main())
