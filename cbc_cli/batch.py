"""Run the S-curves of a config: serially, on local processes, or on a Dask cluster.

Each S-curve is independent; its random stream is derived from the config's seed and its
index, so the results do not depend on the number of workers or on the scheduler. Each
finished S-curve is committed to the results file as it finishes (store.ResultsWriter).
"""

from __future__ import annotations

import multiprocessing
import os
import queue as queue_module
import time
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Optional

import numpy as np

from .config import Config
from .results import SCurve


def scurve_seed(seed: int, index: int) -> int:
    """The seed of S-curve ``index``: independent streams from one config seed."""
    return int(np.random.SeedSequence([int(seed), int(index)]).generate_state(1)[0])


def run_scurve(config: Config, index: int, on_point=None) -> SCurve:
    """Identify S-curve ``index`` of the config (its frequency, its strategy, its seed)."""
    from . import strategies

    frequency = config.experiment.frequency_list[index]
    strategy = strategies.get(config.strategy.type)
    return strategy.run(config, frequency, seed=scurve_seed(config.experiment.seed, index), on_point=on_point)


def failed_scurve(config: Config, index: int, exc: BaseException) -> SCurve:
    """An empty S-curve recording an unexpected error (status 'diverged', the layout's failure)."""
    from .results import History

    nb = 2 * config.experiment.harmonics + 1
    z = np.zeros(0)
    return SCurve(frequency_hz=config.experiment.frequency_list[index], strategy=config.strategy.type,
                  status="diverged", experiment_time_s=0.0, wall_time_s=0.0, response_amplitude=z,
                  force_amplitude=z, reference_amplitude=z, invasiveness=z, time=z,
                  response_harmonics=np.zeros((0, nb)), force_harmonics=np.zeros((0, nb)),
                  converged=np.zeros(0, dtype=np.int8), history=History.empty(),
                  message=f"failed: {type(exc).__name__}: {exc}")


def guarded_scurve(config: Config, index: int, on_point=None) -> SCurve:
    """run_scurve, with an unexpected error turned into that S-curve's failure (others go on)."""
    from .strategies import Interrupted

    try:
        return run_scurve(config, index, on_point)
    except (Interrupted, KeyboardInterrupt):
        raise
    except Exception as exc:  # a bug or an impossible state: record it, keep the batch going
        return failed_scurve(config, index, exc)


def expected_points(config: Config, index: int) -> int:
    from . import strategies

    return strategies.get(config.strategy.type).expected_points(config, config.experiment.frequency_list[index])


@dataclass
class BatchEvents:
    """Callbacks the CLI uses for its progress display (all optional)."""

    started: Callable[[int], None] = lambda index: None
    point: Callable[[int, int, int], None] = lambda index, done, total: None
    finished: Callable[[int, SCurve], None] = lambda index, scurve: None


@dataclass
class Summary:
    """What the summary table needs of a finished S-curve (the arrays stay in the file)."""

    frequency_hz: float
    strategy: str
    status: str
    points: int
    experiment_time_s: float
    wall_time_s: float
    max_invasiveness: float
    unconverged: int
    message: str
    noise_floor: float = float("nan")   # median lowest indicator of the points that never converged [m]
    saturated: int = 0                  # amplifier-clipped samples over the S-curve


def summarise(s: SCurve) -> Summary:
    unconverged = int((s.converged == 0).sum()) if s.converged is not None and s.strategy != "swept" else 0
    floor = float("nan")
    if unconverged and s.steady_state_indicator is not None:
        floor = float(np.nanmedian(s.steady_state_indicator[s.converged == 0]))
    saturated = int(s.saturated.sum()) if s.saturated is not None and s.saturated.size else 0
    return Summary(s.frequency_hz, s.strategy, s.status, s.points, s.experiment_time_s, s.wall_time_s,
                   float(s.invasiveness.max()) if s.points else float("nan"), unconverged, s.message,
                   floor, saturated)


@dataclass
class BatchOutcome:
    """S-curves by index: full SCurve objects when the batch keeps them, else Summary rows."""

    scurves: dict = field(default_factory=dict)
    interrupted: bool = False
    wall_time_s: float = 0.0
    keep: bool = True


def default_workers() -> int:
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - non-Linux
        return max(1, os.cpu_count() or 1)


def _worker(config: Config, index: int, progress_queue) -> SCurve:
    def on_point(done, total):
        if progress_queue is not None:
            try:
                progress_queue.put_nowait((index, done, total))
            except Exception:  # progress is best effort
                pass

    import signal

    from .strategies import Interrupted

    signal.signal(signal.SIGINT, signal.default_int_handler)  # the parent forwards Ctrl-C
    try:
        return guarded_scurve(config, index, on_point)
    except Interrupted as exc:
        return exc.scurve
    finally:
        signal.signal(signal.SIGINT, signal.SIG_IGN)


def run_batch(config: Config, indices: list[int], commit: Callable[[int, SCurve], None],
              workers: int = 1, events: Optional[BatchEvents] = None,
              scheduler: Optional[str] = None, keep: bool = True) -> BatchOutcome:
    """Run the S-curves ``indices``, committing each as it finishes; Ctrl-C marks the rest.

    With ``keep`` the outcome holds the SCurve objects; without, only Summary rows (a long
    campaign then holds no arrays in memory: they are in the results file).
    """
    events = events or BatchEvents()
    start = time.perf_counter()
    outcome = BatchOutcome(keep=keep)
    if scheduler:
        from .distributed import run_on_dask

        run_on_dask(config, indices, commit, scheduler, events, outcome)
    elif workers <= 1 or len(indices) <= 1:
        _run_serial(config, indices, commit, events, outcome)
    else:
        _run_processes(config, indices, commit, workers, events, outcome)
    outcome.wall_time_s = time.perf_counter() - start
    return outcome


def _finish(index, scurve, commit, events, outcome):
    commit(index, scurve)
    events.finished(index, scurve)
    outcome.scurves[index] = scurve if outcome.keep else summarise(scurve)


def _run_serial(config, indices, commit, events, outcome):
    from .strategies import Interrupted

    for index in indices:
        events.started(index)
        try:
            scurve = guarded_scurve(config, index, lambda d, t, i=index: events.point(i, d, t))
        except Interrupted as exc:
            _finish(index, exc.scurve, commit, events, outcome)
            outcome.interrupted = True
            return
        _finish(index, scurve, commit, events, outcome)


def _worker_init():
    """Workers ignore SIGINT from the terminal until told: the parent decides (see below)."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _run_processes(config, indices, commit, workers, events, outcome):
    """A process pool; Ctrl-C in the parent interrupts the running S-curves, which come back
    partial with status 'interrupted', and drops the queued ones."""
    import signal

    ctx = multiprocessing.get_context("spawn")
    manager = ctx.Manager()
    progress = manager.Queue()
    pending = {}
    pool = ProcessPoolExecutor(max_workers=min(workers, len(indices)), mp_context=ctx, initializer=_worker_init)
    try:
        for index in indices:
            pending[pool.submit(_worker, config, index, progress)] = index
        running = set()
        try:
            while pending:
                done, _ = wait(list(pending), timeout=0.1, return_when=FIRST_COMPLETED)
                _drain(progress, events, running)
                for fut in done:
                    index = pending.pop(fut)
                    running.discard(index)
                    _finish(index, fut.result(), commit, events, outcome)
        except KeyboardInterrupt:
            outcome.interrupted = True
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
                    _finish(index, fut.result(timeout=30), commit, events, outcome)
                except Exception:
                    pass
    finally:
        pool.shutdown(wait=True, cancel_futures=True)
        manager.shutdown()


def _drain(progress, events, running):
    while True:
        try:
            index, done, total = progress.get_nowait()
        except (queue_module.Empty, EOFError, OSError):
            return
        if index not in running:
            running.add(index)
            events.started(index)
        events.point(index, done, total)
