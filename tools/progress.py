"""Progress on stderr (tqdm), never on stdout: ``--json`` output stays one JSON document.

On a terminal a bar redrawn in place; redirected (a log file, CI) a plain line every few seconds,
so a long run is never silent.
"""
from __future__ import annotations

import sys
from typing import Any, TextIO

from tqdm import tqdm


class _Lines:
    """A file for tqdm that turns its in-place redraws into whole lines (for a non-terminal)."""

    def __init__(self, f: TextIO) -> None:
        self.f = f

    def write(self, s: str) -> None:
        s = s.replace("\r", "").rstrip("\n")
        if s.strip():
            self.f.write(s + "\n")

    def flush(self) -> None:
        self.f.flush()


class Progress:
    """``Progress(label, total)``; ``update_to(done, **status)``; ``close()`` (or use as a context).

    ``total`` None: a counter without a bar (a run whose end is not known in advance)."""

    def __init__(self, label: str, total: float | None, unit: str = "s", file: TextIO | None = None,
                 disable: bool = False, delay_s: float = 1.0) -> None:
        f = file if file is not None else sys.stderr
        tty = bool(getattr(f, "isatty", lambda: False)())
        self.bar = tqdm(total=total, desc=label, unit=unit, file=f if tty else _Lines(f),
                        mininterval=0.25 if tty else 5.0, maxinterval=5.0 if tty else 10.0, delay=delay_s,
                        dynamic_ncols=tty, ncols=None if tty else 160, ascii=not tty, leave=True,
                        disable=disable, bar_format=(
                            "{desc}: {percentage:3.0f}%|{bar}| {n:.0f}/{total:.0f} {unit} "
                            "[{elapsed}<{remaining}{postfix}]" if total is not None else
                            "{desc}: {n:.1f} {unit} [{elapsed}{postfix}]"))
        self._n = 0.0

    def update_to(self, done: float, **status: Any) -> None:
        if status:
            self.bar.set_postfix(status, refresh=False)
        if self.bar.total is not None:
            done = min(done, self.bar.total)
        step = done - self._n
        if step > 0:
            self._n = done
            self.bar.update(step)

    def __call__(self, done: float, total: float | None = None) -> None:
        """The ``progress(done_s, total_s)`` callback of ``harness.simulation.run``."""
        self.update_to(done)

    def close(self) -> None:
        self.bar.close()

    def __enter__(self) -> Progress:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()
