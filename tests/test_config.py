"""Config tables: a bad field stops start-up with one message naming it; YAML is read safely."""
import pytest
import yaml
from rwdither.fsw import config
from rwdither.fsw.config import ConfigError


def raw():
    return yaml.safe_load(config.default_text())


@pytest.mark.parametrize("section,key,value,needle", [
    ("wheel", "inertia_kg_m2", -0.043, "wheel.inertia_kg_m2: must be > 0"),
    ("wheel", "alpha", 1.0, "wheel.alpha: must be < 1"),
    ("wheel", "alpha", -0.1, "wheel.alpha: must be >= 0"),
    ("wheel", "friction_model", "stribeck", "wheel.friction_model: must be one of"),
    ("controller", "rate_hz", 10.0, "controller.rate_hz: must be <= 5"),
    ("controller", "rate_hz", 1.0, "controller.rate_hz: must be >= 2"),
    ("controller", "bandwidth_rad_s", -0.1, "controller.bandwidth_rad_s: must be > 0"),
    ("controller", "damping_ratio", 0.0, "controller.damping_ratio: must be > 0"),
    ("vehicle", "inertia_kg_m2", [4616, -1, 3155], "vehicle.inertia_kg_m2[1]: must be > 0"),
    ("compensation", "sign_rule", "random", "compensation.sign_rule"),
    ("compensation", "dither_placement", "fpga", "compensation.dither_placement"),
    ("tach", "magnitude_bits", 12.5, "tach.magnitude_bits: must be an integer"),
    ("plant", "dt_s", "fast", "plant.dt_s: must be a number"),
])
def test_CFG_001_out_of_range_field_named(section, key, value, needle):
    d = raw()
    d[section][key] = value
    with pytest.raises(ConfigError) as e:
        config.from_mapping(d)
    assert needle in str(e.value)


def test_CFG_002_missing_and_unknown_keys_named():
    d = raw()
    del d["wheel"]["beta2_nm"]
    with pytest.raises(ConfigError, match=r"wheel.beta2_nm: missing"):
        config.from_mapping(d)
    d = raw()
    d["wheel"]["beta3_nm"] = 1.0
    with pytest.raises(ConfigError, match=r"wheel.beta3_nm: unknown key"):
        config.from_mapping(d)
    d = raw()
    d["wheels"] = {}
    with pytest.raises(ConfigError, match=r"wheels: unknown section"):
        config.from_mapping(d)


def test_CFG_003_bad_case_override_named_and_unknown_case():
    d = raw()
    d["cases"]["bad"] = {"compensation": {"offset_nm": -1.0}}
    with pytest.raises(ConfigError, match=r"cases.bad.compensation.offset_nm: must be >= 0"):
        config.from_mapping(d)
    with pytest.raises(ConfigError, match=r"case 'nope': unknown"):
        config.load().with_case("nope")


def test_CFG_004_yaml_safe_load_refuses_python_objects(tmp_path):
    p = tmp_path / "evil.yaml"
    p.write_text("wheel: !!python/object/apply:os.system ['echo pwned']\n")
    with pytest.raises(ConfigError, match="not valid YAML"):
        config.load(p)


def test_CFG_005_base_inheritance_and_set(tmp_path):
    p = tmp_path / "c.yaml"
    p.write_text("base: paper\nwheel: {alpha: 0.9}\n")
    c = config.load(p)
    assert c.wheel.alpha == 0.9 and c.wheel.beta2_nm == 0.014
    c2 = c.with_overrides(config.parse_set(["controller.rate_hz=2"]))
    assert c2.controller.rate_hz == 2.0 and c2.hash != c.hash


@pytest.mark.parametrize("base_text, base_file, message", [
    ("base: missing.yaml\n", None, "base: 'missing.yaml': no such config file"),
    ("base: list.yaml\n", ("list.yaml", "- 1\n- 2\n"), "base: 'list.yaml' is not a mapping of sections"),
    ("base: chained.yaml\n", ("chained.yaml", "base: paper\n"), "base: 'chained.yaml' names a base itself"),
    ("base: " + "x" * 300 + "\n", None, "cannot be a config file (File name too long)"),
])
def test_CFG_009_bad_base_gives_one_clear_message(tmp_path, base_text, base_file, message):
    if base_file:
        (tmp_path / base_file[0]).write_text(base_file[1])
    p = tmp_path / "c.yaml"
    p.write_text(base_text)
    with pytest.raises(ConfigError) as e:
        config.load(p)
    assert message in str(e.value) and str(p) in str(e.value)


def test_CFG_006_cli_reports_config_error_with_exit_2(capsys):
    from rwdither.tools.cli import main
    assert main(["sim", "--case", "nope", "--no-plots", "--no-logs"]) == 2
    assert "case 'nope': unknown" in capsys.readouterr().err
    assert main(["sim", "--set", "controller.rate_hz=50", "--no-plots", "--no-logs"]) == 2
    assert "controller.rate_hz: must be <= 5" in capsys.readouterr().err


# ------------------------------------------------------------------------------------------------
# CFG-010 .. CFG-014: every number has a physical range
# ------------------------------------------------------------------------------------------------

def _number_fields():
    """(section, key, spec) of every number field (scalar or list) of the config tables."""
    import dataclasses
    return [(sec, f.name, f.metadata["spec"]) for sec, cls in config.SECTIONS.items()
            for f in dataclasses.fields(cls) if f.metadata["spec"]["kind"] in ("num", "vec")]


#: number fields whose upper bound is a check between sections (named in the message) rather than
#: their own: beta1 by the plant step's RK4 stability, the bandwidth by the control rate's Nyquist
#: frequency, the initial wheel speeds by wheel.max_speed_rpm
BOUNDED_BY_A_CHECK = {"wheel.beta1_per_nm_rad": "plant.dt_s: too long for the wheel's friction dynamics",
                      "controller.bandwidth_rad_s": "controller.bandwidth_rad_s: must be < pi*rate_hz",
                      "scenario.wheel_speed_rpm": "scenario.wheel_speed_rpm[0]: must be within +/- wheel.max_speed_rpm"}


def test_CFG_010_every_number_field_has_a_range():
    unbounded = []
    for sec, key, s in _number_fields():
        lower = s.get("gt") is not None or s.get("ge") is not None
        upper = s.get("lt") is not None or s.get("le") is not None
        if not lower and f"{sec}.{key}" != "scenario.wheel_speed_rpm" or not upper and \
                f"{sec}.{key}" not in BOUNDED_BY_A_CHECK:
            unbounded.append(f"{sec}.{key}")
    assert unbounded == []


@pytest.mark.parametrize("x", [1e300, -1e300, 1e30, 1.7976931348623157e308])
@pytest.mark.parametrize("sec,key", [(s, k) for s, k, _ in _number_fields()])
def test_CFG_010_absurd_values_refused_naming_the_field_and_its_range(sec, key, x):
    d = raw()
    d[sec][key] = [x, x, x] if isinstance(d[sec][key], list) else x
    with pytest.raises(ConfigError) as e:
        config.from_mapping(d)
    msg = str(e.value)
    assert "\n" not in msg and len(msg) < 300
    path = f"{sec}.{key}"
    if path in BOUNDED_BY_A_CHECK and msg.startswith(BOUNDED_BY_A_CHECK[path]):
        return
    assert msg.startswith(path), msg
    rng = config.range_text(dict(config.field_spec(config.SECTIONS[sec], key)))
    assert f"(range {rng})" in msg or path in BOUNDED_BY_A_CHECK, msg


def test_CFG_010_range_text():
    assert config.range_text({"gt": 0, "ge": 1e-6, "le": 1e3}) == "[1e-06, 1000]"
    assert config.range_text({"ge": 0, "lt": 1}) == "[0, 1)"
    assert config.range_text({"gt": 0, "le": 10}) == "(0, 10]"
    assert config.range_text({"gt": 0}) == ""


def test_CFG_011_flexible_mode_and_coulomb_substeps_bounded_by_the_plant_step():
    d = raw()
    d["vehicle"]["mode_frequency_rad_s"] = 500.0       # within its range, beyond RK4's reach at dt 0.02
    with pytest.raises(ConfigError, match=r"^plant.dt_s: too long for the vehicle's flexible mode: .* "
                                          r"use dt_s < 0.00556 or a lower vehicle.mode_frequency_rad_s$"):
        config.from_mapping(d)
    d["plant"]["dt_s"] = 0.005
    assert config.from_mapping(d).vehicle.mode_frequency_rad_s == 500.0
    d = raw()
    d["wheel"].update(friction_model="coulomb", coulomb_smoothing_rad_s=1e-9)
    with pytest.raises(ConfigError, match=r"^wheel.coulomb_smoothing_rad_s: the coulomb model's tanh would take "
                                          r"1.3e\+07 RK4 sub-steps per plant step .*use coulomb_smoothing_rad_s >= "):
        config.from_mapping(d)
    d["wheel"]["coulomb_smoothing_rad_s"] = 1e-4       # configs/paper.yaml's coulomb option
    assert config.from_mapping(d).wheel.coulomb_smoothing_rad_s == 1e-4


def test_CFG_012_embedded_configs_load_within_the_ranges():
    from importlib import resources
    for name in ("paper.yaml", "robust.yaml"):
        p = resources.files("rwdither.configs").joinpath(name)
        cfg = config.load(p)
        for c in cfg.cases:
            cfg.with_case(c)


@pytest.mark.parametrize("content, needle", [
    (bytes(range(128, 256)), "line 1: not UTF-8 text"),
    (b"wheel:\n  alpha: 0.9\n\xc3\x28\n", "line 3: not UTF-8 text"),
    (b"\x00\x01binary\x02", "not valid YAML"),
])
def test_CFG_013_binary_file_one_line_naming_it(tmp_path, content, needle):
    p = tmp_path / "c.yaml"
    p.write_bytes(content)
    for load in (config.load, config.load_yaml_file):
        with pytest.raises(ConfigError) as e:
            load(p)
        assert str(e.value).startswith(f"{p}: ") and needle in str(e.value) and "\n" not in str(e.value)


def test_CFG_014_bench_rate_bounded_by_what_the_wheel_reaches(capsys):
    from rwdither.tools import bench as bench_tool
    from rwdither.tools.cli import build_parser, main
    flight = config.load()
    top, why = bench_tool.max_start_rate_rad_s(flight)
    w = flight.wheel
    assert top == pytest.approx((flight.controller.torque_limit_nm - w.beta2_nm) / w.viscous_nm_s_rad)   # 54 rad/s
    assert top < flight.tach_format().full_scale_rad_s and "D 0.009" in why
    for rate in ("1e300", "1e9", f"{top * 1.01}"):
        args = build_parser(["bench"]).parse_args(["bench", "--emulated", "serial", "--rate", rate])
        with pytest.raises(ConfigError, match=r"^--rate .*: must be <= 54 rad/s, the fastest the wheel reaches"):
            bench_tool._check_args(args, flight)
    args = build_parser(["bench"]).parse_args(["bench", "--emulated", "serial", "--rate", f"{top * 0.99}"])
    bench_tool._check_args(args, flight)
    # a wheel without drag: the tach's full scale bounds the rate
    drag_free = flight.with_overrides({"wheel": {"viscous_nm_s_rad": 0.0}})
    assert bench_tool.max_start_rate_rad_s(drag_free)[0] == pytest.approx(flight.tach_format().full_scale_rad_s)
    assert main(["bench", "--emulated", "serial", "--rate", "1e300"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--rate 1e+300: must be <= 54 rad/s" in err[0]
