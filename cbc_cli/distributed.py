"""Run S-curves on a Dask distributed cluster (``cbc run --scheduler ADDRESS``).

Any cluster with a scheduler address works the same way: a ``LocalCluster``, ``dask
scheduler`` / ``dask worker`` started by hand, or a dask-jobqueue SLURMCluster or PBSCluster
(start it in a Python session, print ``cluster.scheduler_address``, pass that address). The
workers need cbc_cli installed in the same version; the config travels with each task, and
each S-curve's seed is derived from the config's seed and its index, so results equal the
serial run's array for array.
"""

from __future__ import annotations

from .errors import InputError


class SchedulerError(InputError):
    """The scheduler address cannot be reached."""


def _task(config, index):
    from .batch import guarded_scurve
    from .strategies import Interrupted

    try:
        return guarded_scurve(config, index)
    except Interrupted as exc:
        return exc.scurve


def run_on_dask(config, indices, commit, address, events, outcome, timeout: float = 10.0):
    """Submit one task per S-curve; commit each as it completes."""
    from dask.distributed import Client, as_completed

    from .batch import _finish

    try:
        client = Client(address, timeout=timeout)
    except (OSError, TimeoutError) as exc:
        raise SchedulerError(f"--scheduler {address}: cannot connect ({exc.__class__.__name__})") from None
    try:
        futures = []
        index_of = {}
        for index in indices:
            fut = client.submit(_task, config, index, pure=False, key=f"cbc-scurve-{index}")
            futures.append(fut)
            index_of[fut.key] = index
            events.started(index)
        try:
            for fut in as_completed(futures):
                index = index_of[fut.key]
                _finish(index, fut.result(), commit, events, outcome)
        except KeyboardInterrupt:
            outcome.interrupted = True
            client.cancel(futures)
    finally:
        client.close()
