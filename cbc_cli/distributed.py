"""Run S-curves on a Dask distributed cluster (``cbc run --scheduler ADDRESS``).

Any cluster with a scheduler address works the same way: a ``LocalCluster``, ``dask
scheduler`` / ``dask worker`` started by hand, or a dask-jobqueue SLURMCluster or PBSCluster
(start it in a Python session, print ``cluster.scheduler_address``, pass that address). The
workers need cbc_cli installed in the same version; the config travels with each task, and
each S-curve's seed is derived from the config's seed and its index, so results equal the
serial run's array for array. The workers need not share a filesystem with the client: each
S-curve comes back whole and the client commits it.
"""

from __future__ import annotations

from . import tasks
from .errors import InputError


class SchedulerError(InputError):
    """The scheduler address cannot be reached."""


def run_on_dask(config, indices, address, events, take, timeout: float = 10.0) -> bool:
    """Submit one task per S-curve; ``take(index, scurve)`` each as it completes. Returns True
    when interrupted (Ctrl-C cancels the tasks not yet done)."""
    from dask.distributed import Client, as_completed

    try:
        client = Client(address, timeout=timeout)
    except (OSError, TimeoutError) as exc:
        raise SchedulerError(f"--scheduler {address}: cannot connect ({exc.__class__.__name__})") from None
    try:
        futures = []
        index_of = {}
        for index in indices:
            fut = client.submit(tasks.guarded_scurve, config, index, pure=False, key=f"cbc-scurve-{index}")
            futures.append(fut)
            index_of[fut.key] = index
            events.started(index)
        try:
            for fut in as_completed(futures):
                take(index_of[fut.key], fut.result())
        except KeyboardInterrupt:
            client.cancel(futures)
            return True
    finally:
        client.close()
    return False
