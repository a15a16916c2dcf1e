"""Where numba caches the kernels.

Compilation is cached (``cache=True``), but numba keys a cached function by its own source
file only: a change to a function it inlines from another file (plant.py into loop.py, say)
would load stale machine code. So the cache lives in a directory named by a hash of every
kernel source, ``<base>/kernels-<hash>``, where base is $NUMBA_CACHE_DIR if set, else
$XDG_CACHE_HOME/cbc_cli (~/.cache/cbc_cli). Set before any kernel is decorated, since
numba picks a function's cache location when ``@njit(cache=True)`` runs.
"""

import hashlib
import os
from pathlib import Path

from numba.core import config as _numba_config


def sources_hash(directory=None) -> str:
    """Hash of the kernel sources: names and bytes of every .py file of ``directory`` (this
    package by default)."""
    h = hashlib.sha1()
    for path in sorted(Path(directory or Path(__file__).parent).glob("*.py")):
        h.update(path.name.encode())
        h.update(path.read_bytes())
    return h.hexdigest()[:16]


def cache_dir() -> str:
    base = os.environ.get("NUMBA_CACHE_DIR") or os.path.join(
        os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache"), "cbc_cli")
    return os.path.join(base, f"kernels-{sources_hash()}")


# numba falls back to its other cache locations if this one cannot be created
_numba_config.CACHE_DIR = cache_dir()
