"""The helic-daq protocol v3 codec (cbc_cli.rig.protocol): known answers and round trips."""

import math
import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cbc_cli.rig import protocol as p


def test_crc16_known_answer():
    # the protocol's known answer (CRC-16/CCITT-FALSE check value of "123456789")
    assert p.crc16(b"123456789") == 0x29B1
    assert p.crc16(b"") == 0xFFFF   # init value, no final XOR


def test_frame_layout_is_the_protocols():
    frame = p.encode_frame(p.STATUS_MSG, 7, b"")
    # magic "HL" little-endian, type, seq, length, no payload, CRC over type..payload
    assert frame[:2] == b"HL"   # 0x4C48 little-endian
    assert frame[2] == 10 and frame[3] == 7 and frame[4:6] == b"\0\0"
    assert struct.unpack("<H", frame[6:8])[0] == p.crc16(frame[2:6])


@settings(max_examples=200, deadline=None)
@given(st.integers(0, 255), st.integers(0, 255), st.binary(max_size=p.MAX_PAYLOAD))
def test_frame_round_trip(msg_type, seq, payload):
    assert p.decode_frame(p.encode_frame(msg_type, seq, payload)) == (msg_type, seq, payload)


@settings(max_examples=200, deadline=None)
@given(st.binary(min_size=1, max_size=64), st.integers(0, 10_000))
def test_any_corruption_of_a_frame_is_detected(payload, where):
    # one flipped bit anywhere (magic, header, payload or CRC) is a ProtocolError, never a wrong frame:
    # CRC-16 detects every single-bit error
    frame = bytearray(p.encode_frame(p.SET_PAR, 3, payload))
    bit = where % (8 * len(frame))
    frame[bit // 8] ^= 1 << (bit % 8)
    with pytest.raises(p.ProtocolError):
        p.decode_frame(bytes(frame))


def test_oversize_and_truncated_frames_are_refused():
    with pytest.raises(p.ProtocolError, match="exceeds"):
        p.encode_frame(p.SET_PAR, 0, bytes(p.MAX_PAYLOAD + 1))
    head = struct.pack("<HBBH", p.MAGIC, 1, 0, 2000)
    with pytest.raises(p.ProtocolError, match="exceeds"):
        p.frame_length(head)
    with pytest.raises(p.ProtocolError, match="truncated"):
        p.frame_length(head[:4])
    with pytest.raises(p.ProtocolError, match="not helic-daq"):
        p.frame_length(b"HTTP/1"[:6])


def test_parameter_definitions_and_values():
    defs = [p.Param("freq", "f", 1, True), p.Param("target_coeffs", "f", 33, True), p.Param("safety", "I", 1, False),
            p.Param("experiment", "c", 16, False)]
    blob = struct.pack("<HH", 0, len(defs)) + b"".join(d.encode() for d in defs)
    start, nxt, back = p.decode_param_page(blob)
    assert (start, nxt, back) == (0, 4, defs)
    assert defs[1].size == 132 and defs[3].size == 16
    assert defs[0].unpack(defs[0].pack(83.25)) == 83.25          # exactly representable in f32
    assert defs[2].unpack(defs[2].pack(5)) == 5
    assert defs[3].unpack(defs[3].pack("cbc-sil")) == "cbc-sil"
    with pytest.raises(p.ProtocolError, match="33 elements"):
        defs[1].pack(np.zeros(5))
    with pytest.raises(p.ProtocolError, match="type code"):
        p.decode_params(b"bad\0z\x01\x00\x01")
    with pytest.raises(p.ProtocolError, match="unterminated"):
        p.decode_params(b"noend")


def test_sources_round_trip():
    src = [("x", "m"), ("phase", "turns"), ("cmd_epoch", "count")]
    assert p.decode_sources(p.encode_sources(src)) == src


def test_stream_packet_round_trip_and_length_check():
    recs = np.arange(12, dtype=np.float32).reshape(3, 4)
    header = p.StreamHeader(4, 2**32 - 1, 123456, 7, 1, 3)
    buf = p.encode_packet(header, recs)
    assert len(buf) == 20 + 4 * 4 * 3
    back, data = p.decode_packet(buf)
    assert back == header and np.array_equal(data, recs)
    with pytest.raises(p.ProtocolError, match="bytes for 3 records"):
        p.decode_packet(buf[:-4])
    with pytest.raises(p.ProtocolError, match="version"):
        p.decode_packet(buf[:2] + b"\x02" + buf[3:])


def test_fourier_series_is_helic_daqs_convention():
    # [mean, a1..a16, b1..b16] with a the cosine and b the sine terms: evaluated at any phase,
    # the series and cbc_cli's [X0, X1s, X1c, ...] are the same signal
    rng = np.random.default_rng(3)
    c = rng.standard_normal(11)     # H = 5
    series = p.fourier_series(c)
    assert series.size == 33
    for theta in np.linspace(0.0, 2 * math.pi, 7):
        k = np.arange(1, 6)
        ours = c[0] + np.sum(c[1::2] * np.sin(k * theta) + c[2::2] * np.cos(k * theta))
        k16 = np.arange(1, 17)
        theirs = series[0] + np.sum(series[1:17] * np.cos(k16 * theta) + series[17:] * np.sin(k16 * theta))
        assert theirs == pytest.approx(ours, abs=1e-12)
    assert np.array_equal(p.coefficients_from_series(series, 5), c)
    with pytest.raises(p.ProtocolError):
        p.fourier_series(np.zeros(2 * 17 + 1))


def _crc16_bitwise(data: bytes) -> int:
    """CRC-16/CCITT-FALSE bit by bit from its definition (poly 0x1021, init 0xFFFF, MSB first)."""
    crc = 0xFFFF
    for byte in data:
        crc ^= byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) & 0xFFFF if crc & 0x8000 else (crc << 1) & 0xFFFF
    return crc


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=300))
def test_crc16_is_the_definition(data):
    # the library's table-driven CRC against the bitwise definition, on any bytes
    assert p.crc16(data) == _crc16_bitwise(data)
