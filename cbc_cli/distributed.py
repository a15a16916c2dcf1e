"""Run S-curves on a Dask distributed cluster (``cbc run --scheduler ADDRESS``).

Any cluster with a scheduler address works the same way: a ``LocalCluster``, ``dask
scheduler`` / ``dask worker`` started by hand, or a dask-jobqueue SLURMCluster or PBSCluster
(start it in a Python session, print ``cluster.scheduler_address``, pass that address). The
workers need cbc_cli installed in the same version; the config travels with each task, and
each S-curve's seed is derived from the config's seed and its index, so results equal the
serial run's array for array. The workers need not share a filesystem with the client: each
S-curve comes back whole and the client commits it.

While an S-curve runs, its worker publishes its points so far (and its progress) every
:data:`~cbc_cli.live.LIVE_INTERVAL_S` to the scheduler's metadata (``Client.set_metadata``,
under ``("cbc-live", run, index)``: one value per running S-curve, replaced, and cleared when
the S-curve is taken, so nothing accumulates there); the client reads the run's every interval
and writes them to the journal as the local workers do, for the live view (``cbc run --view``)
and the progress bar.
"""

from __future__ import annotations

import threading
import uuid

from . import live, tasks
from .errors import InputError


class SchedulerError(InputError):
    """The scheduler address cannot be reached."""


LIVE_KEY = "cbc-live"   # the scheduler's metadata under which the running S-curves are published


def watched_scurve(config, index: int, run: str):
    """On a worker: :func:`cbc_cli.tasks.guarded_scurve`, with its points so far and its progress
    (done, total) published to the scheduler's metadata ``(LIVE_KEY, run, index)`` while it runs.
    Without a client to the scheduler (a worker that cannot make one) it runs unpublished: the
    result is the same."""
    from dask.distributed import get_client

    progress = [0, 0]

    def on_point(done, total):
        progress[0], progress[1] = done, total

    try:
        client = get_client()   # the worker's client, made here in the task's thread
    except Exception:
        return tasks.guarded_scurve(config, index)

    def send(data):
        data["progress"] = list(progress)
        client.set_metadata([LIVE_KEY, run, str(index)], data)

    frequency = config.experiment.frequency_list[index]
    with live.publishing(None, index, frequency, config.strategy.type, send=send):
        return tasks.guarded_scurve(config, index, on_point)


class _Watcher(threading.Thread):
    """The client's side of :func:`watched_scurve`: every LIVE_INTERVAL_S, the run's running
    S-curves from the scheduler, to the journal's live files and the progress display. ``lock`` is
    held by the client's commit too, so that nothing of an S-curve is shown after it was taken."""

    def __init__(self, client, run, journal, events, lock):
        super().__init__(name="cbc-dask-live", daemon=True)
        self.client, self.run_id, self.journal, self.events, self.lock = client, run, journal, events, lock
        self.taken = set()
        self.halt = threading.Event()
        self._seen = {}

    def run(self):
        while not self.halt.wait(live.LIVE_INTERVAL_S):
            try:
                running = self.client.get_metadata([LIVE_KEY, self.run_id], default=None) or {}
                for key, data in running.items():
                    if data:
                        self._show(int(key), data)
            except Exception:   # the view's help must never take a run down (a cluster going away)
                if self.halt.is_set() or self.client.status != "running":
                    return

    def _show(self, index, data):
        if self._seen.get(index) == data.get("published"):
            return
        self._seen[index] = data.get("published")
        with self.lock:
            if index in self.taken:
                return
            done, total = data.pop("progress", (0, 0))
            if self.journal is not None:
                try:
                    live.write_json(live.live_file(self.journal.directory, self.journal.token, index), data)
                except OSError:
                    pass
            if total:
                self.events.point(index, done, total)


def _refused(address: str, timeout: float = 2.0) -> None:
    """A tcp:// scheduler whose port refuses a connection fails at once (Dask's client would retry
    it for its whole timeout); any other answer, or another protocol, is left to the client."""
    import socket
    from urllib.parse import urlsplit

    parts = urlsplit(address if "://" in address else f"tcp://{address}")
    if parts.scheme != "tcp" or not parts.hostname or not parts.port:
        return
    try:
        socket.create_connection((parts.hostname, parts.port), timeout=timeout).close()
    except ConnectionRefusedError as exc:
        raise SchedulerError(f"--scheduler {address}: cannot connect ({exc.__class__.__name__}: nothing listens "
                             "there)") from None
    except OSError:
        return


def run_on_dask(config, indices, address, events, take, timeout: float = 10.0, journal=None) -> bool:
    """Submit one task per S-curve; ``take(index, scurve)`` each as it completes (the running
    ones' points go to ``journal``'s live files meanwhile). Returns True when interrupted
    (Ctrl-C cancels the tasks not yet done)."""
    from dask.distributed import Client, as_completed

    _refused(address)
    try:
        client = Client(address, timeout=timeout)
    except (OSError, TimeoutError) as exc:
        raise SchedulerError(f"--scheduler {address}: cannot connect ({exc.__class__.__name__})") from None
    run = uuid.uuid4().hex[:12]
    lock = threading.Lock()
    watcher = _Watcher(client, run, journal, events, lock)
    try:
        futures = []
        index_of = {}
        for index in indices:
            fut = client.submit(watched_scurve, config, index, run, pure=False, key=f"cbc-scurve-{run}-{index}")
            futures.append(fut)
            index_of[fut.key] = index
            events.started(index)
        watcher.start()
        try:
            for fut in as_completed(futures):
                index = index_of[fut.key]
                scurve = fut.result()
                with lock:
                    watcher.taken.add(index)
                    take(index, scurve)
                _quietly(client.set_metadata, [LIVE_KEY, run, str(index)], None)   # its published points go
        except KeyboardInterrupt:
            client.cancel(futures)
            return True
    finally:
        watcher.halt.set()
        watcher.join(timeout=2.0)
        _quietly(client.set_metadata, [LIVE_KEY, run], None)   # and the run's
        client.close()
    return False


def _quietly(call, *args):
    """The live view's housekeeping on the scheduler: never what ends a run."""
    try:
        call(*args)
    except Exception:
        pass
