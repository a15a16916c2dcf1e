"""The helic-daq protocol-v3 client: the control connection (parameters and sources found by
name, one request and one response at a time), the UDP stream, the discovery beacon and the
table player's upload -- the device as a host sees it, apart from any rig that drives it
(:mod:`cbc_cli.rig.remote` drives a strategy through it; ``cbc target probe`` reads with it).
Every failure is one :class:`~cbc_cli.rig.base.RigError` line naming the target; a link that
stops answering is :class:`~cbc_cli.rig.base.LinkLost`."""

from __future__ import annotations

import collections
import socket
import struct
import threading
import time
from typing import Optional

import numpy as np

from . import protocol as p
from .base import LinkLost, RigError

RECEIVE_BUFFER = 1 << 23
BUSY_RETRY_S = 2.0        # a busy target (one client at a time) is asked again for this long
TABLE_CHUNK = (p.MAX_PAYLOAD - 6) // 4   # f32 elements per SetBlock (helic-daq's own upload's chunk)


class Client:
    """The control connection to one target: one request, exactly one response; parameters and
    sources found by name at connect (never cached across connections). What helic-daq's own
    host library calls a Device: the remote rig, ``cbc target probe`` and the tests all use it."""

    def __init__(self, host: str, port: int, timeout: float):
        self.where = f"{host}:{port}"
        self.host, self.port, self.timeout = host, int(port), float(timeout)
        self.seq = 0
        try:
            self.sock = socket.create_connection((host, self.port), timeout=self.timeout)
        except OSError as exc:
            raise RigError(f"{self.where}: no target answers ({exc.strerror or exc})") from None
        self.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        try:
            self.status = self._first_status()
            if self.status.version != p.VERSION:
                raise RigError(f"{self.where}: protocol version {self.status.version}, cbc_cli speaks helic-v3 "
                               f"(version {p.VERSION})")
            self.params: dict[str, tuple[int, p.Param]] = {}
            start = 0
            while start < self.status.n_params:
                first, nxt, defs = p.decode_param_page(self.request(p.GET_PARAMS, struct.pack("<H", start)))
                if first != start or nxt <= start:
                    raise RigError(f"{self.where}: GetParams paging stalled at {start}")
                for k, d in enumerate(defs):
                    self.params[d.name] = (start + k, d)
                start = nxt
            sources = p.decode_sources(self.request(p.GET_SOURCES))
            self.sources = [name for name, _ in sources]
            self.units = dict(sources)
        except (RigError, p.ProtocolError) as exc:
            self.close()
            raise RigError(str(exc) if isinstance(exc, RigError) else f"{self.where}: {exc}") from None

    def _first_status(self) -> p.Status:
        """Status, the first request; a target still busy with a client that just left (it sees
        the close within a second) is asked again on a new connection for up to BUSY_RETRY_S."""
        deadline = time.monotonic() + BUSY_RETRY_S
        while True:
            try:
                return p.Status.decode(self.request(p.STATUS_MSG))
            except TargetRefused as exc:
                if exc.code != p.BUSY or time.monotonic() > deadline:
                    raise RigError(f"{self.where}: busy with another client") from None
            self.sock.close()
            time.sleep(0.05)
            self.sock = socket.create_connection((self.host, self.port), timeout=self.timeout)
            self.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)

    def request(self, msg_type: int, payload: bytes = b"") -> bytes:
        """Send one request and return its response's payload (an error frame raises RigError)."""
        self.seq = (self.seq + 1) & 0xFF
        self.last_request = time.monotonic()
        name = p.MESSAGE_NAMES.get(msg_type, str(msg_type))
        try:
            self.sock.sendall(p.encode_frame(msg_type, self.seq, payload))
            head = self._recv(p.HEADER.size)
            try:
                length = p.frame_length(head)
            except p.ProtocolError as exc:
                raise RigError(f"{self.where}: not a helic-daq target ({exc})") from None
            rtype, seq, body = p.decode_frame(head + self._recv(length + 2))
        except socket.timeout:
            raise LinkLost(f"{self.where}: no answer to {name} within {self.timeout:g} s (the link is lost)") from None
        except p.ProtocolError as exc:
            raise RigError(f"{self.where}: bad response to {name} ({exc})") from None
        except OSError as exc:
            raise LinkLost(f"{self.where}: the link is lost ({exc.strerror or exc})") from None
        if seq != self.seq:
            raise RigError(f"{self.where}: response to {name} echoes seq {seq}, expected {self.seq}")
        if rtype == p.ERROR:
            code, _ = p.decode_error(body)
            raise TargetRefused(f"{self.where}: {name} refused: error {code} ({p.ERROR_NAMES.get(code, 'unknown')})", code)
        if rtype != msg_type:
            raise RigError(f"{self.where}: response of type {rtype} to {name} (type {msg_type})")
        return body

    def _recv(self, n: int) -> bytes:
        buf = b""
        while len(buf) < n:
            chunk = self.sock.recv(n - len(buf))
            if not chunk:
                raise LinkLost(f"{self.where}: the target closed the connection")
            buf += chunk
        return buf

    def has(self, name: str) -> bool:
        return name in self.params

    def _param(self, name: str) -> tuple[int, p.Param]:
        if name not in self.params:
            raise RigError(f"{self.where}: the target has no parameter {name!r}")
        return self.params[name]

    def get(self, name: str):
        index, d = self._param(name)
        return d.unpack(self.request(p.GET_PAR, struct.pack("<H", index)))

    def set(self, name: str, value) -> None:
        index, d = self._param(name)
        try:
            raw = d.pack(value)
        except (p.ProtocolError, struct.error) as exc:
            raise RigError(f"{self.where}: {name}: {exc}") from None
        self.request(p.SET_PAR, struct.pack("<H", index) + raw)


    # -- tables and the stream ---------------------------------------------------------------------
    def readable(self, name: str) -> bool:
        """Whether one GetPar response can hold the parameter's value (a table cannot)."""
        return self._param(name)[1].size <= p.MAX_PAYLOAD

    def upload_table(self, values, name: str = "table", busy_timeout: float = 1.0) -> None:
        """Stage ``values`` (2..count finite f32) by SetBlock in chunks and Commit them (a busy
        Commit, a swap still pending, is asked again for up to ``busy_timeout`` s)."""
        index, d = self._param(name)
        values = np.asarray(values, dtype="<f4").ravel()
        if not 2 <= values.size <= d.count or not np.all(np.isfinite(values)):
            raise RigError(f"{self.where}: {name}: 2 to {d.count} finite values, not {values.size}")
        for at in range(0, values.size, TABLE_CHUNK):
            chunk = values[at:at + TABLE_CHUNK]
            self.request(p.SET_BLOCK, struct.pack("<HI", index, at) + chunk.tobytes())
        deadline = time.monotonic() + busy_timeout
        while True:
            try:
                self.request(p.COMMIT, struct.pack("<HI", index, values.size))
                return
            except TargetRefused as exc:
                if exc.code != p.BUSY or time.monotonic() > deadline:
                    raise
                time.sleep(0.005)

    def stream(self, names) -> "Stream":
        """The stream of ``names`` (sources, by name), read by a thread (:class:`Stream`)."""
        return Stream(self, names)

    def close(self) -> None:
        try:
            self.sock.close()
        except OSError:
            pass


class TargetRefused(RigError):
    def __init__(self, message: str, code: int):
        super().__init__(message)
        self.code = code


class Stream:
    """A target's UDP stream of the sources ``names``, read by a thread into blocks of records
    (first sample index, (n, values) float64); packet loss counted from packet_seq's gaps."""

    def __init__(self, link: Client, names):
        missing = [n for n in names if n not in link.sources]
        if missing:
            raise RigError(f"{link.where}: the target streams no source {missing[0]!r} (it has {', '.join(link.sources)})")
        self.link = link
        self.names = list(names)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RECEIVE_BUFFER)
        self.sock.bind((link.sock.getsockname()[0], 0))
        self.sock.settimeout(0.2)
        self.blocks: collections.deque = collections.deque()
        self.cond = threading.Condition()
        self.lost_packets = 0
        self.records_dropped = 0
        self.bad = ""
        self._next_seq: Optional[int] = None
        self._running = True
        try:
            self.sock.sendto(b"\0", (link.host, link.port + 1))   # the primer, from the receiving socket
        except OSError:
            pass
        ids = [link.sources.index(n) for n in self.names]
        link.request(p.STREAM_SETUP, struct.pack("<HIB", 1, 0, len(ids)) + bytes(ids))
        self._thread = threading.Thread(target=self._read, name="stream", daemon=True)
        self._thread.start()
        link.request(p.STREAM_START, struct.pack("<H", self.sock.getsockname()[1]))

    def _read(self) -> None:
        while self._running:
            try:
                buf, _ = self.sock.recvfrom(65536)
            except socket.timeout:
                continue
            except OSError:
                break
            try:
                header, recs = p.decode_packet(buf)
            except p.ProtocolError as exc:
                self.bad = str(exc)
                continue
            if header.values_per_record != len(self.names):
                self.bad = f"stream records of {header.values_per_record} values, expected {len(self.names)}"
                continue
            with self.cond:
                if self._next_seq is not None and header.packet_seq != self._next_seq:
                    self.lost_packets += (header.packet_seq - self._next_seq) % (1 << 32)
                self._next_seq = (header.packet_seq + 1) % (1 << 32)
                self.records_dropped = header.records_dropped
                self.blocks.append((header.first_sample_index, recs.astype(np.float64)))
                self.cond.notify()

    def take(self, timeout: float):
        """Every block received so far, waiting up to ``timeout`` [s] for the first."""
        with self.cond:
            if not self.blocks:
                self.cond.wait(timeout)
            out = list(self.blocks)
            self.blocks.clear()
        return out

    def close(self) -> None:
        self._running = False
        try:
            self.link.request(p.STREAM_STOP)
        except RigError:
            pass
        self._thread.join(timeout=1.0)
        self.sock.close()


def probe(host: str, port: int, timeout: float = 2.0) -> dict:
    """Status, parameters with their values, and sources of any protocol-v3 target. A parameter
    too large for one response (a table) is listed with its size and never read (value None)."""
    client = Client(host, port, timeout)
    try:
        params = []
        for name, (index, d) in sorted(client.params.items(), key=lambda kv: kv[1][0]):
            value = None
            if d.size <= p.MAX_PAYLOAD:
                value = client.get(name)
                value = list(value) if isinstance(value, tuple) else value
            params.append({"index": index, "name": name, "type": d.type, "count": d.count, "writable": d.writable,
                           "size": d.size, "value": value})
        st = client.status
        return {"address": client.where,
                "status": {"version": st.version, "n_params": st.n_params, "n_sources": st.n_sources,
                           "sample_rate": st.sample_rate, "uptime_ms": st.uptime_ms},
                "parameters": params,
                "sources": [{"name": n, "unit": client.units[n]} for n in client.sources]}
    finally:
        client.close()


def find_targets(addresses, port: int = p.DISCOVERY_PORT, timeout: float = 1.0) -> list:
    """The discovery beacon asked of each address (UDP ``port``; a target on control port P answers
    on P + 2): the answers, one dict each (address, version, control_port, mac, experiment,
    firmware), within ``timeout`` [s]. Unicast only: a lab's broadcast is helic-daq's own tool's."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.settimeout(0.05)
    found = {}
    try:
        for address in addresses:
            sock.sendto(p.BEACON_REQUEST, (address, port))
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline and len(found) < len(addresses):
            try:
                buf, peer = sock.recvfrom(256)
            except socket.timeout:
                continue
            try:
                found[peer[0]] = {"address": peer[0], **p.decode_beacon(buf)}
            except p.ProtocolError:
                continue
    finally:
        sock.close()
    return list(found.values())
