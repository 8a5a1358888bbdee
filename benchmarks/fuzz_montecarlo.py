"""Fuzz what ``rwdither montecarlo`` checks before it starts a cluster (run on demand, not part of the tests).

    python benchmarks/fuzz_montecarlo.py [--n 100000] [--seed 1] [--classes vary,scheduler,config,argv]
                                         [--timeout 10] [--show 5]

Random inputs go through the functions the command calls before a cluster exists (no cluster is
started, nothing is connected):

- ``vary``: lists of 1-3 ``--vary`` specs (valid and mutated paths, indices, kinds and values: huge,
  subnormal and non-finite numbers, integers beyond float range, text, YAML specials) ->
  ``resolve_dispersions`` -> ``population`` (2 runs of each of 2 cases) -> ``check_population``;
- ``scheduler``: ``--scheduler`` strings (schemes, host names, IPv4/IPv6, ports, junk) ->
  ``parse_scheduler``;
- ``config``: config file bytes (random bytes, mutated ``configs/paper.yaml``, YAML with a
  ``montecarlo:`` section of generated dispersions) -> ``load_config`` -> ``resolve_dispersions``
  -> ``population`` -> ``check_population``;
- ``argv``: whole ``rwdither montecarlo`` argument lists (``--n``, ``--seed``, ``--workers``,
  ``--batch``, ``--scheduler``, ``--case``, ``--set``, ``--dispersions``, ``--vary``) -> the
  command's parser -> ``tools.montecarlo.prepare`` (the command's own pre-cluster checks).

Each input is ``ok`` (accepted), ``refused`` (one ``RwditherError`` line, or argparse's usage exit
2), ``other`` (any other exception, or an error message of several lines or over 600 characters:
an escape) or ``hang`` (still running after ``--timeout`` s, stopped by SIGALRM). Prints per-class
counts and the first ``--show`` escapes; exit status 1 if there was any.
"""
from __future__ import annotations

import argparse
import contextlib
import io
import random
import signal
import sys
import tempfile
import time
import traceback
from pathlib import Path

from rwdither.fsw import config as cfgmod
from rwdither.fsw.errors import RwditherError
from rwdither.harness import montecarlo as mc
from rwdither.tools import cli
from rwdither.tools import montecarlo as tool

MAX_MESSAGE = 600
CLASSES = ("vary", "scheduler", "config", "argv")


class _Alarm(BaseException):
    pass


def _on_alarm(signum, frame):
    raise _Alarm()


# ------------------------------------------------------------------------------------------------
# generators
# ------------------------------------------------------------------------------------------------

BASE = cfgmod.load().with_overrides({"scenario": {"duration_s": 300.0}})
RAWS = {c: mc.case_raw(BASE, c) for c in ("uncompensated", "offset")}
# the fields a dispersion can name: a section's values (a nested table, compensation.adaptive, is not one)
PATHS = [f"{sec}.{k}" for sec, t in RAWS["offset"].items() for k, v in t.items() if not isinstance(v, dict)]
KINDS = list(mc.KINDS) + ["none", "wobble", "", "Relative", "uniform ", "choice:"]
WORDS = ["dahl", "coulomb", "rpm", "rad_s", "truncate", "round", "free", "fixed_base", "command", "estimate",
         "electronics", "fsw", "none", "one_cycle", "true", "false", "yes", "no", "~", "null", "x", ""]
YAML_ODD = [".inf", "-.inf", ".nan", "1e308", "-1e308", "1.7976931348623157e308", "2e308", "5e-324", "1e-320",
            "-0.0", "0x1F", "0o17", "1_000", "1e", "--1", "1..2", "[1, 2]", "[1,", "{a: 1}", "&a 1", "*a",
            "!!python/none", "!!binary aGk=", "2001-02-30", "12:30:00", "'quoted'", '"dq"', "|", ">", "#c",
            "? x", "- 1", "\t", "\x00", "\ud800", "\ufeff", "é", "9" * 400, "1" + "0" * 400]


def number_text(rng: random.Random) -> str:
    r = rng.random()
    if r < 0.25:
        return repr(rng.uniform(-2, 2))
    if r < 0.45:
        return repr(rng.choice([1, -1]) * 10.0 ** rng.uniform(-320, 308.25))
    if r < 0.6:
        return str(rng.randint(-(10 ** rng.randint(1, 30)), 10 ** rng.randint(1, 30)))
    if r < 0.7:
        return str(rng.randint(0, 30))
    if r < 0.85:
        return rng.choice(YAML_ODD)
    return rng.choice(WORDS)


def junk(rng: random.Random, n: int = 12) -> str:
    alphabet = "abcxyz_.[]0123456789=:,-+ e\t\n\\'\"{}!&*#%@/é\x00\x7f\u2028"
    return "".join(rng.choice(alphabet) for _ in range(rng.randint(0, n)))


def a_path(rng: random.Random) -> str:
    r = rng.random()
    p = rng.choice(PATHS)
    if r < 0.01:                    # long names: every message must stay one short line
        sec, key = p.split(".")
        return rng.choice([sec + "." + "a" * rng.randint(60, 5000), "w" * rng.randint(60, 5000) + "." + key,
                           p + "[" + "9" * rng.randint(7, 3000) + "]"])
    if r < 0.55:
        return p
    if r < 0.8:
        return f"{p}[{rng.choice([0, 1, 2, 3, 5, 99, 10 ** 12, -1])}]"
    if r < 0.9:
        i = rng.randrange(len(p) + 1)
        return p[:i] + junk(rng, 3) + p[i:]
    return junk(rng, 20)


def _nominal(path: str):
    sec, key = path.split(".")
    return RAWS["offset"][sec][key]


def a_plausible_spec(rng: random.Random) -> str:
    """A spec that may well be accepted: a real field, a kind that suits it, values near its nominal."""
    path = rng.choice(PATHS)
    v = _nominal(path)
    if isinstance(v, list):
        i = rng.randrange(len(v) + (1 if rng.random() < 0.1 else 0))
        path, v = f"{path}[{i}]", (v[i] if i < len(v) else 0.0)
    if isinstance(v, bool) or isinstance(v, str) or isinstance(v, int) or rng.random() < 0.15:
        opts = [v, v] if not isinstance(v, (bool, str, int)) else [v]
        if isinstance(v, bool):
            opts = [True, False]
        elif isinstance(v, str):
            opts = [v] + rng.sample(WORDS, 2)
        elif isinstance(v, int):
            opts = [v, v + rng.choice([-1, 1, 2])]
        return f"{path}=choice:{','.join(str(o).lower() if isinstance(o, bool) else str(o) for o in opts)}"
    kind = rng.choice(["relative", "scale", "uniform", "normal"])
    if kind == "relative":
        return f"{path}=relative:{rng.choice([0.01, 0.1, 0.3, 0.9, 1.5])}"
    if kind == "scale":
        lo = rng.uniform(0.5, 1.2)
        return f"{path}=scale:{lo!r},{lo * rng.uniform(1.0, 1.5)!r}"
    if kind == "uniform":
        lo = v * rng.uniform(0.8, 1.0)
        return f"{path}=uniform:{min(lo, v)!r},{max(lo, v) * rng.uniform(1.0, 1.3)!r}"
    return f"{path}=normal:{abs(v) * rng.choice([0.0, 0.01, 0.1, 1.0])!r}"


def a_spec(rng: random.Random) -> str:
    if rng.random() < 0.6:
        return a_plausible_spec(rng)
    if rng.random() < 0.04:
        return junk(rng, 40)
    path, kind = a_path(rng), rng.choice(KINDS)
    if kind == "none" and rng.random() < 0.7:
        return f"{path}=none"
    k = rng.choice([0, 1, 1, 2, 2, 2, 3, 4, 6])
    vals = [number_text(rng) for _ in range(k)]
    if rng.random() < 0.01:
        vals.append(rng.choice(["z" * rng.randint(100, 5000), "[" * rng.randint(30, 3000), "1" * rng.randint(400, 5000),
                                "0." + "0" * rng.randint(400, 5000) + "1"]))
    if kind in ("uniform", "scale") and k == 2 and rng.random() < 0.5:
        vals.sort(key=lambda v: _num(v))
    text = f"{path}={kind}:{','.join(vals)}"
    r = rng.random()
    if r < 0.05:
        text = text.replace("=", "", 1)
    elif r < 0.1:
        text = text.replace(":", "", 1)
    elif r < 0.13:
        text = " " + text + " "
    return text


def _num(v: str) -> float:
    try:
        return float(v)
    except (ValueError, OverflowError):
        return 0.0


def a_scheduler(rng: random.Random) -> str:
    if rng.random() < 0.3:
        return rng.choice(["tcp://", ""]) + rng.choice(["127.0.0.1", "localhost", "[::1]", "10.0.0.7", "a.b-c.d"]) \
            + f":{rng.randint(1, 65535)}"
    if rng.random() < 0.1:
        return junk(rng, 40)
    scheme = rng.choice(["tcp://", "tcp://", "TCP://", "tls://", "udp://", "ucx://", "inproc://", "", "", "tcp:/",
                         "tcp//", "://", junk(rng, 4) + "://"])
    host = rng.choice(["127.0.0.1", "localhost", "node-3.cluster.example", "[::1]", "[fe80::1%eth0]", "[::zz]",
                       "::1", "256.1.1.1", "1.2.3", "01.02.03.004", "-bad.example", "a" * 70 + ".example",
                       ("a" * 60 + ".") * 5 + "com", "under_score", "é.example", "", "host name", "[", "]",
                       junk(rng, 10)])
    port = rng.choice(["8786", "1", "65535", "0", "65536", "99999", "-1", "", "08786", "8786 ", "0x10", "1e3",
                       str(rng.randint(0, 10 ** 7)), junk(rng, 4)])
    if rng.random() < 0.02:
        host = rng.choice(["a" * rng.randint(254, 5000), ("b" * 63 + ".") * rng.randint(4, 60) + "c",
                           "[" + "1:" * rng.randint(8, 500) + "1]", "1." * rng.randint(4, 500) + "1"])
    tail = rng.choice(["", "", "", "/", "/path", "?x=1", " ", "\n", ":1", junk(rng, 3)])
    sep = rng.choice([":", ":", ":", "", "::"])
    return f"{scheme}{host}{sep}{port}{tail}"


PAPER_BYTES = cfgmod.default_text().encode()


def mutate(b: bytes, rng: random.Random) -> bytes:
    b = bytearray(b)
    for _ in range(rng.randint(1, 6)):
        op = rng.random()
        if not b:
            b += bytes([rng.randrange(256)])
        i = rng.randrange(len(b))
        if op < 0.3:
            b[i] = rng.randrange(256)
        elif op < 0.5:
            b[i:i] = bytes(rng.randrange(256) for _ in range(rng.randint(1, 8)))
        elif op < 0.65:
            del b[i:i + rng.randint(1, 20)]
        elif op < 0.8:
            b[i:i] = rng.choice(YAML_ODD + [number_text(rng)]).encode("utf-8", "surrogatepass")
        else:
            del b[i:]
    return bytes(b)


def config_bytes(rng: random.Random) -> bytes:
    r = rng.random()
    if r < 0.1:
        return bytes(rng.randrange(256) for _ in range(rng.randint(0, 300)))
    if r < 0.3:
        return mutate(PAPER_BYTES, rng)
    lines = []
    if rng.random() < 0.9:
        lines.append(rng.choice(["base: paper"] * 6 + ["base: missing.yaml", "base: [1]", "base: ~"]))
    for _ in range(rng.choice([0, 0, 1, 2])):
        sec = rng.choice(list(cfgmod.SECTIONS))
        key = rng.choice(list(RAWS["offset"][sec]))
        lines.append(f"{sec}: {{{key}: {number_text(rng)}}}")
    disp = []
    for _ in range(rng.randint(0, 4)):
        if rng.random() < 0.6:          # a plausible spec, written as YAML
            path, rhs = a_plausible_spec(rng).split("=", 1)
            kind, vals = rhs.split(":", 1)
            arg = vals if kind in ("relative", "normal") else f"[{vals}]"
        else:
            path, kind = a_path(rng), rng.choice(list(mc.KINDS) + ["wobble"])
            vals = ", ".join(number_text(rng) for _ in range(rng.choice([1, 2, 2, 3])))
            arg = f"[{vals}]" if rng.random() < 0.7 else vals.split(",")[0]
        disp.append(f"'{path}': {{{kind}: {arg}}}")
    body = ", ".join(disp)
    mc_sec = rng.choice([f"montecarlo: {{dispersions: {{{body}}}}}"] * 6
                        + ["montecarlo: ~", "montecarlo: [1]", f"montecarlo: {{dispersions: {{{body}}}, extra: 1}}"])
    lines.append(mc_sec)
    text = "\n".join(lines) + "\n"
    data = text.encode("utf-8", "surrogatepass")
    return mutate(data, rng) if rng.random() < 0.15 else data


def an_argv(rng: random.Random) -> list[str]:
    argv = ["montecarlo"]
    if rng.random() < 0.5:
        argv += ["--n", rng.choice(["1", "2", "0", "-1", "1000001", str(2 ** 70), "x", "1.5", ""])]
    else:
        argv += ["--n", "1"]
    for flag, values in (("--seed", ["0", "1", "7", "-1", str(2 ** 63), str(2 ** 63 - 1), "x"]),
                         ("--workers", ["0", "1", "2", "0", "-1", "100000", "x"]),
                         ("--batch", ["1", "8", "32", "0", "-3", "100001", "x"]),
                         ("--dispersions", ["wheel", "identified", "full", "wheel", "nope", ""])):
        if rng.random() < 0.2:
            argv += [flag, rng.choice(values)]
    if rng.random() < 0.3:
        argv += ["--scheduler", a_scheduler(rng)]
    for _ in range(rng.choice([1, 1, 1, 2])):       # few cases: every --n runs of each are validated
        argv += ["--case", rng.choice(["offset", "uncompensated", "robust", "offset_dither", "offset", "nope", ""])]
    for _ in range(rng.choice([0, 0, 0, 1])):
        argv += ["--set", f"{rng.choice(PATHS)}={number_text(rng)}" if rng.random() < 0.8 else junk(rng, 20)]
    for _ in range(rng.choice([0, 1, 1, 2])):
        argv += ["--vary", a_spec(rng)]
    return argv


# ------------------------------------------------------------------------------------------------
# the pre-cluster checks
# ------------------------------------------------------------------------------------------------

def run_vary(rng: random.Random, td: Path) -> str:
    specs = [a_spec(rng) for _ in range(rng.randint(1, 3))]
    disp = mc.resolve_dispersions(None, rng.choice([None, "wheel", "full"]), specs)
    mc.check_population(mc.population(RAWS, disp, 2, rng.randrange(1000)))
    return repr(specs)


def run_scheduler(rng: random.Random, td: Path) -> str:
    s = a_scheduler(rng)
    mc.parse_scheduler(s)
    return repr(s)


def run_config(rng: random.Random, td: Path) -> str:
    data = config_bytes(rng)
    p = td / "pop.yaml"
    p.write_bytes(data)
    cfg, file_disp = mc.load_config(p)
    disp = mc.resolve_dispersions(file_disp, None, [])
    raws = {c or "nominal": mc.case_raw(cfg, c) for c in (list(cfg.cases)[:2] or [None])}
    mc.check_population(mc.population(raws, disp, 2, 1))
    return repr(data[:400])


PARSER = cli.build_parser(["montecarlo"])


def run_argv(rng: random.Random, td: Path) -> str:
    argv = an_argv(rng)
    with contextlib.redirect_stderr(io.StringIO()):
        try:
            args = PARSER.parse_args(argv)
        except SystemExit as e:
            if e.code == 2:
                raise _Usage() from None
            raise
    tool.prepare(args)
    return repr(argv)


class _Usage(Exception):
    pass


RUNNERS = {"vary": run_vary, "scheduler": run_scheduler, "config": run_config, "argv": run_argv}


def classify(fn, rng: random.Random, td: Path, timeout_s: float) -> tuple[str, str]:
    state = rng.getstate()
    signal.setitimer(signal.ITIMER_REAL, timeout_s)
    try:
        fn(rng, td)
        return "ok", ""
    except _Alarm:
        return "hang", _replay(fn, state, td)
    except _Usage:
        return "refused", ""
    except RwditherError as e:
        msg = str(e)
        if "\n" in msg or not msg or len(msg) > MAX_MESSAGE:
            return "other", f"{_replay(fn, state, td)}\n    message of {len(msg)} chars: {msg[:300]!r}"
        return "refused", ""
    except Exception:  # noqa: BLE001 - an escape is what the campaign looks for
        return "other", f"{_replay(fn, state, td)}\n" + "".join(traceback.format_exc(limit=-4))
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)


def _replay(fn, state, td: Path) -> str:
    """The input of the case that failed (regenerated from the generator's state, not run)."""
    rng = random.Random()
    rng.setstate(state)
    gen = {run_vary: lambda: [a_spec(rng) for _ in range(rng.randint(1, 3))],
           run_scheduler: lambda: a_scheduler(rng), run_config: lambda: config_bytes(rng)[:400],
           run_argv: lambda: an_argv(rng)}[fn]
    return f"    input: {gen()!r}"[:2000]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=100_000, help="inputs in all, spread evenly over the classes")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--classes", default=",".join(CLASSES), help=f"comma-separated subset of {', '.join(CLASSES)}")
    ap.add_argument("--timeout", type=float, default=10.0, help="seconds before an input counts as a hang")
    ap.add_argument("--show", type=int, default=5, help="escapes to print per class")
    args = ap.parse_args(argv)
    classes = [c for c in args.classes.split(",") if c]
    for c in classes:
        if c not in RUNNERS:
            ap.error(f"--classes: unknown class {c!r} (known: {', '.join(CLASSES)})")
    signal.signal(signal.SIGALRM, _on_alarm)
    rng = random.Random(args.seed)
    per = [args.n // len(classes) + (1 if k < args.n % len(classes) else 0) for k in range(len(classes))]
    escapes = 0
    t_all = time.perf_counter()
    print(f"fuzz_montecarlo: {args.n} inputs, seed {args.seed}, timeout {args.timeout:g} s")
    print(f"{'class':<10}{'inputs':>9}{'ok':>9}{'refused':>9}{'other':>7}{'hang':>6}{'slowest [s]':>13}")
    with tempfile.TemporaryDirectory() as td:
        for cls, n in zip(classes, per, strict=True):
            res = {"ok": 0, "refused": 0, "other": 0, "hang": 0}
            shown: list[str] = []
            slowest = 0.0
            for _ in range(n):
                t0 = time.perf_counter()
                kind, detail = classify(RUNNERS[cls], rng, Path(td), args.timeout)
                slowest = max(slowest, time.perf_counter() - t0)
                res[kind] += 1
                if detail and len(shown) < args.show:
                    shown.append(f"  [{cls} {kind}]\n{detail}")
            escapes += res["other"] + res["hang"]
            print(f"{cls:<10}{n:>9}{res['ok']:>9}{res['refused']:>9}{res['other']:>7}{res['hang']:>6}"
                  f"{slowest:>13.3f}", flush=True)
            for s in shown:
                print(s)
    print(f"escapes (other + hang): {escapes}; {time.perf_counter() - t_all:.0f} s")
    return 1 if escapes else 0


if __name__ == "__main__":
    sys.exit(main())
