"""The running S-curve, published for the live view (``cbc view``, ``cbc run --view``).

A results file holds an S-curve only once it has finished (:class:`~cbc_cli.store.ResultsWriter`
commits whole S-curves). While one runs, the process measuring it -- the run itself, or a
worker -- publishes its points so far to ``<results>.journal/<token>-<i>.live.json`` every
:data:`LIVE_INTERVAL_S` from a thread of its own (a strategy's points cost it one list append):
the amplitudes, each point's time, and the latest point's last period sample by sample. The
file is written as a temporary and renamed, so a reader sees a whole one or none. It is never
linked from the results file, never read by anything but the view, and goes with the journal
when the run ends (or, after a kill, when ``--resume`` cleans the journal). A Dask worker, which
need not share the client's disk, publishes through the scheduler instead and the client writes
the file (:mod:`cbc_cli.distributed`).

A run also leaves ``<token>.run`` in the journal (its process id and host), so that the view can
tell a run in progress from a killed one's file.
"""

from __future__ import annotations

import contextlib
import json
import os
import socket
import threading
import time
from pathlib import Path
from typing import Optional

import numpy as np

LIVE_INTERVAL_S = 0.2      # a point is published this long after it is measured, at most
LIVE_MAX_POINTS = 4000     # a swept S-curve's periods beyond this are thinned in the live file
LIVE_SUFFIX = ".live.json"
RUN_SUFFIX = ".run"

_active: Optional["Publisher"] = None   # this process's publisher, while an S-curve runs


def live_file(directory: Path, token: str, index: int) -> Path:
    return Path(directory) / f"{token}-{index}{LIVE_SUFFIX}"


def run_file(directory: Path, token: str) -> Path:
    return Path(directory) / f"{token}{RUN_SUFFIX}"


def write_json(path: Path, data: dict) -> None:
    """``data`` as JSON at ``path``, through a temporary renamed over it (whole or absent)."""
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(data, separators=(",", ":"), allow_nan=True))
    os.replace(tmp, path)


def mark_running(directory: Path, token: str) -> None:
    """``<token>.run``: who writes this file (the view's test of a run in progress)."""
    Path(directory).mkdir(parents=True, exist_ok=True)
    write_json(run_file(directory, token), {"pid": os.getpid(), "host": socket.gethostname(),
                                            "started": time.time()})


def run_alive(directory: Path, token: str) -> Optional[bool]:
    """True while the run that wrote ``<token>.run`` lives (on this host), False when it is gone,
    None when that cannot be told (no run file, or another host's)."""
    try:
        info = json.loads(run_file(directory, token).read_text())
    except (OSError, ValueError):
        return None
    if info.get("host") != socket.gethostname():
        return None
    try:
        os.kill(int(info["pid"]), 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OSError, ValueError, KeyError, TypeError):
        return True
    return True


class Publisher:
    """Publishes one running S-curve's points (see the module's docstring). The first
    publication comes LIVE_INTERVAL_S after the S-curve started: an S-curve that ends sooner (a
    fast simulation) writes no live file at all, and costs the run nothing but this object."""

    def __init__(self, send, index: int, frequency_hz: float, strategy: str):
        self.send = send            # send(data): the live file written, or a Dask worker's message
        self.index = int(index)
        self.frequency_hz = float(frequency_hz)
        self.strategy = strategy
        self.recorder = None
        self.started = time.perf_counter()
        self._seen = -1             # the points published last (-1: none yet)
        self.stopped = False
        self._lock = threading.Lock()

    def tick(self) -> None:
        if time.perf_counter() - self.started >= LIVE_INTERVAL_S:
            self.publish()

    def stop(self) -> None:
        if self._seen >= 0:  # the live file then holds every point until the S-curve is committed
            self.publish()
        with self._lock:     # a tick caught before the stop publishes nothing after it
            self.stopped = True

    def publish(self) -> None:
        rec = self.recorder
        if rec is None:
            return
        with self._lock:
            if self.stopped:
                return
            n = len(rec.samples)
            if n == self._seen:
                return
            try:
                data = snapshot(rec, n)
            except (ValueError, IndexError):   # caught between two appends: the next tick has it
                return
            data.update(index=self.index, frequency_hz=self.frequency_hz, strategy=self.strategy,
                        published=time.time())
            try:
                self.send(data)
                self._seen = n
            except Exception:   # the journal (or the cluster) went away: the run is ending, nothing to show
                pass


_ticker: Optional[threading.Thread] = None


def _tick_forever() -> None:
    while True:
        time.sleep(LIVE_INTERVAL_S)
        pub = _active
        if pub is not None:
            try:
                pub.tick()
            except Exception:   # never let the view's thread take a run down
                pass


def _ensure_ticker() -> None:
    """One daemon thread per process publishes whichever S-curve is running in it."""
    global _ticker
    if _ticker is None or not _ticker.is_alive():
        _ticker = threading.Thread(target=_tick_forever, name="cbc-live", daemon=True)
        _ticker.start()


def snapshot(rec, n: int) -> dict:
    """The first ``n`` points of a :class:`~cbc_cli.strategies.base.Recorder` as the live file holds
    them: X_f, F_f [N] and time [s] per point (thinned to LIVE_MAX_POINTS), the latest point's
    period (x [m], f [N] at the sample rate), and a target's lost datagrams and recaptured periods
    so far."""
    from .analysis.harmonics import fundamental_amplitude

    x = np.concatenate(list(rec.x))[:n] if rec.x else np.zeros((0, rec.nb))
    f = np.concatenate(list(rec.f))[:n] if rec.f else np.zeros((0, rec.nb))
    col = rec.columns["time"]   # read, not flushed: the strategy's thread appends to it meanwhile
    parts = list(col.parts) + [np.array(list(col.pending), dtype=float)]
    t = np.concatenate(parts)[:n] if n else np.zeros(0)
    keep = np.unique(np.r_[np.linspace(0, n - 1, LIVE_MAX_POINTS).astype(int), n - 1]) if n > LIVE_MAX_POINTS else slice(None)
    latest = next((s for s in reversed(rec.samples[:n]) if s is not None), None)
    rig = rec.rig
    link = rig.link_counters() if rig is not None else {}
    return {
        "points": int(n),
        "response_amplitude": fundamental_amplitude(x)[keep].tolist(),
        "force_amplitude": fundamental_amplitude(f)[keep].tolist(),
        "time": t[keep].tolist() if len(t) == n else [],
        "experiment_time_s": float(rig.time) if rig is not None else 0.0,
        # a target's link so far (a remote rig's counters; none for the simulated rig)
        "lost_packets": link.get("lost_packets"),
        "recaptured_periods": link.get("recaptured_periods"),
        "latest": None if latest is None else {"x": np.asarray(latest[0]).tolist(), "f": np.asarray(latest[1]).tolist(),
                                               "sample_rate_hz": 1.0 / rig.dt if rig is not None else None},
    }


@contextlib.contextmanager
def publishing(journal, index: int, frequency_hz: float, strategy: str, send=None):
    """While the block runs, the S-curve ``index`` started in it publishes its points to the
    journal, or to ``send(data)`` (a Dask worker's: :func:`cbc_cli.distributed.watched_scurve`);
    nothing without either (a run with no results file)."""
    global _active
    if journal is None and send is None:
        yield
        return
    if send is None:
        path = live_file(journal.directory, journal.token, index)

        def send(data):
            write_json(path, data)
    pub = Publisher(send, index, frequency_hz, strategy)
    _ensure_ticker()
    previous, _active = _active, pub
    try:
        yield
    finally:
        _active = previous
        pub.stop()


def attach(recorder) -> None:
    """Called by a strategy's Recorder when it is made: the active publisher follows it."""
    if _active is not None and _active.recorder is None:
        _active.recorder = recorder
