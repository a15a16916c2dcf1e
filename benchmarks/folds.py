"""The folds strategy: accuracy against harmonic balance and rig time against the S-curve grid."""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np

from harness import (BEAM, BIN, CBC, ROOT, beam, best_of, outside, process_time, tree_rss_kib,  # noqa: F401
                     write_config)
from cbc_cli.config import parse_config  # noqa: E402,F401
from cbc_cli.strategies import get  # noqa: E402,F401


def folds_figures(add):
    """The folds strategy's rig time against the grid of stepped S-curves it replaces (12 across
    the same span, the same amplitudes), on the Duffings of tests/test_folds.py and a slower one;
    and `cbc run` of the shipped folds config as a whole process."""
    from cbc_cli.strategies.folds import track_folds
    from tests.test_folds import FOLD_SYSTEMS, _fold_config

    systems = dict(FOLD_SYSTEMS)
    systems["slow"] = (3.0, 30.0, 0.008, 1e10, 33.0, 29.5, 3e-5, 3e-3)
    FOLD_SYSTEMS.update(systems)
    add("## Folds in two parameters (rig time against the S-curve grid it replaces)")
    add("")
    add("`track_folds` on the simulated rig from `frequency_start` to `frequency_stop`, against 12 stepped S-curves "
        "evenly across the same span with the same amplitudes (the grid a manifold's fold curve would need). "
        "Target: the curve in at most half the grid's rig time (and 60 s on the held-out Duffing).")
    add("")
    add("| Duffing | fold points | local S-curves | fold curve rig time [s] | grid rig time [s] | ratio | wall [s] |")
    add("|---|---|---|---|---|---|---|")
    for name in systems:
        cfg, f0, f1, _ = _fold_config(name)
        calls = []
        from cbc_cli.strategies import folds as F

        original = F._Local.measure

        def counted(self, *a, **k):
            calls.append(1)
            return original(self, *a, **k)

        F._Local.measure = counted
        try:
            t0 = time.perf_counter()
            track = track_folds(cfg, f0, f1)
            wall = time.perf_counter() - t0
        finally:
            F._Local.measure = original
        grid = sum(get("stepped").run(cfg, f).experiment_time_s for f in np.linspace(min(f0, f1), max(f0, f1), 12))
        m, fn = systems[name][:2]
        add(f"| {name} ({m:g} kg, {fn:g} Hz) | {len(track.points)} | {len(calls)} | {track.rig_time_s:.1f} | "
            f"{grid:.1f} | {track.rig_time_s / grid:.2f} | {wall:.2f} |")
    add("")
    out = Path(tempfile.mkdtemp()) / "folds.h5"
    t = process_time([CBC, "run", str(ROOT / "configs" / "duffing-folds.yaml"), "-o", str(out), "--force", "--quiet"])
    add(f"`cbc run configs/duffing-folds.yaml` as a whole process: {t:.2f} s.")
    add("")
