"""The error table in fsw/errors.py names every error class the project defines, with its exit code
(REQ ERR-008)."""
from __future__ import annotations

import importlib
import pkgutil
import re

from rwdither.fsw import errors
from rwdither.fsw.errors import RwditherError


def _all_error_classes() -> dict[str, type]:
    out = {}
    mods = []
    for pkg in ("fsw", "drivers", "sim", "harness", "tools", "backends", "analysis", "ground"):
        p = importlib.import_module(f"rwdither.{pkg}")
        mods += [m.name for m in pkgutil.walk_packages(p.__path__, f"rwdither.{pkg}.")]
    assert len(mods) > 50
    for name in mods:
        for v in vars(importlib.import_module(name)).values():
            if isinstance(v, type) and issubclass(v, RwditherError) and v.__module__ == name:
                out[f"{name.removeprefix('rwdither.')}.{v.__name__}"] = v
    return out


def test_ERR_008_the_table_names_every_error_class_with_its_exit_code():
    rows = {}
    for line in (errors.__doc__ or "").splitlines():
        m = re.match(r"^(?:``([\w.]+)``|:class:`(\w+)`)\s+.*?\s(BAD_INPUT|DEVICE_ERROR|FAULT)\s*$", line)
        if m:
            rows[m.group(1) or f"fsw.errors.{m.group(2)}"] = m.group(3)
    classes = {k: v for k, v in _all_error_classes().items() if k != "fsw.errors.RwditherError"}
    assert set(classes) == set(rows), (sorted(set(classes) - set(rows)), sorted(set(rows) - set(classes)))
    for name, cls in classes.items():
        assert cls.exit_code.name == rows[name], name
