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
import sys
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
SERIES_LEN = 2 * kernel.SERIES + 1
REBOOT_DELAY_S = 0.05       # mcu_reboot: the reset follows its reply
APPLY_WAIT_S = 0.5          # arm and diag_reset answer once the loop has applied them (at a sample boundary)
# a request whose handler fails (a fault of the target's, not of the request) is answered with
# this code, as a request the target cannot carry out; v3 has no code of its own for it
HANDLER_FAULT = p.BAD_VALUE
MAC = b"\x02CBC\x00\x01"  # a locally administered address for the beacon

# helic-daq's base registry, in its order (protocol/helic-v3.md, A real helic-daq device):
# name, type, count, writable
BASE = [("firmware", "c", 16, False), ("experiment", "c", 16, False), ("sample_freq", "f", 1, False),
        ("ticks", "I", 1, False), ("loop_time_last", "I", 1, False), ("loop_time_max", "I", 1, False),
        ("clock_jitter", "I", 1, False), ("overruns", "I", 1, False), ("tick_timeouts", "I", 1, False),
        ("records_dropped", "I", 1, False), ("freq", "f", 1, True), ("target_coeffs", "f", SERIES_LEN, True),
        ("forcing_coeffs", "f", SERIES_LEN, True), ("table", "f", kernel.TABLE_SIZE, True), ("table_len", "H", 1, False),
        ("table_freq", "f", 1, True), ("table_gain", "f", 1, True), ("table_interp", "I", 1, True),
        ("table_mode", "I", 1, True), ("table_mult", "I", 1, True), ("table_phase", "f", 1, True),
        ("table_trigger", "I", 1, True), ("wake_phase_min", "I", 1, False), ("wake_phase_max", "I", 1, False),
        ("t_measure_max", "I", 1, False), ("t_actuate_max", "I", 1, False), ("t_rest_max", "I", 1, False),
        ("diag_reset", "I", 1, True), ("cmd_backlog_max", "I", 1, False), ("arm", "I", 1, True),
        ("safety", "I", 1, False), ("mcu_reboot", "I", 1, True)]
# then the dialect's own parameters
CBC_PARAMS = [("ctrl_kp", "f", 1, True), ("ctrl_kd", "f", 1, True), ("trip_displacement", "f", 1, True),
              ("lms_mu", "f", 1, True), ("lms_reset", "I", 1, True)]
STANDARD_PARAMS = [("ctrl_kp", "f", 1, True), ("ctrl_ki", "f", 1, True), ("ctrl_kd", "f", 1, True),
                   ("ctrl_tau_d", "f", 1, True), ("trip_displacement", "f", 1, True)]
# the diagnostics diag_reset clears
DIAGNOSTICS = ("loop_time_max", "clock_jitter", "overruns", "tick_timeouts", "records_dropped", "wake_phase_min",
               "wake_phase_max", "t_measure_max", "t_actuate_max", "t_rest_max", "cmd_backlog_max")
# writes cmd_epoch does not count (as helic-daq's: they are not sample-synchronous commands)
UNCOUNTED = ("arm", "diag_reset", "mcu_reboot")
TABLE_KEYS = {"table_freq": kernel.C_TAB_FREQ, "table_gain": kernel.C_TAB_GAIN, "table_interp": kernel.C_TAB_INTERP,
              "table_mode": kernel.C_TAB_MODE, "table_mult": kernel.C_TAB_MULT, "table_phase": kernel.C_TAB_PHASE}
TABLE_DEFAULTS = {"table_gain": 1.0, "table_interp": 1.0, "table_mult": 1.0}
CBC_SOURCES = [("x", "m", 0), ("v", "m/s", 1), ("f", "N", 2), ("target", "m", 3), ("out", "N", 4),
               ("phase", "turns", 5), ("cmd_epoch", "count", 6)]


def firmware_text() -> str:
    """``<version> <7-char revision>``: the package's version and sil-cbc (software in the loop)."""
    from .. import __version__

    return f"{__version__} sil-cbc"


def standard_sources(channels) -> list:
    """A StandardProgram's sources in helic-daq's order, (name, unit, kernel column): the channels'
    sources with their units, then error [V], target, forcing [V], table [V], phase, out [V],
    cmd_epoch (the stock PID labels target and error in V whatever the input's unit)."""
    out = [(channels.displacement.source, channels.displacement.unit, kernel.R_X),
           (channels.force.source, channels.force.unit, kernel.R_F)]
    if channels.velocity is not None:
        out.append((channels.velocity.source, channels.velocity.unit, kernel.R_V))
    return out + [("error", "V", kernel.R_ERROR), ("target", "V", 3), ("forcing", "V", kernel.R_FORCING),
                  ("table", "V", kernel.R_TABLE), ("phase", "turns", 5), ("out", "V", 4), ("cmd_epoch", "count", 6)]


class SoftwareTarget:
    """A protocol-v3 target whose plant is ``config``'s simulated rig (modes, sensors, noise,
    delay, amplifier, drift), with helic-daq's base registry (identity, timing diagnostics, the
    table player, arm/safety, mcu_reboot) and the beacon on port + 2, in one of two dialects
    (``config.target.device``): ``cbc``, a PD toward target_coeffs plus forcing_coeffs in SI with
    an LMS on the reference's non-fundamental harmonics while lms_mu > 0; ``helic-standard``,
    helic-daq's StandardProgram (its PID on the displacement's reading in device units, output in
    volts, no LMS), the displacement read as ``rest_reading`` + x / scale."""

    def __init__(self, config: Config, host: str = "127.0.0.1", port: int = p.CONTROL_PORT, pace: float = 1.0,
                 drop_packets: float = 0.0, max_gain: float = 1e6, seed: int = 0, lms: bool = True,
                 watchdog: float = WATCHDOG_S, rest_reading: Optional[float] = None):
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
        t = config.target
        self.standard = t is not None and t.standard
        self.control = np.zeros(kernel.N_CONTROL)
        self.table = np.zeros(kernel.TABLE_SIZE)
        self.staging = np.zeros(kernel.TABLE_SIZE)
        self.swap_pending = False
        self.series = {"target_coeffs": np.zeros(SERIES_LEN), "forcing_coeffs": np.zeros(SERIES_LEN)}
        self.counters = {name: 0 for name in DIAGNOSTICS + ("loop_time_last",)}
        self.rest_sleep_us = 0
        if self.standard:
            ch = t.channels
            rest = rest_reading if rest_reading is not None else (ch.displacement.offset
                                                                  if ch.displacement.offset != "auto" else 0.0)
            self.constants = {kernel.C_PID: 1.0, kernel.C_ACT_GAIN: t.actuator_gain,
                              kernel.C_X_SCALE: ch.displacement.scale, kernel.C_X_REST: float(rest),
                              kernel.C_F_SCALE: ch.force.scale, kernel.C_F_REST: float(ch.force.offset),
                              kernel.C_V_SCALE: ch.velocity.scale if ch.velocity is not None else 1.0,
                              kernel.C_OUT_LIMIT: config.rig.voltage_limit if config.rig.amplifier_gain else 0.0}
            self.sources = standard_sources(ch)
            dialect = STANDARD_PARAMS
            self.experiment_name = "standard-sil"
        else:
            self.constants = {}
            self.sources = CBC_SOURCES
            # lms=False: a plain helic-daq device, which has no adaptive filter on the target
            dialect = [d for d in CBC_PARAMS if lms or not d[0].startswith("lms_")]
            self.experiment_name = "cbc-sil"
        self.columns = [c for _, _, c in self.sources]
        self.defs = [p.Param(*d) for d in BASE + dialect]
        self.index = {d.name: i for i, d in enumerate(self.defs)}
        self._defaults()
        self.sample = 0
        self.start_time = time.monotonic()
        self.lock = threading.Lock()
        self.pending: list = []
        self.written: dict = {}       # values of the writable parameters as last written, in their declared
        #                               types (not arm: its state)
        self.faults: set = set()      # (message type, exception) of handler faults already logged
        self.stream_setup: Optional[tuple] = None
        self.stream_to: Optional[tuple] = None
        self.stream_seq = 0
        self.broken = False
        self.running = True
        self.client_active = False
        self._random = random.Random(seed)
        self.tcp, self.udp, self.beacon = _bind_ports(host, port)
        self.tcp.listen(2)            # before the 'listening on' line: a client may connect at once
        self.host, self.port = self.tcp.getsockname()[:2]
        self.udp.setblocking(False)
        self.beacon.settimeout(0.2)
        self.applied = threading.Condition(self.lock)
        self.applied_count = 0
        self.stream_left = 0          # records still to send of a finite stream (count > 0)
        self.reboot_due = False
        self._warm()
        seed_noise(int(seed))

    def _warm(self) -> None:
        """Load (or compile) the loop's kernel before the first client: one sample on copies."""
        kernel.run_samples(self.plant, self.poly, self.terms, self.settings, self.options, self.control.copy(),
                           self.state.copy(), 0, self.delay_line.copy(), self.drift.copy(),
                           self.series["target_coeffs"], self.series["forcing_coeffs"], self.weights.copy(),
                           self.table, np.zeros((1, kernel.N_VALUES)))

    def _defaults(self) -> None:
        """Every parameter at its power-on value (constructor and reset)."""
        self.control[:] = 0.0
        for key, value in self.constants.items():
            self.control[key] = value
        for name, value in TABLE_DEFAULTS.items():
            self.control[TABLE_KEYS[name]] = value

    # -- values ----------------------------------------------------------------------------------
    def value(self, name: str):
        if name in self.written:      # a write reads back at once; the loop takes it at its next tick
            return self.written[name]
        c = self.control
        if name in self.series:
            return self.series[name]
        if name in self.counters:
            return self.counters[name]
        if name in TABLE_KEYS:
            v = c[TABLE_KEYS[name]]
            return v if name in ("table_freq", "table_gain", "table_phase") else int(v)
        fixed = {"firmware": firmware_text(), "experiment": self.experiment_name, "sample_freq": self.sample_rate,
                 "ticks": self.sample & 0xFFFFFFFF, "table_len": int(c[kernel.C_TAB_LEN]), "table_trigger": 0,
                 "freq": c[kernel.C_FREQ], "ctrl_kp": c[kernel.C_KP],
                 "ctrl_kd": c[kernel.C_KD], "ctrl_ki": c[kernel.C_KI], "ctrl_tau_d": c[kernel.C_TAU_D],
                 "arm": int(c[kernel.C_ARMED] > 0.5), "safety": self.safety(), "diag_reset": 0, "mcu_reboot": 0,
                 "trip_displacement": c[kernel.C_TRIP], "lms_mu": c[kernel.C_MU], "lms_reset": 0}
        return fixed[name]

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
        if name in ("freq", "table_freq") and not 0.0 <= v < 0.5 * self.sample_rate:
            return p.BAD_VALUE
        if name in ("ctrl_kp", "ctrl_kd") and not self.standard and abs(v) > self.max_gain:
            return p.BAD_VALUE
        if name in ("trip_displacement", "lms_mu", "ctrl_tau_d") and v < 0.0:
            return p.BAD_VALUE
        if name == "lms_mu" and v >= 2.0 / (1.0 + self.config.experiment.harmonics):
            return p.BAD_VALUE
        if name == "arm" and v not in (0.0, 1.0):
            return p.BAD_VALUE
        if (name == "table_interp" and v not in (0.0, 1.0)) or (name == "table_mode" and v not in range(5)):
            return p.BAD_VALUE
        if (name == "table_mult" and v < 1.0) or (name == "table_phase" and not 0.0 <= v < 1.0):
            return p.BAD_VALUE
        if name == "mcu_reboot" and int(v) != p.MCU_REBOOT_WORD:
            return p.BAD_VALUE
        return None

    def apply(self, name: str, value) -> None:
        """Apply a write at a sample boundary (the loop thread, between chunks)."""
        c = self.control
        if name in self.series:
            self.series[name][:] = value
        elif name == "table":                  # a committed table swapped in
            n = len(value)
            self.table[:n] = value
            c[kernel.C_TAB_LEN] = n
            self.swap_pending = False
        elif name in TABLE_KEYS:
            c[TABLE_KEYS[name]] = value
        elif name == "table_trigger":
            if value:
                c[kernel.C_TAB_SHOT] = 1.0
                c[kernel.C_TAB_POS] = 0.0
        elif name in ("freq", "ctrl_kp", "ctrl_kd", "ctrl_ki", "ctrl_tau_d", "trip_displacement", "lms_mu"):
            c[{"freq": kernel.C_FREQ, "ctrl_kp": kernel.C_KP, "ctrl_kd": kernel.C_KD, "ctrl_ki": kernel.C_KI,
               "ctrl_tau_d": kernel.C_TAU_D, "trip_displacement": kernel.C_TRIP, "lms_mu": kernel.C_MU}[name]] = value
        elif name == "lms_reset" and value:
            self.weights[:] = 0.0
        elif name == "diag_reset" and value:
            for key in DIAGNOSTICS:
                self.counters[key] = 0
            c[kernel.C_CLAMPED] = 0.0
        elif name == "arm":
            if value and not self.broken:
                # arming clears a latched trip only if its cause is gone
                x = float(np.sum(self.state[:self.state.size // 2]))
                trip = c[kernel.C_TRIP]
                if self.standard:
                    x /= self.constants[kernel.C_X_SCALE]
                if trip == 0.0 or abs(x) <= trip:
                    c[kernel.C_TRIPPED] = 0.0
                    c[kernel.C_ARMED] = 1.0
            else:
                c[kernel.C_ARMED] = 0.0
        if name not in UNCOUNTED and not (name == "table_trigger" and not value):
            c[kernel.C_EPOCH] += 1.0

    def reset(self) -> None:
        """A reset of the target (SIGHUP to cbc target serve): as after a power cycle with the
        network kept, the loop starts over: disarmed, parameters at their defaults, the plant at
        rest, uptime and cmd_epoch from zero, the stream stopped."""
        with self.lock:
            self.pending.clear()
            self.written.clear()
            self._defaults()
            self.table[:] = 0.0
            self.staging[:] = 0.0
            self.swap_pending = False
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
                slept = time.perf_counter()
                time.sleep(TICK_S)
                rest = int((time.perf_counter() - slept) * 1e6)
                self.counters["t_rest_max"] = max(self.counters["t_rest_max"], rest)
                continue
            lag_us = max(0, int((due / rate) * 1e6))   # how late this wake is against the pace
            n = min(due, MAX_CHUNK)
            k = self.counters
            with self.lock:
                backlog = len(self.pending)
                # the wake's diagnostics first: a diag_reset among the commands clears them after
                k["cmd_backlog_max"] = max(k["cmd_backlog_max"], backlog)
                k["wake_phase_max"] = max(k["wake_phase_max"], lag_us)
                k["wake_phase_min"] = lag_us if not k["wake_phase_min"] else min(k["wake_phase_min"], lag_us)
                for name, value in self.pending:
                    self.apply(name, value)
                self.pending.clear()
                self.applied_count += backlog
                if backlog:
                    self.applied.notify_all()
                setup, to = self.stream_setup, self.stream_to
            out = block[:n]
            t0 = time.perf_counter()
            code = kernel.run_samples(self.plant, self.poly, self.terms, self.settings, self.options, self.control,
                                      self.state, self.sample, self.delay_line, self.drift,
                                      self.series["target_coeffs"], self.series["forcing_coeffs"], self.weights,
                                      self.table, out)
            per_sample_us = (time.perf_counter() - t0) / n * 1e6
            k["loop_time_last"] = int(math.ceil(per_sample_us))
            k["loop_time_max"] = max(k["loop_time_max"], k["loop_time_last"])
            k["t_actuate_max"] = k["loop_time_max"]   # the plant's step is the actuation here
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
                    recs = out[keep][:, [self.columns[j] for j in sources]].astype("<f4")
                    if count:                  # a finite stream stops after its count of records
                        recs = recs[:self.stream_left]
                        self.stream_left -= len(recs)
                        if self.stream_left <= 0:
                            with self.lock:
                                self.stream_to = None
                    if len(recs):
                        pending_records.append((int(idx[keep][0]), recs))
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
        threading.Thread(target=self._beacon, name="target-beacon", daemon=True).start()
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
            self.beacon.close()

    def stop(self) -> None:
        self.running = False

    def _beacon(self) -> None:
        """The discovery beacon (UDP port + 2): a request answered with the version, the control
        port, a MAC, the experiment's name and the firmware."""
        answer = p.encode_beacon(p.VERSION, self.port, MAC, self.experiment_name, firmware_text())
        while self.running:
            try:
                buf, peer = self.beacon.recvfrom(64)
            except (socket.timeout, OSError):
                if not self.running:
                    break
                continue
            if buf == p.BEACON_REQUEST:
                try:
                    self.beacon.sendto(answer, peer)
                except OSError:
                    pass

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
                if self.reboot_due:     # mcu_reboot: replied, then disarmed, the stream stopped, reset
                    self.reboot_due = False
                    time.sleep(REBOOT_DELAY_S)
                    self.reset()
                    break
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
        except Exception as exc:     # a fault of the target's own: an error frame, the connection kept
            key = (msg_type, type(exc).__name__)
            if key not in self.faults:
                self.faults.add(key)
                print(f"target: {p.MESSAGE_NAMES.get(msg_type, msg_type)} request failed ({type(exc).__name__}: "
                      f"{exc}); answered error {HANDLER_FAULT} ({p.ERROR_NAMES[HANDLER_FAULT]}), connection kept",
                      file=sys.stderr, flush=True)
            return p.encode_frame(p.ERROR, seq, p.encode_error(HANDLER_FAULT, msg_type))
        return p.encode_frame(msg_type, seq, body)

    def _handle(self, msg_type: int, payload: bytes, peer: str) -> bytes:
        if msg_type == p.STATUS_MSG:
            _need(payload, 0)
            uptime = int((time.monotonic() - self.start_time) * 1000)
            return p.Status(p.VERSION, len(self.defs), len(self.sources), self.sample_rate, uptime).encode()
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
            return p.encode_sources([(name, unit) for name, unit, _ in self.sources])
        if msg_type == p.GET_PAR:
            if len(payload) == 0 or len(payload) % 2:
                raise _Refused(p.BAD_LENGTH)
            indices = struct.unpack(f"<{len(payload) // 2}H", payload)
            out = b""
            for i in indices:
                if i >= len(self.defs):
                    raise _Refused(p.BAD_INDEX)
                if len(out) + self.defs[i].size > p.MAX_PAYLOAD:
                    raise _Refused(p.BAD_LENGTH)     # a table: too large for one response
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
            typed = value                   # as the parameter's type reads it back
            value = np.asarray(value, dtype=float) if d.count > 1 else float(value)
            if d.name == "mcu_reboot":
                self.reboot_due = True      # after the reply: disarmed, the stream stopped, reset
                return b""
            with self.lock:
                self.pending.append((d.name, value))
                if d.name not in ("arm", "diag_reset", "lms_reset", "table_trigger"):
                    self.written[d.name] = typed
                if d.name in UNCOUNTED:
                    # not counted in cmd_epoch: answered once the loop has applied it, so that what
                    # is read next (safety, the counters) shows it
                    due = self.applied_count + len(self.pending)
                    deadline = time.monotonic() + APPLY_WAIT_S
                    while self.applied_count < due and self.running and time.monotonic() < deadline:
                        self.applied.wait(0.05)
            return b""
        if msg_type == p.SET_BLOCK:
            if len(payload) < 6:
                raise _Refused(p.BAD_LENGTH)
            index, offset = struct.unpack_from("<HI", payload)
            if index != self.index["table"]:
                raise _Refused(p.BAD_INDEX)
            raw = payload[6:]
            if not raw or len(raw) % 4 or offset + len(raw) // 4 > kernel.TABLE_SIZE:
                raise _Refused(p.BAD_LENGTH)
            with self.lock:
                self.staging[offset:offset + len(raw) // 4] = np.frombuffer(raw, dtype="<f4")
            return b""
        if msg_type == p.COMMIT:
            _need(payload, 6)
            index, length = struct.unpack("<HI", payload)
            if index != self.index["table"]:
                raise _Refused(p.BAD_INDEX)
            with self.lock:
                values = self.staging[:length].copy()
                if not 2 <= length <= kernel.TABLE_SIZE or not np.all(np.isfinite(values)):
                    raise _Refused(p.BAD_VALUE)
                if self.swap_pending:
                    raise _Refused(p.BUSY)     # the last swap has not reached a sample boundary yet
                self.swap_pending = True
                self.pending.append(("table", values))
            return b""
        if msg_type == p.STREAM_SETUP:
            if len(payload) < 7:
                raise _Refused(p.BAD_LENGTH)
            decimation, count, n = struct.unpack_from("<HIB", payload)
            if len(payload) != 7 + n:
                raise _Refused(p.BAD_LENGTH)
            sources = list(payload[7:])
            if decimation < 1 or n < 1 or any(s >= len(self.sources) for s in sources):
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
                self.stream_left = self.stream_setup[1]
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


def _bind_ports(host: str, port: int):
    """A TCP listening socket on ``port``, the stream's UDP socket on port + 1 and the beacon's on
    port + 2; port 0 takes a free triple."""
    for _ in range(50):
        tcp = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        tcp.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        tcp.bind((host, port))
        chosen = tcp.getsockname()[1]
        udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        beacon = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            udp.bind((host, chosen + 1))
            beacon.bind((host, chosen + 2))
        except OSError:
            tcp.close()
            udp.close()
            beacon.close()
            if port:
                raise
            continue
        udp.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 1 << 22)
        return tcp, udp, beacon
    raise OSError(f"no free ports on {host}")
