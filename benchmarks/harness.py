"""The benchmarks' shared harness: the beam preset, whole-process timing, memory sampled from
outside, and RESULTS.md written section by section (``run.py`` runs the topics)."""

from __future__ import annotations

import math
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from cbc_cli.config import parse_config  # noqa: E402

BIN = Path(sys.executable).parent
CBC = str(BIN / "cbc")
BEAM = {
    "mass": 1.0, "natural_frequency": 78.3, "damping_ratio": 0.0035,
    "nonlinearity": [{"type": "polynomial_stiffness", "coefficients": {3: 3.0e11}}],
}


def beam(strategy="stepped", frequencies=(83.25,), sample_rate=10000.0, harmonics=5, **strategy_changes):
    return parse_config({
        "name": f"bench-{strategy}", "system": BEAM, "controller": {"kp": 0.0, "kd": 400.0},
        "strategy": {"type": strategy, "amplitude_start": 1e-5, "amplitude_stop": 5e-4, **strategy_changes},
        "experiment": {"frequencies": list(frequencies), "sample_rate": sample_rate, "harmonics": harmonics},
    })


def best_of(fn, repeats=5):
    best = math.inf
    out = None
    for _ in range(repeats):
        t = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t)
    return best, out


def process_time(args, repeats=3, env=None):
    best = math.inf
    for _ in range(repeats):
        t = time.perf_counter()
        subprocess.run(args, check=True, capture_output=True, env=env)
        best = min(best, time.perf_counter() - t)
    return best


def write_config(path: Path, cfg):
    path.write_text(cfg.to_yaml())
    return path


def tree_rss_kib(pid: int) -> int:
    """Resident memory of a process and all its descendants [KiB] (Linux /proc)."""
    children = {}
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                with open(f"/proc/{entry}/stat") as f:
                    parent = int(f.read().rsplit(")", 1)[1].split()[1])
                children.setdefault(parent, []).append(int(entry))
            except (OSError, ValueError, IndexError):
                pass
    total, stack = 0, [pid]
    while stack:
        q = stack.pop()
        try:
            with open(f"/proc/{q}/status") as f:
                for line in f:
                    if line.startswith("VmRSS:"):
                        total += int(line.split()[1])
                        break
        except OSError:
            pass
        stack += children.get(q, [])
    return total


def outside(args):
    """Run a command as a user would and measure it from outside: wall [s], peak RSS of the
    whole process tree [MiB] (sampled every 20 ms)."""
    t = time.perf_counter()
    proc = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    peak = 0
    while proc.poll() is None:
        peak = max(peak, tree_rss_kib(proc.pid))
        time.sleep(0.02)
    wall = time.perf_counter() - t
    if proc.returncode:
        raise RuntimeError(f"{args} exited {proc.returncode}")
    return wall, peak / 1024


def machine_line() -> str:
    """The machine, the cores available, Python and numpy, and when."""
    cpu = platform.processor() or ""
    try:
        for row in Path("/proc/cpuinfo").read_text().splitlines():
            if row.startswith("model name"):
                cpu = row.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return (f"Machine: {cpu}, {cores()} cores available, Python {platform.python_version()}, "
            f"numpy {np.__version__}. Written by `make bench` ({time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}).")


def cores() -> int:
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
