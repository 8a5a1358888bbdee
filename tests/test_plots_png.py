"""The sim's figures are written with zlib's fast setting (tools.plots.PNG): the same pixels as
PIL's default compression, a cheaper write."""
from __future__ import annotations

import struct

import numpy as np
from PIL import Image
from rwdither.fsw import config
from rwdither.tools import plots


def _zlib_level_bits(path) -> int:
    """FLEVEL of the PNG's zlib stream (0 fastest, 1 fast, 2 default, 3 maximum; RFC 1950)."""
    data = path.read_bytes()
    k = 8
    while k < len(data):
        n, kind = struct.unpack(">I4s", data[k:k + 8])
        if kind == b"IDAT":
            return data[k + 9] >> 6
        k += 12 + n
    raise AssertionError("no IDAT chunk")


def test_sim_figure_png_fast_zlib_same_pixels_as_default(tmp_path):
    path = plots.aliasing_figure(config.load(), tmp_path / "dither_aliasing.png")
    assert _zlib_level_bits(path) == 1                       # zlib levels 2-5 (PNG: level 3)
    im = Image.open(path)
    default = tmp_path / "default.png"
    im.save(default)                                         # PIL's own default level (6)
    assert _zlib_level_bits(default) == 2
    assert np.array_equal(np.asarray(Image.open(default)), np.asarray(im))
