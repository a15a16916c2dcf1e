"""The live view: its overhead and latency, and its screenshot."""

from __future__ import annotations

import json
import math
import shutil
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np

from harness import (BEAM, BIN, CBC, ROOT, beam, best_of, outside, process_time, tree_rss_kib,  # noqa: F401
                     write_config)
from cbc_cli.config import parse_config  # noqa: E402,F401
from cbc_cli.strategies import get  # noqa: E402,F401


VIEW_POLL_S = 0.4   # the page's poll (cbc_cli/view/view.js POLL_MS)


def view_figures(add, shot=None):
    """The live view (issue: the campaign seen while it runs) on a campaign at real time through
    `cbc target serve` (pace 1): the whole `cbc run` process with --view and a page's requests
    (the summary every 0.4 s, a changed S-curve's points, the latest period) against the same
    run without, interleaved; and the latency from a point's measurement (the strategy's progress
    callback) to its first appearance in /api/summary polled at the page's 0.4 s. With ``shot``,
    a headless Chromium screenshot of the page mid-run (the docs' figure)."""
    import threading
    import urllib.request

    import yaml

    from tests.helpers import served_target

    tmp = Path(tempfile.mkdtemp())
    data = {"name": "beam-view", "system": BEAM, "controller": {"kp": 0.0, "kd": 400.0},
            "strategy": {"type": "stepped", "amplitude_start": 1e-5, "amplitude_stop": 3e-4, "amplitude_step": 1e-5},
            "experiment": {"frequencies": [82.0, 83.25, 84.5], "sample_rate": 10000.0, "harmonics": 5}}
    path = tmp / "view.yaml"
    path.write_text(yaml.safe_dump(data))

    def page(url, stop, seen, clock=VIEW_POLL_S):
        keys = {}
        while not stop.is_set():
            try:
                s = json.loads(urllib.request.urlopen(url + "api/summary", timeout=5).read())
                now = time.perf_counter()
                for r in s["scurves"]:
                    seen.setdefault((r["index"], r["points"]), now)
                    if r["status"] != "pending" and keys.get(r["index"]) != (r["status"], r["points"]):
                        keys[r["index"]] = (r["status"], r["points"])
                        urllib.request.urlopen(url + f"api/scurve/{r['index']}", timeout=5).read()
                urllib.request.urlopen(url + "api/latest", timeout=5).read()
            except OSError:
                pass
            stop.wait(clock)

    walls = {False: [], True: []}
    with served_target(path, 1.0) as address:
        for _ in range(3):
            for view in (False, True):
                out = tmp / f"run-{view}.h5"
                args = [CBC, "run", str(path), "--target", address, "-o", str(out), "--force", "--quiet"]
                args += ["--view", "--view-port", "0"] if view else []
                t0 = time.perf_counter()
                proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
                stop, seen = threading.Event(), {}
                poller = None
                if view:
                    line = proc.stdout.readline()
                    url = line.split()[1]
                    poller = threading.Thread(target=page, args=(url, stop, seen), daemon=True)
                    poller.start()
                proc.communicate()
                walls[view].append(time.perf_counter() - t0)
                stop.set()
                if poller is not None:
                    poller.join()
        # latency: the same campaign run here (serially, as a target run is), then on a Dask
        # cluster's worker (a LocalCluster's, in this process so that the strategy's progress can
        # be timed here: its points reach the client through the scheduler's metadata, then the
        # client's journal); each point timed as the strategy reports it, the page served by a
        # ViewProcess as cbc run --view does
        from dask.distributed import LocalCluster

        cfg = parse_config(data).with_target(address)
        measured, seen = _timed_view_run(cfg, tmp / "latency.h5", page, shot, workers=1)
        with LocalCluster(n_workers=1, threads_per_worker=1, processes=False, protocol="tcp://",
                          dashboard_address=None, host="127.0.0.1") as cluster:
            measured_dask, seen_dask = _timed_view_run(cfg, tmp / "latency-dask.h5", page, None,
                                                       scheduler=cluster.scheduler_address)
    lat, missed = _latency(measured, seen)
    lat_dask, missed_dask = _latency(measured_dask, seen_dask)
    without, with_ = min(walls[False]), min(walls[True])
    add("## The live view (`cbc run --view` through `cbc target serve` at real time)")
    add("")
    add("Three stepped S-curves of the beam (82, 83.25, 84.5 Hz, 30 points each) through a pace-1 target: the whole "
        "`cbc run` process without and with `--view` while a page's requests run (the summary every 0.4 s, each "
        "changed S-curve, the latest period), interleaved, three of each.")
    add("")
    add("| run | walls [s] | best [s] |")
    add("|---|---|---|")
    add(f"| without --view | {', '.join(f'{w:.2f}' for w in walls[False])} | {without:.2f} |")
    add(f"| with --view and a page | {', '.join(f'{w:.2f}' for w in walls[True])} | {with_:.2f} |")
    add("")
    add(f"Ratio with/without: **{with_ / without:.3f}** (target <= 1.05; it includes the wait for the open page's "
        "next poll at the end, 0.2 s on average, so that the page shows the run's end).")
    add("")
    add(f"Latency, a point's measurement to its first appearance in `/api/summary` polled every {VIEW_POLL_S} s as "
        f"the page does, over {lat.size} points ({missed} not seen): median **{np.median(lat):.2f} s**, 95th percentile {np.percentile(lat, 95):.2f} s, "
        f"largest **{lat.max():.2f} s** (target < 1 s).")
    add("")
    add(f"The same campaign on a Dask worker (one, of a LocalCluster), whose points come through the scheduler: over "
        f"{lat_dask.size} points ({missed_dask} not seen), median **{np.median(lat_dask):.2f} s**, 95th percentile "
        f"{np.percentile(lat_dask, 95):.2f} s, largest **{lat_dask.max():.2f} s**.")
    add("")


def _timed_view_run(cfg, out, page, shot, **run):
    """batch.run_batch of cfg's S-curves 0-2 into ``out`` (``run``: workers or scheduler) with its
    page served and polled by ``page``: ({(S-curve, point): when the strategy reported it},
    {(S-curve, points): when the page first saw it}); with ``shot``, a screenshot mid-run."""
    import threading

    from cbc_cli import batch, tasks
    from cbc_cli.store import ResultsWriter
    from cbc_cli.view.server import ViewProcess

    writer = ResultsWriter(out, cfg.to_yaml(), attrs={"rig": f"helic-v3://{cfg.target.host}:{cfg.target.port}"})
    server = ViewProcess(out, "127.0.0.1", 0)
    measured, seen, stop = {}, {}, threading.Event()
    poller = threading.Thread(target=page, args=(server.url, stop, seen), daemon=True)
    poller.start()
    shot_at = []
    original = tasks.guarded_scurve

    def timed(config, index, on_point=None):
        def on(done, total):
            measured[(index, done)] = time.perf_counter()
            if shot is not None and index == 1 and done == total // 2 and not shot_at:
                shot_at.append(threading.Thread(target=screenshot, args=(server.url, shot), daemon=True))
                shot_at[0].start()
            if on_point is not None:
                on_point(done, total)
        return original(config, index, on)

    tasks.guarded_scurve = timed
    try:
        batch.run_batch(cfg, [0, 1, 2], writer, **run)
    finally:
        tasks.guarded_scurve = original
    writer.finish()
    time.sleep(2 * VIEW_POLL_S)
    stop.set()
    poller.join()
    server.stop()
    for t in shot_at:
        t.join()
    return measured, seen


def _latency(measured, seen):
    """A point is on the page from the first summary that counts it (its S-curve at >= its
    number): (each point's delay [s] from its measurement, how many were never seen)."""
    first = {}
    for (i, n), t in seen.items():
        for k in range(1, n + 1):
            first[(i, k)] = min(first.get((i, k), math.inf), t)
    lat = np.array([first[k] - t for k, t in measured.items() if k in first])
    return lat, sum(1 for k in measured if k not in first)


def screenshot(url, png):
    """A headless Chromium screenshot of the view at ``url`` (skipped where none is installed)."""
    chromium = shutil.which("chromium") or shutil.which("chromium-browser") or shutil.which("google-chrome")
    if chromium is None:
        return
    with tempfile.TemporaryDirectory() as profile:
        subprocess.run([chromium, "--headless", "--no-sandbox", "--disable-gpu", "--hide-scrollbars",
                        f"--user-data-dir={profile}", "--window-size=1400,1000", "--virtual-time-budget=3000",
                        f"--screenshot={png}", url], capture_output=True, timeout=120)
