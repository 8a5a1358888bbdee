"""Monte Carlo over wheel, sensor and vehicle uncertainty, on the batched plant, local or on a Dask cluster.

A population is ``n`` runs per case. Run ``index`` of every case draws the same dispersed truth
(common random numbers: cases are compared on the same wheels) from a seed derived from the user's
seed and the index alone (``run_seed``), so the results do not depend on how the runs are split into
tasks, on the number of workers or on whether a cluster is used at all.

The runs are grouped by what a batch must share (control rate, scenario duration and t0) and cut into
tasks of ``batch`` vehicles; each task is one ``harness.simulation.run`` on the batched plant, executed
in this process (``workers=0``), on a local Dask cluster of ``workers`` processes (loopback only, no
dashboard) or on an existing cluster (``scheduler="tcp://host:8786"``): the same task function in
every case.
"""
from __future__ import annotations

import copy
import dataclasses
import math
import re
import zlib
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
from rwdither.fsw import config as cfgmod
from rwdither.fsw.config import Config, ConfigError

METRICS = ("peak_roll_error_arcsec", "stuck_s", "crossing_t_s", "crossed")
STATS = ("peak_roll_error_arcsec", "stuck_s")
KINDS = ("relative", "scale", "uniform", "normal", "choice")
SEED_ROOM = 1 << 20          # the plant seeds vehicle i of a batch with sensors.seed + i (see _seeded)
_PATH = re.compile(r"^([a-z_]+)\.([a-z0-9_]+)(?:\[(\d+)\])?$")


# ------------------------------------------------------------------------------------------------
# dispersions
# ------------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Dispersion:
    """One dispersed config value: ``path`` ("section.key" or "section.key[i]"), a kind and its arguments."""

    path: str
    kind: str
    args: tuple

    def draw(self, rng: np.random.Generator, nominal: Any) -> Any:
        k, a = self.kind, self.args
        if k == "choice":
            return a[int(rng.integers(len(a)))]
        if k == "uniform":
            return float(rng.uniform(a[0], a[1]))
        if k == "relative":
            return float(nominal) * float(rng.uniform(1.0 - a[0], 1.0 + a[0]))
        if k == "scale":
            return float(nominal) * float(rng.uniform(a[0], a[1]))
        if k == "normal":
            return float(nominal) + float(rng.normal(0.0, a[0]))
        raise AssertionError(k)

    def spec(self) -> dict:
        """The YAML form: ``{"relative": 0.2}``, ``{"uniform": [lo, hi]}``, ..."""
        return {self.kind: self.args[0] if self.kind in ("relative", "normal") else list(self.args)}


def _split_path(path: str) -> tuple[str, str, int | None]:
    m = _PATH.match(path)
    if not m:
        raise ConfigError(f"dispersion {path!r}: expected section.key or section.key[i]")
    sec, key, idx = m.group(1), m.group(2), m.group(3)
    if sec not in cfgmod.SECTIONS:
        raise ConfigError(f"dispersion {path!r}: unknown section {sec!r}")
    names = {f.name for f in dataclasses.fields(cfgmod.SECTIONS[sec])}
    if key not in names:
        raise ConfigError(f"dispersion {path!r}: unknown key {key!r} (known: {', '.join(sorted(names))})")
    return sec, key, (int(idx) if idx is not None else None)


def make_dispersion(path: str, spec: Any) -> Dispersion:
    """``("wheel.beta2_nm", {"relative": 0.2})`` -> a checked ``Dispersion``."""
    _split_path(path)
    if not isinstance(spec, Mapping) or len(spec) != 1:
        raise ConfigError(f"dispersion {path}: expected one of {{{', '.join(KINDS)}: ...}}, got {spec!r}")
    (kind, a), = spec.items()
    if kind not in KINDS:
        raise ConfigError(f"dispersion {path}: unknown kind {kind!r} (known: {', '.join(KINDS)})")
    args = tuple(a) if isinstance(a, (list, tuple)) else (a,)
    if not args:
        raise ConfigError(f"dispersion {path}: {kind} needs values")
    if kind == "choice":
        return Dispersion(path, kind, args)
    if any(isinstance(x, bool) or not isinstance(x, (int, float)) for x in args):
        raise ConfigError(f"dispersion {path}: {kind} values must be numbers, got {a!r}")
    want = {"relative": 1, "normal": 1, "uniform": 2, "scale": 2}[kind]
    if len(args) != want:
        raise ConfigError(f"dispersion {path}: {kind} takes {want} number(s), got {a!r}")
    if kind in ("uniform", "scale") and not args[0] <= args[1]:
        raise ConfigError(f"dispersion {path}: {kind} needs lo <= hi, got {a!r}")
    if kind in ("relative", "normal") and args[0] < 0:
        raise ConfigError(f"dispersion {path}: {kind} must be >= 0, got {a!r}")
    return Dispersion(path, kind, tuple(float(x) for x in args))


def parse_vary(spec: str) -> tuple[str, Dispersion | None]:
    """``--vary`` text: ``PATH=relative:0.2``, ``PATH=scale:1.0,1.5``, ``PATH=uniform:0.95,0.999``,
    ``PATH=normal:0.01``, ``PATH=choice:2,3,5`` or ``PATH=none`` (remove that dispersion)."""
    if "=" not in spec:
        raise ConfigError(f"--vary {spec!r}: expected PATH=KIND:VALUES (e.g. wheel.beta2_nm=relative:0.2)")
    path, rhs = (s.strip() for s in spec.split("=", 1))
    if rhs == "none":
        _split_path(path)
        return path, None
    if ":" not in rhs:
        raise ConfigError(f"--vary {spec!r}: expected KIND:VALUES after '='")
    kind, vals = rhs.split(":", 1)
    values = [cfgmod.load_yaml_text(v.strip(), f"--vary {path}") for v in vals.split(",") if v.strip()]
    return path, make_dispersion(path, {kind.strip(): values})


def dispersion_set(data: Mapping[str, Any]) -> dict[str, Dispersion]:
    if not isinstance(data, Mapping):
        raise ConfigError("montecarlo dispersions: must be a mapping of path -> {kind: values}")
    return {p: make_dispersion(p, s) for p, s in data.items()}


def embedded_sets() -> tuple[dict[str, dict[str, Dispersion]], str]:
    """The dispersion sets of configs/montecarlo.yaml and the name of the default one."""
    text = resources.files("rwdither.configs").joinpath("montecarlo.yaml").read_text()
    data = cfgmod.load_yaml_text(text, "configs/montecarlo.yaml")["montecarlo"]
    return {k: dispersion_set(v) for k, v in data["sets"].items()}, data["default"]


def load_config(path: str | Path | None) -> tuple[Config, dict[str, Dispersion] | None]:
    """A config and, if the file has a ``montecarlo: {dispersions: ...}`` section, its dispersions."""
    if path is None:
        return cfgmod.load(None), None
    p = Path(path)
    if not p.exists():
        raise ConfigError(f"{p}: no such config file")
    data = cfgmod.load_yaml_text(p.read_text(), str(p))
    if not isinstance(data, Mapping) or "montecarlo" not in data:
        return cfgmod.load(p), None
    mc = data["montecarlo"]
    disp = dispersion_set((mc or {}).get("dispersions", {})) if isinstance(mc, Mapping) else None
    if disp is None:
        raise ConfigError(f"{p}: montecarlo: must be a mapping with 'dispersions'")
    rest = {k: v for k, v in data.items() if k != "montecarlo"}
    if "base" in rest:
        # as fsw.config.load: "base: paper" or a path beside the file, one level
        name = rest.pop("base")
        if name == "paper":
            base = cfgmod.load_yaml_text(cfgmod.default_text(), "configs/paper.yaml")
        else:
            bp = p.parent / str(name)
            if not bp.is_file():
                raise ConfigError(f"{p}: base: {name!r}: no such config file ({bp})")
            base = cfgmod.load(bp).raw
        rest = cfgmod.deep_merge(dict(base), rest)
    try:
        return cfgmod.from_mapping(rest), disp
    except ConfigError as e:
        raise ConfigError(f"{p}: {e}") from None


def resolve_dispersions(file_disp: Mapping[str, Dispersion] | None, set_name: str | None,
                        vary: Sequence[str] = ()) -> dict[str, Dispersion]:
    """The dispersions of a run: the config file's section, else the named (or default) embedded set;
    then each ``--vary``."""
    sets, default = embedded_sets()
    if set_name is not None:
        if set_name not in sets:
            raise ConfigError(f"--dispersions {set_name!r}: unknown set (known: {', '.join(sets)})")
        disp = dict(sets[set_name])
    elif file_disp is not None:
        disp = dict(file_disp)
    else:
        disp = dict(sets[default])
    for v in vary:
        path, d = parse_vary(v)
        if d is None:
            disp.pop(path, None)
        else:
            disp[path] = d
    return disp


# ------------------------------------------------------------------------------------------------
# one run's draw
# ------------------------------------------------------------------------------------------------

def run_seed(seed: int, index: int) -> int:
    """The sensor-noise seed of run ``index`` (from the user's seed and the index only)."""
    s = int(np.random.SeedSequence([int(seed), int(index)]).generate_state(1)[0])
    return SEED_ROOM + s % ((1 << 31) - 2 * SEED_ROOM)


def _rng(seed: int, index: int, path: str) -> np.random.Generator:
    # one stream per (run, parameter): adding or removing a dispersion leaves the others' draws alone
    return np.random.default_rng(np.random.SeedSequence([int(seed), int(index), zlib.crc32(path.encode())]))


def _nominal(raw: Mapping[str, Any], path: str) -> Any:
    sec, key, idx = _split_path(path)
    v = raw[sec][key]
    return v[idx] if idx is not None else v


def draw(raw: Mapping[str, Any], dispersions: Mapping[str, Dispersion], seed: int, index: int) -> dict[str, Any]:
    """Run ``index``'s dispersed values, path -> value (nominals read from ``raw``)."""
    return {p: d.draw(_rng(seed, index, p), _nominal(raw, p)) for p, d in sorted(dispersions.items())}


def overrides_for(raw: Mapping[str, Any], values: Mapping[str, Any]) -> dict:
    """Path -> value draws as a nested override mapping (list elements replace their item)."""
    out: dict = {}
    for path, v in values.items():
        sec, key, idx = _split_path(path)
        d = out.setdefault(sec, {})
        if idx is None:
            d[key] = v
        else:
            lst = list(d.get(key, raw[sec][key]))
            if idx >= len(lst):
                raise ConfigError(f"dispersion {path}: {sec}.{key} has {len(lst)} elements")
            lst[idx] = v
            d[key] = lst
    return out


# ------------------------------------------------------------------------------------------------
# tasks
# ------------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class RunSpec:
    """One run: its case label, index, the case's raw config mapping and the dispersed values."""

    case: str
    index: int
    raw: dict
    values: dict
    seed: int


def _seeded(cfgs: list[Config], seeds: list[int]) -> list[Config]:
    # the plant seeds vehicle i of a batch with sensors.seed + i: subtract the position, so each run's
    # noise comes from its own seed wherever it sits in a batch
    return [c.with_overrides({"sensors": {"seed": s - i}}) for i, (c, s) in enumerate(zip(cfgs, seeds, strict=False))]


def run_batch(specs: Sequence[RunSpec]) -> list[dict]:
    """One task: the runs of ``specs`` as one batch on the batched plant -> one result row each."""
    from rwdither.harness import simulation
    cfgs = []
    for s in specs:
        c = cfgmod.from_mapping(cfgmod.deep_merge(copy.deepcopy(s.raw), overrides_for(s.raw, s.values)))
        cfgs.append(c)
    results = simulation.run(_seeded(cfgs, [s.seed for s in specs]))
    rows = []
    for s, r in zip(specs, results, strict=False):
        row = {"case": s.case, "index": s.index, "seed": s.seed}
        row.update(s.values)
        row.update({k: r.metrics[k] for k in METRICS})
        rows.append(row)
    return rows


def case_raw(cfg: Config, case: str | None) -> dict:
    c = cfg.with_case(case) if case is not None else cfg
    raw = copy.deepcopy(c.raw)
    raw.pop("cases", None)
    return raw


def population(case_raws: Mapping[str, dict], dispersions: Mapping[str, Dispersion], n: int,
               seed: int) -> list[RunSpec]:
    """``n`` runs of every case (index 0..n-1; the same draws in every case where the nominals agree)."""
    specs = []
    for case, raw in case_raws.items():
        for i in range(n):
            specs.append(RunSpec(case, i, raw, draw(raw, dispersions, seed, i), run_seed(seed, i)))
    return specs


def _group_key(s: RunSpec) -> tuple:
    sc = s.raw["scenario"]
    rate = s.values.get("controller.rate_hz", s.raw["controller"]["rate_hz"])
    dur = s.values.get("scenario.duration_s", sc["duration_s"])
    t0 = s.values.get("scenario.t0_s", sc["t0_s"])
    return (float(rate), float(dur), float(t0))


def tasks(specs: Sequence[RunSpec], batch: int) -> list[list[RunSpec]]:
    """Runs grouped by control rate, duration and t0, cut into tasks of at most ``batch`` runs."""
    groups: dict[tuple, list[RunSpec]] = {}
    for s in specs:
        groups.setdefault(_group_key(s), []).append(s)
    out = []
    for key in sorted(groups):
        g = groups[key]
        k = math.ceil(len(g) / batch)
        size = math.ceil(len(g) / k)            # even tasks rather than one short remainder
        out += [g[j:j + size] for j in range(0, len(g), size)]
    return out


def default_batch(n_runs: int, workers: int) -> int:
    """Tasks of 8-32 vehicles: at least ~4 tasks per worker for balance, large enough that a task runs
    seconds against the scheduler's milliseconds."""
    per = math.ceil(n_runs / max(1, 4 * max(1, workers)))
    return max(8, min(32, per))


# ------------------------------------------------------------------------------------------------
# execution
# ------------------------------------------------------------------------------------------------

class LocalDask:
    """A local Dask cluster (processes, one thread each, 127.0.0.1, no dashboard) or a client of an
    existing scheduler; a context manager that yields a ``distributed.Client``."""

    def __init__(self, workers: int = 0, scheduler: str | None = None) -> None:
        self.workers = workers
        self.scheduler = scheduler
        self.cluster = None
        self.client = None

    def __enter__(self):
        import warnings

        from distributed import Client, LocalCluster
        # with the dashboard off the scheduler still serves health checks on 127.0.0.1, at 8787 or,
        # when another cluster holds that port, at a free one: not worth a warning
        warnings.filterwarnings("ignore", message="Port 8787 is already in use")
        if self.scheduler:
            self.client = Client(self.scheduler)
        else:
            self.cluster = LocalCluster(n_workers=self.workers, processes=True, threads_per_worker=1,
                                        host="127.0.0.1", dashboard_address=None)
            self.client = Client(self.cluster)
        return self.client

    def __exit__(self, *exc) -> None:
        # both closed on every path (the cluster's nannies end their workers); an error closing the
        # client must not leave the cluster's processes running
        try:
            if self.client is not None:
                self.client.close()
        finally:
            if self.cluster is not None:
                self.cluster.close()


def n_workers_of(client) -> int:
    return len(client.scheduler_info().get("workers", {})) if client is not None else 0


def execute(specs: Sequence[RunSpec], client=None, batch: int | None = None,
            progress: Callable[[int, int], None] | None = None) -> list[dict]:
    """Run every spec (in this process when ``client`` is None) -> rows in spec order.

    A ``KeyboardInterrupt`` (Ctrl-C, or a stop signal under ``tools.signals.stop_signals``) goes on up
    carrying ``rows``: the runs finished so far, in spec order (closing the cluster ends the rest)."""
    w = n_workers_of(client)
    b = batch or default_batch(len(specs), w)
    tl = tasks(specs, b)
    done = 0
    rows: list[dict] = []
    order = {(s.case, s.index): k for k, s in enumerate(specs)}
    try:
        if client is None:
            for t in tl:
                rows += run_batch(t)
                done += len(t)
                if progress:
                    progress(done, len(specs))
        else:
            from distributed import as_completed
            futs = [client.submit(run_batch, t, pure=False) for t in tl]
            for f in as_completed(futs):
                r = f.result()
                rows += r
                done += len(r)
                if progress:
                    progress(done, len(specs))
    except KeyboardInterrupt as e:
        rows.sort(key=lambda r: order[(r["case"], r["index"])])
        e.rows = rows                  # type: ignore[attr-defined]
        raise
    rows.sort(key=lambda r: order[(r["case"], r["index"])])
    return rows


def warm_up(client) -> None:
    """Compile (or load the cached) plant kernels on every worker, so timing starts warm."""
    if client is None:
        return
    client.run(_warm)


def _warm() -> None:
    import logging

    from rwdither.harness import simulation
    # the tasks a stopped command leaves are cancelled when its client closes: expected, not a warning
    logging.getLogger("distributed.worker.state_machine").setLevel(logging.ERROR)
    c = cfgmod.load().with_overrides({"scenario": {"duration_s": 2.0}})
    simulation.run([c])


# ------------------------------------------------------------------------------------------------
# statistics and tables
# ------------------------------------------------------------------------------------------------

def stats(values: Iterable[float]) -> dict:
    a = np.asarray(list(values), dtype=float)
    if a.size == 0:
        return {"median": None, "p95": None, "max": None}
    return {"median": float(np.median(a)), "p95": float(np.percentile(a, 95)), "max": float(a.max())}


def summarize(rows: Sequence[dict], cases: Sequence[str]) -> dict:
    return {c: {m: stats(r[m] for r in rows if r["case"] == c) for m in STATS} for c in cases}


def write_table(rows: Sequence[dict], path: str | Path) -> Path:
    """One CSV row per run (``pandas.read_csv`` loads it): case, index, seed, dispersed values, metrics."""
    import csv
    p = Path(path)
    cols: list[str] = []
    for r in rows:
        for k in r:
            if k not in cols:
                cols.append(k)
    with p.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=cols)
        w.writeheader()
        for r in rows:
            w.writerow({k: (repr(v) if isinstance(v, float) else v) for k, v in r.items()})
    return p


def read_table(path: str | Path) -> list[dict]:
    import csv
    with Path(path).open(newline="") as f:
        out = []
        for r in csv.DictReader(f):
            row: dict[str, Any] = {}
            for k, v in r.items():
                if k == "case":
                    row[k] = v
                elif v in ("True", "False"):
                    row[k] = v == "True"
                else:
                    try:
                        row[k] = int(v)
                    except ValueError:
                        row[k] = float(v)
            out.append(row)
    return out
