"""Every test runs in its own temporary working directory: a command given no ``--out`` writes its
default ``rwdither-out/`` there, never into the user's checkout or the directory pytest was started in."""
from __future__ import annotations

import os
import tempfile

import pytest
from hypothesis import settings
from hypothesis.database import DirectoryBasedExampleDatabase

# hypothesis remembers its failing examples outside the checkout (no .hypothesis/ where tests run);
# pyproject.toml turns pytest's cache off for the same reason
settings.register_profile("rwdither", database=DirectoryBasedExampleDatabase(
    os.path.join(tempfile.gettempdir(), "rwdither-hypothesis")))
settings.load_profile("rwdither")


@pytest.fixture(autouse=True)
def _cwd_in_tmp(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    yield


@pytest.hookimpl(tryfirst=True)
def pytest_sessionstart(session):
    """The compiled populations' kernel (backends.population) compiled, or loaded from numba's cache,
    once before any test runs: on a fresh checkout (CI) that is ~30 s of one core here, instead of
    every pytest-xdist worker compiling it at the same time when its first simulation runs."""
    if hasattr(session.config, "workerinput"):
        return                                   # an xdist worker: the controller has done it
    from rwdither.fsw import config
    from rwdither.harness import simulation
    cfg = config.load().with_case("offset_dither").with_overrides({"scenario": {"duration_s": 0.4}})
    simulation.run(cfg, compiled=True)
