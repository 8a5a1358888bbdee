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
