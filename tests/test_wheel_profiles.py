"""Wheel profiles (harness.wheels): the names, the bus each speaks on, and how a profile is chosen on
the command line and in the bench config."""
from __future__ import annotations

import argparse

import pytest
from rwdither.fsw.config import ConfigError
from rwdither.harness import wheels


def test_every_profile_names_its_bus_and_each_bus_has_a_default():
    assert set(wheels.names("serial")) == {"rw4-12", "nrwa-t6", "rwdither-nsp"}
    assert set(wheels.names("can")) == {"cia402", "oresat"}
    for bus, name in wheels.DEFAULT_PROFILE.items():
        assert wheels.bus_of(name) == bus


@pytest.mark.parametrize("name,bus,msg", [
    ("rw4-13", "serial", "unknown wheel profile 'rw4-13'"),
    ("oresat", "serial", "speaks can, not serial"),
    ("nrwa-t6", "can", "speaks serial, not can"),
])
def test_a_profile_of_the_wrong_bus_or_unknown_is_one_line(name, bus, msg):
    with pytest.raises(ConfigError, match=msg) as e:
        wheels.profile(name, bus, "serial_wheel.profile")
    assert "\n" not in str(e.value) and str(e.value).startswith("serial_wheel.profile:")


def test_emulate_wheel_option_picks_the_bus_and_refuses_a_contradiction():
    from rwdither.tools.emulate import resolve_wheel
    a = argparse.Namespace(wheel="oresat", wheel_bus=None)
    resolve_wheel(a)
    assert (a.wheel_bus, a.wheel) == ("can", "oresat")
    a = argparse.Namespace(wheel=None, wheel_bus="serial")
    resolve_wheel(a)
    assert a.wheel == wheels.DEFAULT_PROFILE["serial"]
    a = argparse.Namespace(wheel="rw4-12", wheel_bus="can")
    with pytest.raises(ConfigError, match="speaks serial, not can"):
        resolve_wheel(a)


def test_the_bench_config_names_its_profile_and_the_params_keep_it():
    from rwdither.drivers.canopen_wheel import can_params
    from rwdither.drivers.nsp_wheel import SerialWheelParams
    from rwdither.harness.emulate import bench_config
    doc = bench_config("serial", "/dev/pts/3", None, {}, torque_limit_nm=0.5, profile="rwdither-nsp")
    assert SerialWheelParams.from_mapping(doc["serial_wheel"]).profile == "rwdither-nsp"
    doc = bench_config("can", "/dev/pts/3", None, {"channel": "x"}, profile="cia402")
    assert can_params(doc["can"]).profile == "cia402"
    assert can_params({}).profile == wheels.DEFAULT_PROFILE["can"]


def test_a_real_bench_config_with_a_wrong_bus_profile_is_refused_before_any_device_opens(tmp_path):
    from rwdither.harness.bench import RealRig, load_bench
    p = tmp_path / "b.yaml"
    p.write_text("bench: {wheel_bus: serial}\nserial_wheel: {port: /dev/null, torque_limit_nm: 0.5, "
                 "profile: oresat}\n")
    with pytest.raises(ConfigError, match="serial_wheel.profile: wheel profile 'oresat' speaks can"):
        RealRig(load_bench(str(p)), tmp_path)


def test_plant_set_changes_the_emulated_wheel_only():
    """``--plant-set``: the emulated wheel's table differs from the flight config's; the flight
    config is untouched (the flight code keeps what it was designed with)."""
    from rwdither.fsw import config as cfgmod
    from rwdither.harness.bench import EmulatedRig
    flight = cfgmod.load()
    plant = wheels.plant_config(flight, ["wheel.beta2_nm=0.0168", "wheel.viscous_nm_s_rad=0.0072"])
    assert (plant.wheel.beta2_nm, plant.wheel.viscous_nm_s_rad) == (0.0168, 0.0072)
    assert (flight.wheel.beta2_nm, flight.wheel.viscous_nm_s_rad) == (0.014, 0.009)
    for bus in ("serial", "can"):
        rig = EmulatedRig(flight, bus, sensor=False, plant_wheel=plant.wheel)
        try:
            assert rig.truth.params.beta2_nm == 0.0168 and rig.truth.params.viscous_nm_s_rad == 0.0072
        finally:
            rig.close()
        rig = EmulatedRig(flight, bus, sensor=False)
        try:
            assert rig.truth.params.beta2_nm == 0.014
        finally:
            rig.close()


@pytest.mark.parametrize("items,msg", [
    (["vehicle.inertia_kg_m2=[1,1,1]"], "--plant-set: only the emulated wheel's table (wheel.KEY) can differ"),
    (["wheel.beta2_nm"], "--plant-set 'wheel.beta2_nm': expected section.key=value"),
    (["wheel.beta2_nm=-1"], "--plant-set: wheel.beta2_nm"),
    (["wheel.no_such_key=1"], "--plant-set: wheel.no_such_key"),
])
def test_plant_set_bad_items_are_one_line(items, msg):
    from rwdither.fsw import config as cfgmod
    with pytest.raises(ConfigError) as e:
        wheels.plant_config(cfgmod.load(), items)
    assert str(e.value).startswith(msg) and "\n" not in str(e.value), str(e.value)


def test_plant_set_on_a_real_bench_is_refused(tmp_path, capsys):
    from rwdither.tools.cli import main
    p = tmp_path / "b.yaml"
    p.write_text("bench: {wheel_bus: serial}\nserial_wheel: {port: /dev/null, torque_limit_nm: 0.5}\n")
    assert main(["bench", str(p), "--plant-set", "wheel.beta2_nm=0.02", "--out", str(tmp_path / "o")]) == 2
    assert "--plant-set: applies to --emulated" in capsys.readouterr().err


def test_plant_set_reaches_the_hil_warm_start_the_flight_code_keeps_its_tables():
    """A HIL run's warm start simulates the wheel ``--plant-set`` describes (so an in-flight estimator
    has met it by the hand-over), while the flight code keeps the config's tables."""
    from rwdither.fsw import config as cfgmod
    from rwdither.harness.bench import warm_start
    from rwdither.sim import kernels as K
    cfg = cfgmod.load().with_case("adaptive")
    plant = wheels.plant_config(cfg, ["wheel.beta2_nm=0.0168"])
    sc, fs = warm_start(cfg, 1.0, plant.wheel)
    assert sc.t_s >= 1.0 - 1e-9
    assert (sc.plant.wp[0, :, K.WP_B2] == 0.0168).all()
    assert fs.tables.compensation.coulomb_nm == cfg.compensation.coulomb_nm != 0.0168
    sc0, _ = warm_start(cfg, 1.0)
    assert (sc0.plant.wp[0, :, K.WP_B2] == cfg.wheel.beta2_nm).all()
