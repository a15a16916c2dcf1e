"""Run the S-curves of a config: serially, on local processes, or on a Dask cluster.

Each S-curve is independent; its random stream is derived from the config's seed and its
index (tasks.py), so the results do not depend on the number of workers or on the scheduler.
With a :class:`~cbc_cli.store.ResultsWriter` each S-curve is committed as it finishes; local
worker processes write their S-curve's journal file themselves and send back only its
:class:`~cbc_cli.results.Summary`, so the parent neither unpickles nor writes the arrays.

Workers are forked from the parent where the platform allows it (Linux), after the parent has
loaded the kernels: they start in milliseconds with the kernels loaded, so no S-curve pays
for the loading. Elsewhere they are spawned and load the kernels before their first S-curve.
"""

from __future__ import annotations

import multiprocessing
import os
import queue
import signal
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from typing import Callable, Optional

from . import live, tasks
from .config import Config
from .results import SCurve, summarise

# a worker sends its progress at most this often [s]: the display refreshes at 10 Hz, and a
# stepped S-curve finishes a point every ~0.2 ms
PROGRESS_INTERVAL_S = 0.05


@dataclass
class BatchEvents:
    """Callbacks the CLI uses for its progress display (all optional). ``begin`` is called once
    the workers exist (a display thread must not be running when they are forked)."""

    begin: Callable[[], None] = lambda: None
    started: Callable[[int], None] = lambda index: None
    point: Callable[[int, int, int], None] = lambda index, done, total: None
    finished: Callable[[int, object], None] = lambda index, scurve: None


@dataclass
class BatchOutcome:
    """S-curves by index: full SCurve objects when the batch keeps them, else Summary rows."""

    scurves: dict = field(default_factory=dict)
    interrupted: bool = False
    wall_time_s: float = 0.0


def default_workers() -> int:
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - non-Linux
        return max(1, os.cpu_count() or 1)


def run_batch(config: Config, indices: list[int], writer=None, workers: int = 1,
              events: Optional[BatchEvents] = None, scheduler: Optional[str] = None,
              keep: Optional[bool] = None) -> BatchOutcome:
    """Run the S-curves ``indices``; Ctrl-C interrupts the running ones and drops the rest.

    ``writer`` (a ResultsWriter) commits each S-curve as it finishes. ``keep`` (default: no
    writer) puts the SCurve objects in the outcome; otherwise it holds Summary rows and a long
    campaign holds no arrays in memory.
    """
    events = events or BatchEvents()
    keep = writer is None if keep is None else keep
    start = time.perf_counter()
    outcome = BatchOutcome()
    sink = _Sink(writer, keep, events, outcome)
    if scheduler:
        from .distributed import run_on_dask

        events.begin()
        outcome.interrupted = run_on_dask(config, indices, scheduler, events, sink.take, journal=sink.journal)
    elif workers <= 1 or len(indices) <= 1:
        _run_serial(config, indices, events, sink)
    else:
        _run_processes(config, indices, workers, events, sink)
    outcome.wall_time_s = time.perf_counter() - start
    return outcome


class _Sink:
    """Where a finished S-curve goes: the writer, the outcome, the display."""

    def __init__(self, writer, keep, events, outcome):
        self.writer = writer
        self.keep = keep
        self.events = events
        self.outcome = outcome

    @property
    def journal(self):
        """Where a running S-curve publishes its points for the live view (None: no file)."""
        return getattr(self.writer, "journal", None)

    def take(self, index: int, scurve: SCurve) -> None:
        """An S-curve the parent holds (serial, Dask)."""
        if self.writer is not None:
            self.writer.commit(index, scurve)
        self._record(index, scurve if self.keep else summarise(scurve))

    def written(self, index: int, row) -> None:
        """A worker's result: the SCurve, or its Summary when the worker wrote the journal file."""
        if self.writer is not None and self.writer.journal is not None and not isinstance(row, SCurve):
            self.writer.link(index)
        elif self.writer is not None:
            self.writer.commit(index, row)
        self._record(index, row if (self.keep or not isinstance(row, SCurve)) else summarise(row))

    def _record(self, index, row):
        self.outcome.scurves[index] = row
        self.events.finished(index, row)


class _CtrlC:
    """Ctrl-C in the parent process, made safe: raised (KeyboardInterrupt) only while an S-curve
    runs here, where the strategy turns it into a partial S-curve; anywhere else — a commit, the
    wait for the workers — it is remembered and acted on at the next safe point, so that no
    commit is cut short and no interrupt is lost in a library's callback."""

    def __enter__(self):
        self.requested = False
        self.armed = False
        try:
            self._previous = signal.signal(signal.SIGINT, self._handler)
        except ValueError:  # not the main thread: leave Ctrl-C as it is
            self._previous = None
        return self

    def _handler(self, signum, frame):
        self.requested = True
        if self.armed:
            self.armed = False
            raise KeyboardInterrupt

    def __exit__(self, *exc):
        if self._previous is not None:
            signal.signal(signal.SIGINT, self._previous)
        return False


def _run_serial(config, indices, events, sink):
    with _CtrlC() as ctrl:
        tasks.warm_kernels(config)
        events.begin()
        for index in indices:
            if ctrl.requested:
                break
            events.started(index)
            ctrl.armed = True
            try:
                with live.publishing(sink.journal, index, config.experiment.frequency_list[index], config.strategy.type):
                    scurve = tasks.guarded_scurve(config, index, lambda d, t, i=index: events.point(i, d, t))
            finally:
                ctrl.armed = False
            sink.take(index, scurve)
            if scurve.status == "interrupted":
                break
        sink.outcome.interrupted = ctrl.requested


# -- worker processes ----------------------------------------------------------------------

_progress = None  # the worker's queue to the parent (set by _worker_init)


def _worker_init(progress_queue, config):
    """Workers ignore SIGINT from the terminal until told (the parent decides), die with the
    parent, and have the kernels loaded before their first S-curve."""
    global _progress
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _die_with_parent()
    _progress = progress_queue
    tasks.warm_kernels(config)


def _die_with_parent():
    """A worker must not outlive a parent killed with SIGKILL (it would wait on its task queue
    forever): on Linux the kernel sends it SIGKILL when the parent dies."""
    if sys.platform.startswith("linux"):
        try:
            import ctypes

            ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
        except (OSError, AttributeError):  # pragma: no cover - exotic libc
            pass


def _worker(config: Config, index: int, journal, keep: bool):
    """One S-curve in a worker: written to the journal here when there is one (the parent gets
    the Summary), else sent back whole (``keep``) or as its Summary."""
    last = [0.0]

    def on_point(done, total):
        now = time.perf_counter()
        if _progress is not None and (now - last[0] >= PROGRESS_INTERVAL_S or done >= total):
            last[0] = now
            _progress.put((index, done, total))

    signal.signal(signal.SIGINT, _interrupt_once)  # the parent forwards Ctrl-C (and so may the terminal)
    try:
        with live.publishing(journal, index, config.experiment.frequency_list[index], config.strategy.type):
            scurve = tasks.guarded_scurve(config, index, on_point)
    finally:
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    if journal is not None:
        journal.write(index, scurve)
        return summarise(scurve)
    return scurve if keep else summarise(scurve)


def _interrupt_once(signum, frame):
    """A worker's S-curve stops at the first SIGINT; a second one (the terminal's and the
    parent's both arrive) must not cut the partial S-curve's own recording short."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    raise KeyboardInterrupt


def _context():
    """fork where it is safe and available (Linux), else spawn."""
    methods = multiprocessing.get_all_start_methods()
    return multiprocessing.get_context("fork" if sys.platform.startswith("linux") and "fork" in methods
                                       else "spawn")


def _run_processes(config, indices, workers, events, sink):
    """A process pool; Ctrl-C in the parent interrupts the running S-curves, which come back
    partial with status 'interrupted', and drops the queued ones."""
    ctx = _context()
    if ctx.get_start_method() == "fork":
        tasks.warm_kernels(config)  # loaded once here, inherited by every worker
    progress = ctx.SimpleQueue()
    journal = sink.journal
    finished = queue.SimpleQueue()  # futures as they complete (O(1) per S-curve, however many)
    pending = {}
    pool = ProcessPoolExecutor(max_workers=min(workers, len(indices)), mp_context=ctx,
                               initializer=_worker_init, initargs=(progress, config))
    try:
        for index in indices:
            fut = pool.submit(_worker, config, index, journal, sink.keep)
            pending[fut] = index
            fut.add_done_callback(finished.put)
        events.begin()
        running = set()
        with _CtrlC() as ctrl:  # never armed: the parent runs no S-curve
            while pending and not ctrl.requested:
                try:
                    fut = finished.get(timeout=0.1)
                except queue.Empty:
                    fut = None
                _drain(progress, events, running)
                if fut is not None:
                    index = pending.pop(fut)
                    running.discard(index)
                    sink.written(index, fut.result())
            if ctrl.requested:
                sink.outcome.interrupted = True
                for fut in pending:
                    fut.cancel()
                for pid in list(getattr(pool, "_processes", {}) or {}):
                    try:
                        os.kill(pid, signal.SIGINT)
                    except OSError:
                        pass
                for fut, index in list(pending.items()):
                    if fut.cancelled():
                        continue
                    try:
                        sink.written(index, fut.result(timeout=30))
                    except BaseException:  # a worker hit between two S-curves: nothing to keep
                        pass
    finally:
        pool.shutdown(wait=True, cancel_futures=True)
        progress.close()


def _drain(progress, events, running):
    while not progress.empty():
        index, done, total = progress.get()
        if index not in running:
            running.add(index)
            events.started(index)
        events.point(index, done, total)
