"""What a named constructor costs the flight cycle against ``tuple.__new__`` (run on demand).

    python benchmarks/bench_named_tuples.py [--repeat 7]

Times, side by side in one run, one ``FlightSoftware.step`` of the paper's three-wheel vehicle and
the construction of each message the step builds (``WheelStatus``, ``WheelCommand``, ``CompState``,
``CompOut``, ``CycleOutputs``, ...) both ways: ``tuple.__new__(Cls, fields)`` (positional, in C) and
``Cls(name=value, ...)`` (the generated keyword constructor). Prints medians and the extra cost of
keyword construction as a share of one step.
"""
from __future__ import annotations

import argparse
import statistics
import timeit

from rwdither.fsw import config
from rwdither.fsw.app import FlightSoftware, FlightTables
from rwdither.fsw.control.attitude import AttitudeState
from rwdither.fsw.control.compensation import CompOut, CompState
from rwdither.fsw.health.validator import ValidatorState
from rwdither.fsw.interfaces import AttitudeSample, CycleInputs, CycleOutputs, TachSample, WheelCommand, WheelStatus


def _sample(cls, fill):
    return {f: fill(f) for f in cls._fields}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=7)
    a = ap.parse_args()
    cfg = config.load()
    fsw = FlightSoftware(FlightTables.from_config(cfg), 3)
    k = [0]

    def step():
        k[0] += 1
        t = 0.2 * k[0]
        fsw.step(CycleInputs(t, [TachSample(t, 100, 0, k[0]), TachSample(t, 90, 1, k[0]), TachSample(t, 3, 0, k[0])],
                             AttitudeSample(t, (0.0, 0.0, 0.0, 1.0), (0.0, 0.0, 0.0), k[0])))
    n = 2000
    step_us = statistics.median(timeit.repeat(step, number=n, repeat=a.repeat)) / n * 1e6
    per_step = {WheelStatus: 3, WheelCommand: 3, CompState: 3, CompOut: 3, CycleOutputs: 1, AttitudeState: 1,
                ValidatorState: 3}
    extra_us = 0.0
    print(f"FlightSoftware.step (3 wheels): {step_us:.2f} us (median of {a.repeat} x {n})")
    for cls, count in per_step.items():
        vals = tuple(0.0 for _ in cls._fields)
        kw = dict(zip(cls._fields, vals, strict=True))
        m = 200000
        pos = statistics.median(timeit.repeat(lambda cls=cls, vals=vals: tuple.__new__(cls, vals), number=m,
                                              repeat=a.repeat)) / m * 1e6
        named = statistics.median(timeit.repeat(lambda cls=cls, kw=kw: cls(**kw), number=m, repeat=a.repeat)) / m * 1e6
        extra_us += count * (named - pos)
        print(f"  {cls.__name__:<15} {len(cls._fields):>2} fields x{count}: tuple.__new__ {pos:.3f} us, "
              f"named {named:.3f} us")
    print(f"keyword construction costs {extra_us:.2f} us more per step: {100 * extra_us / step_us:.1f} % of a step")


if __name__ == "__main__":
    main()
