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
import functools
import logging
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
from rwdither.fsw.errors import ExitCode, RwditherError

METRICS = ("peak_roll_error_arcsec", "stuck_s", "crossing_t_s", "crossed")
STATS = ("peak_roll_error_arcsec", "stuck_s")
KINDS = ("relative", "scale", "uniform", "normal", "choice")
SEED_ROOM = 1 << 20          # the plant seeds vehicle i of a batch with sensors.seed + i (see _seeded)
MAX_VARY_VALUES = 1000            # a --vary spec's values (a choice's options); a number is at most ~25 characters
MAX_VARY_VALUE_CHARS = 100
_PATH = re.compile(r"([a-z_]+)\.([a-z0-9_]+)(?:\[([0-9]+)\])?")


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


def _split_path(path: Any) -> tuple[str, str, int | None]:
    if not isinstance(path, str):
        raise ConfigError(f"dispersion {cfgmod.short_repr(path)}: a path must be a string, section.key or "
                          f"section.key[i]")
    m = _PATH.fullmatch(path)
    if not m or len(m.group(3) or "") > 6:
        raise ConfigError(f"dispersion {cfgmod.short_repr(path)}: expected section.key or section.key[i]")
    sec, key, idx = m.group(1), m.group(2), m.group(3)
    shown = cfgmod.short_repr(path)
    if sec not in cfgmod.SECTIONS:
        raise ConfigError(f"dispersion {shown}: unknown section {cfgmod.short_repr(sec, 40)} "
                          f"(known: {', '.join(cfgmod.SECTIONS)})")
    names = {f.name for f in dataclasses.fields(cfgmod.SECTIONS[sec])}
    if key not in names:
        raise ConfigError(f"dispersion {shown}: unknown key {cfgmod.short_repr(key, 40)} "
                          f"(known: {', '.join(sorted(names))})")
    return sec, key, (int(idx) if idx is not None else None)


def _target_spec(path: str) -> dict[str, Any]:
    """The field spec a dispersion at ``path`` draws for (a list element's for ``section.key[i]``)."""
    sec, key, idx = _split_path(path)
    spec = dict(cfgmod.field_spec(cfgmod.SECTIONS[sec], key) or {})
    kind = spec.get("kind")
    if idx is None:
        return spec
    if kind not in ("vec", "flags"):
        raise ConfigError(f"dispersion {path}: {sec}.{key} is a single value, not a list: drop the [{idx}]")
    if idx >= spec["n"]:
        raise ConfigError(f"dispersion {path}: {sec}.{key} has {spec['n']} elements, index {idx} is out of "
                          f"range (0..{spec['n'] - 1})")
    return {**spec, "kind": "num" if kind == "vec" else "bool"}


def make_dispersion(path: str, spec: Any) -> Dispersion:
    """``("wheel.beta2_nm", {"relative": 0.2})`` -> a checked ``Dispersion``: the path names a field (a
    list's element with ``[i]``), the kind suits the field (numbers for a number field; ``choice`` of
    valid values for any), and every value is finite with a finite range, so every draw is a number
    (whether it is inside the field's range is checked per run: ``check_population``)."""
    target = _target_spec(path)
    fkind = target.get("kind")
    if not isinstance(spec, Mapping) or len(spec) != 1:
        raise ConfigError(f"dispersion {path}: expected one of {{{', '.join(KINDS)}: ...}}, "
                          f"got {cfgmod.short_repr(spec)}")
    (kind, a), = spec.items()
    if kind not in KINDS:
        raise ConfigError(f"dispersion {path}: unknown kind {cfgmod.short_repr(kind)} (known: {', '.join(KINDS)})")
    args = tuple(a) if isinstance(a, (list, tuple)) else (a,)
    if not args:
        raise ConfigError(f"dispersion {path}: {kind} needs values")
    if kind == "choice":
        for x in args:      # each choice must be a value the field accepts (its type and range)
            cfgmod.check_value(f"dispersion {path}: choice {cfgmod.short_repr(x, 40)}: {path}", x, target)
        return Dispersion(path, kind, args)
    if fkind in ("vec", "flags"):
        raise ConfigError(f"dispersion {path}: a list of {target['n']}: disperse one element ({path}[i]) "
                          f"or give whole lists with choice")
    if fkind != "num":
        what = {"int": "an integer", "bool": "true or false", "str": "a string",
                "choice": "one of " + ", ".join(target.get("options", ()))}.get(fkind or "", "not a number")
        raise ConfigError(f"dispersion {path}: {kind} draws numbers but the field is {what}: use choice")
    if any(isinstance(x, bool) or not isinstance(x, (int, float)) for x in args):
        raise ConfigError(f"dispersion {path}: {kind} values must be numbers, got {cfgmod.short_repr(a)}")
    want = {"relative": 1, "normal": 1, "uniform": 2, "scale": 2}[kind]
    if len(args) != want:
        raise ConfigError(f"dispersion {path}: {kind} takes {want} number(s), got {cfgmod.short_repr(a)}")
    try:
        vals = tuple(float(x) for x in args)
    except OverflowError:       # an integer beyond float range
        vals = (math.inf,)
    if not all(math.isfinite(x) for x in vals):
        raise ConfigError(f"dispersion {path}: {kind} values must be finite, got {cfgmod.short_repr(a)}")
    if kind in ("uniform", "scale") and not vals[0] <= vals[1]:
        raise ConfigError(f"dispersion {path}: {kind} needs lo <= hi, got {cfgmod.short_repr(a)}")
    if kind in ("relative", "normal") and vals[0] < 0:
        raise ConfigError(f"dispersion {path}: {kind} must be >= 0, got {cfgmod.short_repr(a)}")
    width = vals[1] - vals[0] if kind in ("uniform", "scale") else 2.0 * vals[0]
    if not math.isfinite(width) or (kind == "normal" and not math.isfinite(8.0 * vals[0])):
        raise ConfigError(f"dispersion {path}: {kind} range {cfgmod.short_repr(a)} is too wide to draw from "
                          f"(its width overflows a float)")
    return Dispersion(path, kind, vals)


def parse_vary(spec: str) -> tuple[str, Dispersion | None]:
    """``--vary`` text: ``PATH=relative:0.2``, ``PATH=scale:1.0,1.5``, ``PATH=uniform:0.95,0.999``,
    ``PATH=normal:0.01``, ``PATH=choice:2,3,5`` or ``PATH=none`` (remove that dispersion)."""
    shown = cfgmod.short_repr(spec)
    if "=" not in spec:
        raise ConfigError(f"--vary {shown}: expected PATH=KIND:VALUES (e.g. wheel.beta2_nm=relative:0.2)")
    path, rhs = (s.strip() for s in spec.split("=", 1))
    if rhs == "none":
        _split_path(path)
        return path, None
    if ":" not in rhs:
        raise ConfigError(f"--vary {shown}: expected KIND:VALUES after '='")
    kind, vals = rhs.split(":", 1)
    texts = [v.strip() for v in vals.split(",") if v.strip()]
    if len(texts) > MAX_VARY_VALUES or any(len(v) > MAX_VARY_VALUE_CHARS for v in texts):
        raise ConfigError(f"--vary {shown}: at most {MAX_VARY_VALUES} values of at most {MAX_VARY_VALUE_CHARS} "
                          f"characters each")
    values = [cfgmod.load_yaml_text(v, f"--vary {cfgmod.short_repr(path, 60)}") for v in texts]
    try:
        return path, make_dispersion(path, {kind.strip(): values})
    except ConfigError as e:
        msg = str(e)
        for pre in (f"dispersion {path}: ", f"dispersion {cfgmod.short_repr(path)}: "):
            msg = msg[len(pre):] if msg.startswith(pre) else msg
        raise ConfigError(f"--vary {shown}: {msg}") from None


def dispersion_set(data: Mapping[str, Any]) -> dict[str, Dispersion]:
    if not isinstance(data, Mapping):
        raise ConfigError("montecarlo dispersions: must be a mapping of path -> {kind: values}")
    return {p: make_dispersion(p, s) for p, s in data.items()}


@functools.lru_cache(maxsize=1)
def _embedded_sets() -> tuple[dict[str, dict[str, Dispersion]], str]:
    text = resources.files("rwdither.configs").joinpath("montecarlo.yaml").read_text()
    data = cfgmod.load_yaml_text(text, "configs/montecarlo.yaml")["montecarlo"]
    return {k: dispersion_set(v) for k, v in data["sets"].items()}, data["default"]


def embedded_sets() -> tuple[dict[str, dict[str, Dispersion]], str]:
    """The dispersion sets of configs/montecarlo.yaml and the name of the default one (read once;
    fresh mappings each call: callers may change them)."""
    sets, default = _embedded_sets()
    return {k: dict(v) for k, v in sets.items()}, default


def load_config(path: str | Path | None) -> tuple[Config, dict[str, Dispersion] | None]:
    """A config and, if the file has a ``montecarlo: {dispersions: ...}`` section, its dispersions.
    Any problem with the file (missing, binary, not YAML, an invalid table) is one ConfigError naming it."""
    if path is None:
        return cfgmod.load(None), None
    p = Path(path)
    data = cfgmod.load_yaml_file(p)
    if not isinstance(data, Mapping) or "montecarlo" not in data:
        return cfgmod.load(p), None
    mc = data["montecarlo"]
    if not isinstance(mc, Mapping) or set(mc) - {"dispersions"}:
        raise ConfigError(f"{p}: montecarlo: must be a mapping with 'dispersions' only")
    try:
        disp = dispersion_set(mc.get("dispersions") or {})
    except ConfigError as e:
        raise ConfigError(f"{p}: montecarlo: {e}") from None
    # as fsw.config.load: "base: paper" or a path beside the file, one level
    rest = cfgmod.merge_base({k: v for k, v in data.items() if k != "montecarlo"}, p)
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
    """The value at ``path`` in ``raw``; a field the config leaves out has its table's default
    (``wheel.beta2_drift``: 0)."""
    sec, key, idx = _split_path(path)
    section = raw.get(sec)
    if isinstance(section, Mapping) and key in section:
        v = section[key]
    else:
        f = next(f for f in dataclasses.fields(cfgmod.SECTIONS[sec]) if f.name == key)
        v = f.default if f.default is not dataclasses.MISSING else None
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


def run_config(s: RunSpec) -> Config:
    """Run ``s``'s config: its case's mapping with the dispersed values, validated (ConfigError)."""
    return cfgmod.from_mapping(cfgmod.deep_merge(copy.deepcopy(s.raw), overrides_for(s.raw, s.values)))


def check_population(specs: Sequence[RunSpec]) -> None:
    """Validate every run's config here (the config validator, as each task does), so that a draw
    outside a field's range, or one that fails a check between sections, stops the population with
    one ConfigError naming the run, its case and its draws before any cluster starts or any run flies."""
    for s in specs:
        try:
            run_config(s)
        except ConfigError as e:
            drawn = ", ".join(f"{p}={cfgmod.short_repr(v, 24)}" for p, v in s.values.items()) or "nothing"
            drawn = drawn if len(drawn) <= 200 else drawn[:197] + "..."
            raise ConfigError(f"montecarlo run {s.index} of case {s.case} (drew {drawn}): {e}") from None


def run_batch(specs: Sequence[RunSpec]) -> list[dict]:
    """One task: the runs of ``specs`` as one batch on the batched plant -> one result row each."""
    from rwdither.harness import simulation
    cfgs = [run_config(s) for s in specs]
    results = simulation.run(_seeded(cfgs, [s.seed for s in specs]))
    rows = []
    for s, r in zip(specs, results, strict=False):
        row = {"case": s.case, "index": s.index, "seed": s.seed}
        row.update(s.values)
        row.update({k: r.metrics[k] for k in METRICS})
        if s.raw["compensation"].get("adaptive", {}).get("enabled"):
            # the in-flight estimates (a case without the estimator has none: empty in the CSV)
            row.update({k: r.metrics[k] for k in simulation.ADAPT_METRICS})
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
    if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed < 2 ** 63:
        raise ConfigError(f"--seed {cfgmod.short_repr(seed)}: must be an integer 0..2^63-1")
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

class SchedulerError(RwditherError, ConnectionError):
    """A Dask scheduler that cannot be reached or does not answer as one (exit 2: the address is wrong)."""

    exit_code = ExitCode.BAD_INPUT


#: Address schemes ``--scheduler`` takes: Dask's TCP transport (no scheme means tcp).
SCHEDULER_SCHEMES = ("tcp",)
CONNECT_TIMEOUT_S = 10.0
_HOSTNAME = re.compile(r"(?=.{1,253}$)(?:[A-Za-z0-9](?:[A-Za-z0-9-]{0,61}[A-Za-z0-9])?\.)*"
                       r"[A-Za-z0-9](?:[A-Za-z0-9-]{0,61}[A-Za-z0-9])?\.?")
_ADDRESS = re.compile(r"(?:(?P<scheme>[A-Za-z][A-Za-z0-9+.-]{0,15})://)?(?P<host>\[[^\]]{0,64}\]|[^:/\[\]]{0,253})"
                      r":(?P<port>[0-9]{1,5})")


def parse_scheduler(address: Any) -> tuple[str, str, int]:
    """``--scheduler`` text -> (Dask address ``scheme://host:port``, host, port), or ConfigError.

    Forms: ``tcp://HOST:PORT`` or ``HOST:PORT``; HOST a name, an IPv4
    address or a bracketed IPv6 one (``[::1]``); PORT 1-65535. Nothing is connected here."""
    import ipaddress
    shown = cfgmod.short_repr(address)
    if not isinstance(address, str):
        raise ConfigError(f"--scheduler {shown}: must be an address such as tcp://HOST:8786")
    m = _ADDRESS.fullmatch(address.strip())
    if m is None:
        raise ConfigError(f"--scheduler {shown}: expected tcp://HOST:PORT (or HOST:PORT)")
    scheme = (m.group("scheme") or "tcp").lower()
    if scheme not in SCHEDULER_SCHEMES:
        raise ConfigError(f"--scheduler {shown}: unknown scheme {scheme!r}:// (known: "
                          f"{', '.join(s + '://' for s in SCHEDULER_SCHEMES)})")
    host = m.group("host")
    if host.startswith("["):
        try:
            ip = ipaddress.IPv6Address(host[1:-1])
        except ValueError:
            raise ConfigError(f"--scheduler {shown}: {cfgmod.short_repr(host)} is not an IPv6 address") from None
        host_text, host = f"[{ip.compressed}]", ip.compressed
    elif re.fullmatch(r"[0-9.]+", host):
        try:
            host = str(ipaddress.IPv4Address(host))
        except ValueError:
            raise ConfigError(f"--scheduler {shown}: {cfgmod.short_repr(host)} is not an IPv4 address") from None
        host_text = host
    elif _HOSTNAME.fullmatch(host):
        host_text = host
    else:
        raise ConfigError(f"--scheduler {shown}: {cfgmod.short_repr(host)} is not a host name or address")
    port = int(m.group("port"))
    if not 1 <= port <= 65535:
        raise ConfigError(f"--scheduler {shown}: port {port} is outside 1-65535")
    return f"{scheme}://{host_text}:{port}", host, port


class LocalDask:
    """A local Dask cluster (processes, one thread each, 127.0.0.1, no dashboard) or a client of an
    existing scheduler; a context manager that yields a ``distributed.Client``."""

    def __init__(self, workers: int = 0, scheduler: str | None = None) -> None:
        self.workers = workers
        self.scheduler = scheduler
        self.cluster: Any = None        # a distributed.LocalCluster once entered (none with a scheduler)
        self.client: Any = None

    def __enter__(self):
        import warnings

        from distributed import Client, LocalCluster
        # with the dashboard off the scheduler still serves health checks on 127.0.0.1, at 8787 or,
        # when another cluster holds that port, at a free one: not worth a warning
        warnings.filterwarnings("ignore", message="Port 8787 is already in use")
        if self.scheduler:
            self.client = connect(self.scheduler)
        else:
            # silence_logs: the cluster's own processes log only CRITICAL. A run's errors come back to
            # the client as the task's exception; what a worker logged was its shutdown racing the
            # scheduler's after a stop (a "failed to communicate with scheduler during heartbeat"
            # traceback on stderr after Ctrl-C or SIGTERM)
            self.cluster = LocalCluster(n_workers=self.workers, processes=True, threads_per_worker=1,
                                        host="127.0.0.1", dashboard_address=None,
                                        silence_logs=logging.CRITICAL)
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


def _dask_handshake(host: str, port: int, timeout_s: float) -> str | None:
    """None when what listens at host:port greets a new connection as a Dask scheduler does (its
    handshake frame: 8-byte total length, 8-byte frame count, little-endian), else why not."""
    import socket
    import struct
    try:
        with socket.create_connection((host, port), timeout=timeout_s) as sock:
            sock.settimeout(timeout_s)
            head = b""
            while len(head) < 16:
                chunk = sock.recv(16 - len(head))
                if not chunk:
                    return "it closed the connection without a Dask handshake"
                head += chunk
    except TimeoutError:
        return f"nothing answered within {timeout_s:g} s"
    except OSError as e:
        return e.strerror or type(e).__name__
    total, frames = struct.unpack("<QQ", head)
    if not (1 <= frames <= 64 and 8 * (frames + 1) <= total <= 1 << 20):
        return "what answers is not a Dask scheduler"
    return None


def connect(address: str, timeout_s: float | None = None):
    """A ``distributed.Client`` of the scheduler at ``address`` (checked by ``parse_scheduler``);
    one SchedulerError line when nothing listens there, the name does not resolve, nothing answers
    or what answers is not a Dask scheduler (each found by a plain connection first: the Client
    itself would wait without limit on a silent peer, or size a buffer from a stranger's bytes)."""
    from distributed import Client
    timeout_s = CONNECT_TIMEOUT_S if timeout_s is None else timeout_s
    addr, host, port = parse_scheduler(address)
    why = _dask_handshake(host, port, timeout_s)
    if why is not None:
        raise SchedulerError(f"--scheduler {addr}: cannot reach a Dask scheduler there: {why}")
    try:
        return Client(addr, timeout=timeout_s)
    except (OSError, ValueError, TypeError, RuntimeError) as e:   # TimeoutError, CommClosedError: OSErrors
        why = " ".join(str(e).split())[:160] or type(e).__name__
        raise SchedulerError(f"--scheduler {addr}: no Dask scheduler answered there ({why})") from None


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
    """Per case: median, p95 and max of each ``STATS`` metric; for a case that flies the in-flight
    estimator (finite ``adapt_*`` columns) also those of its estimates' relative errors, in absolute
    value, at the crossing and at the end (``adapt_abs_err``: {coulomb, viscous} x {at_crossing, final})."""
    out = {}
    for c in cases:
        mine = [r for r in rows if r["case"] == c]
        s: dict[str, Any] = {m: stats(r[m] for r in mine) for m in STATS}
        errs = {f"{p}_{tag}": [abs(r[f"adapt_{p}_err_{tag}"]) for r in mine
                               if math.isfinite(r.get(f"adapt_{p}_err_{tag}", math.nan))]
                for p in ("coulomb", "viscous") for tag in ("at_crossing", "final")}
        if any(errs.values()):
            s["adapt_abs_err"] = {k: stats(v) for k, v in errs.items()}
        out[c] = s
    return out


def write_table(rows: Sequence[dict], path: str | Path) -> Path:
    """One CSV row per run (``pandas.read_csv`` loads it): case, index, seed, dispersed values, metrics,
    and for a case with the in-flight estimator its estimates and their errors (``adapt_*``; empty,
    NaN to pandas, in the rows of other cases)."""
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
                elif v == "":
                    continue            # a column this run does not have (adapt_*: no estimator)
                elif v in ("True", "False"):
                    row[k] = v == "True"
                else:
                    try:
                        row[k] = int(v)
                    except ValueError:
                        row[k] = float(v)
            out.append(row)
    return out
