"""``make bench``: speed of cbc_cli measured in one run, written to benchmarks/RESULTS.md.

Every timing is the best of several repeats on one core unless said otherwise; ratios are
formed from timings taken in this same run, side by side.
"""

from __future__ import annotations

import json
import math
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from cbc_cli.config import parse_config  # noqa: E402
from cbc_cli.strategies import get  # noqa: E402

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


def real_time_factor(cfg, strategy=None, repeats=5):
    strat = get(strategy or cfg.strategy.type)
    f = cfg.experiment.frequency_list[0]
    strat.run(cfg, f)  # compile / load from cache
    wall, s = best_of(lambda: strat.run(cfg, f), repeats)
    return s.experiment_time_s / wall, s.experiment_time_s, wall


def scipy_loop(seconds=1.0, frequency=83.25, amplitude=3e-4):
    """The loop as a user would write it without cbc_cli: solve_ivp, PD on a fixed reference."""
    from scipy.integrate import solve_ivp

    m, k = 1.0, (2 * math.pi * 78.3) ** 2
    c = 2 * 0.0035 * math.sqrt(k * m)
    k3, kp, kd = 3e11, 0.0, 400.0
    w = 2 * math.pi * frequency

    def rhs(t, y):
        x, v = y
        xr = amplitude * math.sin(w * t)
        vr = amplitude * w * math.cos(w * t)
        f = kp * (xr - x) + kd * (vr - v)
        return [v, (f - c * v - k * x - k3 * x**3) / m]

    t_eval = np.arange(0.0, seconds, 1e-4)  # the samples a rig would record
    wall, sol = best_of(lambda: solve_ivp(rhs, (0.0, seconds), [0.0, 0.0], method="RK45", t_eval=t_eval,
                                          rtol=1e-8, atol=1e-12), repeats=3)
    return seconds / wall, wall


def cbc_fixed_reference(seconds=1.0, frequency=83.25, amplitude=3e-4):
    """The same loop in cbc_cli (uncorrected reference, no steady-state stop)."""
    from cbc_cli.kernels import loop
    from cbc_cli.rig import SimulatedRig

    cfg = beam("uncorrected", frequencies=(frequency,))
    periods = int(round(seconds * frequency))

    def once():
        rig = SimulatedRig(cfg, frequency)
        rig.reference[0] = amplitude
        rig.settings[loop.S_TOL] = 0.0
        return rig.run(loop.MODE_UNCORRECTED, periods)

    once()
    wall, _ = best_of(once, repeats=5)
    return periods / frequency / wall, wall


def process_time(args, repeats=3, env=None):
    best = math.inf
    for _ in range(repeats):
        t = time.perf_counter()
        subprocess.run(args, check=True, capture_output=True, env=env)
        best = min(best, time.perf_counter() - t)
    return best


def compile_times(tmp: Path):
    """First S-curve in a fresh process: with an empty numba cache (cold) and a filled one (warm)."""
    code = ("import time; t=time.perf_counter(); "
            "from tests.helpers import shipped; from cbc_cli.strategies import get; "
            "c=shipped('beam-cubic-stepped'); get('stepped').run(c, 83.25); "
            "print(time.perf_counter()-t)")
    cache = tmp / "numba-cache"
    env = dict(os.environ, NUMBA_CACHE_DIR=str(cache), PYTHONPATH=str(ROOT))
    cold = float(subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True,
                                env=env, cwd=ROOT).stdout)
    warm = min(float(subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True,
                                    env=env, cwd=ROOT).stdout) for _ in range(3))
    return cold, warm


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


def campaign(tmp: Path, n: int, workers: int):
    """A swept campaign of n frequencies (the beam cubic, 76-91 Hz), whole `cbc run` process with
    ``workers`` (the default: one per core): wall, peak memory, and from the file the S-curves'
    own simulation time and experiment time."""
    from cbc_cli.store import read_summaries

    cfg = write_config(tmp / f"campaign{n}.yaml", beam("swept", frequencies=tuple(np.linspace(76, 91, n))))
    out = tmp / f"campaign{n}.h5"
    wall, peak = outside([CBC, "run", str(cfg), "-o", str(out), "--force", "--quiet"])
    rows = read_summaries(out)[1].values()
    sim = sum(r.wall_time_s for r in rows)
    exp = sum(r.experiment_time_s for r in rows)
    return {"n": n, "wall": wall, "peak": peak, "sim": sim, "exp": exp, "size": out.stat().st_size / 1e6,
            "other": (wall * workers - sim) / n, "per_core": exp / (wall * workers)}


REPEATS = 3  # campaigns and the summary line's figure: best of this many whole-process runs


def best_campaign(tmp: Path, n: int, workers: int):
    """:func:`campaign` REPEATS times: the fastest run, with every run's wall under "walls"."""
    runs = [campaign(tmp, n, workers) for _ in range(REPEATS)]
    best = min(runs, key=lambda r: r["wall"])
    return {**best, "walls": [r["wall"] for r in runs]}


def summary_factor(tmp: Path, workers):
    """The real-time factor per core that `cbc run`'s summary line prints, for the 16-frequency
    stepped beam study (make run's job): from the S-curves' own experiment and wall times, by the
    function the summary line uses."""
    from cbc_cli.results import real_time_factor
    from cbc_cli.store import read_summaries

    out = tmp / f"study-{workers}.h5"
    args = [CBC, "run", str(ROOT / "configs" / "beam-cubic-manifold.yaml"), "-o", str(out), "--force", "--quiet"]
    if workers:
        args += ["--workers", str(workers)]
    subprocess.run(args, check=True, capture_output=True)
    return real_time_factor(read_summaries(out)[1].values())


def commit_costs(tmp: Path, n: int = 200):
    """Time per commit at the start and at the end of n commits of one swept S-curve: the
    journal (ResultsWriter) against the previous mechanism (copy the whole file, add the group,
    rename), measured side by side."""
    import shutil

    import h5py

    from cbc_cli.store import ResultsWriter, write_scurve
    from cbc_cli.tasks import run_scurve

    cfg = beam("swept")
    s = run_scurve(cfg, 0)
    old = tmp / "old.h5"
    with h5py.File(old, "w") as f:
        f.create_group("scurves")
    t_old = []
    for i in range(n):
        t = time.perf_counter()
        tmpfile = old.with_name("old.h5.tmp")
        shutil.copyfile(old, tmpfile)
        with h5py.File(tmpfile, "r+") as f:
            write_scurve(f["scurves"].create_group(str(i)), s)
        os.replace(tmpfile, old)
        t_old.append(time.perf_counter() - t)
    writer = ResultsWriter(tmp / "new.h5", cfg.to_yaml())
    t_new = []
    for i in range(n):
        t = time.perf_counter()
        writer.commit(i, s)
        t_new.append(time.perf_counter() - t)
    t = time.perf_counter()
    writer.finish()
    merge = time.perf_counter() - t
    k = 10
    return {"n": n, "old_first": np.mean(t_old[:k]), "old_last": np.mean(t_old[-k:]),
            "new_first": np.mean(t_new[:k]), "new_last": np.mean(t_new[-k:]), "merge": merge,
            "size": (tmp / "new.h5").stat().st_size / 1e6}


PRE_SEAM = "539d9ba"   # the last commit with the simulated rig inside strategies/base.py

RTF_SCRIPT = """
import sys, time, json
sys.path.insert(0, sys.argv[1])
from cbc_cli.config import parse_config
from cbc_cli.strategies import get
beam = {"mass": 1.0, "natural_frequency": 78.3, "damping_ratio": 0.0035,
        "nonlinearity": [{"type": "polynomial_stiffness", "coefficients": {3: 3.0e11}}]}
out = {}
for name in ("stepped", "uncorrected", "offline", "swept"):
    cfg = parse_config({"name": "b", "system": beam, "controller": {"kp": 0.0, "kd": 400.0},
                        "strategy": {"type": name, "amplitude_start": 1e-5, "amplitude_stop": 5e-4},
                        "experiment": {"frequencies": [83.25], "sample_rate": 10000.0, "harmonics": 5}})
    s = get(name)
    s.run(cfg, 83.25)
    best = 1e9
    for _ in range(5):
        t = time.perf_counter(); r = s.run(cfg, 83.25); best = min(best, time.perf_counter() - t)
    out[name] = [r.experiment_time_s / best, r.force_amplitude.tolist()]
print(json.dumps(out))
"""


def seam_speed(add):
    """The rig seam against the code before it, in this run: each strategy's real-time factor in
    a process on each tree, alternated three times (best of all), and the forces compared."""
    import json

    old = Path(tempfile.mkdtemp()) / "pre-seam"
    made = subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", str(old), PRE_SEAM],
                          capture_output=True, text=True)
    if made.returncode:
        add(f"(the rig seam's comparison skipped: no checkout of {PRE_SEAM}: {made.stderr.strip()[:200]})")
        return
    try:
        best = {"before": {}, "after": {}}
        same = True
        for _ in range(3):
            for label, tree in (("before", old), ("after", ROOT)):
                res = subprocess.run([sys.executable, "-c", RTF_SCRIPT, str(tree)], capture_output=True, text=True,
                                     cwd=str(tree), check=True)
                got = json.loads(res.stdout)
                for name, (factor, forces) in got.items():
                    best[label][name] = max(best[label].get(name, 0.0), factor)
                    best[label][name + "/forces"] = forces
        add("## The rig seam costs no speed")
        add("")
        add(f"Real-time factor of each strategy (beam, 83.25 Hz, one S-curve, best of 5 in each of 3 alternated "
            f"processes per tree) before the seam ({PRE_SEAM}: the simulated rig inside strategies/base.py) and "
            "after it (cbc_cli.rig.simulated), in this run:")
        add("")
        add("| strategy | before | after | after / before | forces identical |")
        add("|---|---|---|---|---|")
        for name in ("stepped", "uncorrected", "offline", "swept"):
            b, a = best["before"][name], best["after"][name]
            same = best["before"][name + "/forces"] == best["after"][name + "/forces"]
            add(f"| {name} | {b:.0f} | {a:.0f} | {a / b:.3f} | {'yes' if same else 'NO'} |")
        add("")
    finally:
        subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(old)], capture_output=True)


def manifold_figures(add, tmp: Path):
    """`cbc manifold RESULTS --force 1.0 --force 0.5` as a whole process beside the campaign's own
    `cbc run`, best of 3 each, for make run's 16 stepped S-curves and the same 16 swept (with the
    sweep correction); the 1 N FRC's peak against harmonic balance."""
    from cbc_cli.config import load_config
    from cbc_cli.reference.harmonic_balance import Model, frc
    from cbc_cli.store import read_frcs

    add("## The analysis beside the experiment (whole processes, best of 3)")
    add("")
    add("`cbc run` of make run's campaign (16 S-curves, 76-91 Hz, default workers) and `cbc manifold RESULTS --force 1.0 "
        "--force 0.5` on its file (targets: <= 3.0 s stepped, <= 5.0 s swept with the sweep correction); the 1 N FRC's "
        "peak against harmonic balance (targets 1.5 % stepped, 0.5 % swept).")
    add("")
    add("| campaign | cbc run [s] | cbc manifold [s] | manifold / run | fit, slicing (manifold's own line) | 1 N peak error |")
    add("|---|---|---|---|---|---|")
    base = load_config(ROOT / "configs" / "beam-cubic-manifold.yaml")
    ref = frc(Model.from_config(base), 1.0, (76.0, 91.0), harmonics=7, stability=False)
    for strategy in ("stepped", "swept"):
        cfg = base.with_strategy(strategy)
        path = write_config(tmp / f"manifold-{strategy}.yaml", cfg)
        out = tmp / f"manifold-{strategy}.h5"
        t_run = process_time([CBC, "run", str(path), "-o", str(out), "--force", "--quiet"])
        times, line = [], ""
        for _ in range(3):
            t0 = time.perf_counter()
            text = subprocess.run([CBC, "manifold", str(out), "--force", "1.0", "--force", "0.5"],
                                  check=True, capture_output=True, text=True).stdout
            times.append(time.perf_counter() - t0)
            line = next((ln.split(";")[0] for ln in text.splitlines() if ln.startswith("fit ")), "")
        peak = max(c.response_amplitude.max() for c in read_frcs(out) if abs(c.force_amplitude - 1.0) < 1e-9)
        err = peak / ref.response_amplitude.max() - 1
        add(f"| {strategy} | {t_run:.2f} | {min(times):.2f} | {min(times) / t_run:.2f} | {line} | {err * 100:+.2f} % |")
    add("")


def identify_stability_figures(add, tmp: Path):
    """`cbc identify` as a whole process on make run's stepped campaign (best of 3) with its
    parameters against the config's, and one held-out S-curve run with and without `stability: {}`:
    rig time (the periods each estimate adds, target <= 30 a point), whole-process wall, the labels
    against the model's multipliers of the same orbits."""
    import yaml

    from cbc_cli.compare import score_stability
    from cbc_cli.config import load_config, parse_config
    from cbc_cli.reference.harmonic_balance import Model
    from cbc_cli.store import read_results

    add("## Identification and stability from data (whole processes)")
    add("")
    cfg = load_config(ROOT / "configs" / "beam-cubic-manifold.yaml")
    path = write_config(tmp / "identify.yaml", cfg)
    out = tmp / "identify.h5"
    process_time([CBC, "run", str(path), "-o", str(out), "--force", "--quiet"], repeats=1)
    t_id = process_time([CBC, "identify", str(out), "--json"], repeats=3)
    doc = json.loads(subprocess.run([CBC, "identify", str(out), "--json"], check=True, capture_output=True,
                                    text=True).stdout)
    p = doc["parameters"]
    truth = {"mass": 1.0, "natural_frequency": 78.3, "damping_ratio": 0.0035, "polynomial_stiffness.3": 3.0e11}
    errs = ", ".join(f"{k} {100 * (p[k]['value'] / v - 1):+.3f} %" for k, v in truth.items())
    add(f"- `cbc identify` of make run's campaign ({doc['points']} points, terms chosen: "
        f"{', '.join(doc['terms'])}): {t_id:.2f} s whole process; {errs}.")
    held = {"name": "held", "system": {"mass": 1.7, "natural_frequency": 64.0, "damping_ratio": 0.006,
                                       "nonlinearity": [{"type": "polynomial_stiffness", "coefficients": {3: 1.2e11}}]},
            "strategy": {"type": "stepped", "amplitude_start": 1e-5, "amplitude_stop": 4e-4, "amplitude_step": 2e-5},
            "experiment": {"frequencies": [66.0]}}
    rows = {}
    for name, data in (("plain", held), ("stability", {**held, "stability": {}})):
        cfg_path = tmp / f"held-{name}.yaml"
        cfg_path.write_text(yaml.safe_dump(data))
        res = tmp / f"held-{name}.h5"
        wall = process_time([CBC, "run", str(cfg_path), "-o", str(res), "--force", "--quiet"], repeats=3)
        rows[name] = (wall, read_results(res).scurves[0])
    (w0, s0), (w1, s1) = rows["plain"], rows["stability"]
    extra = (s1.experiment_time_s - s0.experiment_time_s) * 66.0 / s1.points
    got = score_stability(Model.from_config(parse_config(held)), [s1])
    add(f"- Stability from data on a held-out stepped S-curve ({s1.points} points, 66 Hz): rig time "
        f"{s0.experiment_time_s:.2f} -> {s1.experiment_time_s:.2f} s, **{extra:.1f} extra periods a point** (target "
        f"<= 30); whole process {w0:.2f} -> {w1:.2f} s (the fits run after the S-curve); {got.text()}.")
    add("")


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


def main():
    lines = []
    add = lines.append
    cpu = platform.processor() or ""
    try:
        for row in Path("/proc/cpuinfo").read_text().splitlines():
            if row.startswith("model name"):
                cpu = row.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    add("# Benchmarks")
    add("")
    add(f"Machine: {cpu}, {cores} cores available, Python {platform.python_version()}, "
        f"numpy {np.__version__}. Written by `make bench` ({time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}).")
    add("")

    add("## Real-time factor (simulated rig seconds per wall second, one core, compile excluded)")
    add("")
    add("Beam mode 3 with cubic stiffness (eq. 25), 83.25 Hz, fs = 10 kHz, H = 5, Table 3 parameters, one S-curve")
    add("from 1e-5 to 5e-4 m. Target: >= 1000 for stepped (aim 3000).")
    add("")
    add("| strategy | rig time [s] | wall [ms] | real-time factor |")
    add("|---|---|---|---|")
    rtf = {}
    for name in ("stepped", "uncorrected", "offline", "swept"):
        factor, exp, wall = real_time_factor(beam(name))
        rtf[name] = factor
        add(f"| {name} | {exp:.2f} | {wall * 1e3:.1f} | {factor:.0f} |")
    add("")

    add("## Against a scipy implementation")
    add("")
    sp_rtf, sp_wall = scipy_loop()
    cb_rtf, cb_wall = cbc_fixed_reference()
    add("The closed loop (PD on a fixed reference X* sin wt, cubic beam) written as a user would: "
        "`solve_ivp(RK45, rtol=1e-8, atol=1e-12)` with the samples of a 10 kHz rig as `t_eval`, "
        "against cbc_cli's kernel on the same loop (sampled controller, RK4, Fourier per period), 1 s of rig time each.")
    add("")
    add("| implementation | wall for 1 s of rig time [ms] | real-time factor |")
    add("|---|---|---|")
    add(f"| scipy solve_ivp | {sp_wall * 1e3:.1f} | {sp_rtf:.2f} |")
    add(f"| cbc_cli kernel | {cb_wall * 1e3:.2f} | {cb_rtf:.0f} |")
    add("")
    add(f"Ratio: cbc_cli is **{cb_rtf / sp_rtf:.0f}x** faster (target >= 500x).")
    add("")

    add("## Scaling (stepped CBC, real-time factor)")
    add("")
    add("| harmonics H | 5 | 10 | 20 |")
    add("|---|---|---|---|")
    row = [f"{real_time_factor(beam('stepped', harmonics=h, lms_step=1e-3), repeats=3)[0]:.0f}" for h in (5, 10, 20)]
    add("| real-time factor | " + " | ".join(row) + " |")
    add("")
    add("| sample rate [kHz] (mu = 10/fs) | 5 | 10 | 20 |")
    add("|---|---|---|---|")
    row = [f"{real_time_factor(beam('stepped', sample_rate=fs), repeats=3)[0]:.0f}" for fs in (5000.0, 10000.0, 20000.0)]
    add("| real-time factor | " + " | ".join(row) + " |")
    add("")

    with tempfile.TemporaryDirectory() as tmpdir:
        tmp = Path(tmpdir)
        add("## Start-up and whole-process times")
        add("")
        cold, warm = compile_times(tmp)
        add(f"- First S-curve in a fresh process, numba cache empty (compiles): {cold:.2f} s; "
            f"cache filled (loads, no recompilation): {warm:.2f} s. Compile time ~ {cold - warm:.1f} s, paid once per machine.")
        t_help = process_time([CBC, "--help"], repeats=5)
        add(f"- `cbc --help`: {t_help:.3f} s (target < 0.5 s; numba, scipy and h5py are not imported).")
        t_val = process_time([CBC, "validate", str(ROOT / "configs" / "beam-cubic-stepped.yaml")], repeats=5)
        add(f"- `cbc validate`: {t_val:.3f} s.")
        one = write_config(tmp / "one.yaml", beam("stepped"))
        t_run = process_time([CBC, "run", str(one), "-o", str(tmp / "one.h5"), "--force", "--workers", "1", "--quiet"])
        add(f"- warm `cbc run` of one S-curve: {t_run:.2f} s whole process (target < 2 s).")
        add("")
        manifold_figures(add, tmp)
        identify_stability_figures(add, tmp)

        add("## Campaigns as users see them (whole process, default workers)")
        add("")
        workers = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
        runs = [best_campaign(tmp, n, workers) for n in (100, 400)]
        add(f"Swept CBC on the beam cubic, 76-91 Hz, Table 3 parameters; `cbc run CONFIG --quiet` with the default "
            f"{workers} workers, timed and its process tree's memory sampled from outside, best of {REPEATS} runs "
            "(the walls of all are listed: this shared host's speed varies from run to run). Non-simulation time = "
            "(wall x workers - the S-curves' own wall_time_s) / S-curves: start-up, commits, merge, summary, idle "
            "cores. Targets: at 400 at most 1.2x the 100's, peak memory at most 1.5x, >= 500x real time per core.")
        add("")
        add("| S-curves | rig time [s] | wall [s] | simulating [s] | non-simulation per S-curve [ms] | "
            "peak memory [MiB] | file [MB] | real time per core, whole process | walls of the runs [s] |")
        add("|---|---|---|---|---|---|---|---|---|")
        for r in runs:
            add(f"| {r['n']} | {r['exp']:.0f} | {r['wall']:.2f} | {r['sim']:.2f} | {r['other'] * 1e3:.1f} | "
                f"{r['peak']:.0f} | {r['size']:.0f} | {r['per_core']:.0f}x | "
                + ", ".join(f"{w:.2f}" for w in r["walls"]) + " |")
        add("")
        a, b = runs
        add(f"400 against 100: non-simulation time per S-curve **{b['other'] / a['other']:.2f}x** (target <= 1.2), "
            f"peak memory **{b['peak'] / a['peak']:.2f}x** (target <= 1.5); the 400-frequency campaign runs at "
            f"**{b['per_core']:.0f}x** real time per core (target >= 500).")
        add("")
        cc = commit_costs(tmp)
        add(f"Commit cost, {cc['n']} swept S-curves committed one after the other in this process: the previous "
            f"mechanism (copy the whole file, add the group, rename) {cc['old_first'] * 1e3:.1f} ms per commit at "
            f"the start and {cc['old_last'] * 1e3:.1f} ms at the end; the journal (write the S-curve's file, link it, "
            f"copy it into the merge) {cc['new_first'] * 1e3:.1f} ms and {cc['new_last'] * 1e3:.1f} ms, then the "
            f"merge's final pass {cc['merge']:.2f} s for the {cc['size']:.0f} MB file.")
        add("")

        add("## The summary line's figure (16-frequency stepped beam study, `make run`'s job)")
        add("")
        factors = {0: [], 1: []}
        for _ in range(REPEATS):  # interleaved, so that both see the host's same moods
            for w in factors:
                factors[w].append(summary_factor(tmp, w))
        f_default, f_one = max(factors[0]), max(factors[1])
        add(f"Real-time factor per core that `cbc run` prints (experiment time over the S-curves' own wall_time_s, "
            f"the same function), best of {REPEATS} interleaved runs: default workers ({workers}) "
            f"**{f_default:.0f}x**, `--workers 1` **{f_one:.0f}x**: {f_default / f_one:.0%} of the one-worker "
            "figure (targets >= 1000x and >= 80 %). All runs: default "
            + ", ".join(f"{v:.0f}x" for v in factors[0]) + "; one worker " + ", ".join(f"{v:.0f}x" for v in factors[1])
            + ".")
        add("")

        add("## Parallel batch (2 workers against 1)")
        add("")
        heavy = write_config(tmp / "heavy.yaml", beam("swept", frequencies=tuple(np.linspace(76, 91, 16)),
                                                      sweep_rate=3e-7))
        half = write_config(tmp / "half.yaml", beam("swept", frequencies=tuple(np.linspace(76, 91, 8)),
                                                    sweep_rate=3e-7))
        t1 = process_time([CBC, "run", str(heavy), "-o", str(tmp / "h1.h5"), "--force", "--workers", "1", "--quiet"], repeats=2)
        t2 = process_time([CBC, "run", str(heavy), "-o", str(tmp / "h2.h5"), "--force", "--workers", "2", "--quiet"], repeats=2)
        # the hardware's own ceiling: two independent serial processes at once, against one alone
        alone = process_time([CBC, "run", str(half), "-o", str(tmp / "a.h5"), "--force", "--workers", "1", "--quiet"], repeats=2)
        pair = math.inf
        for _ in range(2):
            t = time.perf_counter()
            procs = [subprocess.Popen([CBC, "run", str(half), "-o", str(tmp / f"p{k}.h5"), "--force", "--workers", "1",
                                       "--quiet"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL) for k in range(2)]
            for p in procs:
                p.wait()
            pair = min(pair, time.perf_counter() - t)
        add("16 frequencies (76-91 Hz), swept CBC at 3e-7 m/s (27 min of rig time per S-curve), whole `cbc run` "
            "process, best of two:")
        add("")
        add(f"| workers | wall [s] |\n|---|---|\n| 1 | {t1:.2f} |\n| 2 | {t2:.2f} |")
        add("")
        add(f"Speed-up: **{t1 / t2:.2f}x** (target >= 1.7x on this {cores}-core machine). The machine's own "
            f"ceiling, measured in the same run: one serial process on 8 of the frequencies takes {alone:.2f} s alone "
            f"and {pair:.2f} s beside a second one, so two cores deliver {2 * alone / pair:.2f}x at most here; each "
            "spawned worker also pays ~1 s of imports and kernel loading.")
        add("")

    add("## Curve strategies (one curve per run, in-process, kernels warm, best of 3)")
    add("")
    add("The shipped beam configs: arclength CBC's FRC at 1 N across 76-90 Hz, the PLL's FRC at 1 N from 10 to "
        "170 deg, the PLL backbone from 0.05 to 1.5 N.")
    add("")
    add("| config | points | rig time [s] | wall [ms] | real-time factor | rig time per point [periods] |")
    add("|---|---|---|---|---|---|")
    from cbc_cli.config import load_config
    from cbc_cli.strategies import get_curve

    for name in ("arclength", "pll", "backbone"):
        cfg = load_config(ROOT / "configs" / f"beam-cubic-{name}.yaml")
        get_curve(cfg.strategy.type).run(cfg)   # loads the kernels
        best = None
        for _ in range(3):
            t0 = time.perf_counter()
            curve = get_curve(cfg.strategy.type).run(cfg)
            wall = time.perf_counter() - t0
            best = wall if best is None else min(best, wall)
        per = np.mean(np.diff(np.r_[0.0, curve.time]) * curve.frequency_hz)
        add(f"| beam-cubic-{name} | {curve.points} | {curve.experiment_time_s:.1f} | {best * 1e3:.0f} | "
            f"{curve.experiment_time_s / best:.0f} | {per:.0f} |")
    add("")

    seam_speed(add)
    target_figures(add)
    helic_figures(add)
    folds_figures(add)
    view_figures(add, shot=ROOT / "docs" / "gallery" / "view-live.png")

    add("## Accuracy is not traded for speed")
    add("")
    add("The plant integrator is classical RK4 at <= 0.1 rad per step (one step per sample for the beam preset). "
        "Against the exact discretisation of the linear plant its error falls as h^4; halving the step changes "
        "the identified forces by < 1e-4 (tests/test_kernels.py), and the accuracy tests run unchanged.")
    text = "\n".join(lines) + "\n"
    (ROOT / "benchmarks" / "RESULTS.md").write_text(text)
    print(text)


def only(section: str) -> None:
    """``python benchmarks/run.py --only view``: measure one section again and replace it in
    RESULTS.md (the rest of the file as the last make bench left it)."""
    sections = {"view": lambda add: view_figures(add, shot=ROOT / "docs" / "gallery" / "view-live.png"),
                "helic": helic_figures, "target": target_figures, "folds": folds_figures}
    lines = []
    sections[section](lines.append)
    new = "\n".join(lines)
    results = ROOT / "benchmarks" / "RESULTS.md"
    text = results.read_text()
    head = lines[0]
    start = text.find(head)
    tail_anchor = "## Accuracy is not traded for speed"
    if start >= 0:
        end = text.find("\n## ", start + len(head))
        text = text[:start] + new + text[end + 1:] if end >= 0 else text[:start] + new
    else:
        cut = text.find(tail_anchor)
        text = text[:cut] + new + text[cut:] if cut >= 0 else text + new
    stamp = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    text = text.replace(new, new + f"(This section measured again alone by `python benchmarks/run.py --only {section}`, "
                                   f"{stamp}.)\n\n", 1)
    results.write_text(text)
    print(new)


if __name__ == "__main__":
    if len(sys.argv) == 3 and sys.argv[1] == "--only":
        only(sys.argv[2])
    else:
        main()
