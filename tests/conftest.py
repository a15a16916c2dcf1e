"""The suite's session: the numba kernels compiled once, on both cores, before the tests that need them.

On a cold cache (a fresh clone) each kernel used to be compiled inside the first test that called
it, one after the other on one core (about 100 s of a 528 s suite). Here two processes
(tests/warm_kernels.py) compile them into the on-disk cache from the session's start, while the
tests that need no kernel run first; the first test that may need one waits for them. Every
process after that (the tests', the CLI's, the workers', the targets') loads the kernels from the
cache. Nothing changes on a warm cache but two short processes that only load."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
# tests that never call a kernel (whole modules, or tests by name): they run while the kernels compile
KERNEL_FREE_MODULES = ("test_protocol.py", "test_docs.py")
KERNEL_FREE_TESTS = ("test_any_yaml_document_is_a_config_or_a_config_error", "test_any_text_is_a_config_or_a_config_error",
                     "test_mutated_valid_config_is_a_config_or_a_config_error", "test_registry_is_covered",
                     "test_every_term_is_odd", "test_terms_are_continuous_where_the_papers_are",
                     "test_bad_results_file_one_line_no_output")
WARM_TIMEOUT_S = 600.0
_warmers: list = []


def pytest_sessionstart(session):
    if os.environ.get("NUMBA_DISABLE_JIT") == "1":
        return
    for part in (0, 1):
        _warmers.append(subprocess.Popen([sys.executable, "-m", "tests.warm_kernels", str(part)], cwd=ROOT,
                                         stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))


def _kernel_free(item) -> bool:
    return Path(str(item.fspath)).name in KERNEL_FREE_MODULES or item.originalname in KERNEL_FREE_TESTS


def pytest_collection_modifyitems(session, config, items):
    items.sort(key=lambda item: not _kernel_free(item))   # stable: the order kept within each part


def pytest_runtest_setup(item):
    if _warmers and not _kernel_free(item):
        _wait()


def _wait():
    deadline = time.monotonic() + WARM_TIMEOUT_S
    while _warmers:
        proc = _warmers[0]
        try:
            proc.wait(timeout=max(0.0, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            proc.kill()
        _warmers.pop(0)


def pytest_sessionfinish(session, exitstatus):
    for proc in _warmers:
        proc.kill()
