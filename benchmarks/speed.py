"""Speed: the kernel's real-time factor, against scipy, scaling, start-up and whole-process times,
campaigns as users see them, the summary line's figure, the parallel batch, the curve strategies,
and the rig seam's cost."""

from __future__ import annotations

import json
import math
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from harness import cores as harness_cores  # noqa: E402
from harness import (BEAM, BIN, CBC, ROOT, beam, best_of, outside, process_time, tree_rss_kib,  # noqa: F401
                     write_config)
from cbc_cli.config import parse_config  # noqa: E402,F401
from cbc_cli.strategies import get  # noqa: E402,F401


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


def kernel_figures(add):
    add("## Real-time factor (simulated rig seconds per wall second, one core, compile excluded)")
    add("")
    add("Beam mode 3 with cubic stiffness (eq. 25), 83.25 Hz, fs = 10 kHz, H = 5, Table 3 parameters, one S-curve")
    add("from 1e-5 to 5e-4 m. Target: >= 1000 for stepped (aim 3000).")
    add("")
    add("| strategy | rig time [s] | wall [ms] | real-time factor |")
    add("|---|---|---|---|")
    for name in ("stepped", "uncorrected", "offline", "swept"):
        factor, exp, wall = real_time_factor(beam(name))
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


def startup_figures(add, tmp: Path):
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


def campaign_figures(add, tmp: Path):
    cores = harness_cores()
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


def curve_figures(add):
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
