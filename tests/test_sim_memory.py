"""The simulation's memory does not grow while it runs (truth streamed into arrays sized for the
scenario, records to their sinks): measured with tracemalloc over simulated cycles, after warm-up."""
import tracemalloc

from rwdither.fsw import config
from rwdither.harness.simulation import simulation_loop


def test_simulation_memory_flat_while_it_runs():
    cfg = config.load().with_case("offset_dither")
    loop, be = simulation_loop(cfg, keep_truth=True)
    for _ in range(200):
        loop.cycle()
    tracemalloc.start()
    try:
        before = tracemalloc.take_snapshot()
        n = 600
        for _ in range(n):
            loop.cycle()
        after = tracemalloc.take_snapshot()
    finally:
        tracemalloc.stop()
    grown = sum(d.size_diff for d in after.compare_to(before, "filename"))
    per_s = grown / (n / cfg.controller.rate_hz)
    assert per_s < 200.0, f"{per_s:.0f} B per simulated second"     # it was ~3 kB per vehicle
    rec = be.recorder()
    assert len(rec.t) == 800 and rec.data["cmd"].shape == (800, 1, 3)
