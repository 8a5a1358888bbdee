"""docs/requirements.md is kept true: its tables against the test modules, read with ``ast``.

- every id in the tables is unique;
- every ``tests/<module>.py::<name>`` in a "verified by" cell names a test function that exists
  (a module-level function, or ``Class::method``), and every row is verified by a test or by a
  stated inspection;
- every requirement id that a test name (``test_COMP_003_...``) or a test docstring (module,
  class or function) under tests/ uses has its row, ranges such as ``HLT-001..004`` included.

The test modules are parsed, never imported.
"""
from __future__ import annotations

import ast
import pathlib
import re

import pytest

ROOT = pathlib.Path(__file__).resolve().parent.parent
DOC = ROOT / "docs" / "requirements.md"
TESTS = ROOT / "tests"

PART = r"[A-Z][A-Z0-9]{1,5}"
# an id in text: PREFIX-NNN, prefixes chained by hyphens (TLM-LOG-001, SIM-NSP-002)
ID_RE = re.compile(rf"\b({PART}(?:-{PART})*)-(\d{{3}})\b")
# a range in text: HLT-001..004, ID-001..ID-005, NSP-001 .. NSP-006
RANGE_RE = re.compile(rf"\b({PART}(?:-{PART})*)-(\d{{3}})\s*\.\.\s*(?:\1-)?(\d{{3}})\b")
# an id in a test name: test_COMP_003_..., test_TSP_001_TSP_003_..., test_TLM_LOG_002_...
NAME_ID_RE = re.compile(rf"(?:^|_)({PART}(?:_{PART})*)_(\d{{3}})(?=_|$)")
# standards and algorithms that look like ids but are none of ours
NOT_IDS = {"RS-232", "RS-422", "RS-485", "IEEE-754", "SHA-256", "SHA-512", "ISO-646"}
VERIFIER_RE = re.compile(r"tests/[\w/]+\.py::\w+(?:::\w+)?")
ROW_ID_RE = re.compile(rf"^{PART}(?:-{PART})*-\d{{3}}$")


def parse_rows(text: str) -> list[tuple[int, str, str, str]]:
    """(line number, id, requirement, verified by) of every table row of the document."""
    rows = []
    for n, line in enumerate(text.splitlines(), 1):
        s = line.strip()
        if not s.startswith("|"):
            continue
        cells = [c.strip() for c in re.split(r"(?<!\\)\|", s.strip("|"))]
        if cells[0] in ("id", "") or set(cells[0]) <= set("-: "):
            continue                    # header or separator
        assert len(cells) == 3, f"{DOC.name}:{n}: a row has 3 cells (id, requirement, verified by): {s!r}"
        assert ROW_ID_RE.match(cells[0]), f"{DOC.name}:{n}: {cells[0]!r} is not a requirement id"
        rows.append((n, cells[0], cells[1], cells[2]))
    return rows


def ids_in_text(text: str) -> set[str]:
    """Requirement ids a text cites, ranges expanded."""
    found = {f"{p}-{k}" for p, k in ID_RE.findall(text)}
    for p, a, b in RANGE_RE.findall(text):
        found |= {f"{p}-{k:03d}" for k in range(int(a), int(b) + 1)}
    return found - NOT_IDS


def ids_in_name(name: str) -> set[str]:
    return {f"{p.replace('_', '-')}-{k}" for p, k in NAME_ID_RE.findall(name)} - NOT_IDS


def _test_modules() -> list[pathlib.Path]:
    return sorted(p for p in TESTS.rglob("test_*.py") if p.resolve() != pathlib.Path(__file__).resolve())


def _test_functions(path: pathlib.Path) -> set[str]:
    """``name`` of every module-level test function and ``Class::name`` of every test method."""
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    out = set()
    for node in tree.body:
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef) and node.name.startswith("test"):
            out.add(node.name)
        elif isinstance(node, ast.ClassDef):
            out |= {f"{node.name}::{f.name}" for f in node.body
                    if isinstance(f, ast.FunctionDef | ast.AsyncFunctionDef) and f.name.startswith("test")}
    return out


def cited_ids(path: pathlib.Path) -> dict[str, str]:
    """Requirement id -> where a test module cites it (test names and docstrings)."""
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    rel = path.relative_to(ROOT).as_posix()
    out: dict[str, str] = {}
    for i in ids_in_text(ast.get_docstring(tree) or ""):
        out.setdefault(i, f"{rel} (module docstring)")
    for node in ast.walk(tree):
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef | ast.ClassDef):
            is_test = node.name.startswith(("test", "Test"))
            names = ids_in_name(node.name) if is_test else set()
            for i in names | ids_in_text(ast.get_docstring(node) or ""):
                out.setdefault(i, f"{rel}::{node.name}")
    return out


@pytest.fixture(scope="module")
def rows():
    got = parse_rows(DOC.read_text(encoding="utf-8"))
    assert len(got) > 100, "docs/requirements.md: tables not found"
    return got


def test_every_id_in_the_tables_is_unique(rows):
    seen: dict[str, int] = {}
    dup = [f"{i} (lines {seen[i]} and {n})" for n, i, _, _ in rows if seen.setdefault(i, n) != n]
    assert not dup, "ids given more than one row: " + ", ".join(dup)


def test_every_row_states_a_requirement_and_its_verification(rows):
    bad = [f"line {n}: {i}" for n, i, req, ver in rows
           if "shall" not in req or not (VERIFIER_RE.search(ver) or ver.startswith("inspection:"))]
    assert not bad, "rows without a requirement sentence or a verifier: " + ", ".join(bad)


def test_every_verifier_names_an_existing_test_function(rows):
    known: dict[str, set[str]] = {}
    missing = []
    for n, i, _, ver in rows:
        for ref in VERIFIER_RE.findall(ver):
            module, name = ref.split("::", 1)
            path = ROOT / module
            if module not in known:
                known[module] = _test_functions(path) if path.is_file() else set()
            if name not in known[module]:
                missing.append(f"line {n} ({i}): {ref}")
    assert not missing, "verified by a test that does not exist: " + ", ".join(missing)


def test_every_id_a_test_cites_has_its_row(rows):
    in_tables = {i for _, i, _, _ in rows}
    cited: dict[str, str] = {}
    for path in _test_modules():
        for i, where in cited_ids(path).items():
            cited.setdefault(i, where)
    lost = sorted(f"{i} ({where})" for i, where in cited.items() if i not in in_tables)
    assert not lost, "requirement ids used by tests without a row in docs/requirements.md: " + ", ".join(lost)


# --- the checker itself ------------------------------------------------------------------------------

def test_the_parsers_read_ids_ranges_and_names():
    assert ids_in_text("REQ HLT-001..004, APP-004; TLM-CKP-001 and RS-485") == {
        "HLT-001", "HLT-002", "HLT-003", "HLT-004", "APP-004", "TLM-CKP-001"}
    assert ids_in_text("ID-001..ID-003 and NSP-001 .. NSP-002") == {"ID-001", "ID-002", "ID-003",
                                                                   "NSP-001", "NSP-002"}
    assert ids_in_name("test_TSP_001_TSP_003_golden_frame") == {"TSP-001", "TSP-003"}
    assert ids_in_name("test_TLM_LOG_002_round_trip") == {"TLM-LOG-002"}
    assert ids_in_name("test_C404_010_zero_crossing") == {"C404-010"}
    assert ids_in_name("test_statusword_decoding") == set()


def test_a_row_naming_a_missing_test_is_caught(tmp_path):
    mod = tmp_path / "test_x.py"
    mod.write_text("def test_A_001_here():\n    pass\n\nclass TestK:\n    def test_in_class(self):\n        pass\n")
    assert _test_functions(mod) == {"test_A_001_here", "TestK::test_in_class"}
    rows = parse_rows("| id | requirement | verified by |\n|---|---|---|\n"
                      "| AB-001 | The x shall y. | `tests/test_x.py::test_A_001_here`<br>`tests/test_x.py::gone` |\n")
    assert rows == [(3, "AB-001", "The x shall y.",
                     "`tests/test_x.py::test_A_001_here`<br>`tests/test_x.py::gone`")]
    refs = VERIFIER_RE.findall(rows[0][3])
    assert [r.split("::", 1)[1] in _test_functions(mod) for r in refs] == [True, False]
