"""The software-in-the-loop target behind ``cbc target serve``: the config's simulated rig behind
helic-daq protocol v3, free-running against the wall clock.

Threads: the loop (:func:`cbc_cli.kernels.target.run_samples` in chunks, paced so that sample
``i`` runs at wall time ``i / (pace fs)`` after the anchor, the stream sent from it) and the
control server (one client at a time; a second is answered busy and closed). A command lands at
the next chunk's first sample, like a real target's at a sample boundary: ``cmd_epoch`` counts the
commands applied, so the first record that differs is the first one affected.

Where the protocol is silent (docs/rig.md, *Running on a real rig*):
- the stream's UDP port is the control port + 1 (2350 and 2351); ``--port 0`` takes a pair free;
- an overrun is counted when the loop falls more than OVERRUN_LAG_S behind its pace; the clock
  is then re-anchored (the target slows rather than bursting), so ``overruns`` stays zero exactly
  when the pace was kept; ``loop_time_max`` is the largest compute time of one sample [us];
- out-of-range writes (non-finite, ``freq`` outside [0, fs/2), a gain beyond ``--max-gain``) get
  error 6 and change nothing.
"""

from __future__ import annotations

import math
import random
import socket
import struct
import threading
import time
from typing import Optional

import numpy as np

from ..config import Config
from ..kernels import target as kernel
from ..kernels.loop import seed_noise
from . import protocol as p
from .simulated import SimulatedRig

OVERRUN_LAG_S = 0.05        # the loop this far behind its pace is an overrun
TICK_S = 0.0002             # the loop's wall-clock tick
FLUSH_S = 0.005             # the stream is flushed at least this often (the protocol's 5 ms)
MAX_CHUNK = 20000           # samples per kernel call at most
FRAME_S = 2.0               # the rest of a begun frame must arrive within this
BUSY_S = 1.0                # a second client is answered busy and closed after this
KEEPALIVE = (2, 2, 5)       # TCP keep-alive: idle 2 s, probes every 2 s, 5 probes (10 s)
WATCHDOG_S = 10.0           # a client silent this long is gone: disarmed and disconnected
SOURCES = [("x", "m"), ("v", "m/s"), ("f", "N"), ("target", "m"), ("out", "N"), ("phase", "turns"),
           ("cmd_epoch", "count")]
SERIES_LEN = 2 * kernel.SERIES + 1

# name, type, count, writable
PARAMS = [("freq", "f", 1, True), ("target_coeffs", "f", SERIES_LEN, True), ("forcing_coeffs", "f", SERIES_LEN, True),
          ("ctrl_kp", "f", 1, True), ("ctrl_kd", "f", 1, True), ("arm", "I", 1, True), ("safety", "I", 1, False),
          ("diag_reset", "I", 1, True), ("overruns", "I", 1, False), ("tick_timeouts", "I", 1, False),
          ("clock_jitter", "I", 1, False), ("loop_time_max", "I", 1, False), ("records_dropped", "I", 1, False),
          ("trip_displacement", "f", 1, True), ("lms_mu", "f", 1, True), ("lms_reset", "I", 1, True),
          ("experiment", "c", 16, False)]


class SoftwareTarget:
    """A protocol-v3 target whose plant is ``config``'s simulated rig (modes, sensors, noise,
    delay, amplifier, drift) and whose loop is a PD toward target_coeffs plus forcing_coeffs, with
    an LMS on the reference's non-fundamental harmonics while lms_mu > 0."""

    def __init__(self, config: Config, host: str = "127.0.0.1", port: int = p.CONTROL_PORT, pace: float = 1.0,
                 drop_packets: float = 0.0, max_gain: float = 1e6, seed: int = 0, lms: bool = True,
                 watchdog: float = WATCHDOG_S):
        if not pace > 0.0:
            raise ValueError("--pace: must be positive")
        if not 0.0 <= drop_packets < 1.0:
            raise ValueError("--drop-packets: a fraction in [0, 1)")
        self.config = config
        self.pace = float(pace)
        self.watchdog = float(watchdog)
        self.resets = 0
        self.drop = float(drop_packets)
        self.max_gain = float(max_gain)
        rig = SimulatedRig(config, config.experiment.frequency_list[0])
        rig.seed(seed)
        self.sample_rate = config.experiment.sample_rate
        self.dt = rig.dt
        self.plant, self.poly, self.terms = rig.plant, rig.poly, rig.terms
        self.settings, self.options = rig.settings, rig.options
        self.delay_line, self.drift = rig.delay_line, rig.drift
        self.state = np.zeros_like(rig.state)
        self.weights = np.zeros(2 * config.experiment.harmonics + 1)
        self.control = np.zeros(kernel.N_CONTROL)
        self.series = {"target_coeffs": np.zeros(SERIES_LEN), "forcing_coeffs": np.zeros(SERIES_LEN)}
        self.counters = {"overruns": 0, "tick_timeouts": 0, "clock_jitter": 0, "loop_time_max": 0, "records_dropped": 0}
        # lms=False: a plain helic-daq device, which has no adaptive filter on the target
        self.defs = [p.Param(*d) for d in PARAMS if lms or not d[0].startswith("lms_")]
        self.index = {d.name: i for i, d in enumerate(self.defs)}
        self.sample = 0
        self.start_time = time.monotonic()
        self.lock = threading.Lock()
        self.pending: list = []
        self.written: dict = {}       # values of the writable parameters as last written (not arm: its state)
        self.stream_setup: Optional[tuple] = None
        self.stream_to: Optional[tuple] = None
        self.stream_seq = 0
        self.broken = False
        self.running = True
        self.client_active = False
        self._random = random.Random(seed)
        self.tcp, self.udp = _bind_pair(host, port)
        self.tcp.listen(2)            # before the 'listening on' line: a client may connect at once
        self.host, self.port = self.tcp.getsockname()[:2]
        self.udp.setblocking(False)
        self._warm()
        seed_noise(int(seed))

    def _warm(self) -> None:
        """Load (or compile) the loop's kernel before the first client: one sample on copies."""
        kernel.run_samples(self.plant, self.poly, self.terms, self.settings, self.options, self.control.copy(),
                           self.state.copy(), 0, self.delay_line.copy(), self.drift.copy(),
                           self.series["target_coeffs"], self.series["forcing_coeffs"], self.weights.copy(),
                           np.zeros((1, kernel.N_VALUES)))

    # -- values ----------------------------------------------------------------------------------
    def value(self, name: str):
        if name in self.written:      # a write reads back at once; the loop takes it at its next tick
            return self.written[name]
        c = self.control
        if name in self.series:
            return self.series[name]
        if name in self.counters:
            return self.counters[name]
        return {"freq": c[kernel.C_FREQ], "ctrl_kp": c[kernel.C_KP], "ctrl_kd": c[kernel.C_KD],
                "arm": int(c[kernel.C_ARMED] > 0.5), "safety": self.safety(), "diag_reset": 0,
                "trip_displacement": c[kernel.C_TRIP], "lms_mu": c[kernel.C_MU], "lms_reset": 0,
                "experiment": "cbc-sil"}[name]

    def safety(self) -> int:
        c = self.control
        return (int(c[kernel.C_ARMED] > 0.5) | (int(c[kernel.C_TRIPPED] > 0.5) << 1)
                | (int(c[kernel.C_CLAMPED] > 0.5) << 2))

    def check(self, name: str, value) -> Optional[int]:
        """The error code a write of ``value`` gets (None: accepted)."""
        vals = np.atleast_1d(np.asarray(value, dtype=float))
        if not np.all(np.isfinite(vals)):
            return p.BAD_VALUE
        v = float(vals[0])
        if name == "freq" and not 0.0 <= v < 0.5 * self.sample_rate:
            return p.BAD_VALUE
        if name in ("ctrl_kp", "ctrl_kd") and abs(v) > self.max_gain:
            return p.BAD_VALUE
        if name in ("trip_displacement", "lms_mu") and v < 0.0:
            return p.BAD_VALUE
        if name == "lms_mu" and v >= 2.0 / (1.0 + self.config.experiment.harmonics):
            return p.BAD_VALUE
        if name == "arm" and v not in (0.0, 1.0):
            return p.BAD_VALUE
        return None

    def apply(self, name: str, value) -> None:
        """Apply a write at a sample boundary (the loop thread, between chunks)."""
        c = self.control
        if name in self.series:
            self.series[name][:] = value
        elif name == "freq":
            c[kernel.C_FREQ] = value
        elif name == "ctrl_kp":
            c[kernel.C_KP] = value
        elif name == "ctrl_kd":
            c[kernel.C_KD] = value
        elif name == "trip_displacement":
            c[kernel.C_TRIP] = value
        elif name == "lms_mu":
            c[kernel.C_MU] = value
        elif name == "lms_reset" and value:
            self.weights[:] = 0.0
        elif name == "diag_reset" and value:
            for key in self.counters:
                self.counters[key] = 0
            c[kernel.C_CLAMPED] = 0.0
        elif name == "arm":
            if value and not self.broken:
                # arming clears a latched trip only if its cause is gone
                x = float(np.sum(self.state[:self.state.size // 2]))
                trip = c[kernel.C_TRIP]
                if trip == 0.0 or abs(x) <= trip:
                    c[kernel.C_TRIPPED] = 0.0
                    c[kernel.C_ARMED] = 1.0
            else:
                c[kernel.C_ARMED] = 0.0
        c[kernel.C_EPOCH] += 1.0

    def reset(self) -> None:
        """A reset of the target (SIGHUP to cbc target serve): as after a power cycle with the
        network kept, the loop starts over: disarmed, parameters at their defaults, the plant at
        rest, uptime and cmd_epoch from zero, the stream stopped."""
        with self.lock:
            self.pending.clear()
            self.written.clear()
            self.control[:] = 0.0
            for series in self.series.values():
                series[:] = 0.0
            self.weights[:] = 0.0
            self.state[:] = 0.0
            self.delay_line[:] = 0.0
            for key in self.counters:
                self.counters[key] = 0
            self.stream_to = None
            self.stream_setup = None
            self.broken = False
            self.start_time = time.monotonic()
            self.resets += 1

    # -- the loop --------------------------------------------------------------------------------
    def loop(self) -> None:
        rate = self.pace * self.sample_rate
        anchor_t, anchor_i = time.monotonic(), self.sample
        block = np.zeros((MAX_CHUNK, kernel.N_VALUES))
        pending_records: list = []
        while self.running:
            now = time.monotonic()
            due = anchor_i + int((now - anchor_t) * rate) - self.sample
            if due > OVERRUN_LAG_S * rate:
                self.counters["overruns"] += 1
                anchor_t, anchor_i = now, self.sample
                due = int(TICK_S * rate) + 1
            if due <= 0:
                time.sleep(TICK_S)
                continue
            n = min(due, MAX_CHUNK)
            with self.lock:
                for name, value in self.pending:
                    self.apply(name, value)
                self.pending.clear()
                setup, to = self.stream_setup, self.stream_to
            out = block[:n]
            t0 = time.perf_counter()
            code = kernel.run_samples(self.plant, self.poly, self.terms, self.settings, self.options, self.control,
                                      self.state, self.sample, self.delay_line, self.drift,
                                      self.series["target_coeffs"], self.series["forcing_coeffs"], self.weights, out)
            per_sample_us = (time.perf_counter() - t0) / n * 1e6
            self.counters["loop_time_max"] = max(self.counters["loop_time_max"], int(math.ceil(per_sample_us)))
            if code:
                self.broken = True
                self.control[kernel.C_ARMED] = 0.0
                self.control[kernel.C_TRIPPED] = 1.0
                self.state[:] = 0.0
            first = self.sample
            self.sample += n
            if setup is not None and to is not None:
                decimation, count, sources = setup
                idx = np.arange(first, first + n)
                keep = (idx % decimation) == 0
                if keep.any():
                    pending_records.append((int(idx[keep][0]), out[keep][:, sources].astype("<f4")))
                # flushed every chunk (at least every FLUSH_S: the protocol's bound): a host acting on
                # a period waits for its records no longer than one tick
                self._send(pending_records, decimation, len(sources), to)
                pending_records = []
            else:
                pending_records = []

    def _send(self, blocks, decimation, values, to) -> None:
        per = (p.MAX_DATAGRAM - p.STREAM_HEADER.size) // (4 * values)
        for first, recs in blocks:
            for k in range(0, len(recs), per):
                chunk = recs[k:k + per]
                header = p.StreamHeader(values, self.stream_seq, first + k * decimation,
                                        self.counters["records_dropped"], decimation, len(chunk))
                self.stream_seq += 1
                if self.drop and self._random.random() < self.drop:
                    continue
                try:
                    self.udp.sendto(p.encode_packet(header, chunk), to)
                except (BlockingIOError, OSError):
                    self.counters["records_dropped"] += len(chunk)

    # -- the control server ----------------------------------------------------------------------
    def serve_forever(self) -> None:
        """Run the loop in a thread and answer clients until :meth:`stop`."""
        self.tcp.settimeout(0.2)
        loop = threading.Thread(target=self.loop, name="target-loop", daemon=True)
        loop.start()
        try:
            while self.running:
                try:
                    conn, addr = self.tcp.accept()
                except socket.timeout:
                    continue
                except OSError:
                    break
                if self.client_active:
                    threading.Thread(target=self._busy, args=(conn,), daemon=True).start()
                    continue
                self.client_active = True
                threading.Thread(target=self._client, args=(conn, addr), daemon=True).start()
        finally:
            self.running = False
            loop.join(timeout=2.0)
            self.tcp.close()
            self.udp.close()

    def stop(self) -> None:
        self.running = False

    def _busy(self, conn) -> None:
        """A second client: its first request gets error 7 (busy), and the connection closes."""
        conn.settimeout(BUSY_S)
        try:
            head = _recv_exact(conn, p.HEADER.size)
            msg_type = head[2] if head else 0
            conn.sendall(p.encode_frame(p.ERROR, head[3] if head else 0, p.encode_error(p.BUSY, msg_type)))
        except OSError:
            pass
        finally:
            conn.close()

    def _client(self, conn, addr) -> None:
        conn.settimeout(0.5)
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        conn.setsockopt(socket.SOL_SOCKET, socket.SO_KEEPALIVE, 1)
        for opt, value in zip(("TCP_KEEPIDLE", "TCP_KEEPINTVL", "TCP_KEEPCNT"), KEEPALIVE):
            if hasattr(socket, opt):
                conn.setsockopt(socket.IPPROTO_TCP, getattr(socket, opt), value)
        heard = time.monotonic()
        try:
            while self.running:
                try:
                    head = _recv_exact(conn, p.HEADER.size)
                except socket.timeout:
                    if time.monotonic() - heard > self.watchdog:
                        break      # the host vanished: disarmed below, as when it closes
                    continue
                heard = time.monotonic()
                if head is None:
                    break
                try:
                    length = p.frame_length(head)
                    rest = _recv_exact(conn, length + 2, patient=True)
                    if rest is None:
                        break
                    msg_type, seq, payload = p.decode_frame(head + rest)
                except (p.ProtocolError, socket.timeout):
                    break   # bad framing: the protocol drops the connection
                conn.sendall(self.respond(msg_type, seq, payload, addr[0]))
        except OSError:
            pass
        finally:
            conn.close()
            with self.lock:   # the protocol: disarm when the connection closes; the stream stops
                self.pending.append(("arm", 0))
                self.stream_to = None
            self.client_active = False

    def respond(self, msg_type: int, seq: int, payload: bytes, peer: str) -> bytes:
        """The response frame to one request."""
        try:
            body = self._handle(msg_type, payload, peer)
        except _Refused as exc:
            return p.encode_frame(p.ERROR, seq, p.encode_error(exc.code, msg_type))
        return p.encode_frame(msg_type, seq, body)

    def _handle(self, msg_type: int, payload: bytes, peer: str) -> bytes:
        if msg_type == p.STATUS_MSG:
            _need(payload, 0)
            uptime = int((time.monotonic() - self.start_time) * 1000)
            return p.Status(p.VERSION, len(self.defs), len(SOURCES), self.sample_rate, uptime).encode()
        if msg_type == p.GET_PARAMS:
            _need(payload, 2)
            (start,) = struct.unpack("<H", payload)
            if start > len(self.defs):
                raise _Refused(p.BAD_INDEX)
            body, nxt = b"", start
            while nxt < len(self.defs) and len(body) + len(self.defs[nxt].encode()) <= p.MAX_PAYLOAD - 4:
                body += self.defs[nxt].encode()
                nxt += 1
            return struct.pack("<HH", start, nxt) + body
        if msg_type == p.GET_SOURCES:
            _need(payload, 0)
            return p.encode_sources(SOURCES)
        if msg_type == p.GET_PAR:
            if len(payload) == 0 or len(payload) % 2:
                raise _Refused(p.BAD_LENGTH)
            indices = struct.unpack(f"<{len(payload) // 2}H", payload)
            out = b""
            for i in indices:
                if i >= len(self.defs):
                    raise _Refused(p.BAD_INDEX)
                out += self.defs[i].pack(self.value(self.defs[i].name))
            if len(out) > p.MAX_PAYLOAD:
                raise _Refused(p.BAD_LENGTH)
            return out
        if msg_type == p.SET_PAR:
            if len(payload) < 2:
                raise _Refused(p.BAD_LENGTH)
            (i,) = struct.unpack_from("<H", payload)
            if i >= len(self.defs):
                raise _Refused(p.BAD_INDEX)
            d = self.defs[i]
            if not d.writable:
                raise _Refused(p.READ_ONLY)
            if len(payload) - 2 != d.size:
                raise _Refused(p.BAD_LENGTH)
            value = d.unpack(payload[2:])
            if self.check(d.name, value) is not None:
                raise _Refused(p.BAD_VALUE)
            value = np.asarray(value, dtype=float) if d.count > 1 else float(value)
            with self.lock:
                self.pending.append((d.name, value))
                if d.name not in ("arm", "diag_reset", "lms_reset"):
                    self.written[d.name] = value
            return b""
        if msg_type in (p.SET_BLOCK, p.COMMIT):
            raise _Refused(p.BAD_INDEX)   # no table parameters on this target
        if msg_type == p.STREAM_SETUP:
            if len(payload) < 7:
                raise _Refused(p.BAD_LENGTH)
            decimation, count, n = struct.unpack_from("<HIB", payload)
            if len(payload) != 7 + n:
                raise _Refused(p.BAD_LENGTH)
            sources = list(payload[7:])
            if decimation < 1 or n < 1 or any(s >= len(SOURCES) for s in sources):
                raise _Refused(p.BAD_VALUE)
            with self.lock:
                if self.stream_to is not None:
                    raise _Refused(p.BUSY)
                self.stream_setup = (decimation, count, sources)
            return b""
        if msg_type == p.STREAM_START:
            _need(payload, 2)
            (port,) = struct.unpack("<H", payload)
            with self.lock:
                if self.stream_setup is None:
                    raise _Refused(p.BAD_VALUE)
                self.stream_seq = 0
                self.stream_to = (peer, port)
            return b""
        if msg_type == p.STREAM_STOP:
            _need(payload, 0)
            with self.lock:
                self.stream_to = None
            return b""
        raise _Refused(p.UNKNOWN_TYPE)


class _Refused(Exception):
    def __init__(self, code: int):
        super().__init__(p.ERROR_NAMES.get(code, str(code)))
        self.code = code


def _need(payload: bytes, n: int) -> None:
    if len(payload) != n:
        raise _Refused(p.BAD_LENGTH)


def _recv_exact(conn, n: int, patient: bool = False) -> Optional[bytes]:
    """n bytes from the connection, or None when it closed first. A timeout before the first
    byte propagates (the caller polls), unless ``patient``; once a frame has begun, its rest
    must come within FRAME_S."""
    buf = b""
    deadline = None
    while len(buf) < n:
        try:
            chunk = conn.recv(n - len(buf))
        except socket.timeout:
            if not buf and not patient:
                raise
            deadline = deadline or time.monotonic() + FRAME_S
            if time.monotonic() > deadline:
                raise
            continue
        if not chunk:
            return None
        buf += chunk
    return buf


def _bind_pair(host: str, port: int):
    """A TCP listening socket on ``port`` and a UDP socket on port + 1 (the stream's); port 0
    takes a free pair."""
    for _ in range(50):
        tcp = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        tcp.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        tcp.bind((host, port))
        chosen = tcp.getsockname()[1]
        udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            udp.bind((host, chosen + 1))
        except OSError:
            tcp.close()
            udp.close()
            if port:
                raise
            continue
        udp.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 1 << 22)
        return tcp, udp
    raise OSError(f"no free pair of ports on {host}")
