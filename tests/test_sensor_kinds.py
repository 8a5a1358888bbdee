"""The sensor kinds (``harness.sensors``) in the bench: one registry, every kind through the same
rigs, CLI options and sensor-fault path.

Requirements exercised:
  SNK-001 the registry is the one list of kinds; an unknown kind is refused naming the known ones
  SNK-002 each kind's emulator comes with the config section that connects its driver, which loads
  SNK-003 a silent sensor of every kind is a bench fault within SENSOR_SILENT_CYCLES + 1 control
          cycles and ends in SAFE with zero torque (the native sensor's path)
  SNK-004 the zero-crossing HIL run on each kind has 0 faults and reproduces ``rwdither sim``
  SNK-005 ``rwdither emulate --sensor KIND --write-config`` writes a section the bench loads
"""
from __future__ import annotations

import json
import threading

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from rwdither.fsw import config
from rwdither.fsw.clock import SimClock
from rwdither.fsw.config import ConfigError
from rwdither.fsw.interfaces import Mode
from rwdither.harness import bench, sensors
from rwdither.harness.emulate import _start_torque_sensor, bench_config
from rwdither.harness.simulation import run
from rwdither.tools.cli import main

FLIGHT = config.load()
KINDS = ["native", "modbus", "ascii"]


def test_SNK_001_registry_lists_the_kinds_and_refuses_others(capsys):
    assert set(KINDS) <= set(sensors.names())
    assert sensors.split({"port": "x"})[0].name == "native"          # kind absent: native
    with pytest.raises(ConfigError, match=r"torque_sensor\.kind: sensor kind 'nope' is not available "
                                          r"\(kinds: native, modbus, ascii"):
        sensors.load({"kind": "nope", "port": "x"})
    with pytest.raises(ConfigError, match=r"torque_sensor\.baudrate"):
        sensors.load({"kind": "modbus", "port": "x", "baudrate": 5})
    with pytest.raises(ConfigError, match=r"torque_sensor: must be a mapping"):
        sensors.load(["port"])
    # the CLI options take their choices from the registry: a kind that is not registered is a usage error
    missing = "cia404" if "cia404" not in sensors.KINDS else "nope"
    for argv in (["bench", "--emulated", "can", "--sensor", missing], ["emulate", "--sensor", missing]):
        with pytest.raises(SystemExit) as ei:
            main(argv)
        assert ei.value.code == 2
        assert f"sensor kind {missing!r} is not available" in capsys.readouterr().err


def test_SNK_001_sensor_on_a_real_bench_comes_from_the_config(tmp_path, capsys):
    assert main(["bench", "--sensor", "modbus", "--out", str(tmp_path)]) == 2
    assert "--sensor: applies to --emulated" in capsys.readouterr().err


@settings(max_examples=200, deadline=None)
@given(st.dictionaries(st.sampled_from(["kind", "port", "baudrate", "scale", "poll_hz", "pattern", "register"]),
                       st.one_of(st.sampled_from(KINDS + ["x", ""]), st.integers(-5, 300_000),
                                 st.floats(allow_nan=True), st.text(max_size=6)), max_size=5))
def test_SNK_001_loader_property_any_section_loads_or_names_a_field(section):
    try:
        kind, params = sensors.load(section)
    except ConfigError as e:
        assert str(e).startswith("torque_sensor")
        return
    assert kind.name == section.get("kind", "native") and params.port.strip()


@pytest.mark.parametrize("kind", KINDS)
def test_SNK_002_each_emulator_comes_with_a_section_its_driver_loads(kind):
    value = [0.0125]
    emu = sensors.emulate(kind, sensors.EmulatorContext(source=lambda: value[0], rate_hz=100.0))
    try:
        k, params = sensors.load(emu.section)
        assert k.name == kind == emu.section["kind"]
        clock = SimClock(0.0)
        drv = sensors.build(emu.section, clock, threaded=False)
        drv.start()
        try:
            got = None
            for _ in range(200):                    # lockstep ticks until a reading arrives (pty latency)
                clock.advance(0.01)
                emu.device.emit_once(clock.now_s())
                got = drv.read_torque() or got
                if got is not None and drv.counters["frames"] >= 3:
                    break
            assert got is not None and got.torque_nm == pytest.approx(0.0125, abs=1e-6)
        finally:
            drv.stop()
    finally:
        emu.device.close()


@pytest.mark.parametrize("kind", KINDS)
def test_SNK_003_silent_sensor_of_each_kind_ends_in_zero_torque(kind):
    """The sensor goes silent mid-run: within SENSOR_SILENT_CYCLES + 1 control cycles (every emulated
    kind's stale_after_s is 5 drive ticks, 0.05 s, a quarter of a control period) the flight code is
    in SAFE, commanding zero torque with the drive disabled."""
    r = bench.EmulatedRig(FLIGHT, "can", sensor_kind=kind)
    r.start()
    try:
        loop = bench.BenchPhase(r, bench._phase_config(FLIGHT, "offset"))
        loop.run(1.0, lambda t, w: 0.02)
        assert loop.fsw.mode == Mode.CONTROL and loop.last_cmd.torque_nm > 0.0
        assert r.sensor.last_sample is not None and r.sensor.fault is None
        n0 = len(loop.records)
        r.sensor_device.go_silent()
        loop.run(1.0, lambda t, w: 0.02)
        safe_at = next(i for i, rec in enumerate(loop.records[n0:]) if rec["mode"] == int(Mode.SAFE))
        assert safe_at <= bench.BenchPhase.SENSOR_SILENT_CYCLES + 1
        assert loop.last_cmd.torque_nm == 0.0 and not loop.last_cmd.enable
        assert r.drive.applied_torque_nm == 0.0
        assert r.sensor.counters["timeouts"] == 1
    finally:
        r.close()


@pytest.fixture(scope="module")
def sim_offset_dither():
    """``rwdither sim --case offset_dither``: peak roll error 4.67 arcsec, stuck 2.2 s."""
    return run(FLIGHT.with_case("offset_dither"))[0].metrics


@pytest.mark.parametrize("kind", [k for k in KINDS if k != "native"])
def test_SNK_004_zero_crossing_on_each_kind_matches_the_simulation(kind, sim_offset_dither, tmp_path, capsys):
    """``rwdither bench --emulated can --sensor KIND --experiment zero-crossing --case offset_dither
    --json``, shortened to the 90 s around the crossing (hand-over at 700 s, as HIL-001, which is
    this run for the native kind, the rig's default: tests/test_bench.py): 0 faults,
    peak roll error within 10 % of the simulation's and stuck time within 3 s (HIL-001's tolerance:
    the bench's own parts, the 100 Hz drive cycle, the tach re-quantization and the sensor's
    sampling, move it; measured: native +2.0 %, modbus and ascii +2.6 %, both of which carry the
    torque at 1 uN-m resolution)."""
    rc = main(["bench", "--emulated", "can", "--sensor", kind, "--experiment", "zero-crossing", "--case",
               "offset_dither", "--duration", "90", "--json", "--out", str(tmp_path)])
    res = json.loads(capsys.readouterr().out)
    assert rc == 0 and res["faults"] == 0 and res["crossed"]
    ref = sim_offset_dither
    assert res["peak_roll_error_arcsec"] == pytest.approx(ref["peak_roll_error_arcsec"], rel=0.10)
    assert abs(res["stuck_s"] - ref["stuck_s"]) <= 3.0


@pytest.mark.parametrize("kind", KINDS)
def test_SNK_005_emulate_writes_a_section_the_bench_loads(kind, tmp_path):
    """``rwdither emulate --sensor KIND``'s sensor part: a real-time device and its config section,
    which the bench config carries and ``load_bench`` / the registry accept."""
    value = [0.01]
    dev, section = _start_torque_sensor(lambda: value[0], kind)
    try:
        assert section["kind"] == kind
        doc = bench_config("can", "/dev/null", section["port"], {"channel": "x"}, torque_section=section)
        assert doc["torque_sensor"] == section
        k, params = sensors.load(doc["torque_sensor"])
        assert k.name == kind
        # a threaded driver (what RealRig builds) reads the device in real time
        from rwdither.fsw.clock import MonotonicClock
        drv = sensors.build(section, MonotonicClock(), threaded=True)
        drv.start()
        try:
            done = threading.Event()
            for _ in range(300):
                if drv.counters["frames"] >= 5:
                    break
                done.wait(0.01)
            assert drv.counters["frames"] >= 5
            assert drv.last_sample.torque_nm == pytest.approx(0.01, abs=1e-6)
        finally:
            drv.stop()
    finally:
        dev.close()


def test_SNK_005_bench_in_real_time_against_the_emulator_process(tmp_path):
    """``rwdither emulate --wheel-bus serial --sensor modbus --write-config CFG`` and ``rwdither bench
    CFG`` as two processes in real time, as with hardware: the config names the kind, the bench's
    sensor reads the emulated one throughout a coastdown (0 faults, the reaction torque it logs is
    the friction torque of the coasting wheel, not zero). Modbus: the kind whose emulator has the
    most parts (pymodbus's server, the relay, the sampler); the others' real-time path is the
    in-process test above."""
    kind = "modbus"
    import subprocess
    import sys

    import numpy as np
    import yaml
    from emulator_proc import REPO, start_emulator
    from rwdither.ground.logs import read_log

    cfg = tmp_path / "bench.yaml"
    proc, lines = start_emulator(cfg, "--wheel-bus", "serial", "--sensor", kind, duration_s=60.0)
    try:
        assert any(ln.startswith(f"torque sensor ({kind}): /dev/") for ln in lines), lines
        doc = yaml.safe_load(cfg.read_text())
        assert doc["torque_sensor"]["kind"] == kind
        out = tmp_path / "out"
        r = subprocess.run([sys.executable, "-m", "rwdither.tools.cli", "bench", str(cfg), "--experiment",
                            "coastdown", "--duration", "3", "--rate", "3", "--json", "--out", str(out)],
                           capture_output=True, text=True, cwd=REPO, timeout=120)
    finally:
        proc.terminate()
        proc.communicate(timeout=15)
    assert r.returncode == 0, r.stderr
    m = json.loads(r.stdout)
    assert m["faults"] == 0 and m["cycles"] > 0
    hr = read_log(next(p["hr"] for p in m["phases"] if p["phase"] == "coast"))
    tr = np.asarray(hr["reaction_torque_nm"], dtype=float)
    assert len(tr) > 50 and np.all(np.isfinite(tr)) and np.median(np.abs(tr)) > 1e-4


def test_SNK_006_native_frames_fuzzed_10_5_every_bad_one_counted():
    """The native kind at the same fuzzing depth as the others: 10^5 mutated frames (bit flips, byte
    replacement, insertion, deletion, truncation; zeros inside a frame split it), each followed by a
    delimiter, through ``FrameDecoder``: no exception; every non-empty chunk is a frame or counted
    once under its cause; what is accepted is the original sample, but for CRC-16 coincidences."""
    import random

    from cobs import cobs
    from rwdither.drivers.torque_protocol import FrameDecoder, decode_packet, encode_sample
    rng = random.Random(404)
    good = encode_sample(7, 123456, 0.0125, 0)[:-1]          # the 15 encoded bytes, no delimiter
    golden = decode_packet(cobs.decode(good))
    dec = FrameDecoder(synced=True)
    chunks = 0
    accepted_changed = 0
    for i in range(100_000):
        f = bytearray(good)
        op = i % 5
        if op == 0:
            f[rng.randrange(len(f))] ^= 1 << rng.randrange(8)
        elif op == 1:
            f[rng.randrange(len(f))] = rng.randrange(256)
        elif op == 2:
            f.insert(rng.randrange(len(f) + 1), rng.randrange(256))
        elif op == 3:
            del f[rng.randrange(len(f))]
        else:
            f = f[:rng.randrange(len(f))]
        chunks += sum(1 for part in bytes(f).split(b"\x00") if part)
        for s in dec.feed(bytes(f) + b"\x00"):
            accepted_changed += s != golden        # the original recovered intact (e.g. from a chunk's tail) is fine
    c = dec.counters
    assert c["frames"] + c["crc_errors"] + c["bad_length"] + c["cobs_errors"] + c["bad_version"] == chunks
    assert c["crc_errors"] > 10_000 and c["bad_length"] > 10_000
    assert accepted_changed <= 10
