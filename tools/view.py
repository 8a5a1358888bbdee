"""``rwdither view LOG...``: recorded logs played through the live view's page in a browser.

Each LOG is a telemetry log (its high-rate log and event log beside it are played with it) or a
directory (every log in it: every phase of a bench run); pause, seek and speed on the page. Several
browsers can watch at once, each with its own position. ``--foxglove`` plays the log to Foxglove
instead (``rwdither.ground.foxglove``). Runs until Ctrl-C (or SIGTERM).
"""
from __future__ import annotations

import sys
import time

from rwdither.tools.cliutil import UsageError
from rwdither.tools.signals import stop_line, stop_signals

DEFAULT_PORT = 8770
DEFAULT_FOXGLOVE_PORT = 8765          # Foxglove's own (ground.foxglove.DEFAULT_PORT)


def port_arg(text: str) -> int:
    """A TCP port, 0 (any free port) .. 65535."""
    try:
        p = int(text)
    except ValueError:
        raise UsageError(f"port: expected a number 0..65535, got {text!r}") from None
    if not 0 <= p <= 65535:
        raise UsageError(f"port: expected a number 0..65535, got {p}")
    return p


def _port_type(text: str) -> int:
    import argparse
    try:
        return port_arg(text)
    except UsageError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def add_view_args(p, flag: str) -> None:
    """``--view [PORT]`` (``flag``) and ``--view-host`` (the bench's live view)."""
    p.add_argument(flag, nargs="?", type=_port_type, const=DEFAULT_PORT, default=None, metavar="PORT",
                   help=f"serve a live view of the run on http://127.0.0.1:PORT/ (default {DEFAULT_PORT}; 0: any "
                        "free port; the address is printed on stderr; read-only: docs/viewing.md)")
    p.add_argument(f"{flag}-host", default="127.0.0.1", metavar="HOST",
                   help="address the live view listens on (default 127.0.0.1; anything else lets other "
                        "machines watch, and is said on stderr)")


def is_loopback(host: str) -> bool:
    """Whether ``host`` is this machine only (127.0.0.0/8, ::1, localhost)."""
    import ipaddress
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def start_view(source, host: str, port: int, command: str):
    """A started ``ViewServer`` for ``source``; its address on stderr (loudly when not loopback).
    A port that cannot be bound is one line, exit 2."""
    from rwdither.ground.web.server import ViewServer
    try:
        srv = ViewServer(source, host, port).start()
    except OSError as e:
        raise UsageError(f"cannot serve the view on {host}:{port}: {e.strerror or e}") from e
    if not is_loopback(host):
        print(f"rwdither {command}: WARNING: the view listens on {host}, not on the loopback address: any "
              f"machine that reaches this one can watch this run (read-only)", file=sys.stderr)
    print(f"rwdither {command}: view at {srv.url}", file=sys.stderr, flush=True)
    return srv


def browser_view(rig, host: str, port: int, title: str):
    """The browser view of a bench run: a ``ground.live.LiveSink`` on ``rig.sinks`` (every phase made
    from now on publishes to it) and its server, started (its address on stderr). A port that cannot
    be bound closes the rig and raises ``UsageError``."""
    from rwdither.ground.live import LiveSink
    from rwdither.ground.web.server import LiveSource
    sink = LiveSink()
    try:
        srv = start_view(LiveSource(sink.feed, title), host, port, "bench")
    except BaseException:
        rig.close()
        raise
    rig.sinks = (*getattr(rig, "sinks", ()), sink)
    return srv


def register(sub) -> None:
    p = sub.add_parser("view", help="play recorded logs in a browser (strip charts; pause, seek, speed)",
                       description=__doc__.split("\n\n")[0])
    p.add_argument("logs", nargs="+", metavar="LOG",
                   help="telemetry log (with its .hr.csv and .events.csv beside it) or a directory of logs")
    p.add_argument("--port", type=_port_type, default=DEFAULT_PORT,
                   help=f"port on 127.0.0.1 (default {DEFAULT_PORT}; 0: any free port)")
    p.add_argument("--host", default="127.0.0.1", help="address to listen on (default 127.0.0.1)")
    p.add_argument("--speed", type=float, default=1.0, help="play speed the page starts at (default 1)")
    p.add_argument("--no-browser", action="store_true", help="do not open the system browser")
    p.add_argument("--foxglove", nargs="?", type=_port_type, const=DEFAULT_FOXGLOVE_PORT, default=None,
                   metavar="PORT", help="play to Foxglove on PORT instead "
                                        f"(default {DEFAULT_FOXGLOVE_PORT}; docs/viewing.md)")
    p.set_defaults(func=main)


def main(args) -> int:
    from rwdither.ground.web.player import MAX_SPEED, MIN_SPEED, LogSource, load_segments
    from rwdither.tools.cliutil import number
    number(args.speed, "--speed", lo=MIN_SPEED, hi=MAX_SPEED)
    if args.foxglove is not None:
        return _foxglove(args)
    segments = load_segments(args.logs)          # LogError: one line, exit 2
    title = segments[0].path if len(segments) == 1 else f"{len(segments)} logs"
    with stop_signals() as stop:
        srv = start_view(LogSource(segments, title, speed=args.speed), args.host, args.port, "view")
        try:
            if not args.no_browser:
                import webbrowser
                webbrowser.open(srv.url)
            while True:
                time.sleep(0.5)
                stop.check()
        except KeyboardInterrupt:
            print(stop_line("view", stop, "view closed"), file=sys.stderr)
            return int(stop.exit_code())
        finally:
            srv.close()


def _foxglove(args) -> int:
    from rwdither.ground.web.player import expand
    try:
        from rwdither.ground import foxglove
    except ImportError as e:
        raise UsageError(f"--foxglove: the Foxglove player is not available ({e})") from None
    with stop_signals() as stop:
        try:
            for path in expand(args.logs):
                def ready(url: str, p=path) -> None:
                    print(f"rwdither view: playing {p} to Foxglove at {url}", file=sys.stderr, flush=True)
                res = foxglove.play_log(str(path), args.host, args.foxglove, args.speed, on_ready=ready)
                print(f"rwdither view: {path}: {res.records} records, {sum(res.messages.values())} messages",
                      file=sys.stderr)
        except KeyboardInterrupt:
            print(stop_line("view", stop, "Foxglove player closed"), file=sys.stderr)
            return int(stop.exit_code())
    return 0
