"""Through real-time targets: cbc target serve and the helic-standard dialect."""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from harness import (BEAM, BIN, CBC, ROOT, beam, best_of, outside, process_time, tree_rss_kib,  # noqa: F401
                     write_config)
from cbc_cli.config import parse_config  # noqa: E402,F401
from cbc_cli.strategies import get  # noqa: E402,F401


def target_figures(add):
    """`cbc target serve` on loopback: S-curves through the wire against in-process (rig time,
    the link's idle time, accuracy against harmonic balance), the stream's throughput per pace."""
    sys.path.insert(0, str(ROOT / "tests"))
    from helpers import served_target

    from cbc_cli.reference.harmonic_balance import Model, scurve
    from cbc_cli.rig import remote

    tmp = Path(tempfile.mkdtemp())
    add("## Real-time targets (`cbc target serve` on loopback, a subprocess)")
    add("")
    add("S-curves of the beam at 83.25 Hz through the target against the in-process rig: rig time, the link's "
        "idle rig time between a period's end and the next command's landing (median per command), and the "
        "force error against harmonic balance (median / max).")
    add("")
    add("| strategy | pace | in-process rig time [s] | wire rig time [s] | ratio | idle per command [samples] | "
        "error in-process | error wire | wall [s] |")
    add("|---|---|---|---|---|---|---|---|---|")
    gaps = []
    original = remote.RemoteRig.close

    def close(self):
        gaps.extend(self.idle_gaps)
        original(self)

    remote.RemoteRig.close = close
    try:
        for name, pace in (("stepped", 5.0), ("offline", 5.0), ("stepped", 1.0), ("stepped", 20.0)):
            cfg = beam(name)
            path = tmp / f"{name}.yaml"
            write_config(path, cfg)
            inproc = get(name).run(cfg, 83.25)
            model = Model.from_config(cfg)
            with served_target(path, pace) as address:
                gaps.clear()
                t0 = time.perf_counter()
                wire = get(name).run(cfg.with_target(address), 83.25)
                wall = time.perf_counter() - t0
            errs = []
            for s in (inproc, wire):
                ref = scurve(model, 83.25, s.response_amplitude)
                e = np.abs(s.force_amplitude / ref.force_amplitude - 1)
                errs.append(f"{np.median(e) * 100:.3f} / {e.max() * 100:.3f} %")
            add(f"| {name} | {pace:g} | {inproc.experiment_time_s:.2f} | {wire.experiment_time_s:.2f} | "
                f"{wire.experiment_time_s / inproc.experiment_time_s:.3f} | {np.median(gaps):.0f} | {errs[0]} | "
                f"{errs[1]} | {wall:.1f} |")
    finally:
        remote.RemoteRig.close = original
    add("")
    add("The stream the host sustains: x, f, phase, cmd_epoch and out at every sample (fs = 10 kHz), read for 3 s "
        "of wall time by the remote rig's reader thread; the target's own counters after it.")
    add("")
    add("| pace | records per second | datagrams lost | records dropped (target) | overruns (target) |")
    add("|---|---|---|---|---|")
    path = tmp / "stepped.yaml"
    for pace in (1.0, 5.0, 20.0):
        with served_target(path, pace) as address:
            link = remote.Link(*address.split(":"), timeout=2.0)
            stream = remote.Stream(link)
            try:
                stream.take(1.0)
                t0, n = time.perf_counter(), 0
                while time.perf_counter() - t0 < 3.0:
                    n += sum(len(r) for _, r in stream.take(0.5))
                rate = n / (time.perf_counter() - t0)
                lost = stream.lost_packets
                dropped, overruns = link.get("records_dropped"), link.get("overruns")
            finally:
                stream.close()
                link.close()
        add(f"| {pace:g} | {rate:,.0f} | {lost} | {dropped} | {overruns} |")
    add("")


def helic_figures(add):
    """A helic-standard target (the StandardProgram in device units, no LMS: the host's harmonic
    cancellation) at helic-daq's 8 kHz from a 10 kHz config, against the in-process rig at 8 kHz:
    the held-out S-curve of tests/test_helic.py."""
    import yaml

    sys.path.insert(0, str(ROOT))
    from tests.helpers import served_target
    from tests.test_helic import STANDARD, force_errors, with_strategy

    tmp = Path(tempfile.mkdtemp())
    add("## A helic-standard target (`cbc target serve` in helic-daq's StandardProgram dialect)")
    add("")
    add("The held-out Duffing of tests/test_helic.py at 66 Hz (20 points) through an 8 kHz helic-standard target at "
        "pace 5 from a 10 kHz config (laser in mm with a 25 mm standoff, force in V, 8 N/V, no LMS on the target), "
        "against the in-process rig at 8 kHz: force error against harmonic balance (median / max) and rig time.")
    add("")
    add("| strategy | in-process rig time [s] | target rig time [s] | ratio | error in-process | error target | wall [s] |")
    add("|---|---|---|---|---|---|---|")
    path = tmp / "std.yaml"
    path.write_text(yaml.safe_dump(STANDARD))
    with served_target(path, 5.0, "--sample-rate", 8000, "--rest-reading", 25.0) as address:
        for name in ("stepped", "offline"):
            data = with_strategy(STANDARD, type=name)
            cfg = parse_config(data).with_target(address).with_sample_rate(8000.0)
            local = cfg.model_copy(update={"target": None})
            inproc = get(name).run(local, 66.0)
            t0 = time.perf_counter()
            wire = get(name).run(cfg, 66.0)
            wall = time.perf_counter() - t0
            errs = [force_errors(data, s) for s in (inproc, wire)]
            add(f"| {name} | {inproc.experiment_time_s:.2f} | {wire.experiment_time_s:.2f} | "
                f"{wire.experiment_time_s / inproc.experiment_time_s:.3f} | "
                + " | ".join(f"{np.median(e) * 100:.3f} / {e.max() * 100:.3f} %" for e in errs) + f" | {wall:.1f} |")
    add("")
