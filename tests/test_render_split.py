"""tools.plots.render: this process's own work (``first``) runs while the child draws and counts on
its side of the split; an error in it ends the child; the objects held before the fork are left
out of the collector's passes on both sides while they draw, and given back after."""
from __future__ import annotations

import gc
import multiprocessing as mp
import os
import sys

import pytest
from rwdither.tools import plots

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="render forks on Linux only")


def _who(_k: int) -> tuple[int, int]:
    return os.getpid(), gc.get_freeze_count()


def test_render_first_runs_here_while_the_child_draws_and_takes_its_share_of_the_split():
    seen: list = []
    tasks = [(1.0, _who, (k,)) for k in range(4)]
    out = plots.render(tasks, workers=2, first=(10.0, lambda: seen.append(len(mp.active_children()))))
    assert seen == [1]                                   # called once, the child drawing meanwhile
    assert {pid for pid, _ in out} == {out[0][0]} != {os.getpid()}   # its cost left every task to the child
    three = tasks[:3]
    assert [pid for pid, _ in plots.render(three, workers=2)].count(os.getpid()) == 2
    pids = [pid for pid, _ in plots.render(three, workers=2, first=(1.0, lambda: None))]
    assert pids.count(os.getpid()) == 1                  # this side: first (1.0) and one task


def test_render_freezes_what_it_holds_while_both_draw_and_thaws_it_after():
    assert gc.get_freeze_count() == 0
    out = plots.render([(1.0, _who, (k,)) for k in range(2)], workers=2)
    assert len({pid for pid, _ in out}) == 2             # one task here, one in the child
    assert all(frozen > 0 for _, frozen in out)
    assert gc.get_freeze_count() == 0


def test_render_first_error_ends_the_child_and_comes_out_here():
    def boom() -> None:
        raise OSError(28, "No space left on device")
    with pytest.raises(OSError, match="No space left"):
        plots.render([(1.0, _who, (k,)) for k in range(3)], workers=2, first=(1.0, boom))
    assert not mp.active_children()
    assert gc.get_freeze_count() == 0
