"""Every test runs in its own temporary working directory: a command given no ``--out`` writes its
default ``rwdither-out/`` there, never into the user's checkout or the directory pytest was started in."""
from __future__ import annotations

import pytest


@pytest.fixture(autouse=True)
def _cwd_in_tmp(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    yield
