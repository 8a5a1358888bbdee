"""Loaders of configs and foreign logs: a bad file is one short message, never a hang, a traceback
or a config that is accepted and fails later.

  LDR-001 a corrupt raw CAN log is one CanLogError/ReplayError naming the file (BLF objects of
          size 0, smaller than their header or frame, zlib bombs; frame and wall-time bounds;
          python-can's per-object warnings shown a few times, then counted)
  LDR-002 YAML anchors/aliases, deep nesting and oversized files are refused; every config
          message echoes at most a short repr of a value (also the telemetry-log reader's)
  LDR-003 loader failures (huge integers, directories, non-UTF-8) and values that would fail
          later (case names, sub-cycle durations, subnormal steps and inertias, a bandwidth past
          Nyquist, an RK4-unstable step) are refused at load as ``section.key: reason``;
          ``--set`` reads the usual float spellings
"""
from __future__ import annotations

import logging
import re
import struct
import zlib
from pathlib import Path

import can
import pytest
import yaml
from guards import Hang, no_hang  # noqa: F401,I001
from rwdither.fsw import config
from rwdither.fsw.config import ConfigError
from rwdither.fsw.telemetry.log import LogError
from rwdither.ground.can_logs import CanLogError, check_blf, open_can_log, read_can_log
from rwdither.ground.logs import ReplayError, read_tach_csv
from rwdither.tools import cli


def run_cli(capsys, *argv) -> tuple[int, str, str]:
    rc = cli.main([*map(str, argv)])
    out = capsys.readouterr()
    return rc, out.out, out.err


# ----------------------------------------------------------------------------------------------
# LDR-001 raw CAN logs
# ----------------------------------------------------------------------------------------------

def write_blf(path: Path, n: int = 5, compression_level: int = 0) -> bytes:
    with can.BLFWriter(str(path), compression_level=compression_level) as w:
        for k in range(n):
            w.on_message_received(can.Message(timestamp=100.0 + 0.01 * k, arbitration_id=0x080,
                                              is_extended_id=False, data=bytes([k])))
    return path.read_bytes()


def first_inner_object(b: bytes) -> int:
    """Offset of the first object inside the first (uncompressed) log container."""
    container = b.index(b"LOBJ", 144)
    return b.index(b"LOBJ", container + 4)


def stamp(b: bytes, at: int, version: int, size: int) -> bytes:
    """Object at ``at`` with header version ``version`` and object size ``size``."""
    out = bytearray(b)
    struct.pack_into("<HL", out, at + 6, version, size)
    return bytes(out)


def test_LDR_001_blf_zero_size_object_is_one_message_not_a_hang(tmp_path, capsys):
    """Header version 0, size 0: python-can's BLFReader loops on it forever, one warning a turn."""
    good = write_blf(tmp_path / "good.blf")
    p = tmp_path / "zero.blf"
    p.write_bytes(stamp(good, first_inner_object(good), 0, 0))
    with no_hang():
        with pytest.raises(ReplayError, match=r"zero\.blf: corrupt BLF: inflated byte 0: object size 0") as e:
            read_can_log(p)
        assert "\n" not in str(e.value)
        rc, out, err = run_cli(capsys, "replay", p)
    assert rc == 2 and out == "" and err.count("\n") == 1 and "zero.blf" in err and "object size 0" in err
    assert len(read_can_log(tmp_path / "good.blf")) == 5


@pytest.mark.parametrize("version,size,needle", [
    (1, 0, "object size 0 is smaller than its header"),       # the reader would yield this frame forever
    (2, 8, "object size 8 is smaller than its header"),
    (1, 40, "object type 1 (header version 1) of 40 bytes, smaller than the 48"),
    (2, 1 << 30, "above 1048576 bytes"),
])
def test_LDR_001_blf_bad_object_sizes_refused(tmp_path, version, size, needle):
    good = write_blf(tmp_path / "good.blf")
    p = tmp_path / "bad.blf"
    p.write_bytes(stamp(good, first_inner_object(good), version, size))
    with no_hang(), pytest.raises(CanLogError, match=re.escape(needle)):
        list(open_can_log(p))


def test_LDR_001_blf_zlib_bomb_refused_before_inflating(tmp_path):
    good = write_blf(tmp_path / "good.blf", compression_level=6)
    container = good.index(b"LOBJ", 144)
    payload = zlib.compress(b"\0" * (20 << 20), 9)       # ~20 kB inflating to 20 MiB
    obj_size = 16 + 16 + len(payload)
    obj = struct.pack("<4sHHLL", b"LOBJ", 16, 1, obj_size, 10) + struct.pack("<H6xL4x", 2, 20 << 20) + payload
    p = tmp_path / "bomb.blf"
    p.write_bytes(good[:container] + obj + b"\0" * (obj_size % 4))
    with no_hang(), pytest.raises(CanLogError, match=r"bomb\.blf: corrupt BLF: byte 144: log container "
                                                     r"inflates past 16777216 bytes"):
        check_blf(p)


def test_LDR_001_reader_warnings_shown_three_times_then_counted(tmp_path, caplog):
    """Objects of an unknown header version (sane sizes) are skipped by python-can with a
    warning each; a file of 200 of them gives 3 warnings and one count, not 200 lines."""
    objs = b"".join(struct.pack("<4sHHLL", b"LOBJ", 16, 7, 32, 1) + bytes(16) for _ in range(200))
    frame = struct.pack("<4sHHLL", b"LOBJ", 32, 1, 48, 1) + struct.pack("<LHHQ", 2, 0, 0, 0) + \
        struct.pack("<HBBL8s", 1, 0, 1, 0x80, b"\x01" + bytes(7))
    data = objs + frame
    container = struct.pack("<4sHHLL", b"LOBJ", 16, 1, 32 + len(data), 10) + struct.pack("<H6xL4x", 0, len(data)) + data
    head = bytearray(write_blf(tmp_path / "good.blf")[:144])
    p = tmp_path / "skips.blf"
    p.write_bytes(bytes(head) + container)
    with caplog.at_level(logging.WARNING), no_hang():
        msgs = read_can_log(p)
    assert len(msgs) == 1 and msgs[0].data == bytearray(b"\x01")
    reader = [r for r in caplog.records if r.name == "can.io.blf"]
    assert len(reader) == 3 and all("skips.blf" in r.getMessage() for r in reader)
    summary = [r.getMessage() for r in caplog.records if r.name == "rwdither.ground.can_logs"]
    assert summary == [f"{p}: 197 more CAN log reader warnings not shown (200 in all)"]


def test_LDR_001_frame_and_time_bounds(tmp_path):
    p = tmp_path / "ten.asc"
    with can.Logger(str(p)) as lg:
        for k in range(10):
            lg.on_message_received(can.Message(timestamp=1.0 + k, arbitration_id=0x080, data=b""))
    assert len(list(open_can_log(p, max_messages=10))) == 10
    with pytest.raises(CanLogError, match=r"ten\.asc: more than 9 messages"):
        list(open_can_log(p, max_messages=9))
    with pytest.raises(CanLogError, match=r"ten\.asc: message 0: reading the CAN log took longer than -1 s"):
        list(open_can_log(p, max_seconds=-1.0))
    with pytest.raises(CanLogError, match=r"above the 100-byte limit"):
        list(open_can_log(p, max_bytes=100))
    with pytest.raises(CanLogError, match=r"not a regular file"):
        list(open_can_log(tmp_path))
    with pytest.raises(CanLogError, match=r"no such CAN log"):
        list(open_can_log(tmp_path / "none.blf"))


# ----------------------------------------------------------------------------------------------
# LDR-002 YAML: aliases, depth, size; bounded echoes
# ----------------------------------------------------------------------------------------------

def alias_bomb(levels: int, width: int = 9) -> str:
    parts = ["&a0 [" + ", ".join(["lol"] * width) + "]"]
    parts += [f"&a{i} [" + ", ".join([f"*a{i - 1}"] * width) + "]" for i in range(1, levels)]
    return "wheel: {inertia_kg_m2: [" + ", ".join(parts) + "]}\n"


def test_LDR_002_alias_bomb_refused_in_one_short_line(tmp_path):
    """Four levels (229 bytes) made a 53 kB message, nine levels (484 bytes) took 51 s and 3 GB."""
    for levels in (4, 9):
        p = tmp_path / f"bomb{levels}.yaml"
        p.write_text(alias_bomb(levels))
        with no_hang(), pytest.raises(ConfigError) as e:
            config.load(p)
        msg = str(e.value)
        assert "anchors and aliases" in msg and "line 1" in msg and len(msg) < 200 and "\n" not in msg
    with pytest.raises(ConfigError, match="anchors and aliases"):
        config.load_yaml_text("a: &x 1\nb: *x\n")


def test_LDR_002_deep_and_huge_documents_refused(tmp_path):
    with pytest.raises(ConfigError, match="nested deeper than 32 levels"):
        config.load_yaml_text("x: " + "[" * 5000 + "]" * 5000)
    big = tmp_path / "big.yaml"
    big.write_text("base: paper\n" + "#" * (config.MAX_YAML_BYTES + 1) + "\n")
    with pytest.raises(ConfigError, match=r"big\.yaml: larger than 1048576 bytes"):
        config.load(big)


@pytest.mark.parametrize("value", ["x" * 100_000, list(range(100_000)), {f"k{i}": i for i in range(10_000)},
                                   [[[[[[["deep"]]]]]]] * 1000, 10 ** 4000],
                         ids=["long-str", "long-list", "big-dict", "nested", "huge-int"])
def test_LDR_002_config_messages_echo_a_short_repr(value):
    d = yaml.safe_load(config.default_text())
    d["controller"]["bandwidth_rad_s"] = value
    with pytest.raises(ConfigError, match=r"^controller\.bandwidth_rad_s: must be ") as e:
        config.from_mapping(d)
    assert len(str(e.value)) < 200
    d = yaml.safe_load(config.default_text())
    d["wheel"]["x" * 10_000] = 1
    with pytest.raises(ConfigError, match=r"^wheel\.'xxx.*: unknown key") as e:
        config.from_mapping(d)
    assert len(str(e.value)) < 400


def test_LDR_002_tach_csv_message_echoes_a_short_field(tmp_path):
    p = tmp_path / "t.csv"
    p.write_text("t_s,rate_rad_s\n0.0,1.0\n0.1," + "9" * 20_000 + "\n0.2,x" + "y" * 20_000 + "\n")
    with pytest.raises(LogError, match=r"t\.csv:3: column 'rate_rad_s': (non-finite value|not a number): '9999") as e:
        read_tach_csv(p)
    assert len(str(e.value)) < 200
    p.write_text("t_s,rate_rad_s\n0.0,1.0\n0.2,x" + "y" * 20_000 + "\n")
    with pytest.raises(LogError, match=r"t\.csv:3: column 'rate_rad_s': not a number: 'xyyy") as e:
        read_tach_csv(p)
    assert len(str(e.value)) < 200


# ----------------------------------------------------------------------------------------------
# LDR-003 one message instead of a traceback; refused at load instead of failing later
# ----------------------------------------------------------------------------------------------

def test_LDR_003_loader_failures_are_one_config_error(tmp_path):
    p = tmp_path / "big_int.yaml"
    p.write_text("base: paper\nwheel: {inertia_kg_m2: " + "9" * 400 + "}\n")
    with pytest.raises(ConfigError, match=r"wheel\.inertia_kg_m2: must be finite \(\|x\| < 1\.8e308\), got 9999"):
        config.load(p)
    d = tmp_path / "dir.yaml"
    d.mkdir()
    with pytest.raises(ConfigError, match=r"dir\.yaml: is a directory, not a config file"):
        config.load(d)
    b = tmp_path / "latin1.yaml"
    b.write_bytes("base: paper\n# caf\u00e9\n".encode("latin-1"))
    with pytest.raises(ConfigError, match=r"latin1\.yaml: line 2: not UTF-8 text"):
        config.load(b)
    with pytest.raises(ConfigError, match=r"<string>: not valid YAML: .*day is out of range"):
        config.load_yaml_text("when: 2001-02-30\n")
    n = tmp_path / "nsp.yaml"
    n.mkdir()
    from rwdither.drivers.nsp import NspTable
    with pytest.raises(ConfigError, match=r"nsp\.yaml: is a directory, not a NSP table file"):
        NspTable.load(n)


@pytest.mark.parametrize("name", [1, None, "", "a/b", "../x", True, 1.5])
def test_LDR_003_case_names_are_plain_strings(name):
    d = yaml.safe_load(config.default_text())
    d["cases"][name] = {"compensation": {"dither": False}}
    with pytest.raises(ConfigError, match=r"^cases\..*: a case name must be a string"):
        config.from_mapping(d)


@pytest.mark.parametrize("section,key,value,needle", [
    ("scenario", "duration_s", 0.01,
     "scenario.duration_s: must be at least one control cycle (1/controller.rate_hz = 0.2 s)"),
    ("scenario", "duration_s", 1e-9, "scenario.duration_s: must be at least one control cycle"),
    ("plant", "dt_s", 1.0e-300, "plant.dt_s: must be >= 1e-06"),
    ("wheel", "inertia_kg_m2", 5e-324, "wheel.inertia_kg_m2: must be >= 1e-06"),
    ("wheel", "inertia_kg_m2", 4e-4, "plant.dt_s: too long for the wheel's friction dynamics"),
    ("wheel", "beta1_per_nm_rad", 1e300, "plant.dt_s: too long for the wheel's friction dynamics"),
    ("controller", "bandwidth_rad_s", 1.0e300, "controller.bandwidth_rad_s: must be < pi*rate_hz = 15.71 rad/s"),
    ("controller", "integral_time_s", 1e-300, "controller.integral_time_s: must be >= one control period"),
    ("vehicle", "inertia_kg_m2", [4616.0, 1e-300, 3155.0], "vehicle.inertia_kg_m2[1]: must be >= 0.0001"),
    ("scenario", "wheel_speed_rpm", [200.0, 1e300, 0.0],
     "scenario.wheel_speed_rpm[1]: must be within +/- wheel.max_speed_rpm"),
    ("scenario", "t0_s", 1e300, "scenario.t0_s: must be <= 1e+09"),
])
def test_LDR_003_values_that_would_fail_later_refused_at_load(section, key, value, needle):
    d = yaml.safe_load(config.default_text())
    d[section][key] = value
    with pytest.raises(ConfigError) as e:
        config.from_mapping(d)
    assert str(e.value).startswith(needle)
    # the same value in a case is named with the case
    d = yaml.safe_load(config.default_text())
    d["cases"]["bad"] = {section: {key: value}}
    with pytest.raises(ConfigError) as e:
        config.from_mapping(d)
    assert str(e.value).startswith(f"cases.bad.{needle}")


def test_LDR_003_set_reads_the_usual_float_spellings():
    cases = {"1e-9": 1e-9, "1E5": 1e5, ".5": 0.5, "1.0e300": 1e300, "-2.5e+3": -2500.0, "7": 7, "3.": 3.0}
    for text, want in cases.items():
        got = config.parse_set([f"scenario.duration_s={text}"])["scenario"]["duration_s"]
        assert got == want and type(got) is type(want), text
    assert config.parse_set(["compensation.sign_rule=command"]) == {"compensation": {"sign_rule": "command"}}
    c = config.load().with_overrides(config.parse_set(["scenario.duration_s=6e2"]))
    assert c.scenario.duration_s == 600.0
    for text in ("inf", "-Infinity", "nan"):
        with pytest.raises(ConfigError, match=r"scenario\.duration_s: must be finite"):
            config.load().with_overrides(config.parse_set([f"scenario.duration_s={text}"]))
    for bad in ("=1", "scenario=1", "scenario..x=1", "a.b=1"):
        try:
            over = config.parse_set([bad])
        except ConfigError:
            continue
        with pytest.raises(ConfigError):
            config.load().with_overrides(over)


def test_LDR_003_yaml_files_read_1e_spellings_as_numbers(tmp_path):
    p = tmp_path / "c.yaml"
    p.write_text("base: paper\nplant: {dt_s: 1e-2}\nscenario: {duration_s: 6E2}\n")
    c = config.load(p)
    assert c.plant.dt_s == 0.01 and c.scenario.duration_s == 600.0
    assert config.load().hash == config.from_mapping(config.load_yaml_text(config.default_text())).hash

