"""The benchmarks are run on demand, not by the suite: this keeps them from rotting unseen. Each
one's module level (its imports of the project) must load, so a moved class breaks a test here
rather than the next person who runs the benchmark."""
from __future__ import annotations

import runpy
import sys
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parents[1] / "benchmarks"


@pytest.mark.parametrize("path", sorted(BENCH.glob("*.py")), ids=lambda p: p.name)
def test_BEN_001_every_benchmark_loads(path, monkeypatch):
    monkeypatch.syspath_prepend(str(BENCH))          # as when run as a script from its folder
    monkeypatch.setattr(sys, "argv", [str(path), "--help"])
    ns = runpy.run_path(str(path), run_name="benchmark_under_test")     # not "__main__": no run
    assert callable(ns.get("main")), f"{path.name}: no main()"
