"""Robust compensation design: the offset + dither design that minimises a statistic of the peak roll
error over a Monte Carlo population (docs/montecarlo.md).

The design space (``SPACE``) is the compensation table's own choices: offset size and dither
amplitude as multiples of the wheel's nominal beta2 (so the search is centred on the wheel it designs
for), dither on or off, its frequency and placement (drive electronics or flight software), the sign
rule, the rate estimator and the window width in tach LSBs. The coulomb and viscous feed-forwards
take the wheel's nominal beta2 and D.

The optimiser is optuna's TPE sampler (seeded: the same seed gives the same designs), asked for a
generation of designs at a time so every generation is one Monte Carlo execution (all its runs on the
cluster at once). Each design is flown on the same population (common random numbers), so the
designs are compared on the same wheels.
"""
from __future__ import annotations

import copy
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from rwdither.fsw import config as cfgmod
from rwdither.fsw.config import Config
from rwdither.harness import montecarlo as mc

SIGN_RULES = ("command", "last_nonzero", "sign_bit", "estimate")
PLACEMENTS = ("electronics", "fsw")
# name -> (kind, range or choices); multiples of beta2 and of the tach LSB
SPACE: dict[str, tuple[str, Any]] = {
    "offset_x_beta2": ("float", (0.5, 2.0)),
    "dither": ("bool", None),
    "dither_amplitude_x_beta2": ("float", (0.2, 2.0)),
    "dither_freq_rad_s": ("logfloat", (5.0, 40.0)),
    "dither_placement": ("choice", PLACEMENTS),
    "sign_rule": ("choice", SIGN_RULES),
    "rate_estimator": ("bool", None),
    "window_lsb": ("float", (0.9, 3.0)),     # below 1 LSB only a zero reading is inside
}
# designs every search evaluates first (with the config's own): docs/physics.md's best point, the paper's
# offset C1 = beta2 and a one-LSB window (only a zero reading inside) with the unbiased rate estimate and its sign
KNOWN = ({"offset_x_beta2": 1.0, "window_lsb": 1.0, "rate_estimator": True, "sign_rule": "estimate",
          "dither": False},)
DITHER_ONLY = ("dither_amplitude_x_beta2", "dither_freq_rad_s", "dither_placement")


def design_of(cfg: Config) -> dict:
    """The design a config flies, in the design space's terms (relative to its own wheel)."""
    c, b2, lsb = cfg.compensation, cfg.wheel.beta2_nm, cfg.tach_format().lsb_rad_s
    d = {"offset_x_beta2": round(c.offset_nm / b2, 9), "dither": bool(c.dither), "sign_rule": c.sign_rule,
         "rate_estimator": bool(c.rate_estimator), "window_lsb": round(c.window_rad_s / lsb, 6)}
    if c.dither:
        d.update({"dither_amplitude_x_beta2": round(c.dither_amplitude_nm / b2, 9),
                  "dither_freq_rad_s": c.dither_freq_rad_s, "dither_placement": c.dither_placement})
    return d


def compensation_for(cfg: Config, design: Mapping[str, Any]) -> dict:
    """The compensation table of ``design`` for ``cfg``'s wheel and tach (feed-forwards at its nominal
    beta2 and D; the offset always on)."""
    b2, lsb = cfg.wheel.beta2_nm, cfg.tach_format().lsb_rad_s
    comp = dict(cfg.raw["compensation"])
    comp.update({"viscous_ff": True, "viscous_nm_s_rad": cfg.wheel.viscous_nm_s_rad, "coulomb_ff": True,
                 "coulomb_nm": b2, "offset": True, "offset_nm": float(design["offset_x_beta2"]) * b2,
                 "window_rad_s": float(design["window_lsb"]) * lsb,
                 "rate_estimator": bool(design["rate_estimator"]), "sign_rule": design["sign_rule"],
                 "dither": bool(design["dither"])})
    if design["dither"]:
        comp.update({"dither_amplitude_nm": float(design["dither_amplitude_x_beta2"]) * b2,
                     "dither_freq_rad_s": float(design["dither_freq_rad_s"]),
                     "dither_placement": design["dither_placement"]})
    return comp


def config_for(cfg: Config, design: Mapping[str, Any]) -> Config:
    raw = copy.deepcopy(cfg.raw)
    raw["compensation"] = compensation_for(cfg, design)
    return cfgmod.from_mapping(raw)


@dataclass
class Evaluated:
    design: dict
    peak: dict                     # median, p95, max of peak roll error [arcsec]
    stuck: dict                    # median, p95, max of stuck time [s]
    value: float                   # the objective
    trial: int

    def to_json(self) -> dict:
        return {"design": self.design, "peak_roll_error_arcsec": self.peak, "stuck_s": self.stuck,
                "objective_value": self.value, "trial": self.trial}


@dataclass
class DesignResult:
    best: Evaluated
    ranked: list[Evaluated]        # every design, best first
    objective: str
    n: int
    start: Evaluated | None = None  # the config's own design on the same population
    notes: list[str] = field(default_factory=list)


def evaluate(cfg: Config, designs: Sequence[Mapping[str, Any]], dispersions: Mapping[str, mc.Dispersion],
             n: int, seed: int, client=None,
             progress: Callable[[int, int], None] | None = None) -> list[tuple[dict, dict]]:
    """Fly each design on the same ``n``-run population -> (peak stats, stuck stats) per design."""
    raws = {}
    for k, d in enumerate(designs):
        raw = copy.deepcopy(cfg.raw)
        raw.pop("cases", None)
        raw["compensation"] = compensation_for(cfg, d)
        raws[f"d{k}"] = raw
    specs = mc.population(raws, dispersions, n, seed)
    mc.check_population(specs)          # every drawn config valid before a run flies (one ConfigError line)
    rows = mc.execute(specs, client=client, progress=progress)
    s = mc.summarize(rows, list(raws))
    return [(s[k]["peak_roll_error_arcsec"], s[k]["stuck_s"]) for k in raws]


def _suggest(trial) -> dict:
    d: dict[str, Any] = {}
    for name, (kind, arg) in SPACE.items():
        if name in DITHER_ONLY and not d.get("dither"):
            continue
        if kind == "float":
            d[name] = trial.suggest_float(name, *arg)
        elif kind == "logfloat":
            d[name] = trial.suggest_float(name, *arg, log=True)
        elif kind == "bool":
            d[name] = trial.suggest_categorical(name, [False, True])
        else:
            d[name] = trial.suggest_categorical(name, list(arg))
    return d


def design(cfg: Config, dispersions: Mapping[str, mc.Dispersion], *, n: int = 64, trials: int = 48,
           generation: int = 4, objective: str = "p95", seed: int = 1, client=None, start: bool = True,
           seeds: Sequence[Mapping[str, Any]] = (),
           progress: Callable[[str], None] | None = None) -> DesignResult:
    """Search ``SPACE`` for the design minimising ``objective`` (p95 or max) of the peak roll error over
    ``n`` dispersed runs; ``trials`` designs in generations of ``generation``. With ``start`` the config's
    own design is the first trial (the search then never reports worse than what the config flies);
    ``seeds``: further designs to evaluate first (e.g. a known design, rescaled to this wheel)."""
    import optuna
    if objective not in ("p95", "max", "median"):
        raise cfgmod.ConfigError(f"--objective {objective!r}: choose p95 or max")
    import warnings
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    warnings.filterwarnings("ignore", category=optuna.exceptions.ExperimentalWarning)
    sampler = optuna.samplers.TPESampler(seed=seed, n_startup_trials=max(generation, min(16, trials // 3)),
                                         multivariate=True, group=True, constant_liar=True)
    study = optuna.create_study(direction="minimize", sampler=sampler)
    own = design_of(cfg)
    start_eval = None
    if start:
        study.enqueue_trial(own)
    for sd in seeds:
        study.enqueue_trial({k: v for k, v in sd.items() if k in SPACE})
    evaluated: list[Evaluated] = []
    k = 0
    try:
        while k < trials:
            batch = [study.ask() for _ in range(min(generation, trials - k))]
            designs = [_suggest(t) for t in batch]
            res = evaluate(cfg, designs, dispersions, n, seed, client=client)
            for t, d, (pk, st) in zip(batch, designs, res, strict=False):
                v = pk[objective]
                study.tell(t, v if v is not None and math.isfinite(v) else float("inf"))
                e = Evaluated(d, pk, st, v, t.number)
                evaluated.append(e)
                if start and t.number == 0:
                    start_eval = e
            k += len(batch)
            if progress:
                best = min(evaluated, key=lambda e: e.value)
                progress(f"design: {k}/{trials} designs, best {objective} {best.value:.3f} arcsec")
    except KeyboardInterrupt as e:
        # stopped (Ctrl-C, a stop signal): the generations evaluated whole go up with it, as ``partial``
        # (None before the first); the one in flight is lost
        e.partial = _result(evaluated, objective, n, start_eval) if evaluated else None  # type: ignore[attr-defined]
        raise
    return _result(evaluated, objective, n, start_eval)


def _result(evaluated: list[Evaluated], objective: str, n: int, start_eval: Evaluated | None) -> DesignResult:
    ranked = sorted(evaluated, key=lambda e: (e.value, e.peak["max"]))
    return DesignResult(ranked[0], ranked, objective, n, start_eval)


def flat(design: Mapping[str, Any], cfg: Config) -> dict:
    """A design in the config's own units (what ``--json``'s ``best`` reports)."""
    comp = compensation_for(cfg, design)
    keys = ["offset_nm", "window_rad_s", "rate_estimator", "sign_rule", "dither"]
    if design.get("dither"):
        keys += ["dither_amplitude_nm", "dither_freq_rad_s", "dither_placement"]
    out = {k: comp[k] for k in keys}
    out.update({k: design[k] for k in ("offset_x_beta2", "window_lsb")})
    if design.get("dither"):
        out["dither_amplitude_x_beta2"] = design["dither_amplitude_x_beta2"]
    return out
