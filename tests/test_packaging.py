"""The built wheel, installed into a fresh virtual environment: one top-level import name
(``rwdither``), the configs inside it, a console script that runs beside unrelated top-level
``tools`` / ``sim`` modules, and a source hash over the installed package's own files."""
import base64
import csv
import hashlib
import json
import os
import shutil
import site
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

from rwdither.fsw.telemetry.log import SOURCE_PACKAGES  # what the source hash covers

ROOT = Path(__file__).resolve().parents[1]
_COPY_IGNORE = shutil.ignore_patterns(".git", ".venv", "build", "dist", "*.egg-info", "__pycache__",
                                      ".pytest_cache", "rwdither-out", "out")


def _run(cmd, cwd, env, timeout=120):
    p = subprocess.run([str(c) for c in cmd], cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)
    assert p.returncode == 0, f"{cmd}: exit {p.returncode}\n{p.stdout}\n{p.stderr}"
    return p.stdout


def _expected_source_hash(root: Path) -> str:
    """The algorithm of ``fsw.telemetry.log.source_hash`` written out again, over the checkout."""
    files = sorted((f.relative_to(root).as_posix(), f) for pkg in SOURCE_PACKAGES
                   for f in (root / pkg).rglob("*.py") if f.is_file())
    h = hashlib.sha256()
    for rel, f in files:
        data = f.read_bytes()
        h.update(f"{rel}\0{len(data)}\0".encode())
        h.update(data)
    return h.hexdigest()[:12]


def _throwaway_wheel(dest: Path) -> Path:
    """A wheel of a distribution with a top-level ``tools`` package and a ``sim`` module, each of
    which fails loudly if anything imports it (as the project would if it were not namespaced)."""
    files = {
        "tools/__init__.py": "raise ImportError('throwaway top-level tools package imported')\n",
        "tools/cli.py": "raise ImportError('throwaway tools.cli imported')\n",
        "sim.py": "raise ImportError('throwaway top-level sim module imported')\n",
        "throwaway_tools-0.0.1.dist-info/METADATA": "Metadata-Version: 2.1\nName: throwaway-tools\nVersion: 0.0.1\n",
        "throwaway_tools-0.0.1.dist-info/WHEEL": "Wheel-Version: 1.0\nGenerator: tests\nRoot-Is-Purelib: true\n"
                                                 "Tag: py3-none-any\n",
        "throwaway_tools-0.0.1.dist-info/top_level.txt": "sim\ntools\n",
    }
    record = []
    for name, text in files.items():
        data = text.encode()
        digest = base64.urlsafe_b64encode(hashlib.sha256(data).digest()).rstrip(b"=").decode()
        record.append(f"{name},sha256={digest},{len(data)}")
    record.append("throwaway_tools-0.0.1.dist-info/RECORD,,")
    path = dest / "throwaway_tools-0.0.1-py3-none-any.whl"
    with zipfile.ZipFile(path, "w") as z:
        for name, text in files.items():
            z.writestr(name, text)
        z.writestr("throwaway_tools-0.0.1.dist-info/RECORD", "\n".join(record) + "\n")
    return path


_PROBE = r"""
import importlib.metadata as md, json, site, sys
import rwdither, rwdither.fsw, rwdither.tools.cli, rwdither.configs
dist = md.distribution("rwdither")
print(json.dumps({
    "site": site.getsitepackages(),
    "path": list(rwdither.__path__),
    "modules": [rwdither.fsw.__file__, rwdither.tools.cli.__file__, list(rwdither.configs.__path__)[0]],
    "dist_at": str(dist.locate_file("")),
    "files": [str(f) for f in dist.files],
    "top_level": dist.read_text("top_level.txt"),
    "entry": [(e.name, e.value) for e in dist.entry_points if e.group == "console_scripts"],
}))
"""

_PROBE_AFTER = r"""
import json, sys
from rwdither.fsw.telemetry import log
out = {"hash": log.source_hash(), "log_file": log.__file__}
for name in ("tools", "sim"):
    try:
        __import__(name)
        out[name] = "imported"
    except ImportError as e:
        out[name] = str(e)
print(json.dumps(out))
"""


def _parent_site_dirs() -> list[str]:
    """The running interpreter's site-packages directories (a venv's own first, then its base's when
    it was made with --system-site-packages; the user site if enabled), as they exist."""
    dirs = list(site.getsitepackages())
    if site.ENABLE_USER_SITE:
        dirs.append(site.getusersitepackages())
    dirs += [sysconfig.get_paths()["purelib"], sysconfig.get_paths()["platlib"]]
    out: list[str] = []
    for d in dirs:
        if Path(d).is_dir() and d not in out:
            out.append(d)
    return out


def test_PKG_001_wheel_in_a_fresh_venv(tmp_path):
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV", "PYTHONHOME")}
    env["PIP_DISABLE_PIP_VERSION_CHECK"] = "1"
    work = tmp_path / "work"            # cwd of every child: the checkout is not on its sys.path
    work.mkdir()
    # build from a copy, so the checkout gets no build/ directory (and no stale one gets in the wheel)
    src = tmp_path / "src"
    shutil.copytree(ROOT, src, ignore=_COPY_IGNORE)
    wheels = tmp_path / "wheels"
    _run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "-w", wheels, src], work, env, timeout=300)
    (whl,) = wheels.glob("rwdither-*.whl")

    venv = tmp_path / "venv"
    _run([sys.executable, "-m", "venv", "--without-pip", venv], work, env)
    py = venv / "bin" / "python"
    site_dir = Path(_run([py, "-c", "import sysconfig; print(sysconfig.get_path('purelib'))"], work, env).strip())
    assert site_dir.is_relative_to(venv)
    # the dependencies (and pip) come from the running interpreter's site-packages, wherever they are
    # (a virtual environment's own, not only its base interpreter's, which is all --system-site-packages
    # would give): plain path lines, so their .pth files (an editable rwdither's finder) stay out
    parent = _parent_site_dirs()
    assert parent, "no site-packages directory of the running interpreter"
    (site_dir / "_rwdither_test_parent_site.pth").write_text("".join(f"{d}\n" for d in parent))
    # pip from the parent's site-packages, run by the venv's interpreter, installs into the venv
    _run([py, "-m", "pip", "install", "-q", "--no-deps", "--no-index", whl], work, env)
    assert (site_dir / "rwdither" / "fsw" / "errors.py").is_file()
    # PEP 561: every package of the project ships its type information
    for pkg in ("fsw", "drivers", "sim", "backends", "analysis", "ground", "harness", "tools"):
        assert (site_dir / "rwdither" / pkg / "py.typed").is_file(), pkg

    info = json.loads(_run([py, "-c", _PROBE], work, env))
    # `import rwdither` resolves to the venv's own copy, not to an editable checkout
    assert info["path"][0] == str(site_dir / "rwdither"), info["path"]
    assert all(Path(m).is_relative_to(site_dir / "rwdither") for m in info["modules"]), info["modules"]
    assert Path(info["dist_at"]) == site_dir
    # one top-level import name; the other entries are the dist-info and the console script
    files = info["files"]
    tops = {f.split("/")[0] for f in files if not f.startswith("..") and ".dist-info/" not in f}
    assert tops == {"rwdither"}, tops
    assert info["top_level"] is None or info["top_level"].split() == ["rwdither"]
    assert ["rwdither", "rwdither.tools.cli:main"] in [list(e) for e in info["entry"]]
    # every config and the EDS of the checkout are inside the package
    want = {f"rwdither/configs/{p.name}" for pat in ("*.yaml", "*.eds") for p in (ROOT / "configs").glob(pat)}
    assert want and {n for n in want if n.endswith(".yaml")} and {n for n in want if n.endswith(".eds")}
    assert want <= set(files), want - set(files)
    # every .py of the checkout's packages is in the wheel, and nothing else from outside them
    py_files = {f for f in files if f.endswith(".py")}
    assert py_files == {f"rwdither/{p.relative_to(src).as_posix()}" for pkg in (*SOURCE_PACKAGES, "configs")
                        for p in (src / pkg).rglob("*.py")}

    # an unrelated distribution with top-level `tools` and `sim` in the same venv
    _run([py, "-m", "pip", "install", "-q", "--no-deps", "--no-index", _throwaway_wheel(tmp_path)], work, env)
    assert (site_dir / "tools" / "__init__.py").is_file() and (site_dir / "sim.py").is_file()
    rwd = venv / "bin" / "rwdither"
    assert "usage: rwdither" in _run([rwd, "--help"], work, env)
    res = json.loads(_run([rwd, "coastdown", "--json", "--out", tmp_path / "out"], work, env))
    assert len(res["eigenvalues"]) == 2 and res["damped_freq_rad_s"] > 0 and list((tmp_path / "out").glob("*.png"))
    after = json.loads(_run([py, "-c", _PROBE_AFTER], work, env))
    assert "throwaway top-level tools" in after["tools"] and "throwaway top-level sim" in after["sim"]
    assert Path(after["log_file"]).is_relative_to(site_dir / "rwdither")
    # the installed package hashes its own files: the same value as the sources it was built from,
    # and the same algorithm as the checkout's own hash
    from rwdither.fsw.telemetry.log import source_hash
    assert after["hash"] == _expected_source_hash(src)
    assert source_hash() == _expected_source_hash(ROOT)
    with open(next(site_dir.glob("rwdither-*.dist-info")) / "RECORD", newline="") as f:
        assert {row[0] for row in csv.reader(f)} >= py_files
