"""``make paper``: the paper's study redone on the simulated rig, as results/paper/REPORT.md.

Inputs are the results of ``configs/paper/*.yaml`` (run first by ``make paper``). For each of
the five systems (eqs. 25-29) this fits the response manifold of each strategy, slices the
FRCs at the paper's forcing levels, computes the harmonic-balance model's FRCs and open-loop
sweeps, and writes Tables 4-5 and Figures 11-18 analogues with their measured errors.

    python -m cbc_cli.report [--configs configs/paper] [--out results/paper] [--workers 2]
"""

from __future__ import annotations

import argparse
import math
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

SYSTEMS = {
    # name: (figure, title, force levels [N]; the first is the figure's main level)
    "cubic": ("14", "cubic stiffness (eq. 25)", [1.0]),
    "hsh": ("15", "hardening-softening-hardening stiffness (eq. 26)", [0.6]),
    "pwl": ("16", "piecewise-linear stiffness (eq. 27)", [0.6]),
    "qd": ("17", "cubic stiffness and quadratic damping (eq. 28)", [2.0, 0.7]),
    "friction": ("18", "cubic stiffness and Coulomb friction (eq. 29)", [2.0, 0.7]),
}
STRATEGIES = ("offline", "stepped", "swept")
# the paper's Tables 4 and 5 [s]
PAPER_TABLE4 = {"swept": (13, 429), "uncorrected": (17, None), "stepped": (18, 614), "offline": (32, 869)}
PAPER_TABLE5 = {
    "swept": {"cubic": 429, "hsh": 262, "pwl": 411, "qd": 318, "friction": 278},
    "stepped": {"cubic": 614, "hsh": 520, "pwl": 623, "qd": 379, "friction": 364},
    "offline": {"cubic": 869, "hsh": 609, "pwl": 715, "qd": 558, "friction": 546},
}
TABLE4_FREQUENCY = 83.25
RIG_POINTS = 50  # the paper's S-curve at 83.25 Hz had about 50 points (h = 1e-5 m, Table 3)


# the rig's waits at 83.25 Hz (Table 4): stepped 18 s for ~50 points, offline 32 s
TARGET_PERIODS_PER_POINT = PAPER_TABLE4["stepped"][0] * TABLE4_FREQUENCY / RIG_POINTS
TARGET_OFFLINE_RATIO = PAPER_TABLE4["offline"][0] / PAPER_TABLE4["stepped"][0]
DRIFT_TIMES = (0.03, 0.1, 0.3, 1.0)   # [s] the calibration's grid of drift time constants
CALIBRATION_SEEDS = tuple(range(11, 19))


def mmss(seconds):
    seconds = int(round(seconds))
    return f"{seconds // 60:02d}:{seconds % 60:02d}"


def _manifold_job(path, levels, with_grid=False):
    """Fit one strategy's manifold and slice its FRCs (runs in a worker process); the gridded
    surface only when a figure draws it."""
    from .manifold import fit_scurves
    from .store import read_results

    res = read_results(path)
    curves = [s for s in res.scurves.values() if s.points]
    t = time.perf_counter()
    man = fit_scurves(curves)
    fit = time.perf_counter() - t
    def slices(manifold):
        frcs = {}
        for level in levels:
            try:
                c = manifold.frc(level)
                frcs[level] = (c.frequency_hz, c.response_amplitude, c.stable, c.folds())
            except Exception as exc:  # a level outside the measured S-curves: report it, go on
                frcs[level] = str(exc)
        return frcs

    # swept S-curves also as recorded, without the sweep correction (the paper's processing)
    raw = slices(man.as_recorded_) if man.sweep_corrected_ else None
    grid = man.grid() if with_grid else None
    return {"frcs": slices(man), "frcs_raw": raw, "fit_s": fit,
            "grid": (grid.frequency_hz, grid.response_amplitude, grid.force_amplitude) if grid else None,
            "status": [s.status for s in res.scurves.values()],
            "experiment_time_s": sum(s.experiment_time_s for s in res.scurves.values()),
            "invasiveness_max": max(float(s.invasiveness.max()) for s in curves),
            "invasiveness_median": float(np.median(np.concatenate([s.invasiveness for s in curves]))),
            "points": sum(s.points for s in curves)}


def _model_job(config_path, levels, span):
    """Harmonic-balance FRCs with stability and open-loop sweeps of one system."""
    from .config import load_config
    from .reference.harmonic_balance import Model, frc
    from .reference.sweeps import sweeps_up_down

    cfg = load_config(config_path)
    model = Model.from_config(cfg)
    out = {"frc": {}, "sweeps": {}}
    for level in levels:
        c = frc(model, level, span, harmonics=9)
        out["frc"][level] = (c.frequency_hz, c.response_amplitude, c.stable)
    up, down = sweeps_up_down(cfg, levels[0], 0.1, span=span)
    out["sweeps"] = {"up": (up.frequency_hz, up.response_amplitude), "down": (down.frequency_hz, down.response_amplitude)}
    return out


def periods_per_point(config, strategy: str, rig=None, measurement_noise=None, seeds=CALIBRATION_SEEDS) -> float:
    """Mean periods per point of one strategy's S-curve at 83.25 Hz, from amplitude_start in
    RIG_POINTS steps of h (the rig's ~50 points), over ``seeds``; ``rig`` [dict] and
    ``measurement_noise`` [m] override the config's."""
    from . import strategies

    s = config.strategy
    cfg = config.with_strategy(strategy, amplitude_stop=s.amplitude_start + (RIG_POINTS - 1) * s.amplitude_step)
    update = {}
    if rig is not None:
        update["rig"] = cfg.rig.model_copy(update=rig)
    if measurement_noise is not None:
        update["experiment"] = cfg.experiment.model_copy(update={"measurement_noise": measurement_noise})
    cfg = cfg.model_copy(update=update)
    runs = [strategies.get(strategy).run(cfg, TABLE4_FREQUENCY, seed=seed) for seed in seeds]
    return float(np.mean([c.experiment_time_s * TABLE4_FREQUENCY / c.points for c in runs]))


def calibrate_drift(config_path: Path, drift_times=DRIFT_TIMES, bisections: int = 12) -> list[dict]:
    """Calibrate the rig's displacement drift on Table 4's S-curve at 83.25 Hz.

    For each time constant, bisect (on a log scale) the drift std that makes stepped CBC wait
    the rig's TARGET_PERIODS_PER_POINT (18 s for ~50 points), then measure offline/stepped at it
    (the rig: 32/18). Two numbers fit two parameters; Table 5 is then a prediction."""
    from .config import load_config

    cfg = load_config(config_path)

    def waits(strategy, sigma, tau):
        return periods_per_point(cfg, strategy, rig={"displacement_drift": sigma, "drift_time": tau})

    rows = []
    for tau in drift_times:
        lo, hi = math.log(1e-8), math.log(1e-4)
        for _ in range(bisections):
            mid = 0.5 * (lo + hi)
            if waits("stepped", math.exp(mid), tau) < TARGET_PERIODS_PER_POINT:
                lo = mid
            else:
                hi = mid
        sigma = float(f"{math.exp(0.5 * (lo + hi)):.2g}")
        stepped = waits("stepped", sigma, tau)
        offline = waits("offline", sigma, tau)
        rows.append({"drift_time": tau, "drift": sigma, "stepped": stepped, "offline": offline,
                     "ratio": offline / stepped})
    return rows


def best_calibration(rows: list[dict]) -> dict:
    """The time constant whose offline/stepped is nearest the rig's 32/18."""
    return min(rows, key=lambda r: abs(math.log(r["ratio"] / TARGET_OFFLINE_RATIO)))


def manifold_times(configs: Path, edit, workers: int = 2) -> dict:
    """Experiment time [s] of every system's manifold per strategy with each config changed by
    ``edit(data) -> data`` (a variant of the rig), and the cubic's S-curves at 83.25 Hz per strategy."""
    import yaml

    from .campaign import run_campaign
    from .config import load_config, parse_config

    times, table4 = {}, {}
    for system in SYSTEMS:
        times[system] = {}
        for st in STRATEGIES:
            data = edit(yaml.safe_load(load_config(configs / f"{system}-{st}.yaml").to_yaml()))
            data.pop("output", None)
            cfg = parse_config(data)
            got = run_campaign(cfg, None, workers=workers, warn=False)
            times[system][st] = sum(s.experiment_time_s for s in got.scurves.values())
            if system == "cubic":
                table4[st] = min(got.scurves.values(), key=lambda c: abs(c.frequency_hz - TABLE4_FREQUENCY))
    return {"times": times, "table4": table4}


def systems_header(*first: str) -> list[str]:
    """Header and rule of a markdown table with the given first columns, then one per system."""
    cols = list(first) + [f"{j + 1}: {sy}" for j, sy in enumerate(SYSTEMS)]
    return ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]


def without_drift(data: dict) -> dict:
    data.pop("rig", None)
    return data


def on_six_mode_rig(rig: dict):
    """The edit that puts a system's nonlinearity on the six-mode beam with the rig's hardware."""
    def edit(data):
        data["system"] = {"modes": rig["system"]["modes"], "nonlinearity": data["system"]["nonlinearity"]}
        data["experiment"].update(measurement_noise=rig["experiment"]["measurement_noise"], seed=1)
        data["rig"] = rig["rig"]
        return data
    return edit


def slowest(times: dict) -> dict:
    return {sy: max(STRATEGIES, key=lambda st: times[sy][st]) for sy in SYSTEMS}


@dataclass
class _Study:
    """What the report's sections share: the inputs, the runs' results, and what one section
    measures for a later one (the calibration rows, the loop's decay, Table 4's S-curves)."""

    configs: Path
    out: Path
    workers: int
    results: dict
    eq24: tuple
    cfg: object = None
    decay: float = 0.0
    rows: list = field(default_factory=list)
    cubic: dict = field(default_factory=dict)


def _run_jobs(configs: Path, out: Path, workers: int):
    """The manifolds of every system and strategy and the model's FRCs, in parallel:
    (results by (system, strategy or "model"), (eq. 24 manifold, eq. 24 model))."""
    from .config import load_config

    results = {}
    jobs = {}
    with ProcessPoolExecutor(max_workers=workers) as pool:
        for system, (_, _, levels) in SYSTEMS.items():
            cfg = load_config(configs / f"{system}-stepped.yaml")
            freqs = cfg.experiment.frequency_list
            span = (min(freqs), max(freqs))
            jobs[(system, "model")] = pool.submit(_model_job, configs / f"{system}-stepped.yaml", levels, span)
            for strategy in STRATEGIES:
                jobs[(system, strategy)] = pool.submit(_manifold_job, out / f"{system}-{strategy}.h5", levels,
                                                       (system, strategy) == ("cubic", "stepped"))
        eq24_job = pool.submit(_manifold_job, out / "cubic-eq24-stepped.h5", [1.0])
        eq24_model = pool.submit(_model_job, configs / "cubic-eq24-stepped.yaml", [1.0], (76.0, 91.0))
        for key, fut in jobs.items():
            results[key] = fut.result()
        eq24 = (eq24_job.result(), eq24_model.result())

    return results, eq24


def _intro(st: _Study) -> list[str]:
    """The title and what was done."""
    from .config import load_config

    configs = st.configs
    lines = []
    add = lines.append
    cfg = st.cfg = load_config(configs / "cubic-stepped.yaml")
    hw = cfg.rig
    add("# The paper's study on the simulated rig")
    add("")
    add("Abeloos et al. (2021), sections 4.3-4.4, redone by `make paper`: the beam's mode 3 (78.3 Hz, 0.35 %, "
        "modal mass 1 kg) with the five artificial nonlinearities of eqs. 25-29, each identified by offline, "
        "stepped and swept CBC with Table 3's parameters (kd = 400 N s/m, H = 5, fs = 10 kHz), manifolds "
        "fitted by GP regression and sliced into FRCs, against the harmonic-balance model (9 harmonics) and "
        "open-loop sine sweeps (0.1 Hz/s). The rig's one departure from the model is a slow drift of the "
        f"displacement channel ({hw.displacement_drift * 1e6:.2g} um, {hw.drift_time:g} s), calibrated on two "
        "numbers of Table 4 (next section). Every number below was measured in this run.")
    add("")
    return lines


def _waits(st: _Study) -> list[str]:
    """The rig's waits: white noise cannot be it, the drift's calibration."""
    from .analysis.steady_state import coefficient_std, noise_for_wait

    configs, cfg = st.configs, st.cfg
    hw = cfg.rig
    lines = []
    add = lines.append
    decay = 2 * cfg.system.mass / (cfg.system.linear_damping + cfg.controller.kd)
    ideal_waits = periods_per_point(cfg, "stepped", rig={"displacement_drift": 0.0})
    white = noise_for_wait(TARGET_PERIODS_PER_POINT, cfg.strategy.tol_convergence, TABLE4_FREQUENCY,
                           cfg.experiment.sample_rate, cfg.experiment.harmonics, cfg.strategy.interval_periods,
                           cfg.strategy.buffer_periods)
    white_waits = {st: periods_per_point(cfg, st, rig={"displacement_drift": 0.0}, measurement_noise=white)
                   for st in ("uncorrected", "stepped", "offline")}
    sd5 = coefficient_std(white, TABLE4_FREQUENCY, cfg.experiment.sample_rate, cfg.experiment.harmonics)[-2]
    omega83 = 2 * math.pi * TABLE4_FREQUENCY
    rows = calibrate_drift(configs / "cubic-stepped.yaml")
    best = best_calibration(rows)
    add("## The rig's waits")
    add("")
    add(f"On the model alone the closed loop settles in 2m/(c + kd) = {decay * 1e3:.1f} ms, so every point passes "
        f"the steady-state test (Fig. 10) at its first chance: stepped CBC waits {ideal_waits:.1f} periods per point "
        f"at 83.25 Hz, the minimum interval_periods = {cfg.strategy.interval_periods} allows. The rig waited "
        f"{TARGET_PERIODS_PER_POINT:.0f} (Table 4: 18 s for ~{RIG_POINTS} points), offline "
        f"{TARGET_OFFLINE_RATIO:.2f} times as long: something on the rig kept the indicator near "
        f"tol_conv = {cfg.strategy.tol_convergence:g} m. The simulated rig is given that something, "
        "measured here on the 83.25 Hz S-curve with the rig's 50 points, 8 seeds:")
    add("")
    add(f"- *White sensor noise cannot be it.* The indicator's pass probability has a closed form (each of the "
        f"{2 * cfg.experiment.harmonics + 1} coefficient stds over {cfg.strategy.buffer_periods} periods is chi-square; "
        "tests/test_waits.py checks it against the simulation); it puts the rig's wait at displacement noise "
        f"{white * 1e6:.2f} um. Simulated with that noise: uncorrected {white_waits['uncorrected']:.1f}, stepped "
        f"{white_waits['stepped']:.1f}, but offline {white_waits['offline']:.0f} periods per point "
        f"({white_waits['offline'] / white_waits['stepped']:.1f}x stepped against the rig's "
        f"{TARGET_OFFLINE_RATIO:.2f}x): each correction X*_nf := X_nf copies the noise of the harmonics into the "
        f"reference, kd 5w sigma_X5 = {cfg.controller.kd * 5 * omega83 * sd5:.2f} N at harmonic 5 against "
        f"tol_inv,a = {cfg.strategy.tol_invasiveness_abs:g} N, and the corrections run to max_corrections.")
    add("- *A slow drift of the displacement channel can.* `rig.displacement_drift` / `rig.drift_time`: two "
        "first-order lags in cascade driven by white noise (a second-order Gauss-Markov process). It moves X_0 "
        "between periods but reaches the harmonics only through its slope (std sigma T / (pi k tau), "
        "tests/test_waits.py), so it lengthens every wait and leaves the corrections working. Calibration: for "
        f"each time constant, the std at which stepped waits {TARGET_PERIODS_PER_POINT:.0f} periods per point "
        "(bisection), and offline/stepped there:")
    add("")
    add("| drift_time [s] | displacement_drift [um] | stepped [periods/point] | offline [periods/point] | offline/stepped (rig 1.78) |")
    add("|---|---|---|---|---|")
    for r in rows:
        add(f"| {r['drift_time']:g} | {r['drift'] * 1e6:.2g} | {r['stepped']:.1f} | {r['offline']:.1f} | {r['ratio']:.2f} |")
    add("")
    matches = (math.isclose(best["drift"], hw.displacement_drift, rel_tol=1e-9)
               and math.isclose(best["drift_time"], hw.drift_time, rel_tol=1e-9))
    spread = [r["ratio"] for r in rows]
    add(f"The nearest offline/stepped is at {best['drift_time']:g} s, {best['drift'] * 1e6:.2g} um; the configs under "
        f"configs/paper/ use {hw.drift_time:g} s, {hw.displacement_drift * 1e6:.2g} um"
        + (" (the same)." if matches else " (**not** this run's best: rerun `python -m cbc_cli.report --calibrate`).")
        + f" The time constant is weakly identified (offline/stepped {min(spread):.2f}-{max(spread):.2f} across "
        f"{DRIFT_TIMES[0]:g}-{DRIFT_TIMES[-1]:g} s, about the scatter of 8 seeds); Table 5's order does not hinge on "
        "it (measured at the grid's ends at the end of Table 5). "
        "What is fitted: stepped's and offline's S-curve times of Table 4. What is predicted: the uncorrected "
        "S-curve, swept (its time is the ramp), and all of Table 5. We do not claim the rig's mechanism was a "
        "drift; any disturbance that holds the indicator near tol_conv between periods without reaching the "
        "harmonics acts the same on the timings.")
    add("")
    st.decay, st.rows = decay, rows
    return lines


def _table4(st: _Study) -> list[str]:
    """Table 4: the S-curve at 83.25 Hz and the manifold, cubic stiffness."""
    from .store import read_results

    out, cfg = st.out, st.cfg
    lines = []
    add = lines.append
    add("## Table 4: time to identify the S-curve at 83.25 Hz and the manifold (cubic stiffness)")
    add("")
    add("| algorithm | S-curve (ours) | periods/point (ours) | S-curve (paper) | manifold (ours) | manifold (paper) |")
    add("|---|---|---|---|---|---|")
    cubic = {}
    for strategy in ("swept", "uncorrected", "stepped", "offline"):
        res = read_results(out / f"cubic-{strategy}.h5")
        s = min(res.scurves.values(), key=lambda c: abs(c.frequency_hz - TABLE4_FREQUENCY))
        cubic[strategy] = (s, sum(c.experiment_time_s for c in res.scurves.values()), res)
        paper_s, paper_m = PAPER_TABLE4[strategy]
        ppp = "-" if strategy == "swept" else f"{s.experiment_time_s * s.frequency_hz / s.points:.1f}"
        add(f"| {strategy} | {mmss(s.experiment_time_s)} | {ppp} | {mmss(paper_s)} | {mmss(cubic[strategy][1])} | "
            f"{mmss(paper_m) if paper_m else '-'} |")
    add("")
    ramp = (cfg.strategy.amplitude_stop - cfg.strategy.amplitude_start) / cfg.strategy.sweep_rate
    add(f"Our S-curves run to {cfg.strategy.amplitude_stop * 1e3:g} mm ({cubic['stepped'][0].points} points, the "
        f"rig's ~{RIG_POINTS}); compare periods per point (the rig: stepped {TARGET_PERIODS_PER_POINT:.0f}, "
        f"uncorrected {PAPER_TABLE4['uncorrected'][0] * TABLE4_FREQUENCY / RIG_POINTS:.0f}, offline "
        f"{PAPER_TABLE4['offline'][0] * TABLE4_FREQUENCY / RIG_POINTS:.0f}). Swept's time is the ramp, "
        f"(X*_stop - X*_start)/eta = {ramp:.1f} s, whatever the rig.")
    add("")
    st.cubic = cubic
    return lines


def _table5(st: _Study) -> list[str]:
    """Table 5: the manifold's time for all five systems, and at the drift grid's ends."""
    configs, results, workers, rows = st.configs, st.results, st.workers, st.rows
    lines = []
    add = lines.append
    add("## Table 5: time to identify the manifold, all five systems")
    add("")
    lines += systems_header("algorithm")
    times = {st: {sy: results[(sy, st)]["experiment_time_s"] for sy in SYSTEMS} for st in STRATEGIES}
    by_system = {sy: {st: times[st][sy] for st in STRATEGIES} for sy in SYSTEMS}
    for st in ("swept", "stepped", "offline"):
        add(f"| {st} (ours) | " + " | ".join(mmss(times[st][sy]) for sy in SYSTEMS) + " |")
        add(f"| {st} (paper) | " + " | ".join(mmss(PAPER_TABLE5[st][sy]) for sy in SYSTEMS) + " |")
    for a, b in (("offline", "swept"), ("stepped", "swept"), ("offline", "stepped")):
        add(f"| {a}/{b} (ours) | " + " | ".join(f"{times[a][sy] / times[b][sy]:.2f}" for sy in SYSTEMS) + " |")
        add(f"| {a}/{b} (paper) | " + " | ".join(f"{PAPER_TABLE5[a][sy] / PAPER_TABLE5[b][sy]:.2f}" for sy in SYSTEMS) + " |")
    add("")
    slow = slowest(by_system)
    order_ok = all(times["swept"][sy] < times["stepped"][sy] < times["offline"][sy] for sy in SYSTEMS)
    add(f"Slowest strategy per system: {', '.join(f'{sy} {st}' for sy, st in slow.items())}. "
        + ("Offline is the slowest strategy for all five systems, as in Table 5"
           if all(v == "offline" for v in slow.values()) else "Offline is **not** the slowest for all five systems")
        + ("; and swept < stepped < offline for all five, the paper's order." if order_ok else
           "; the order swept < stepped < offline does not hold for every system."))
    add("")

    # the same order at the ends of the calibration grid: the drift time is weakly identified
    for r in (rows[0], rows[-1]):
        def at(data, r=r):
            data["rig"] = {"displacement_drift": r["drift"], "drift_time": r["drift_time"]}
            return data
        te = manifold_times(configs, at, workers)["times"]
        ordered = sum(te[sy]["swept"] < te[sy]["stepped"] < te[sy]["offline"] for sy in SYSTEMS)
        add(f"With the drift at {r['drift_time']:g} s, {r['drift'] * 1e6:.2g} um instead: swept < stepped < offline for "
            f"{ordered} of 5 systems (manifold times swept/stepped/offline: "
            + ", ".join(f"{sy} {mmss(te[sy]['swept'])}/{mmss(te[sy]['stepped'])}/{mmss(te[sy]['offline'])}" for sy in SYSTEMS)
            + ").")
        add("")
    return lines


def _model_alone(st: _Study) -> list[str]:
    """Table 5 without the drift: the model alone."""
    configs, workers, decay = st.configs, st.workers, st.decay
    lines = []
    add = lines.append
    nodrift = manifold_times(configs, without_drift, workers)
    t0 = nodrift["times"]
    add("### Without the drift: the model alone")
    add("")
    add("The same configs with the rig's drift removed (ideal sensors), manifold times:")
    add("")
    lines += systems_header("algorithm")
    for st in ("swept", "stepped", "offline"):
        add(f"| {st} | " + " | ".join(mmss(t0[sy][st]) for sy in SYSTEMS) + " |")
    add("| offline/stepped | " + " | ".join(f"{t0[sy]['offline'] / t0[sy]['stepped']:.2f}" for sy in SYSTEMS) + " |")
    add("")
    s0 = nodrift["table4"]["stepped"]
    add(f"Slowest here: {', '.join(f'{sy} {st}' for sy, st in slowest(t0).items())}. With no disturbance stepped CBC "
        f"waits {s0.experiment_time_s * s0.frequency_hz / s0.points:.1f} periods per point (decay {decay * 1e3:.1f} ms), "
        "so stepped and offline take about a third of the rig's time while swept's ramp is unchanged: swept becomes "
        "the slowest. Offline/stepped, set by the corrections, is as on the rig either way.")
    add("")
    return lines


def _six_mode(st: _Study) -> list[str]:
    """Table 5 on the six-mode rig."""
    from .config import load_config

    configs, workers = st.configs, st.workers
    lines = []
    add = lines.append
    rig_cfg_path = configs.parent / "beam-six-modes-rig.yaml"
    if rig_cfg_path.exists():
        import yaml

        six = manifold_times(configs, on_six_mode_rig(yaml.safe_load(load_config(rig_cfg_path).to_yaml())), workers)
        t6 = six["times"]
        add("### On the six-mode rig")
        add("")
        add("Each system's nonlinearity on the six-mode beam of Table 2 with the hardware of "
            "`configs/beam-six-modes-rig.yaml` (vibrometer noise on both channels, 16-bit ADC, one sample of delay, "
            "160 N/V amplifier; no drift), same frequencies and strategies; S-curve at 83.25 Hz and manifold times:")
        add("")
        lines += systems_header("algorithm", "S-curve 83.25 Hz")
        for st in ("swept", "stepped", "offline"):
            add(f"| {st} | {mmss(six['table4'][st].experiment_time_s)} | " + " | ".join(mmss(t6[sy][st]) for sy in SYSTEMS) + " |")
        add("")
        slow6 = slowest(t6)
        n_off = sum(1 for v in slow6.values() if v == "offline")
        add(f"Slowest on the six-mode rig: {', '.join(f'{sy} {st}' for sy, st in slow6.items())} (offline for {n_off} "
            "of 5): the other modes slow the corrections where the harmonics are large (cubic, eq. 28, friction), "
            "but without a disturbance every stepped point still passes at its first chance.")
        add("")
    return lines


def _accuracy(st: _Study) -> list[str]:
    """FRC peak and fold errors against the model; why swept reads low as recorded."""
    from .reference.harmonic_balance import turning_points

    results, cfg = st.results, st.cfg
    lines = []
    add = lines.append
    add("## FRC accuracy against the model")
    add("")
    add("Peak amplitude of each strategy's FRC (manifold slice) against the harmonic-balance FRC, and the folds. "
        "Swept: with the sweep correction (`cbc manifold`'s default), and as recorded (the paper's processing).")
    add("")
    add("| system | F0 [N] | model peak [mm] at [Hz] | model folds [Hz] | offline | stepped | swept | swept as recorded | folds offline / stepped / swept [Hz] |")
    add("|---|---|---|---|---|---|---|---|---|")
    peak_errors = {}
    for system, (_, _, levels) in SYSTEMS.items():
        model = results[(system, "model")]
        for level in levels:
            fm, xm, sm = model["frc"][level]
            p = int(np.argmax(xm))
            cells = []
            folds = []
            for st in STRATEGIES:
                got = results[(system, st)]["frcs"][level]
                if isinstance(got, str):
                    cells.append("no FRC")
                    folds.append("-")
                    continue
                f, x, stab, (ff, fx) = got
                err = x.max() / xm.max() - 1
                peak_errors[(system, level, st)] = err
                cells.append(f"{err:+.2%}")
                folds.append(", ".join(f"{v:.2f}" for v in ff) or "-")
            raw = (results[(system, "swept")]["frcs_raw"] or {}).get(level)
            if raw is None or isinstance(raw, str):
                cells.append("no FRC")
            else:
                peak_errors[(system, level, "swept-raw")] = raw[1].max() / xm.max() - 1
                cells.append(f"{peak_errors[(system, level, 'swept-raw')]:+.2%}")
            add(f"| {system} | {level:g} | {xm[p] * 1e3:.4f} at {fm[p]:.2f} | "
                f"{', '.join(f'{v:.2f}' for v in fm[turning_points(fm)]) or '-'} | " + " | ".join(cells) + " | " + " / ".join(folds) + " |")
    add("")
    limits = {"offline": 0.02, "stepped": 0.02, "swept": 0.05, "swept-raw": 0.05}
    main_ok = {st: all(abs(peak_errors.get((sy, SYSTEMS[sy][2][0], st), np.inf)) < lim for sy in SYSTEMS)
               for st, lim in limits.items()}
    yes = {k: "yes" if v else "**no**" for k, v in main_ok.items()}
    add(f"At each system's main level: offline within 2 %: {yes['offline']}; stepped within 2 %: {yes['stepped']}; "
        f"swept within 5 %: {yes['swept']} (as recorded: {yes['swept-raw']}).")
    add("")
    omega = 2 * math.pi * 80.0
    eta = cfg.strategy.sweep_rate
    bias = 2 * cfg.system.mass * omega * eta
    raw_main = [peak_errors.get((sy, SYSTEMS[sy][2][0], "swept-raw"), np.nan) for sy in SYSTEMS]
    cor_main = [peak_errors.get((sy, SYSTEMS[sy][2][0], "swept"), np.nan) for sy in SYSTEMS]
    add("**Why swept CBC as recorded reads the peak low, and the correction.** While the amplitude ramps at eta, the "
        f"inertia of the growing oscillation needs a quadrature force 2 m w dX/dt = 2 m w eta = {bias:.3f} N (at 80 Hz, "
        f"eta = {eta:g} m/s) beyond the force that holds each X_f, so the recorded F_q, the damping-like part that "
        "alone sets the peak (F_p = 0 there), is too high and the FRC peaks early and low. Relative to the forcing: "
        + ", ".join(f"{bias / lv:.1%} of {lv:g} N" for lv in sorted({lv for _, _, lvs in SYSTEMS.values() for lv in lvs}))
        + ". For the friction system at 0.7 N the net forcing beyond friction is only 0.7 - 4(0.5)/pi = 0.064 N, so "
        "the same bias removes most of the peak; the paper saw the effect as 'a slight discrepancy near the resonance "
        "peak'. In general the growth needs D'(iw) dX/dt (D the dynamic stiffness), which the manifold itself measures "
        "through its frequency derivatives: `cbc manifold` fits the swept points once, adds (dF_p/dw) (dX/dt)/X to "
        "their F_q and subtracts (dF_q/dw) (dX/dt)/X from their F_p (dX/dt from each S-curve's record; for one mode "
        "exactly -2 m w dX/dt and -c dX/dt), and refits; it needs no model and no mass. "
        f"Main-level peak errors as recorded {min(raw_main):+.1%} to {max(raw_main):+.1%}, corrected "
        f"{min(cor_main):+.2%} to {max(cor_main):+.2%} (tests/test_sweep_correction.py).")
    add("")
    return lines


def _invasiveness(st: _Study) -> list[str]:
    """Invasiveness over each manifold's S-curves."""
    results = st.results
    lines = []
    add = lines.append
    add("Invasiveness max|F_nf| over each manifold's S-curves [N], median / max:")
    add("")
    add("| system | offline | stepped | swept |")
    add("|---|---|---|---|")
    for system in SYSTEMS:
        add(f"| {system} | " + " | ".join(
            f"{results[(system, st)]['invasiveness_median']:.3g} / {results[(system, st)]['invasiveness_max']:.3g}"
            for st in STRATEGIES) + " |")
    add("")
    return lines


def _figures(st: _Study) -> list[str]:
    """Figs. 11-18."""
    from . import plots
    from .store import read_results

    out, cfg, cubic, results = st.out, st.cfg, st.cubic, st.results
    lines = []
    add = lines.append
    add("## Figures")
    add("")
    fig11 = plots.paper_scurves(cubic, out / "fig11-scurves.png", cfg)
    fig12 = plots.paper_invasiveness(cubic, out / "fig12-invasiveness.png")
    stepped_cubic = read_results(out / "cubic-stepped.h5")
    fig13 = plots.paper_manifold(stepped_cubic, results[("cubic", "stepped")]["grid"], out / "fig13-manifold.png")
    add(f"![Fig. 11]({fig11.name})")
    add("")
    add("Fig. 11: S-curves at 83.25 Hz, no corrections, offline, stepped and swept, with the model (dashed).")
    add("")
    add(f"![Fig. 12]({fig12.name})")
    add("")
    add("Fig. 12: invasiveness max|F_nf| per period at 83.25 Hz.")
    add("")
    add(f"![Fig. 13]({fig13.name})")
    add("")
    add("Fig. 13: S-curves of stepped CBC around mode 3 and the manifold interpolated from them.")
    add("")
    for system, (fig, title, levels) in SYSTEMS.items():
        path = plots.paper_frc(system, title, levels, {st: results[(system, st)] for st in STRATEGIES},
                               results[(system, "model")], out / f"fig{fig}-frc-{system}.png")
        add(f"![Fig. {fig}]({path.name})")
        add("")
        add(f"Fig. {fig}: {title}, FRCs at {', '.join(f'{v:g} N' for v in levels)}: open-loop sweeps up and down "
            f"at {levels[0]:g} N, the model (black; dashed where unstable), offline, stepped and swept CBC "
            "(solid stable, dashed unstable). A CBC FRC ends where it leaves the measured S-curves "
            "(X_f below amplitude_start = 0.01 mm); the model's continues.")
        add("")
    return lines


def _eq24(st: _Study) -> list[str]:
    """The beam's own nonlinearity (eq. 24)."""
    eq24, results = st.eq24, st.results
    lines = []
    add = lines.append
    got, model = eq24
    base = results[("cubic", "stepped")]["frcs"][1.0]
    with_eq24 = got["frcs"][1.0]
    m_base = results[("cubic", "model")]["frc"][1.0]
    m_24 = model["frc"][1.0]
    add("## The beam's own nonlinearity (eq. 24)")
    add("")
    if not isinstance(base, str) and not isinstance(with_eq24, str):
        add("Adding eq. 24 (k_stif = -2.7e6 N/m^2 on x^2 sgn x, k_damp = -1.2 N s^2/m^2 on x'^2 sgn x') to the cubic "
            f"beam (`configs/paper/cubic-eq24-stepped.yaml`) moves the 1 N FRC peak from {base[1].max() * 1e3:.4f} mm "
            f"at {base[0][np.argmax(base[1])]:.2f} Hz to {with_eq24[1].max() * 1e3:.4f} mm at "
            f"{with_eq24[0][np.argmax(with_eq24[1])]:.2f} Hz (stepped CBC); the model moves from "
            f"{m_base[1].max() * 1e3:.4f} to {m_24[1].max() * 1e3:.4f} mm. The softening x^2 term lowers the "
            "backbone slightly and the negative quadratic damping raises the peak: a percent-level effect, which "
            "is why the paper could leave it out of the artificial-nonlinearity tests.")
    add("")
    return lines


SECTIONS = (_intro, _waits, _table4, _table5, _model_alone, _six_mode, _accuracy, _invasiveness, _figures, _eq24)


def build(configs: Path, out: Path, workers: int = 2) -> Path:
    """Run the study and write ``out``/REPORT.md: each section of SECTIONS in turn."""
    start = time.perf_counter()
    out.mkdir(parents=True, exist_ok=True)
    st = _Study(configs, out, workers, *_run_jobs(configs, out, workers))
    lines = [line for section in SECTIONS for line in section(st)]
    add = lines.append
    results = st.results
    statuses = [s for key, r in results.items() if key[1] != "model" for s in r["status"]]
    add(f"All {len(statuses)} S-curves: {statuses.count('complete')} complete, "
        f"{len(statuses) - statuses.count('complete')} not. Report built in {time.perf_counter() - start:.0f} s.")
    report = out / "REPORT.md"
    report.write_text("\n".join(lines) + "\n")
    return report


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--configs", type=Path, default=Path("configs/paper"))
    ap.add_argument("--out", type=Path, default=Path("results/paper"))
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--calibrate", action="store_true",
                    help="only calibrate the rig's displacement drift on Table 4 and print it")
    args = ap.parse_args()
    if args.calibrate:
        rows = calibrate_drift(args.configs / "cubic-stepped.yaml")
        for r in rows:
            print(f"drift_time {r['drift_time']:g} s: displacement_drift {r['drift']:.2g} m -> stepped "
                  f"{r['stepped']:.1f} periods/point, offline/stepped {r['ratio']:.2f}")
        best = best_calibration(rows)
        print(f"best: displacement_drift {best['drift']:.2g} m, drift_time {best['drift_time']:g} s "
              f"(targets {TARGET_PERIODS_PER_POINT:.1f} periods/point, offline/stepped {TARGET_OFFLINE_RATIO:.2f})")
        return
    print(f"wrote {build(args.configs, args.out, args.workers)}")


if __name__ == "__main__":
    main()
