"""Architecture rules, enforced (docs/architecture.md, "Folders and what they may import").

- fsw imports only fsw, and reads the OS clock only in fsw/clock.py;
- sim imports fsw's messages, tables and clock (never the flight logic) and drivers' protocol codecs
  (never a driver);
- drivers import fsw's messages, tables, clock and telemetry (never the flight logic), never sim;
- harness is the only package a module of which may import both drivers and sim;
- tools is the command line and reporting: no tools module imports both drivers and sim;
- the one loop (fsw/loop.py) is the only caller of ``FlightSoftware.step`` (statically and at run time);
- analysis is pure numpy/scipy: it imports fsw, the plant of sim, numpy, scipy and the standard library
  only (no drivers, no sim devices, no harness, no tools, no matplotlib, no argparse);
- ground (log readers, CAN-log tools, the replay's pieces and diff) imports neither sim nor tools;
- every class with the loop backend's ``sample`` / ``apply`` / ``advance`` lives in backends/;
- harness composes: no argparse; ``FlightLoop(`` is built only in harness/;
- tools is commands: each module under 400 lines; the error -> exit-code mapping only in tools/cli.py;
- fsw/telemetry (writer, channels, recorder, events, checkpoints) imports the standard library and fsw only;
- a params table's defaults are its field helpers' ``default=`` (no ``DEFAULTS`` dict, no ``_default`` wrapper);
- a clock (``clock``, ``*_clock``) is typed ``fsw.clock.Clock``, never ``Any``.
"""
import ast
import pathlib
import sys

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
PACKAGES = ("fsw", "sim", "drivers", "backends", "analysis", "harness", "tools", "configs")


def _imports(path):
    tree = ast.parse(path.read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                yield a.name, node.lineno
        elif isinstance(node, ast.ImportFrom) and node.module:
            if node.level:
                yield "<relative>", node.lineno
            elif node.module == "rwdither" or node.module.count(".") == 1 and node.module.startswith("rwdither."):
                # "from rwdither.drivers import cia402": the imported names are modules
                for a in node.names:
                    yield f"{node.module}.{a.name}", node.lineno
            else:
                yield node.module, node.lineno


def _own(mod: str) -> list[str] | None:
    """``rwdither.x.y`` -> ["x", "y"]; None for a module outside the project."""
    parts = mod.split(".")
    return parts[1:] if parts[0] == "rwdither" else None


def _files(pkg):
    return sorted((ROOT / pkg).rglob("*.py"))


def _violations(pkg, allowed):
    bad = []
    for f in _files(pkg):
        for mod, line in _imports(f):
            if mod == "<relative>":
                bad.append(f"{f.relative_to(ROOT)}:{line}: relative import")
                continue
            own = _own(mod)
            if own is not None and not allowed(own):
                bad.append(f"{f.relative_to(ROOT)}:{line} imports {mod}")
    return bad


FSW_FOR_DEVICES = {"interfaces", "config", "clock", "units", "errors"}
PROTOCOL_CODECS = {"cia402", "nsp", "torque_protocol", "base", "can_frames"}


def test_ARCH_001_fsw_imports_only_fsw():
    assert not _violations("fsw", lambda own: own[0] == "fsw")


def test_ARCH_002_fsw_reads_the_os_clock_only_in_clock_module():
    bad = []
    for f in _files("fsw"):
        if f.name == "clock.py":
            continue
        for mod, line in _imports(f):
            if mod.split(".")[0] in ("time", "datetime", "random", "secrets"):
                bad.append(f"{f.relative_to(ROOT)}:{line} imports {mod}")
    assert not bad, bad


def test_ARCH_003_sim_imports_messages_and_protocol_codecs_only():
    def ok(own):
        if own[0] == "sim":
            return True
        if own[0] == "fsw":
            return len(own) > 1 and own[1] in FSW_FOR_DEVICES
        if own[0] == "drivers":
            return len(own) > 1 and own[1] in PROTOCOL_CODECS
        return False
    bad = _violations("sim", ok)
    assert not bad, bad


def test_ARCH_004_drivers_never_import_sim_or_flight_logic():
    def ok(own):
        if own[0] == "drivers":
            return True
        return own[0] == "fsw" and len(own) > 1 and own[1] in FSW_FOR_DEVICES | {"telemetry"}
    bad = _violations("drivers", ok)
    assert not bad, bad


def test_ARCH_005_only_harness_imports_both_drivers_and_sim():
    bad = []
    for pkg in PACKAGES:
        if pkg in ("harness", "sim"):      # sim's protocol-codec imports are checked by ARCH-003
            continue
        for f in _files(pkg):
            tops = {(_own(m) or [""])[0] for m, _ in _imports(f)}
            if {"drivers", "sim"} <= tops:
                bad.append(str(f.relative_to(ROOT)))
    assert not bad, bad


def test_ARCH_006_nothing_imports_tools_but_tools():
    bad = []
    for pkg in PACKAGES:
        if pkg == "tools":
            continue
        bad += _violations(pkg, lambda own: own[0] != "tools")
    assert not bad, bad


def _step_calls(path):
    tree = ast.parse(path.read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) and node.func.attr == "step":
            recv = node.func.value
            while isinstance(recv, ast.Subscript):
                recv = recv.value
            name = recv.id if isinstance(recv, ast.Name) else getattr(recv, "attr", "")
            yield name, node.lineno


def test_ARCH_007_only_the_loop_calls_step_statically():
    """Every ``.step(`` call in the package is the loop's, or a matplotlib axes' (``ax...``)."""
    bad = []
    for pkg in PACKAGES:
        for f in _files(pkg):
            if f.relative_to(ROOT).as_posix() == "fsw/loop.py":
                continue
            for name, line in _step_calls(f):
                if not name.startswith("ax"):
                    bad.append(f"{f.relative_to(ROOT)}:{line} calls {name}.step(...)")
    assert not bad, bad
    assert any(True for _ in _step_calls(ROOT / "fsw" / "loop.py")), "the loop must call step"


def test_ARCH_007_only_the_loop_calls_step_at_run_time(monkeypatch, tmp_path):
    """Fly a simulation, a replay of its log and a lockstep bench phase; every step call comes from
    rwdither.fsw.loop."""
    from rwdither.fsw import config
    from rwdither.fsw.app import FlightSoftware
    from rwdither.fsw.telemetry.log import TelemetryLogWriter, make_meta
    from rwdither.fsw.telemetry.recorder import LogSink, record_columns
    from rwdither.ground.logs import read_log
    from rwdither.harness import bench, simulation
    from rwdither.harness.replay import replay_log

    callers: set[str] = set()
    real = FlightSoftware.step

    def spy(self, inputs):
        callers.add(sys._getframe(1).f_globals.get("__name__", "?"))
        return real(self, inputs)
    monkeypatch.setattr(FlightSoftware, "step", spy)
    cfg = config.load().with_case("offset").with_overrides({"scenario": {"duration_s": 4.0}})
    lp = tmp_path / "s.log.csv"
    sink = LogSink(TelemetryLogWriter(lp, make_meta(cfg, case="offset"), record_columns(3)), 3)
    simulation.run(cfg, sinks=[[sink]])
    sink.close()
    replay_log(read_log(lp), cfg)
    rig = bench.EmulatedRig(config.load(), "serial", sensor=False)
    try:
        rig.start()
        bench.BenchPhase(rig, bench._phase_config(config.load(), comp=bench.OFF)).run(1.0, lambda t, w: 0.0)
    finally:
        rig.close()
    assert callers == {"rwdither.fsw.loop"}


@pytest.mark.parametrize("pkg", PACKAGES)
def test_ARCH_008_every_package_is_under_the_rwdither_namespace(pkg):
    import importlib
    mod = importlib.import_module(f"rwdither.{pkg}")
    assert pathlib.Path(mod.__file__).resolve().parent == (ROOT / pkg).resolve()


def test_ARCH_009_only_the_channel_dictionary_spells_per_wheel_columns():
    """A per-wheel column is named through ``channels.wheel_column(name, i)`` (which checks the name),
    never by formatting a channel name with an index: ``f"cmd_torque_nm_{i}"`` in a package module
    is a column the channel dictionary does not know about when the channel is renamed."""
    import re

    from rwdither.fsw.telemetry.channels import WHEEL_NAMES
    spelled = re.compile(r"""f["']({})_\{{""".format("|".join(sorted(WHEEL_NAMES, key=len, reverse=True))))
    bad = []
    for pkg in PACKAGES:
        for f in _files(pkg):
            if f.relative_to(ROOT).as_posix() == "fsw/telemetry/channels.py":
                continue
            for k, line in enumerate(f.read_text().splitlines(), 1):
                if spelled.search(line):
                    bad.append(f"{f.relative_to(ROOT)}:{k}: {line.strip()}")
    assert not bad, bad
    # the rule has teeth: the pattern finds what it forbids
    assert spelled.search('x = data[f"cmd_torque_nm_{i}"]') and not spelled.search('W("cmd_torque_nm", i)')


#: the plant of sim (kernels, wheel and vehicle models) and its truth record: analysis may run them
SIM_PLANT = {"wheel", "kernels", "vehicle", "truth"}
#: third-party modules analysis may import
ANALYSIS_THIRD_PARTY = {"numpy", "scipy"}


def _stdlib(mod: str) -> bool:
    return mod.split(".")[0] in sys.stdlib_module_names or mod == "__future__"


def test_ARCH_010_analysis_imports_fsw_the_plant_numpy_scipy_and_stdlib_only():
    bad = []
    for f in _files("analysis"):
        for mod, line in _imports(f):
            own = _own(mod) if mod != "<relative>" else ["<relative>"]
            if own is None:
                ok = (_stdlib(mod) and mod.split(".")[0] != "argparse") or mod.split(".")[0] in ANALYSIS_THIRD_PARTY
            else:
                ok = own[0] in ("analysis", "fsw") or own[0] == "sim" and len(own) > 1 and own[1] in SIM_PLANT
            if not ok:
                bad.append(f"{f.relative_to(ROOT)}:{line} imports {mod}")
    assert not bad, bad
    assert _files("analysis"), "analysis/ holds the pure computations"


# ------------------------------------------------------------------------------- one device base

def _device_modules():
    import importlib
    for pkg in ("drivers", "sim"):
        for f in _files(pkg):
            if f.name != "__init__.py":
                yield f, importlib.import_module(f"rwdither.{pkg}.{f.stem}")


def test_ARCH_011_at_most_two_files_of_drivers_and_sim_start_a_thread():
    """Threads of periodic devices are the device base's (its own cycle thread, ``_spawn``): at most
    two files of drivers/ and sim/ spell ``threading.Thread(``."""
    files = sorted(str(f.relative_to(ROOT)) for pkg in ("drivers", "sim") for f in _files(pkg)
                   if "threading.Thread(" in f.read_text())
    assert "drivers/base.py" in files
    assert len(files) <= 2, files


def test_ARCH_012_every_one_cycle_verb_in_drivers_and_sim_is_the_device_base():
    """Every class of drivers/ and sim/ that defines ``cycle_once``, ``poll`` or ``_cycle`` as a method
    (the one-cycle verbs; typing Protocols aside) derives from ``drivers.base.PeriodicDevice``; the
    devices migrated to the base are among those checked, so the check is not empty."""
    import inspect

    from rwdither.drivers.base import PeriodicDevice
    checked, bad = set(), []
    for f, mod in _device_modules():
        for name, cls in vars(mod).items():
            if not inspect.isclass(cls) or cls.__module__ != mod.__name__ or getattr(cls, "_is_protocol", False):
                continue
            if any(inspect.isfunction(vars(cls).get(v)) for v in ("cycle_once", "poll", "_cycle")):
                checked.add(name)
                if not issubclass(cls, PeriodicDevice):
                    bad.append(f"{f.relative_to(ROOT)}: {name}")
    assert not bad, bad
    assert {"SerialWheelCycle", "CanopenWheel", "SensorSupervision", "SerialTorqueSensor", "ModbusTorqueSensor",
            "Cia404TorqueSensor", "TorqueSensorDevice", "NspWheelDevice", "ModbusSensorDevice"} <= checked, checked


def test_ARCH_013_ground_imports_neither_sim_nor_tools():
    bad = _violations("ground", lambda own: own[0] not in ("sim", "tools"))
    assert not bad, bad
    assert {f.name for f in _files("ground")} >= {"logs.py", "can_logs.py", "replay.py", "diff.py"}


def _backend_classes(pkg):
    """Classes of ``pkg`` defining all of the loop backend's ``sample``, ``apply`` and ``advance``
    (the ``fsw.loop.Backend`` protocol itself is none)."""
    for f in _files(pkg):
        for node in ast.walk(ast.parse(f.read_text())):
            if isinstance(node, ast.ClassDef) and "Protocol" not in {getattr(b, "id", "") for b in node.bases}:
                methods = {n.name for n in node.body if isinstance(n, ast.FunctionDef)}
                if {"sample", "apply", "advance"} <= methods:
                    yield f"{f.relative_to(ROOT)}:{node.name}"


def test_ARCH_014_every_loop_backend_lives_in_backends():
    outside = [c for pkg in PACKAGES if pkg != "backends" for c in _backend_classes(pkg)]
    assert not outside, outside
    inside = {c.split(":")[1] for c in _backend_classes("backends")}
    assert inside >= {"SimulationBackend", "BenchBackend", "HilBackend", "ReplayBackend", "CanLogBackend",
                      "CsvTachReplay"}, inside


#: harness modules that still parse command-line values (argparse ``type=`` helpers and
#: ``emulate.run(args)``): the emulators' options belong in tools/emulate.py. The list may only shrink.
HARNESS_ARGPARSE_LEFT: set[str] = set()


def test_ARCH_015_harness_has_no_argparse():
    users = {f.relative_to(ROOT).as_posix() for f in _files("harness")
             if any(m.split(".")[0] == "argparse" for m, _ in _imports(f))}
    assert users <= HARNESS_ARGPARSE_LEFT, users - HARNESS_ARGPARSE_LEFT
    assert users == HARNESS_ARGPARSE_LEFT, f"argparse gone, drop from the list: {HARNESS_ARGPARSE_LEFT - users}"


def _constructions(path, name):
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Call):
            f = node.func
            if (f.id if isinstance(f, ast.Name) else getattr(f, "attr", None)) == name:
                yield node.lineno


#: none left: the bench session's loop is built by the factory harness/bench.py hands it
FLIGHT_LOOP_BUILT_OUTSIDE_HARNESS: set[str] = set()


def test_ARCH_016_flight_loops_are_built_in_harness_only():
    """``FlightLoop(`` in the packages and the benchmarks (tests excluded: they build loops to test it)."""
    places = {}
    for f in [g for pkg in PACKAGES for g in _files(pkg)] + sorted((ROOT / "benchmarks").glob("*.py")):
        rel = f.relative_to(ROOT).as_posix()
        lines = list(_constructions(f, "FlightLoop"))
        if lines and not rel.startswith("harness/"):
            places[rel] = lines
    assert set(places) <= FLIGHT_LOOP_BUILT_OUTSIDE_HARNESS, places
    assert any(True for f in _files("harness") for _ in _constructions(f, "FlightLoop"))


def test_ARCH_017_tools_modules_are_under_400_lines():
    long = {f.name: n for f in _files("tools") if (n := len(f.read_text().splitlines())) >= 400}
    assert not long, long


def _exit_mappings(path):
    """``except`` clauses that turn an exception into an exit status: their body returns or exits with
    an ``ExitCode`` member, an exception's ``exit_code`` or ``sys.exit(...)``. A ``KeyboardInterrupt``
    clause is not one: a stop signal's status is the signal's (tools.signals), not an error's. A
    command returning a result's status (replay's 1 for differences) is no ``except`` clause."""
    for node in ast.walk(ast.parse(path.read_text())):
        if not isinstance(node, ast.ExceptHandler):
            continue
        t = node.type
        names = [getattr(e, "id", getattr(e, "attr", "")) for e in (t.elts if isinstance(t, ast.Tuple) else [t])]
        if names == ["KeyboardInterrupt"]:
            continue
        for sub in ast.walk(node):
            exit_attr = isinstance(sub, ast.Attribute) and (sub.attr == "exit_code"
                                                            or getattr(sub.value, "id", "") == "ExitCode")
            if exit_attr or isinstance(sub, ast.Call) and getattr(sub.func, "attr", "") == "exit":
                yield node.lineno
                break


def test_ARCH_018_errors_map_to_exit_codes_only_in_cli_main(tmp_path):
    bad = [f"{f.relative_to(ROOT)}:{line}" for pkg in PACKAGES for f in _files(pkg)
           if f.relative_to(ROOT).as_posix() != "tools/cli.py" for line in _exit_mappings(f)]
    assert not bad, bad
    assert list(_exit_mappings(ROOT / "tools" / "cli.py")), "cli.main maps the errors"
    # the rule has teeth: a command's own mapping is found
    sample = tmp_path / "command.py"
    sample.write_text("def main(a):\n    try:\n        run(a)\n    except LogError as e:\n"
                      "        print(e)\n        return ExitCode.BAD_INPUT\n    except KeyboardInterrupt:\n"
                      "        return stop.exit_code()\n")
    assert list(_exit_mappings(sample)) == [4]


def test_ARCH_019_flight_telemetry_imports_stdlib_and_fsw_only():
    bad = []
    for f in _files("fsw/telemetry"):
        for mod, line in _imports(f):
            own = _own(mod) if mod != "<relative>" else ["<relative>"]
            if not (own is None and _stdlib(mod) or own is not None and own[0] == "fsw"):
                bad.append(f"{f.relative_to(ROOT)}:{line} imports {mod}")
    assert not bad, bad


ALL_PACKAGES = PACKAGES + ("ground",)


def _defaults_conventions(source: str):
    """A params table's defaults belong in its field helpers (``num(..., default=...)``): a ``DEFAULTS``
    (or ``*_DEFAULTS``) mapping bound in a module or class, or a ``_default(`` field wrapper, is the old way."""
    tree = ast.parse(source)
    scopes = [tree] + [n for n in ast.walk(tree) if isinstance(n, ast.ClassDef)]
    for scope in scopes:
        for node in scope.body:
            targets = node.targets if isinstance(node, ast.Assign) else [node.target] \
                if isinstance(node, ast.AnnAssign) else []
            for t in targets:
                if isinstance(t, ast.Name) and (t.id == "DEFAULTS" or t.id.endswith("_DEFAULTS")):
                    yield f"{t.id} at line {node.lineno}"
    for node in ast.walk(tree):
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef) and node.name == "_default":
            yield f"def _default at line {node.lineno}"
        elif isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id == "_default":
            yield f"_default( at line {node.lineno}"


def test_ARCH_020_params_defaults_live_in_the_field_helpers():
    bad = {f.relative_to(ROOT).as_posix(): found for pkg in ALL_PACKAGES for f in _files(pkg)
           if (found := list(_defaults_conventions(f.read_text())))}
    assert not bad, bad
    sample = ("class P:\n    DEFAULTS = {'a': 1}\n\n\nSENSOR_DEFAULTS: dict = {}\nDEFAULT_PORT = 1\n\n\n"
              "def _default(f, v):\n    return f\n\n\nx = _default(1, 2)\n")
    assert len(list(_defaults_conventions(sample))) == 4


def _mentions_any(annotation) -> bool:
    """``Any`` anywhere in an annotation: ``Any``, ``typing.Any``, ``Any | None``, ``"Any"``."""
    for n in ast.walk(annotation):
        if isinstance(n, ast.Name) and n.id == "Any" or isinstance(n, ast.Attribute) and n.attr == "Any":
            return True
        if isinstance(n, ast.Constant) and isinstance(n.value, str):
            try:
                if _mentions_any(ast.parse(n.value, mode="eval").body):
                    return True
            except SyntaxError:
                pass
    return False


def _is_clock_name(name: str) -> bool:
    return name == "clock" or name.endswith("_clock")


def _clocks_typed_any(source: str):
    """Parameters and attributes named ``clock`` / ``*_clock`` annotated ``Any`` (they are ``fsw.clock.Clock``)."""
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef | ast.Lambda):
            a = node.args
            for arg in a.posonlyargs + a.args + a.kwonlyargs + [x for x in (a.vararg, a.kwarg) if x]:
                if _is_clock_name(arg.arg) and arg.annotation is not None and _mentions_any(arg.annotation):
                    yield f"parameter {arg.arg} at line {arg.lineno}"
        elif isinstance(node, ast.AnnAssign):
            t = node.target
            name = t.id if isinstance(t, ast.Name) else t.attr if isinstance(t, ast.Attribute) else ""
            if _is_clock_name(name) and _mentions_any(node.annotation):
                yield f"attribute {name} at line {node.lineno}"


def test_ARCH_021_clocks_are_typed_clock_not_any():
    bad = {f.relative_to(ROOT).as_posix(): found for pkg in ALL_PACKAGES for f in _files(pkg)
           if (found := list(_clocks_typed_any(f.read_text())))}
    assert not bad, bad
    sample = ("class S:\n    clock: Any\n\n"
              "    def __init__(self, clock: Any | None = None, *, wall_clock: 'Any') -> None:\n"
              "        self._clock: typing.Any = clock\n\n\n"
              "def f(clock: Clock, sim_clock: Clock | None, clocks: Any):\n    pass\n")
    assert len(list(_clocks_typed_any(sample))) == 4


def test_ARCH_022_sinks_get_the_loops_cycle_record_never_the_flight_code():
    """``CycleInputs`` carries HAL samples only (the timing is the loop's ``CycleRecord``'s); every
    ``on_cycle`` in the packages (and ground/) takes one record, no parameter is the flight code; no
    sink's module outside fsw/ drains or peeks at the flight code's event buffer (the loop hands the
    events on; the composition that owns a flight instance, harness/, may clear a warm start's)."""
    from rwdither.fsw.interfaces import CycleInputs, CycleRecord
    assert not {"slips", "lag_s"} & set(CycleInputs._fields)
    assert {"slips", "lag_s", "events", "state"} <= set(CycleRecord._fields)
    bad, peeks = [], []
    for f in [g for pkg in PACKAGES + ("ground",) for g in _files(pkg)]:
        rel = f.relative_to(ROOT).as_posix()
        src = f.read_text()
        sinks = [n for n in ast.walk(ast.parse(src)) if isinstance(n, ast.FunctionDef) and n.name == "on_cycle"]
        for node in sinks:
            names = [a.arg for a in node.args.args if a.arg != "self"]
            if len(names) != 1 or names[0] in ("fsw", "fs"):
                bad.append(f"{rel}:{node.lineno} on_cycle({', '.join(names)})")
        if sinks and not rel.startswith("fsw/") and (".events.drain()" in src or ".events.records" in src):
            peeks.append(rel)
    assert bad == [] and peeks == [], (bad, peeks)


def test_ARCH_023_the_cycle_on_plain_numbers_has_two_callers_and_fsw_imports_no_compiler():
    """``fsw.cycle.vehicle_cycle`` is called by ``FlightSoftware.step`` (CPython, every backend of
    the loop) and by the compiled populations' kernel, nowhere else; no flight-code module imports
    numba (the compiled path registers fsw's functions from outside, backends/population.py)."""
    callers = set()
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            tree = ast.parse(path.read_text())
            for node in ast.walk(tree):
                if isinstance(node, ast.Call):
                    f = node.func
                    name = f.attr if isinstance(f, ast.Attribute) else (f.id if isinstance(f, ast.Name) else None)
                    if name == "vehicle_cycle":
                        callers.add(str(path.relative_to(ROOT)))
            if pkg == "fsw":
                bad = [(m, n) for m, n in _imports(path) if m.split(".")[0] == "numba"]
                assert not bad, f"{path.relative_to(ROOT)} imports numba: {bad}"
    assert callers == {"fsw/app.py", "backends/population.py"}, callers
    from rwdither.backends import population
    from rwdither.fsw import cycle
    assert cycle.vehicle_cycle in cycle.CORE and population._fly.py_func.__module__ == "rwdither.backends.population"
