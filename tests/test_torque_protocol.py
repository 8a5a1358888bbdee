"""Torque sensor frame codec (drivers.torque_protocol).

Requirements exercised (spec: docs/torque_sensor.md):
  TSP-001 frame = COBS(payload + CRC) + 0x00, payload layout little-endian, 16 bytes on the wire
  TSP-002 CRC-16/CCITT-FALSE over the 12 payload bytes, stored little-endian
  TSP-003 seq wraps modulo 2**16, t_device_us modulo 2**32
  TSP-004 the decoder resynchronizes after garbage on the next 0x00 (and recovers a frame that
          garbage ran straight into)
  TSP-005 the decoder never raises; every rejected chunk is counted once; every byte is accounted
"""
from __future__ import annotations

import math
import struct

import numpy as np
import pytest
from cobs import cobs
from rwdither.drivers import torque_protocol as tp
from rwdither.drivers.torque_protocol import FrameDecoder, encode_packet, encode_sample

ERRORS = ("crc_errors", "bad_length", "cobs_errors", "bad_version")


def crc16_ccitt_false_bitwise(data: bytes) -> int:
    """Independent reference: MSB-first shift register, poly 0x1021, init 0xFFFF, no xorout."""
    crc = 0xFFFF
    for byte in data:
        crc ^= byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) if crc & 0x8000 else (crc << 1)
            crc &= 0xFFFF
    return crc


def errors(d: FrameDecoder) -> int:
    return sum(d.counters[k] for k in ERRORS)


def account(d: FrameDecoder, stream: bytes) -> None:
    """TSP-005 invariant: every non-delimiter byte is in a frame, in garbage, or pending."""
    non_delim = len(stream) - stream.count(0)
    assert non_delim == tp.ENCODED_SIZE * d.counters["frames"] + d.counters["garbage_bytes"] + d.pending


# ------------------------------------------------------------------------------- CRC

def test_TSP_002_crc_variant_pinned_by_check_value():
    assert tp.CRC_NAME == "CRC-16/CCITT-FALSE"
    assert tp.crc16(b"123456789") == 0x29B1 == tp.CRC_CHECK_VALUE
    assert crc16_ccitt_false_bitwise(b"123456789") == 0x29B1


def test_TSP_002_crc_matches_independent_bitwise_reference():
    rng = np.random.default_rng(7)
    for n in (0, 1, 2, 12, 13, 100):
        data = rng.integers(0, 256, n, dtype=np.uint8).tobytes()
        assert tp.crc16(data) == crc16_ccitt_false_bitwise(data)
    assert tp.crc16(b"") == 0xFFFF


# ------------------------------------------------------------------------------- golden vectors

def test_TSP_001_golden_frame_worked_by_hand():
    # seq=1, t=1000 us, torque=+0.5 N-m (float32 0x3F000000), status OK.
    # payload: 01 | 01 00 | E8 03 00 00 | 00 00 00 3F | 00 ; CRC-16/CCITT-FALSE = 0xEC73 -> 73 EC
    # COBS groups split at each zero: [01 01] [E8 03] [] [] [] [] [3F] [73 EC]
    #   -> 03 01 01 | 03 E8 03 | 01 | 01 | 01 | 01 | 02 3F | 03 73 EC ; then the 00 delimiter.
    payload = bytes.fromhex("01 0100 e8030000 0000003f 00")
    assert crc16_ccitt_false_bitwise(payload) == 0xEC73
    assert encode_packet(1, 1000, 0.5, 0) == payload + bytes.fromhex("73ec")
    frame = bytes.fromhex("03 01 01 03 e8 03 01 01 01 01 02 3f 03 73 ec 00")
    assert encode_sample(1, 1000, 0.5, 0) == frame
    assert len(frame) == tp.FRAME_SIZE == 16
    d = FrameDecoder()
    (s,) = d.feed(frame)
    assert (s.version, s.seq, s.t_device_us, s.torque_nm, s.status) == (1, 1, 1000, 0.5, 0)


def test_TSP_001_TSP_003_golden_frame_all_ones_fields_negative_torque():
    # seq=0xFFFF, t=0xFFFFFFFF us, torque=-2.0 (0xC0000000), status OVERRANGE (0x01).
    # payload: 01 | FF FF | FF FF FF FF | 00 00 00 C0 | 01 ; CRC = 0xBC4A -> 4A BC
    # COBS: [01 FF FF FF FF FF FF] [] [] [C0 01 4A BC] -> 08 01 FFx6 | 01 | 01 | 05 C0 01 4A BC
    payload = bytes.fromhex("01 ffff ffffffff 000000c0 01")
    assert crc16_ccitt_false_bitwise(payload) == 0xBC4A
    frame = bytes.fromhex("08 01 ff ff ff ff ff ff 01 01 05 c0 01 4a bc 00")
    assert encode_sample(0xFFFF, 0xFFFFFFFF, -2.0, tp.DeviceStatus.OVERRANGE) == frame
    (s,) = FrameDecoder().feed(frame)
    assert (s.seq, s.t_device_us, s.torque_nm, s.status) == (0xFFFF, 0xFFFFFFFF, -2.0, 1)


def test_TSP_001_payload_layout_is_little_endian_struct():
    pkt = encode_packet(0x1234, 0x89ABCDEF, 1.5, 0x02)
    assert pkt[:12] == bytes([1, 0x34, 0x12, 0xEF, 0xCD, 0xAB, 0x89]) + struct.pack("<f", 1.5) + b"\x02"
    assert int.from_bytes(pkt[12:], "little") == crc16_ccitt_false_bitwise(pkt[:12])


# ------------------------------------------------------------------------------- round trip

def test_TSP_001_round_trip_random_samples_float32_exact():
    rng = np.random.default_rng(11)
    n = 2000
    seqs = rng.integers(0, 1 << 16, n)
    times = rng.integers(0, 1 << 32, n, dtype=np.uint64)
    torques = rng.normal(0.0, 0.05, n)
    stats = rng.integers(0, 256, n)
    stream = b"".join(encode_sample(int(a), int(b), float(c), int(e))
                      for a, b, c, e in zip(seqs, times, torques, stats, strict=False))
    d = FrameDecoder()
    out = d.feed(stream)
    assert len(out) == n and errors(d) == 0 and d.counters["garbage_bytes"] == 0
    for s, a, b, c, e in zip(out, seqs, times, torques, stats, strict=False):
        assert (s.seq, s.t_device_us, s.status) == (a, b, e)
        assert s.torque_nm == float(np.float32(c))
    account(d, stream)


def test_TSP_003_seq_and_device_time_wrap():
    (s,) = FrameDecoder().feed(encode_sample(65536 + 5, (1 << 32) + 7, 0.0, 0))
    assert (s.seq, s.t_device_us) == (5, 7)
    (s,) = FrameDecoder().feed(encode_sample(-1, -1, 0.0, 0))
    assert (s.seq, s.t_device_us) == (0xFFFF, 0xFFFFFFFF)


def test_encoder_rejects_status_out_of_byte_range_and_saturates_float32():
    with pytest.raises(ValueError):
        encode_sample(0, 0, 0.0, 256)
    with pytest.raises(ValueError):
        encode_sample(0, 0, 0.0, -1)
    (s,) = FrameDecoder().feed(encode_sample(0, 0, 1e39, 0))
    assert s.torque_nm == math.inf
    (s,) = FrameDecoder().feed(encode_sample(0, 0, -1e39, 0))
    assert s.torque_nm == -math.inf
    (s,) = FrameDecoder().feed(encode_sample(0, 0, math.nan, 0))
    assert math.isnan(s.torque_nm)


def test_TSP_001_byte_by_byte_and_random_splits_give_same_samples():
    stream = b"".join(encode_sample(i, 10 * i, 0.001 * i, 0) for i in range(200))
    whole = FrameDecoder().feed(stream)
    d = FrameDecoder()
    one = [s for b in stream for s in d.feed(bytes([b]))]
    assert one == whole
    rng = np.random.default_rng(3)
    cuts = np.sort(rng.integers(0, len(stream), 60))
    d = FrameDecoder()
    parts = [s for a, b in zip([0, *cuts], [*cuts, len(stream)], strict=False) for s in d.feed(stream[a:b])]
    assert parts == whole and d.counters["frames"] == 200


# ------------------------------------------------------------------------------- COBS edge cases

def _find(pred, limit=200000):
    for i in range(limit):
        pkt = encode_packet(i & 0xFFFF, i, 0.0, 0)
        if pred(pkt):
            return i
    raise AssertionError("no sample found")


@pytest.mark.parametrize("case", ["no_zero", "mostly_zero", "crc_low_zero", "crc_high_zero", "both_crc_zero"])
def test_TSP_001_cobs_edge_cases(case):
    if case == "no_zero":
        # every payload byte non-zero: one COBS group of 14 bytes, code byte 0x0F
        torque = struct.unpack("<f", bytes([1, 1, 1, 0x3F]))[0]
        pkt = encode_packet(0x0101, 0x01010101, torque, 1)
        assert 0 not in pkt
        args = (0x0101, 0x01010101, torque, 1)
    elif case == "mostly_zero":
        pkt = encode_packet(0, 0, 0.0, 0)          # 01 followed by eleven zeros, then the CRC
        assert pkt[1:12] == bytes(11)
        args = (0, 0, 0.0, 0)
    else:
        low = case in ("crc_low_zero", "both_crc_zero")
        high = case in ("crc_high_zero", "both_crc_zero")
        i = _find(lambda p: (p[12] == 0) == low and (p[13] == 0) == high)
        args = (i & 0xFFFF, i, 0.0, 0)
        pkt = encode_packet(*args)
        assert (pkt[12] == 0) == low and (pkt[13] == 0) == high
    frame = encode_sample(*args)
    assert len(frame) == 16 and frame[-1] == 0 and 0 not in frame[:-1]
    assert cobs.decode(frame[:-1]) == pkt
    if case == "no_zero":
        assert frame[0] == 0x0F
    d = FrameDecoder()
    (s,) = d.feed(frame + frame)[:1]
    assert (s.seq, s.t_device_us) == (args[0] & 0xFFFF, args[1])
    assert d.counters["frames"] == 2 and errors(d) == 0


def test_TSP_001_idle_delimiters_are_ignored():
    f = encode_sample(9, 9, 0.25, 0)
    d = FrameDecoder()
    out = d.feed(b"\x00\x00" + f + b"\x00\x00\x00" + f)
    assert len(out) == 2 and errors(d) == 0 and d.counters["garbage_bytes"] == 0


# ------------------------------------------------------------------------------- errors / resync

def test_TSP_005_each_error_class_counted_once():
    good = encode_sample(1, 2, 0.125, 0)
    # CRC: flip one bit of the packet's CRC, re-encode so the COBS layer is valid
    pkt = bytearray(encode_packet(1, 2, 0.125, 0))
    pkt[-1] ^= 0x01
    bad_crc = cobs.encode(bytes(pkt)) + b"\x00"
    # version 2 with a correct CRC
    bad_ver = cobs.encode(encode_packet(1, 2, 0.125, 0, version=2)) + b"\x00"
    # a well-formed COBS chunk of the wrong size
    short = cobs.encode(b"\x01\x02\x03") + b"\x00"
    # a code byte that points past the end of the chunk
    bad_cobs = b"\x09\x01\x02\x00"
    # a 15-byte chunk that is not valid COBS (the last group overruns)
    bad_cobs15 = bytes([0x0F] + [1] * 13) + b"\x00"
    cases = {"crc_errors": bad_crc, "bad_version": bad_ver, "bad_length": short,
             "cobs_errors": bad_cobs}
    for name, chunk in cases.items():
        d = FrameDecoder()
        out = d.feed(chunk + good)
        assert len(out) == 1 and out[0].seq == 1, name
        assert d.counters[name] == 1 and errors(d) == 1, name
        assert d.counters["garbage_bytes"] == len(chunk) - 1, name
        account(d, chunk + good)
    d = FrameDecoder()
    d.feed(bad_cobs15)
    assert errors(d) == 1 and d.counters["frames"] == 0


def test_TSP_004_truncated_frame_lost_next_frame_kept():
    f1, f2 = encode_sample(1, 1, 0.1, 0), encode_sample(2, 2, 0.2, 0)
    stream = f1[:7] + f1[8:] + f2     # a byte lost on the line
    d = FrameDecoder()
    out = d.feed(stream)
    assert [s.seq for s in out] == [2] and errors(d) == 1
    account(d, stream)


def test_TSP_004_garbage_without_zero_runs_into_frame_frame_recovered():
    f = encode_sample(42, 1, -0.03, 0)
    junk = bytes(range(1, 200))       # 199 non-zero bytes: no delimiter to resync on
    d = FrameDecoder()
    out = d.feed(junk + f + f)
    assert [s.seq for s in out] == [42, 42]
    assert d.counters["tail_recoveries"] == 1 and errors(d) == 0
    assert d.counters["garbage_bytes"] == len(junk)
    assert d.pending == 0
    account(d, junk + f + f)


def test_TSP_004_garbage_with_zeros_resyncs_on_next_delimiter():
    rng = np.random.default_rng(5)
    frames = [encode_sample(i, i, 0.01 * i, 0) for i in range(50)]
    stream = b""
    for i, f in enumerate(frames):
        if i % 5 == 2:
            stream += rng.integers(0, 256, 40, dtype=np.uint8).tobytes() + b"\x00"
        stream += f
    d = FrameDecoder()
    out = d.feed(stream)
    assert [s.seq for s in out] == list(range(50))
    assert errors(d) >= 10
    account(d, stream)


def test_TSP_004_unsynced_start_discards_partial_frame_without_error():
    f = encode_sample(1, 1, 0.5, 0)
    stream = f[5:] + f + f
    d = FrameDecoder(synced=False)
    out = d.feed(stream)
    assert len(out) == 2 and errors(d) == 0
    assert d.counters["garbage_bytes"] == len(f) - 5 - 1
    account(d, stream)
    d2 = FrameDecoder(synced=True)          # the same stream on a synced decoder: one error
    assert len(d2.feed(stream)) == 2 and errors(d2) == 1


def test_TSP_004_unsynced_start_on_a_frame_boundary_keeps_the_first_frame():
    f = encode_sample(1, 1, 0.5, 0)
    d = FrameDecoder(synced=False)
    assert [s.seq for s in d.feed(f + f)] == [1, 1]
    assert errors(d) == 0 and d.counters["garbage_bytes"] == 0
    d = FrameDecoder(synced=False)           # probation ends at the first delimiter, even idle
    d.feed(b"\x00" + b"\x07\x07\x00")
    assert d.counters["cobs_errors"] == 1


def test_TSP_004_reset_drops_partial_chunk_and_hunts():
    f = encode_sample(3, 3, 0.5, 0)
    d = FrameDecoder()
    d.feed(f[:6])
    assert d.pending == 6
    d.reset()
    assert d.pending == 0 and d.counters["garbage_bytes"] == 6
    assert d.feed(f[6:] + f)[0].seq == 3 and errors(d) == 0


def test_TSP_005_over_long_chunk_memory_is_bounded():
    d = FrameDecoder()
    d.feed(b"\x55" * 100000)
    assert d.pending == tp.ENCODED_SIZE
    d.feed(b"\x00")
    assert d.counters["bad_length"] == 1 and d.counters["garbage_bytes"] == 100000


# ------------------------------------------------------------------------------- fuzz

def _complete_chunks(stream: bytes) -> int:
    parts = stream.split(b"\x00")[:-1]     # the tail after the last 0x00 is still pending
    return sum(1 for p in parts if p)


def test_TSP_005_fuzz_random_and_mutated_streams_never_raise_and_count_everything():
    rng = np.random.default_rng(20240601)
    originals = [encode_sample(i, 1000 * i, 0.001 * (i - 20), i % 3) for i in range(40)]
    valid = {(s.seq, s.t_device_us, s.torque_nm, s.status)
             for s in FrameDecoder().feed(b"".join(originals))}
    n_cases = 0
    bad_seen = 0
    for trial in range(12000):
        if trial % 2 == 0:
            # random bytes, zero-heavy half the time so short chunks of every kind occur
            n = int(rng.integers(0, 120))
            p0 = 0.5 if trial % 4 == 0 else 1 / 256
            raw = rng.integers(1, 256, n, dtype=np.uint8)
            raw[rng.random(n) < p0] = 0
            stream = raw.tobytes()
        else:
            k = int(rng.integers(1, 6))
            start = int(rng.integers(0, len(originals) - k))
            buf = bytearray(b"".join(originals[start:start + k]))
            for _ in range(int(rng.integers(1, 4))):
                op = int(rng.integers(0, 4))
                pos = int(rng.integers(0, len(buf)))
                if op == 0:
                    buf[pos] ^= 1 << int(rng.integers(0, 8))       # bit flip
                elif op == 1:
                    buf[pos] = int(rng.integers(0, 256))            # byte replace
                elif op == 2:
                    del buf[pos]                                    # byte lost
                else:
                    buf.insert(pos, int(rng.integers(0, 256)))      # byte inserted
            stream = bytes(buf)
        d = FrameDecoder()
        cuts = sorted(int(c) for c in rng.integers(0, len(stream) + 1, 3))
        out = []
        for a, b in zip([0, *cuts], [*cuts, len(stream)], strict=False):
            out += d.feed(stream[a:b])
        n_cases += 1
        # every complete, non-empty chunk is either a frame or exactly one counted error
        assert d.counters["frames"] + errors(d) == _complete_chunks(stream), stream.hex()
        assert d.counters["frames"] == len(out)
        account(d, stream)
        bad_seen += errors(d)
        if trial % 2 == 1:
            # no corrupted frame is accepted as something that was never sent
            for s in out:
                assert (s.seq, s.t_device_us, s.torque_nm, s.status) in valid
    assert n_cases >= 10_000
    assert bad_seen > 10_000
