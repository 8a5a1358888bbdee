"""Argument checks shared by the commands: output directories, log and config targets, numbers.

Each raises ``UsageError`` (exit code 2, one line on stderr) instead of letting a traceback out.
"""
from __future__ import annotations

import logging
import math
import os
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from pathlib import Path

from rwdither.fsw.errors import RwditherError


class UsageError(RwditherError, ValueError):
    """A command-line argument that cannot be used (exit code 2)."""


def _why(e: OSError) -> str:
    return e.strerror or type(e).__name__


def out_dir(path: str | os.PathLike, option: str = "--out") -> Path:
    """The output directory, created if missing; refused if it names a file or cannot be written."""
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise UsageError(f"{option}: {p} exists and is not a directory")
    try:
        p.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise UsageError(f"{option}: cannot create directory {p}: {_why(e)}") from e
    if not os.access(p, os.W_OK | os.X_OK):
        raise UsageError(f"{option}: directory {p} is not writable")
    return p


def _same(a: Path, b: Path) -> bool:
    try:
        return a.exists() and b.exists() and os.path.samefile(a, b)
    except OSError:
        return False


def output_file(path: str | os.PathLike, option: str, *, overwrite: bool = False,
                protect: Iterable[str | os.PathLike | None] = ()) -> Path:
    """A file the command is about to write at a path the user named: its directory is created if
    missing; refused if it is a directory, not a regular file (``/dev/null``), one of ``protect``
    (the command's own input, e.g. the config: never, even with ``--overwrite``), or exists and
    ``overwrite`` is false (a file is never clobbered by accident)."""
    p = Path(path)
    if not p.name or p.is_dir():
        raise UsageError(f"{option}: {path} is a directory; give a file path")
    for q in protect:
        if q is not None and _same(p, Path(q)):
            raise UsageError(f"{option}: {path} is the command's own input file; choose another path")
    if p.exists() or p.is_symlink():
        if not p.is_file():
            raise UsageError(f"{option}: {path} is not a regular file")
        if not overwrite:
            raise UsageError(f"{option}: {path} exists (pass --overwrite to replace it)")
    try:
        p.parent.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise UsageError(f"{option}: cannot create directory {p.parent}: {_why(e)}") from e
    if not os.access(p.parent, os.W_OK | os.X_OK):
        raise UsageError(f"{option}: directory {p.parent} is not writable")
    return p


def input_file(path: str | os.PathLike | None, what: str) -> None:
    """An input file named on the command line: it must exist and be a file (not a directory)."""
    if path is None:
        return
    p = Path(path)
    if p.is_dir():
        raise UsageError(f"{what}: {path} is a directory; give a file")
    if not p.exists():
        raise UsageError(f"{what}: {path} does not exist")


def number(value: float | None, option: str, *, lo: float | None = None, hi: float | None = None,
           lo_open: bool = False, allow_none: bool = True) -> float | None:
    """A finite number within [lo, hi] (``lo_open``: strictly above lo)."""
    if value is None:
        if allow_none:
            return None
        raise UsageError(f"{option}: a value is required")
    v = float(value)
    ok = math.isfinite(v) and (lo is None or (v > lo if lo_open else v >= lo)) and (hi is None or v <= hi)
    if not ok:
        rng = []
        if lo is not None:
            rng.append(f"{'>' if lo_open else '>='} {lo:g}")
        if hi is not None:
            rng.append(f"<= {hi:g}")
        raise UsageError(f"{option}: must be a finite number {' and '.join(rng)}, got {value!r}".replace("'", ""))
    return v


def json_safe(obj):
    """``obj`` with every non-finite float as None and numpy scalars as Python numbers: what
    ``json.dumps(..., allow_nan=False)`` accepts (``--json`` output is always valid JSON)."""
    if isinstance(obj, dict):
        return {str(k): json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    if isinstance(obj, bool) or obj is None or isinstance(obj, (str, int)):
        return obj
    try:
        f = float(obj)
    except (TypeError, ValueError):
        return str(obj)
    if hasattr(obj, "dtype") and getattr(obj.dtype, "kind", "") in "iub":
        return int(obj)
    return f if math.isfinite(f) else None


def dumps(obj, **kw) -> str:
    import json
    return json.dumps(json_safe(obj), allow_nan=False, **kw)


def fmt_value(v) -> str:
    """A number for a table: 4 significant digits (no float noise), ints as they are."""
    if isinstance(v, bool) or v is None:
        return "-" if v is None else ("yes" if v else "no")
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if not math.isfinite(v):
            return "-"
        return f"{v:.4g}" if v != 0 else "0"
    if isinstance(v, (list, tuple)):
        return ", ".join(fmt_value(x) for x in v) or "-"
    return str(v)


class _Held(logging.Handler):
    def __init__(self, level: int) -> None:
        super().__init__(level)
        self.records: list[logging.LogRecord] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.records.append(record)


@contextmanager
def held_log_records(level: int = logging.WARNING) -> Iterator[list[logging.LogRecord]]:
    """Hold back the log records of a block (the caller reports the same thing in its own line, or
    re-emits them with ``release``); records below ``level`` go on as before."""
    h = _Held(level)
    root = logging.getLogger()
    root.addHandler(h)
    try:
        yield h.records
    finally:
        root.removeHandler(h)


def release(records: list[logging.LogRecord]) -> None:
    """Emit held records as if they had not been held."""
    for r in records:
        logging.getLogger(r.name).handle(r)


def sensor_kind_arg(text: str) -> str:
    """argparse ``type=`` for ``--sensor KIND`` (the kinds ``harness.sensors`` registers)."""
    import argparse

    from rwdither.harness.sensors import KINDS
    if text not in KINDS:
        raise argparse.ArgumentTypeError(f"sensor kind {text!r} is not available (kinds: {', '.join(KINDS)})")
    return text


PLANT_SET_HELP = ("the emulated wheel differs from the flight config: override its wheel table, e.g. "
                  "--plant-set wheel.beta2_nm=0.0168 (repeatable; wheel.* only; the flight code keeps its config)")

