"""Architecture rules, enforced: flight code imports neither drivers nor sim and reads no OS clock."""
import ast
import pathlib

ROOT = pathlib.Path(__file__).resolve().parents[1]


def _imports(path):
    tree = ast.parse(path.read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                yield a.name, node.lineno
        elif isinstance(node, ast.ImportFrom) and node.module:
            yield node.module, node.lineno


def test_ARCH_001_fsw_never_imports_drivers_or_sim():
    bad = []
    for f in (ROOT / "fsw").rglob("*.py"):
        for mod, line in _imports(f):
            if mod.split(".")[:2] in (["rwdither", "drivers"], ["rwdither", "sim"], ["rwdither", "tools"]):
                bad.append(f"{f.relative_to(ROOT)}:{line} imports {mod}")
    assert not bad, bad


def test_ARCH_002_fsw_reads_the_os_clock_only_in_clock_module():
    bad = []
    for f in (ROOT / "fsw").rglob("*.py"):
        if f.name == "clock.py":
            continue
        for mod, line in _imports(f):
            if mod in ("time", "datetime", "random"):
                bad.append(f"{f.relative_to(ROOT)}:{line} imports {mod}")
    assert not bad, bad


def test_ARCH_003_sim_never_imports_fsw_control():
    bad = []
    for f in (ROOT / "sim").rglob("*.py"):
        for mod, line in _imports(f):
            if mod.startswith("rwdither.fsw.control") or mod.startswith("rwdither.fsw.app"):
                bad.append(f"{f.relative_to(ROOT)}:{line} imports {mod}")
    assert not bad, bad
