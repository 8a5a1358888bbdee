"""Frame codec of the reaction-torque sensor serial stream (spec: ``docs/torque_sensor.md``).

One frame carries one sample. On the wire a frame is the COBS encoding of a 14-byte packet,
followed by one ``0x00`` delimiter (COBS guarantees the encoded bytes contain no zero)::

    packet = payload (12 bytes, little-endian) + CRC-16 (2 bytes, little-endian)
    payload = version:u8  seq:u16  t_device_us:u32  torque_nm:float32  status:u8

The CRC is CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF, not reflected, xorout 0x0000, check
value 0x29B1 for ``b"123456789"``), computed over the 12 payload bytes. A packet of 14 bytes
always COBS-encodes to exactly 15 bytes, so a frame is 16 bytes on the wire.

``FrameDecoder`` is a streaming decoder: it never raises on bad input; every rejected chunk
between two delimiters is counted once, in exactly one of ``cobs_errors``, ``bad_length``,
``crc_errors`` or ``bad_version``; every received non-delimiter byte that is not part of an
accepted frame is counted in ``garbage_bytes``. It resynchronizes on the next ``0x00``; in
addition, because every valid frame has the same encoded length, a chunk that is too long is
tried once more on its last 15 bytes, so garbage that runs straight into a frame (no zero in
between) costs that frame nothing.
"""
from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from enum import IntFlag

import crcmod.predefined
from cobs import cobs

PROTOCOL_VERSION = 1
"""Value of the payload's ``version`` byte that this codec writes and accepts."""

CRC_NAME = "CRC-16/CCITT-FALSE"
CRC_CHECK_VALUE = 0x29B1
"""CRC-16/CCITT-FALSE of the ASCII bytes ``123456789`` (the catalogue check value)."""

_crc16 = crcmod.predefined.mkCrcFun("crc-ccitt-false")

_PAYLOAD = struct.Struct("<BHIfB")
PAYLOAD_SIZE = _PAYLOAD.size            # 12
CRC_SIZE = 2
PACKET_SIZE = PAYLOAD_SIZE + CRC_SIZE   # 14
ENCODED_SIZE = PACKET_SIZE + 1          # 15: COBS adds one overhead byte per 254 data bytes
FRAME_SIZE = ENCODED_SIZE + 1           # 16 with the trailing 0x00 delimiter
DELIMITER = 0x00

SEQ_MODULUS = 1 << 16
TIME_MODULUS_US = 1 << 32


def crc16(data: bytes) -> int:
    """CRC-16/CCITT-FALSE of ``data`` (0..0xFFFF)."""
    return _crc16(data)


class DeviceStatus(IntFlag):
    """The payload's ``status`` byte as set by the sensor; 0 means a valid measurement."""

    OK = 0
    OVERRANGE = 0x01      # the measurement saturated at the sensor's full scale
    SENSOR_FAULT = 0x02   # bridge / excitation / ADC fault: the torque value is not a measurement
    NOT_READY = 0x04      # warming up or zeroing after power-on


@dataclass(frozen=True, slots=True)
class DecodedSample:
    """One accepted frame: the device's own sequence number, clock and reading.

    ``torque_nm`` is the float32 value as sent (before any driver scale/offset); ``t_device_us``
    is the device's free-running microsecond clock (wraps at 2**32).
    """

    version: int
    seq: int
    t_device_us: int
    torque_nm: float
    status: int


def _pack_float32(x: float) -> float:
    # struct refuses finite doubles beyond float32 range; a sensor saturates, so do we (to +-inf,
    # which the receiving driver flags as a range error).
    try:
        struct.pack("<f", x)
        return x
    except OverflowError:
        return math.copysign(math.inf, x)


def encode_packet(seq: int, t_device_us: int, torque_nm: float, status: int,
                  version: int = PROTOCOL_VERSION) -> bytes:
    """The 14-byte packet (payload + CRC), before COBS. ``seq`` and ``t_device_us`` wrap."""
    if not 0 <= int(status) <= 0xFF:
        raise ValueError(f"status {status} outside 0..255")
    if not 0 <= int(version) <= 0xFF:
        raise ValueError(f"version {version} outside 0..255")
    payload = _PAYLOAD.pack(int(version), int(seq) % SEQ_MODULUS, int(t_device_us) % TIME_MODULUS_US,
                            _pack_float32(float(torque_nm)), int(status))
    return payload + crc16(payload).to_bytes(CRC_SIZE, "little")


def encode_sample(seq: int, t_device_us: int, torque_nm: float, status: int = 0) -> bytes:
    """One complete 16-byte frame: COBS(packet) + ``0x00``.

    ``seq`` wraps modulo 2**16 and ``t_device_us`` modulo 2**32 (a free-running counter on the
    device); ``torque_nm`` is sent as float32 (beyond float32 range it saturates to +-inf);
    ``status`` is a ``DeviceStatus`` value 0..255 (ValueError otherwise).
    """
    return cobs.encode(encode_packet(seq, t_device_us, torque_nm, status)) + b"\x00"


def decode_packet(packet: bytes) -> DecodedSample | str:
    """Check and unpack one de-COBSed packet; returns the sample or the name of the failed check."""
    if len(packet) != PACKET_SIZE:
        return "bad_length"
    payload, crc_rx = packet[:PAYLOAD_SIZE], int.from_bytes(packet[PAYLOAD_SIZE:], "little")
    if crc16(payload) != crc_rx:
        return "crc_errors"
    version, seq, t_us, torque, status = _PAYLOAD.unpack(payload)
    if version != PROTOCOL_VERSION:
        return "bad_version"
    return DecodedSample(version, seq, t_us, torque, status)


COUNTER_NAMES = ("frames", "crc_errors", "bad_length", "cobs_errors", "bad_version",
                 "garbage_bytes", "tail_recoveries")


class FrameDecoder:
    """Streaming frame decoder; ``feed`` never raises on any byte string.

    ``synced=True`` assumes the stream starts on a frame boundary (a file, a test vector).
    ``synced=False`` (what a driver that opens a port mid-stream wants) puts the first chunk on
    probation: if it is a valid frame it is accepted, otherwise its bytes count as
    ``garbage_bytes`` but no frame error is counted, so the partial frame that a mid-stream open
    almost always sees is not reported as a CRC or length error.

    Counters (``.counters``, cumulative):
      frames          accepted frames
      crc_errors      chunks that de-COBS to 14 bytes with a wrong CRC
      bad_length      chunks that de-COBS to a length other than 14, or run past 15 bytes
      cobs_errors     chunks that are not valid COBS
      bad_version     CRC-valid packets of an unknown protocol version
      garbage_bytes   non-delimiter bytes not part of an accepted frame
      tail_recoveries over-long chunks whose last 15 bytes were a valid frame (also in frames)
    Empty chunks (consecutive delimiters, idle fill) are ignored and counted nowhere.
    """

    def __init__(self, synced: bool = True) -> None:
        self.counters: dict[str, int] = {k: 0 for k in COUNTER_NAMES}
        self._buf = bytearray()
        self._overflow = 0          # bytes of the current chunk already dropped (too long)
        self._probation = not synced

    @property
    def pending(self) -> int:
        """Bytes of the current, not yet delimited chunk held in the buffer (<= 15)."""
        return len(self._buf)

    def reset(self, synced: bool = False) -> None:
        """Drop any partial chunk (counted as garbage); unless ``synced``, the next chunk is on probation.

        A driver calls this after reopening a port; counters are kept.
        """
        self.counters["garbage_bytes"] += len(self._buf)
        self._buf.clear()
        self._overflow = 0
        self._probation = not synced

    def feed(self, data: bytes) -> list[DecodedSample]:
        """Consume ``data`` (any length, may split frames anywhere); return the accepted samples."""
        out: list[DecodedSample] = []
        buf = bytes(data)
        pos = 0
        n = len(buf)
        while pos < n:
            z = buf.find(b"\x00", pos)
            if z < 0:
                self._append(buf[pos:])
                break
            self._append(buf[pos:z])
            self._end_chunk(out)
            pos = z + 1
        return out

    def _append(self, part: bytes) -> None:
        self._buf += part
        excess = len(self._buf) - ENCODED_SIZE
        if excess > 0:
            # Keep only the newest 15 bytes: they are the only ones that can still be a frame.
            del self._buf[:excess]
            self._overflow += excess
            self.counters["garbage_bytes"] += excess

    def _end_chunk(self, out: list[DecodedSample]) -> None:
        c = self.counters
        chunk = bytes(self._buf)
        overflow = self._overflow
        self._buf.clear()
        self._overflow = 0
        probation, self._probation = self._probation, False
        if not chunk:
            return                      # idle delimiter
        result = self._decode_chunk(chunk)
        if isinstance(result, DecodedSample):
            c["frames"] += 1
            if overflow:
                c["tail_recoveries"] += 1
            out.append(result)
            return
        c["garbage_bytes"] += len(chunk)
        if not probation:
            c["bad_length" if overflow else result] += 1

    @staticmethod
    def _decode_chunk(chunk: bytes) -> DecodedSample | str:
        if len(chunk) != ENCODED_SIZE:
            # A 14-byte packet always encodes to 15 bytes; anything else cannot be a frame. Still
            # tell a structurally broken chunk from a well-formed one of the wrong size.
            try:
                cobs.decode(chunk)
            except cobs.DecodeError:
                return "cobs_errors"
            return "bad_length"
        try:
            packet = cobs.decode(chunk)
        except cobs.DecodeError:
            return "cobs_errors"
        return decode_packet(packet)

