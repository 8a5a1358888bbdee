"""Truth-table tests of the digital tachometer word, ``fsw.interfaces.TachFormat``.

12 bits of magnitude plus a sign bit over +/-6000 rpm (paper Table 1): one LSB is
6000 rpm / 4095 = 1.4652 rpm = 0.15343 rad/s. An LSB edge is the rate that decodes from a count,
``decode(k, 0) = k * lsb_rad_s``; the edge tests check every count of the 12-bit range.
"""
from __future__ import annotations

import math

import numpy as np
import pytest
from rwdither.fsw import config
from rwdither.fsw.interfaces import TachFormat

TRUNC = TachFormat(12, 6000.0 * 2 * math.pi / 60, "truncate")
ROUND = TachFormat(12, 6000.0 * 2 * math.pi / 60, "round")
LSB = TRUNC.lsb_rad_s
EPS = 1e-9          # rad/s: far above the float spacing at full scale (1e-13), far below one LSB
KS = range(1, 4096)


def test_TACH_001_lsb_is_full_scale_over_4095():
    assert TRUNC.max_counts == 4095
    assert LSB == pytest.approx(6000.0 / 4095 * 2 * math.pi / 60, rel=1e-15)
    assert LSB == pytest.approx(0.15343, abs=1e-5)
    assert LSB * 60 / (2 * math.pi) == pytest.approx(1.4652, abs=1e-4)       # rpm per count
    assert config.load().tach_format() == TRUNC


def test_TACH_002_truncate_counts_around_every_lsb_edge():
    """truncate: k*LSB - eps reads k-1 and k*LSB + eps reads k, for k = 1..4095."""
    below = [k for k in KS if TRUNC.encode(k * LSB - EPS) != (k - 1, 0)]
    above = [k for k in KS if TRUNC.encode(k * LSB + EPS) != (k, 0)]
    assert below == [] and above == []
    assert TRUNC.encode(0.0) == (0, 0)
    assert TRUNC.encode(LSB - EPS) == (0, 0)          # a reading of 0 covers |w| < 1 LSB


def test_TACH_003_round_counts_around_every_half_lsb_edge():
    """round: (k - 1/2)LSB - eps reads k-1, (k - 1/2)LSB + eps and k*LSB (+/- eps) read k."""
    bad = []
    for k in KS:
        edge = (k - 0.5) * LSB
        if (ROUND.encode(edge - EPS)[0] != k - 1 or ROUND.encode(edge + EPS)[0] != k
                or ROUND.encode(k * LSB)[0] != k or ROUND.encode(k * LSB - EPS)[0] != k
                or ROUND.encode(k * LSB + EPS)[0] != k):
            bad.append(k)
    assert bad == []
    assert ROUND.encode(0.5 * LSB - EPS) == (0, 0)    # a reading of 0 covers |w| < 1/2 LSB


def test_TACH_004_truncate_exact_at_lsb_edge_and_roundtrip():
    bad = [k for k in range(4096) if TRUNC.encode(TRUNC.decode(k, 0)) != (k, 0)]
    assert bad == []


def test_TACH_005_round_ties_at_half_lsb_read_up():
    bad = [k for k in range(4095) if ROUND.encode((k + 0.5) * LSB)[0] != k + 1]
    assert bad == []


@pytest.mark.parametrize("fmt", [TRUNC, ROUND], ids=["truncate", "round"])
def test_TACH_006_sign_bit(fmt):
    """Sign bit 1 for negative rate, kept when the magnitude reads 0; -0.0 is not negative."""
    assert fmt.encode(-3.2 * LSB) == (3, 1)
    assert fmt.encode(3.2 * LSB) == (3, 0)
    assert fmt.encode(-0.2 * LSB) == (0, 1)          # below one count: direction still known
    assert fmt.encode(-1e-300) == (0, 1)
    assert fmt.encode(-0.0) == (0, 0)
    assert fmt.encode(0.0) == (0, 0)
    assert fmt.decode(0, 1) == 0.0 and fmt.decode(0, 0) == 0.0
    assert fmt.decode(3, 1) == -3 * LSB


@pytest.mark.parametrize("fmt", [TRUNC, ROUND], ids=["truncate", "round"])
def test_TACH_007_saturates_beyond_full_scale(fmt):
    fs = fmt.full_scale_rad_s
    assert fmt.encode(fs + EPS) == (4095, 0)
    assert fmt.encode(2 * fs) == (4095, 0)
    assert fmt.encode(-1e6) == (4095, 1)
    assert fmt.encode(fs - 2 * LSB) == (4093, 0)
    assert fmt.decode(*fmt.encode(1e9)) == pytest.approx(fs, rel=1e-15)


def test_TACH_008_infinite_rate_saturates():
    assert TRUNC.encode(math.inf) == (4095, 0)
    assert TRUNC.encode(-math.inf) == (4095, 1)


def test_TACH_008_nan_rate_is_rejected():
    with pytest.raises(ValueError):
        TRUNC.encode(math.nan)


def test_TACH_009_roundtrip_error_bounds():
    """truncate: 0 <= |x| - |dec| < LSB; round: ||x| - |dec|| <= LSB/2; sign kept when nonzero.
    100 000 rates uniform over +/- full scale plus rates on and next to every edge."""
    rng = np.random.default_rng(12)
    fs = TRUNC.full_scale_rad_s
    xs = list(rng.uniform(-fs, fs, 100_000))
    xs += [s * (k * LSB + d) for k in range(4095) for d in (-EPS, 0.0, EPS, 0.5 * LSB)
           for s in (1, -1)]
    xs = [x for x in xs if abs(x) <= fs]
    tol = 1e-12          # float rounding of k * lsb
    for x in xs:
        dt = TRUNC.decode(*TRUNC.encode(x))
        err = abs(x) - abs(dt)
        assert -tol <= err < LSB + tol, x
        dr = ROUND.decode(*ROUND.encode(x))
        assert abs(abs(x) - abs(dr)) <= 0.5 * LSB + tol, x
        for d in (dt, dr):
            assert d == 0.0 or math.copysign(1, d) == math.copysign(1, x)


@pytest.mark.parametrize("counts", [-1, 4096, 10_000])
def test_TACH_010_decode_rejects_out_of_range_counts(counts):
    with pytest.raises(ValueError, match="outside 0..4095"):
        TRUNC.decode(counts, 0)


def test_TACH_011_other_word_sizes():
    f = TachFormat(8, 100.0, "truncate")
    assert f.max_counts == 255 and f.lsb_rad_s == pytest.approx(100.0 / 255)
    assert f.encode(100.0 / 255 * 10.5) == (10, 0)
    assert TachFormat(8, 100.0, "round").encode(100.0 / 255 * 10.6) == (11, 0)
    assert f.encode(1000.0) == (255, 0)
    with pytest.raises(ValueError):
        f.decode(256, 0)
