"""The helic-daq wire protocol, version 3: control frames with CRC-16, parameter and source
definitions, the UDP stream's packets. Pure encode/decode functions; every one raises
:class:`ProtocolError` (one line: what is wrong) on bad input and never anything else.

Control frame (TCP, little-endian): ``magic u16 (0x4C48), type u8, seq u8, length u16, payload,
crc u16``, the CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF, no reflection, no final XOR) over
type, seq, length and payload. Stream packet (UDP): a 20-byte header ``magic u16, version u8,
values_per_record u8, packet_seq u32, first_sample_index u32, records_dropped u32, decimation
u16, record_count u16`` and record-major float32 values.
"""

from __future__ import annotations

import binascii
import struct
from dataclasses import dataclass

import numpy as np

MAGIC = 0x4C48
VERSION = 3
CONTROL_PORT = 2350
STREAM_PORT = 2351
DISCOVERY_PORT = 2352     # the beacon; a target on control port P answers on P + 2
MCU_REBOOT_WORD = 0x52454254   # the only value mcu_reboot accepts ("REBT")
BEACON_REQUEST = struct.pack("<HB", MAGIC, 0x01)
BEACON = struct.Struct("<HBBH6s16s16s")   # magic, 0x02, version, control_port, mac, experiment, firmware
MAX_PAYLOAD = 1024
MAX_DATAGRAM = 1472
HEADER = struct.Struct("<HBBH")           # magic, type, seq, length
STREAM_HEADER = struct.Struct("<HBBIIIHH")
STATUS = struct.Struct("<BHBfI")          # version, n_params, n_sources, sample_rate, uptime_ms

# message types
GET_PARAMS, GET_SOURCES, GET_PAR, SET_PAR, SET_BLOCK, COMMIT = 1, 2, 3, 4, 5, 6
STREAM_SETUP, STREAM_START, STREAM_STOP, STATUS_MSG, ERROR = 7, 8, 9, 10, 255
MESSAGE_NAMES = {GET_PARAMS: "GetParams", GET_SOURCES: "GetSources", GET_PAR: "GetPar", SET_PAR: "SetPar",
                 SET_BLOCK: "SetBlock", COMMIT: "Commit", STREAM_SETUP: "StreamSetup",
                 STREAM_START: "StreamStart", STREAM_STOP: "StreamStop", STATUS_MSG: "Status", ERROR: "Error"}

# error codes (payload of an Error response: code u8, request type u8)
BAD_FRAME, UNKNOWN_TYPE, BAD_INDEX, BAD_LENGTH, READ_ONLY, BAD_VALUE, BUSY = 1, 2, 3, 4, 5, 6, 7
ERROR_NAMES = {BAD_FRAME: "bad frame", UNKNOWN_TYPE: "unknown message type", BAD_INDEX: "bad parameter index",
               BAD_LENGTH: "bad length", READ_ONLY: "parameter is read-only", BAD_VALUE: "bad value",
               BUSY: "busy"}

TYPE_CODES = "BbHhIifc"


class ProtocolError(Exception):
    """A malformed frame, packet or definition; str() says what."""


def crc16(data: bytes) -> int:
    """CRC-16/CCITT-FALSE of ``data`` (known answer: b"123456789" -> 0x29B1): the standard
    library's CRC-CCITT (poly 0x1021, no reflection, no final XOR) from the initial value 0xFFFF."""
    return binascii.crc_hqx(data, 0xFFFF)


def encode_frame(msg_type: int, seq: int, payload: bytes = b"") -> bytes:
    """One control frame."""
    if len(payload) > MAX_PAYLOAD:
        raise ProtocolError(f"payload of {len(payload)} bytes exceeds {MAX_PAYLOAD}")
    body = struct.pack("<BBH", msg_type & 0xFF, seq & 0xFF, len(payload)) + payload
    return struct.pack("<H", MAGIC) + body + struct.pack("<H", crc16(body))


def frame_length(header: bytes) -> int:
    """Bytes of payload announced by a frame's 6-byte header (checks magic and length)."""
    if len(header) != HEADER.size:
        raise ProtocolError("frame header truncated")
    magic, _, _, length = HEADER.unpack(header)
    if magic != MAGIC:
        raise ProtocolError(f"bad magic 0x{magic:04X} (not helic-daq)")
    if length > MAX_PAYLOAD:
        raise ProtocolError(f"frame length {length} exceeds {MAX_PAYLOAD}")
    return length


def decode_frame(buf: bytes) -> tuple[int, int, bytes]:
    """(type, seq, payload) of one complete control frame."""
    length = frame_length(bytes(buf[:HEADER.size]))
    if len(buf) != HEADER.size + length + 2:
        raise ProtocolError(f"frame of {len(buf)} bytes, its header says {HEADER.size + length + 2}")
    _, msg_type, seq, _ = HEADER.unpack_from(buf)
    (stored,) = struct.unpack_from("<H", buf, HEADER.size + length)
    if crc16(bytes(buf[2:HEADER.size + length])) != stored:
        raise ProtocolError("CRC mismatch")
    return msg_type, seq, bytes(buf[HEADER.size:HEADER.size + length])


def encode_error(code: int, request_type: int) -> bytes:
    return struct.pack("<BB", code, request_type & 0xFF)


def decode_error(payload: bytes) -> tuple[int, int]:
    if len(payload) != 2:
        raise ProtocolError(f"error payload of {len(payload)} bytes (expected 2)")
    return payload[0], payload[1]


@dataclass(frozen=True)
class Status:
    version: int
    n_params: int
    n_sources: int
    sample_rate: float
    uptime_ms: int

    def encode(self) -> bytes:
        return STATUS.pack(self.version, self.n_params, self.n_sources, self.sample_rate, self.uptime_ms & 0xFFFFFFFF)

    @classmethod
    def decode(cls, payload: bytes) -> "Status":
        if len(payload) != STATUS.size:
            raise ProtocolError(f"Status payload of {len(payload)} bytes (expected {STATUS.size})")
        return cls(*STATUS.unpack(payload))


@dataclass(frozen=True)
class Param:
    """A parameter definition: name, struct type code, element count, writable."""

    name: str
    type: str
    count: int
    writable: bool

    @property
    def size(self) -> int:
        return struct.calcsize("<" + self.type) * self.count

    def encode(self) -> bytes:
        return self.name.encode("ascii") + b"\0" + struct.pack("<cHB", self.type.encode(), self.count, int(self.writable))

    def pack(self, values) -> bytes:
        """The raw value of ``values`` (a scalar or a sequence of count elements)."""
        if self.type == "c":
            raw = values.encode("ascii") if isinstance(values, str) else bytes(values)
            return raw[:self.count].ljust(self.count, b"\0")
        vals = np.atleast_1d(np.asarray(values)).ravel()
        if vals.size != self.count:
            raise ProtocolError(f"{self.name}: {vals.size} values for {self.count} elements")
        if self.type != "f":       # an integer type: a whole value held as a float packs as its int
            if not np.all(np.isfinite(vals)) or np.any(vals != np.round(vals)):
                raise ProtocolError(f"{self.name}: {vals.tolist()} is not a whole {self.type!r} value")
            vals = vals.astype(np.int64)
        return struct.pack(f"<{self.count}{self.type}", *vals.tolist())

    def unpack(self, raw: bytes):
        """A scalar (count 1), a tuple, or a string (type c)."""
        if len(raw) != self.size:
            raise ProtocolError(f"{self.name}: {len(raw)} bytes for a value of {self.size}")
        if self.type == "c":
            return raw.rstrip(b"\0").decode("ascii", "replace")
        vals = struct.unpack(f"<{self.count}{self.type}", raw)
        return vals[0] if self.count == 1 else vals


def _nul_string(payload: bytes, offset: int, what: str) -> tuple[str, int]:
    end = payload.find(b"\0", offset)
    if end < 0:
        raise ProtocolError(f"unterminated {what}")
    try:
        return payload[offset:end].decode("ascii"), end + 1
    except UnicodeDecodeError:
        raise ProtocolError(f"non-ASCII {what}") from None


def decode_params(payload: bytes) -> list[Param]:
    out, offset = [], 0
    while offset < len(payload):
        name, offset = _nul_string(payload, offset, "parameter name")
        if offset + 4 > len(payload):
            raise ProtocolError(f"parameter {name!r}: definition truncated")
        code, count, writable = struct.unpack_from("<cHB", payload, offset)
        code = code.decode("latin-1")
        if code not in TYPE_CODES:
            raise ProtocolError(f"parameter {name!r}: type code {code!r} is not one of {TYPE_CODES}")
        if writable not in (0, 1):
            raise ProtocolError(f"parameter {name!r}: writable flag {writable}")
        out.append(Param(name, code, count, bool(writable)))
        offset += 4
    return out


def decode_param_page(payload: bytes) -> tuple[int, int, list[Param]]:
    """(start, next, definitions) of a GetParams response."""
    if len(payload) < 4:
        raise ProtocolError("GetParams page header truncated")
    start, nxt = struct.unpack_from("<HH", payload)
    if nxt < start:
        raise ProtocolError(f"GetParams page {start}..{nxt} is reversed")
    params = decode_params(payload[4:])
    if len(params) != nxt - start:
        raise ProtocolError(f"GetParams page {start}..{nxt} holds {len(params)} definitions")
    return start, nxt, params


def encode_sources(sources) -> bytes:
    return b"".join(n.encode("ascii") + b"\0" + u.encode("ascii") + b"\0" for n, u in sources)


def decode_sources(payload: bytes) -> list[tuple[str, str]]:
    out, offset = [], 0
    while offset < len(payload):
        name, offset = _nul_string(payload, offset, "source name")
        unit, offset = _nul_string(payload, offset, "source unit")
        out.append((name, unit))
    return out


@dataclass
class StreamHeader:
    values_per_record: int
    packet_seq: int
    first_sample_index: int
    records_dropped: int
    decimation: int
    record_count: int

    def encode(self) -> bytes:
        return STREAM_HEADER.pack(MAGIC, VERSION, self.values_per_record, self.packet_seq & 0xFFFFFFFF,
                                  self.first_sample_index & 0xFFFFFFFF, self.records_dropped & 0xFFFFFFFF,
                                  self.decimation, self.record_count)


def encode_packet(header: StreamHeader, records: np.ndarray) -> bytes:
    """A stream datagram: the header and the (records, values) float32 block."""
    return header.encode() + np.ascontiguousarray(records, dtype="<f4").tobytes()


def decode_packet(buf: bytes) -> tuple[StreamHeader, np.ndarray]:
    """(header, (record_count, values_per_record) float32 records) of a stream datagram."""
    if len(buf) < STREAM_HEADER.size:
        raise ProtocolError(f"stream packet of {len(buf)} bytes (header is {STREAM_HEADER.size})")
    magic, version, values, seq, first, dropped, decimation, count = STREAM_HEADER.unpack_from(buf)
    if magic != MAGIC:
        raise ProtocolError(f"stream packet with bad magic 0x{magic:04X}")
    if version != VERSION:
        raise ProtocolError(f"stream packet of version {version} (expected {VERSION})")
    if len(buf) != STREAM_HEADER.size + 4 * values * count:
        raise ProtocolError(f"stream packet of {len(buf)} bytes for {count} records of {values} values")
    data = np.frombuffer(buf, dtype="<f4", offset=STREAM_HEADER.size).reshape(count, values)
    return StreamHeader(values, seq, first, dropped, decimation, count), data


def fourier_series(coefficients, harmonics: int = 16) -> np.ndarray:
    """helic-daq's series ``[mean, a1..a16, b1..b16]`` (a: cosine, b: sine) from cbc_cli's
    ``[X0, X1s, X1c, ..., XHs, XHc]`` (kernels.fourier's axis convention)."""
    c = np.asarray(coefficients, dtype=float)
    h = (c.size - 1) // 2
    if h > harmonics:
        raise ProtocolError(f"{h} harmonics do not fit a series of {harmonics}")
    out = np.zeros(2 * harmonics + 1)
    out[0] = c[0]
    out[1:1 + h] = c[2::2]                      # a_k = X_kc
    out[1 + harmonics:1 + harmonics + h] = c[1::2]  # b_k = X_ks
    return out


def coefficients_from_series(series, harmonics: int) -> np.ndarray:
    """The inverse of :func:`fourier_series`: cbc_cli's ``[X0, X1s, X1c, ...]`` to harmonic H."""
    s = np.asarray(series, dtype=float)
    n = (s.size - 1) // 2
    out = np.zeros(2 * harmonics + 1)
    out[0] = s[0]
    out[2::2] = s[1:1 + harmonics] if harmonics <= n else np.pad(s[1:1 + n], (0, harmonics - n))
    out[1::2] = s[1 + n:1 + n + harmonics] if harmonics <= n else np.pad(s[1 + n:], (0, harmonics - n))
    return out


def encode_beacon(version: int, control_port: int, mac: bytes, experiment: str, firmware: str) -> bytes:
    """The discovery beacon's answer (44 bytes, no CRC)."""
    return BEACON.pack(MAGIC, 0x02, version, control_port, bytes(mac)[:6].ljust(6, b"\0"),
                       experiment.encode("ascii")[:16], firmware.encode("ascii")[:16])


def decode_beacon(buf: bytes) -> dict:
    """The fields of a beacon answer (ProtocolError if it is not one)."""
    if len(buf) != BEACON.size:
        raise ProtocolError(f"beacon answer of {len(buf)} bytes (expected {BEACON.size})")
    magic, kind, version, port, mac, experiment, firmware = BEACON.unpack(buf)
    if magic != MAGIC or kind != 0x02:
        raise ProtocolError("not a beacon answer (magic or kind)")
    return {"version": version, "control_port": port, "mac": ":".join(f"{b:02x}" for b in mac),
            "experiment": experiment.rstrip(b"\0").decode("ascii", "replace"),
            "firmware": firmware.rstrip(b"\0").decode("ascii", "replace")}
