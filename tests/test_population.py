"""Compiled populations (backends.population): the same flight code as FlightLoop, bit for bit.

A batch flown compiled gives exactly what the cycle-by-cycle loop gives for it: every command and
status channel (the telemetry logs, byte for byte), every event, the truth the metrics read, and the
flight codes' final state; a log it writes replays with 0 differences (docs/requirements.md, SIM-POP).
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from rwdither.fsw import config
from rwdither.fsw.app import FlightSoftware, FlightTables
from rwdither.fsw.telemetry.checkpoints import CheckpointWriter
from rwdither.fsw.telemetry.events_log import EventLogWriter
from rwdither.fsw.telemetry.log import TelemetryLogWriter, make_meta
from rwdither.fsw.telemetry.recorder import LogSink, RecordSink, record_columns
from rwdither.harness import montecarlo as mc
from rwdither.harness import simulation as sim

ROOT = Path(__file__).resolve().parents[1]
TRUTH = ("t_s", "att_err_rad", "att_err_max_rad", "body_rate_rad_s", "wheel_rate_rad_s", "wheel_rate_mean_rad_s",
         "reaction_torque_mean_nm", "modal", "cmd_torque_nm")


def _cases() -> list[tuple[str, config.Config]]:
    out = []
    for name in ("paper.yaml", "robust.yaml"):
        base = config.load(str(ROOT / "configs" / name))
        for case in base.raw.get("cases") or {}:
            out.append((f"{name}:{case}", base.with_case(case)))
    return out


def _dispersed(n_each: int, seed: int = 7) -> list[tuple[str, config.Config]]:
    """``n_each`` draws of every embedded dispersion set, on the paper's offset_dither case (and the
    adaptive case for the sets that age the wheel)."""
    sets, _ = mc.embedded_sets()
    base = config.load()
    out = []
    for set_name, disp in sets.items():
        case = "adaptive" if set_name == "drift" else "offset_dither"
        raw = mc.case_raw(base, case)
        for k in range(n_each):
            spec = mc.RunSpec(case, k, raw, mc.draw(raw, disp, seed, k), mc.run_seed(seed, k))
            cfg = mc.run_config(spec)
            out.append((f"{set_name}[{k}]", cfg.with_overrides({"sensors": {"seed": spec.seed}})))
    return out


def _with(cfg: config.Config, duration_s: float, roll_rpm_scale: float = 1.0) -> config.Config:
    """``cfg`` run for ``duration_s``; the roll wheel starting at ``roll_rpm_scale`` of its speed (0.3:
    it reaches zero after about 220 s instead of 740 s, so a short run crosses)."""
    rpm = list(cfg.scenario.wheel_speed_rpm)
    rpm[1] *= roll_rpm_scale
    return cfg.with_overrides({"scenario": {"duration_s": duration_s, "wheel_speed_rpm": rpm}})


def _fly_logged(cfgs: list[config.Config], out: Path, compiled: bool, every: int = 700):
    """Run the batch with a log, an event log and checkpoints per vehicle -> (results, paths, fsw states)."""
    out.mkdir(parents=True, exist_ok=True)
    sinks, paths = [], []
    for i, c in enumerate(cfgs):
        p = out / f"v{i}.log.csv"
        w = TelemetryLogWriter(p, make_meta(c), record_columns(3), fsync_every=10_000)
        sinks.append(LogSink(w, 3, EventLogWriter(out / f"v{i}.events.csv"),
                             checkpoint_writer=CheckpointWriter(out / f"v{i}.checkpoints.jsonl", every=every)))
        paths.append(p)
    res = sim.run(cfgs, sinks=[[s] for s in sinks], compiled=compiled)
    for s in sinks:
        s.close()
    return res, paths


def _same_runs(a, b) -> None:
    for ra, rb in zip(a, b, strict=True):
        for f in TRUTH:
            assert np.array_equal(getattr(ra, f), getattr(rb, f)), f
        assert ra.events == rb.events
        ka = {k: v for k, v in ra.metrics.items() if k != "adaptive_series"}
        kb = {k: v for k, v in rb.metrics.items() if k != "adaptive_series"}
        assert json.dumps(ka, default=str) == json.dumps(kb, default=str)
        if "adaptive_series" in ra.metrics:
            assert np.array_equal(ra.metrics["adaptive_series"], rb.metrics["adaptive_series"])


def _same_files(pa: list[Path], pb: list[Path]) -> int:
    """The logs, event logs and checkpoints of two runs are the same bytes -> data rows compared."""
    rows = 0
    for a, b in zip(pa, pb, strict=True):
        for suffix in (".log.csv", ".events.csv", ".checkpoints.jsonl"):
            fa, fb = (p.with_name(p.name.replace(".log.csv", suffix)) for p in (a, b))
            assert fa.read_bytes() == fb.read_bytes(), fa.name
        rows += a.read_bytes().count(b"\n") - 3
    return rows


@pytest.fixture(scope="module")
def embedded_runs(tmp_path_factory):
    """Every case of the embedded configs and two draws of each dispersion set, 300 s (1,500 cycles
    each at 5 Hz) through the roll wheel's zero crossing, flown both ways with logs: one batch per
    shared rate."""
    named = [(n, _with(c, 300.0, 0.3)) for n, c in _cases() + _dispersed(2)]
    groups: dict[float, list] = {}
    for n, c in named:
        groups.setdefault(c.controller.rate_hz, []).append((n, c))
    d = tmp_path_factory.mktemp("pop")
    out = []
    for rate, group in groups.items():
        cfgs = [c for _, c in group]
        a, pa = _fly_logged(cfgs, d / f"c{rate}", compiled=True)
        b, pb = _fly_logged(cfgs, d / f"l{rate}", compiled=False)
        out.append(([n for n, _ in group], cfgs, a, b, pa, pb))
    return out


def test_SIM_POP_001_every_embedded_case_and_dispersion_sample_is_the_loop_bit_for_bit(embedded_runs):
    names = [n for g in embedded_runs for n in g[0]]
    assert {"paper.yaml:adaptive", "robust.yaml:robust", "drift[1]", "full[0]"} <= set(names)
    rows = 0
    for _, cfgs, a, b, pa, pb in embedded_runs:
        _same_runs(a, b)
        assert _same_files(pa, pb) == sum(round(300.0 * c.controller.rate_hz) for c in cfgs)
        rows += sum(round(300.0 * c.controller.rate_hz) for c in cfgs)
    assert rows > 20_000


def test_SIM_POP_002_the_compiled_logs_carry_windows_dither_and_the_estimator(embedded_runs):
    """The comparison above is not vacuous: the logs hold window entries, electronics and fsw dither,
    estimator updates and noisy sensors."""
    from rwdither.ground.logs import read_log
    seen = set()
    for _, cfgs, _, _, pa, _ in embedded_runs:
        for c, p in zip(cfgs, pa, strict=True):
            d = read_log(p).data
            if (d["in_window_1"] == 1).any():
                seen.add("window")
            if (d["dither_enabled_1"] == 1).any():
                seen.add("electronics dither")
            if (np.abs(d["dither_fsw_nm_1"]) > 0).any():
                seen.add("fsw dither")
            if (d["adapt_status_1"] == 1).any():
                seen.add("learning")
            if c.sensors.tach_noise_rad_s > 0:
                seen.add("tach noise")
    assert seen == {"window", "electronics dither", "fsw dither", "learning", "tach noise"}


def test_SIM_POP_003_a_compiled_log_replays_with_zero_differences(embedded_runs, tmp_path):
    names, _, _, _, pa, _ = embedded_runs[0]
    log = pa[names.index("paper.yaml:adaptive")]
    for jit in ("0", "1"):          # the replay flies the flight code in CPython: compiled or not, the same
        env = dict(os.environ, NUMBA_DISABLE_JIT=jit)
        out = subprocess.run([sys.executable, "-m", "rwdither.tools.cli", "replay", str(log), "--diff", "--json"],
                             capture_output=True, text=True, timeout=300, env=env)
        assert out.returncode == 0, out.stderr[-2000:]
        res = json.loads(out.stdout)
        assert res["differences"] == 0 and res["event_differences"] == 0 and res["cycles"] == 1500


def test_SIM_POP_004_the_flight_codes_end_in_the_loops_state():
    cfgs = [_with(c, 120.0) for _, c in _cases()[:5]]
    be_a = sim.SimulationBackend(cfgs)
    fa = [FlightSoftware(FlightTables.from_config(c), 3) for c in cfgs]
    from rwdither.backends import population
    population.fly(be_a, fa, [None] * len(cfgs), [c.compensation.adaptive.enabled for c in cfgs])
    loop, be_b = sim.simulation_loop(cfgs, [[] for _ in cfgs])
    loop.run(be_b.n_cycles)
    for x, y in zip(fa, loop.fsws, strict=True):
        assert x.snapshot() == y.snapshot()
        assert [type(v) for v in x.S] == [type(v) for v in y.S]
        assert x.events.counts == y.events.counts and x.events.total == y.events.total
    assert np.array_equal(be_a.sc.plant.x, be_b.sc.plant.x) and be_a.sc.seq == be_b.sc.seq
    assert be_a.clock.now_s() == be_b.clock.now_s()


def test_SIM_POP_005_run_chooses_the_loop_for_sinks_it_cannot_fly_compiled(tmp_path):
    cfg = _with(config.load().with_case("offset"), 4.0)
    assert sim.compilable(None) and sim.compilable([[]])
    assert not sim.compilable(None, keep_records=True) and not sim.compilable([[RecordSink(3)]])
    r = sim.run(cfg, keep_records=True)[0]            # kept records need the loop: it still runs
    assert len(r.records) == 20
    with pytest.raises(ValueError, match="compiled population"):
        sim.run(cfg, keep_records=True, compiled=True)


def test_SIM_POP_006_the_kernel_cache_is_keyed_on_the_flight_code_source(tmp_path, monkeypatch):
    from rwdither.backends import population
    a = population._sources_stamp()
    f = tmp_path / "cycle.py"
    f.write_text("x = 1\n")
    monkeypatch.setattr(population, "_DEPENDENCIES", [*population._DEPENDENCIES, f])
    b = population._sources_stamp()
    f.write_text("x = 2\n")
    assert len({a, b, population._sources_stamp()}) == 3
    deps = {str(p) for p in population._DEPENDENCIES}
    assert {str(ROOT / "fsw" / "cycle.py"), str(ROOT / "backends" / "population.py")} <= deps


def test_SIM_POP_007_without_compilation_the_same_functions_give_the_same_flight(tmp_path):
    """NUMBA_DISABLE_JIT=1: the population kernel runs as Python (the plant too) and still flies
    exactly what the loop flies."""
    code = (
        "import json, numpy as np\n"
        "from rwdither.fsw import config\n"
        "from rwdither.harness import simulation as sim\n"
        "base = config.load().with_overrides({'scenario': {'duration_s': 6.0}})\n"
        "cs = [base.with_case('adaptive'), base.with_case('offset_dither_fsw')]\n"
        "a = sim.run(cs, compiled=True)\n"
        "b = sim.run(cs, compiled=False)\n"
        "same = all(np.array_equal(getattr(x, f), getattr(y, f)) for x, y in zip(a, b) for f in "
        "('att_err_rad', 'wheel_rate_rad_s', 'cmd_torque_nm')) and [x.events for x in a] == [y.events for y in b]\n"
        "import numba; print(json.dumps({'same': bool(same), 'jit': not numba.config.DISABLE_JIT}))\n")
    env = dict(os.environ, NUMBA_DISABLE_JIT="1")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    assert json.loads(out.stdout.strip().splitlines()[-1]) == {"same": True, "jit": False}


def _one_log(tmp_path, cfg):
    w = TelemetryLogWriter(tmp_path / "a.log.csv", make_meta(cfg), record_columns(3), fsync_every=10_000)
    return LogSink(w, 3, EventLogWriter(tmp_path / "a.events.csv"),
                   checkpoint_writer=CheckpointWriter(tmp_path / "a.checkpoints.jsonl", every=400))


def test_SIM_POP_008_a_log_that_fails_on_its_writer_thread_stops_the_run_with_its_error(tmp_path, monkeypatch):
    """The logs are written on a thread of their own while the kernel flies on: a write error still
    reaches the caller (the run stops with it), and the log ends with the rows before the failed
    block, no gap and nothing after it."""
    cfg = _with(config.load().with_case("offset_dither"), 1200.0)       # 6,000 ticks: blocks of 400
    sink = _one_log(tmp_path, cfg)
    real = TelemetryLogWriter.write_encoded
    calls = []

    def failing(self, data, n_rows):
        calls.append(n_rows)
        if len(calls) == 2:
            raise OSError(28, "No space left on device")
        return real(self, data, n_rows)

    monkeypatch.setattr(TelemetryLogWriter, "write_encoded", failing)
    with pytest.raises(OSError, match="No space left"):
        sim.run(cfg, sinks=[[sink]])
    sink.close()
    from rwdither.ground.logs import read_log
    log = read_log(tmp_path / "a.log.csv")
    assert len(calls) == 2 and len(log.data["cycle"]) == calls[0] == 400
    assert np.array_equal(log.data["cycle"], np.arange(400))


def test_SIM_POP_009_a_stop_between_chunks_leaves_every_row_flown_in_the_log(tmp_path):
    cfg = _with(config.load().with_case("offset_dither"), 1200.0)
    sink = _one_log(tmp_path, cfg)
    seen = []

    def stop(t_s, total_s):
        seen.append(t_s)
        if len(seen) == 3:
            raise KeyboardInterrupt
    with pytest.raises(KeyboardInterrupt):
        sim.run(cfg, sinks=[[sink]], progress=stop)
    sink.close()
    from rwdither.ground.logs import read_log
    log = read_log(tmp_path / "a.log.csv")
    flown = round(seen[-1] * cfg.controller.rate_hz)
    assert flown == 1200 and len(log.data["cycle"]) == flown and not log.truncated
    cps = (tmp_path / "a.checkpoints.jsonl").read_text().splitlines()[1:]      # after the magic line
    assert [json.loads(c)["record"] for c in cps] == [400, 800, 1200]
