"""Isolas: arclength from an S-curve against the model's branches, and its rig time against the
grid of stepped S-curves a manifold would need; the model's critical points and branches."""

from __future__ import annotations

import subprocess
import time
from pathlib import Path

import numpy as np

from harness import CBC, ROOT  # noqa: F401
from cbc_cli.reference.scoring import branch_amplitude_errors  # noqa: E402

SYSTEMS = {   # the seeded arclength config: the stepped S-curve grid whose manifold holds the isola, its folds config
    "two-mode-isola-arclength": ("configs/two-mode-isola-manifold.yaml", "two-mode-isola-folds"),
    "two-mode-wide-isola-arclength": ("configs/two-mode-wide-isola-manifold.yaml", "two-mode-wide-isola-folds"),
}


def _errors(e) -> str:
    """An error array's median / max cell [%]."""
    return f"{100 * np.median(e):.2f} / {100 * e.max():.2f} %"


def _pieces(curve, piece: int, got) -> list:
    """The cells of a measured curve's isola ``piece`` and main branch against the model's branches
    ``got``: isola span, the model's, main branch errors, isola errors."""
    iso, model = curve.frequency_hz[curve.branch == piece], got.curves[-1].frequency_hz
    return [f"{iso.min():.3f}-{iso.max():.3f}", f"{model.min():.3f}-{model.max():.3f}",
            _errors(branch_amplitude_errors(curve, 0, got.curves[0])),
            _errors(branch_amplitude_errors(curve, piece, got.curves[-1]))]


def _model_point(ref, kind: int, frequency_hz: float):
    """The model's critical point of ``kind`` nearest ``frequency_hz``: its index, or None."""
    r = np.nonzero(ref.kind == kind)[0]
    return int(r[np.argmin(np.abs(ref.frequency_hz[r] - frequency_hz))]) if r.size else None


def _run_folds(path, out, *extra):
    """`cbc run` of a folds config (``extra``: more arguments): (its /folds/0/critical_points as
    a dict, or None; its rig time [s])."""
    import h5py

    subprocess.run([str(CBC), "run", str(path), "-o", str(out), "--quiet", *extra], check=False, capture_output=True)
    with h5py.File(out, "r") as f:
        g = f["folds/0"]
        cp = {k: g["critical_points"][k][()] for k in g["critical_points"]} if "critical_points" in g else None
        return cp, float(g.attrs["experiment_time_s"])


def isola_figures(add, tmp: Path):
    from cbc_cli.campaign import run_campaign
    from cbc_cli.config import load_config
    from cbc_cli.reference.branches import frc_branches, surface
    from cbc_cli.reference.critical import model_critical_points
    from cbc_cli.reference.harmonic_balance import Model
    from cbc_cli.store import read_curves

    add("## Isolas by arclength from an S-curve (against the model's branches and the S-curve grid)")
    add("")
    add("`cbc run` of each shipped seeded arclength config as a whole process; its main branch and isola against the "
        "model's own branches (harmonic balance at 15 harmonics, X_f at the nearest point of the same piece, the piece "
        "taken as the polyline through its points); its rig time against the stepped S-curve grid whose manifold "
        "holds the isola (the manifold configs below, run in memory). The issue's bars: both within 3 %, the isola "
        "closed, in at most a quarter of the grid's rig time.")
    add("")
    add("| config | status | isola closed | isola [Hz] | model's isola [Hz] | main X_f error med / max | "
        "isola X_f error med / max | rig time [s] | grid rig time [s] | ratio | wall [s] |")
    add("|---|---|---|---|---|---|---|---|---|---|---|")
    models = []
    for name, (grid_path, _) in SYSTEMS.items():
        out = tmp / f"{name}.h5"
        t0 = time.perf_counter()
        subprocess.run([str(CBC), "run", str(ROOT / "configs" / f"{name}.yaml"), "-o", str(out), "--quiet"],
                       check=False, capture_output=True)
        wall = time.perf_counter() - t0
        cfg = load_config(ROOT / "configs" / f"{name}.yaml")
        curve = read_curves(out)["frc/0"]
        model = Model.from_config(cfg)
        lo, hi = sorted(cfg.experiment.frequency_list)
        got = frc_branches(model, cfg.strategy.force_amplitude, (lo - 0.1, hi + 0.1), 1.3 * curve.response_amplitude.max(),
                           harmonics=15, frequencies=41, amplitudes=61, stability=False)
        grid = run_campaign(load_config(ROOT / grid_path), None, quiet=True)
        cells = [name, curve.status]
        if curve.branch is not None and curve.branch_closed.size == 2 and len(got.curves) == 2:
            cells += [str(bool(curve.branch_closed[1]))] + _pieces(curve, 1, got)
        else:
            cells += ["-", "-", "-", "-", "-"]
        cells += [f"{curve.experiment_time_s:.0f}", f"{grid.rig_time_s:.0f}",
                  f"{curve.experiment_time_s / grid.rig_time_s:.2f}", f"{wall:.1f}"]
        add("| " + " | ".join(cells) + " |")
        models.append((name, cfg, model, grid.rig_time_s, got))
    add("")
    add("The model's critical points (reference.critical: S-curve minima refined by Brent on harmonic balance, 15 "
        "harmonics, from a 31 x 61 grid) and the time `cbc reference --force` takes to list every branch:")
    add("")
    add("| config | minimum (isola born) | saddle (branches join) | critical points [s] | every branch at the run's force [s] |")
    add("|---|---|---|---|---|")
    crit = {}
    for name, cfg, model, _, _ in models:
        lo, hi = sorted(cfg.experiment.frequency_list)
        top = 1.3 * cfg.strategy.amplitude_stop
        t0 = time.perf_counter()
        fg, ag = np.linspace(lo, hi, 31), np.linspace(top / 61, top, 61)
        F, X, _ = surface(model, fg, ag, 15)
        cp = model_critical_points(model, fg, ag, F, X, 15)
        t_cp = time.perf_counter() - t0
        t0 = time.perf_counter()
        frc_branches(model, cfg.strategy.force_amplitude, (lo, hi), top, harmonics=15)
        t_br = time.perf_counter() - t0

        def word(kind):
            k = np.nonzero(cp.kind == kind)[0]
            return (f"{cp.frequency_hz[k[0]]:.4f} Hz, {cp.force_amplitude[k[0]]:.5g} N, {1e3 * cp.response_amplitude[k[0]]:.4g} mm"
                    if k.size else "-")

        add(f"| {name} | {word(1)} | {word(0)} | {t_cp:.1f} | {t_br:.1f} |")
        crit[name] = cp
    add("")
    for name, cfg, _, grid_rig, _ in models:
        grid_path, folds = SYSTEMS[name]
        manifold_figures(add, tmp, Path(grid_path).stem, cfg.strategy.force_amplitude, crit[name])
        folds_figures(add, tmp, folds, crit[name], grid_rig)
    target_figures(add, tmp, {name: (grid_rig, got) for name, _, _, grid_rig, got in models})
    target_folds_figures(add, tmp, {SYSTEMS[name][1]: (crit[name], grid_rig) for name, _, _, grid_rig, _ in models})


def folds_figures(add, tmp: Path, name: str, ref, grid_rig: float):
    """configs/<name>.yaml (folds) by `cbc run`: its critical points against the model's ``ref``,
    its rig time against the grid's ``grid_rig`` [s]."""
    t0 = time.perf_counter()
    cp, rig = _run_folds(ROOT / "configs" / f"{name}.yaml", tmp / f"{name}.h5")
    wall = time.perf_counter() - t0
    add(f"`cbc run configs/{name}.yaml` ({rig:.0f} s of rig time, {rig / grid_rig:.2f} of the manifold's grid; "
        f"{wall:.1f} s wall): the critical points the fold curves met against the model's. The issue's bars: within "
        "0.05 Hz and 1 %, in at most half the grid's rig time.")
    add("")
    add("| critical point | measured (Hz, N, +- force_std) | model (Hz, N) | error |")
    add("|---|---|---|---|")
    for kind, word in ((1, "isola born"), (0, "branches join")):
        k = np.nonzero(cp["kind"] == kind)[0] if cp is not None else []
        j = _model_point(ref, kind, cp["frequency_hz"][k[0]]) if len(k) else None
        if j is None:
            add(f"| {word} | - | - | - |")
            continue
        k = int(k[0])
        add(f"| {word} | {cp['frequency_hz'][k]:.4f}, {cp['force_amplitude'][k]:.4g} +- {cp['force_std'][k]:.2g} | "
            f"{ref.frequency_hz[j]:.4f}, {ref.force_amplitude[j]:.5g} | "
            f"{abs(cp['frequency_hz'][k] - ref.frequency_hz[j]):.3f} Hz, "
            f"{100 * (cp['force_amplitude'][k] / ref.force_amplitude[j] - 1):+.2f} % |")
    if cp is not None and len(cp["kind"]) > 2:
        add(f"({len(cp['kind'])} critical points in all: the extra ones are not the model's.)")
    add("")


def manifold_figures(add, tmp: Path, name: str, level: float, ref):
    """configs/<name>.yaml (a stepped S-curve grid) by `cbc run`, then the manifold at ``level`` [N]
    with one GP and with local GPs, against the model's branches and its critical points ``ref``."""
    from cbc_cli.config import load_config
    from cbc_cli.manifold import fit_scurves
    from cbc_cli.reference.branches import frc_branches
    from cbc_cli.reference.harmonic_balance import Model
    from cbc_cli.store import read_results

    out = tmp / f"{name}.h5"
    subprocess.run([str(CBC), "run", str(ROOT / "configs" / f"{name}.yaml"), "-o", str(out), "--quiet"],
                   check=False, capture_output=True)
    res = read_results(out)
    scurves = [s for s in res.scurves.values() if s.points]
    rig = sum(s.experiment_time_s for s in scurves)
    cfg = load_config(ROOT / "configs" / f"{name}.yaml")
    freqs = np.array([s.frequency_hz for s in scurves])
    spacing = np.unique(np.round(np.diff(np.sort(freqs)), 3))
    got = frc_branches(Model.from_config(cfg), level, (freqs.min() - 0.05, freqs.max() + 0.05), cfg.strategy.amplitude_stop,
                       harmonics=15, frequencies=41, amplitudes=61, stability=False)
    add(f"The manifold of `configs/{name}.yaml` ({len(scurves)} stepped S-curves "
        f"{' or '.join(f'{d:g}' for d in spacing)} Hz apart, amplitude steps of {1e6 * cfg.strategy.amplitude_step:g} um, "
        f"{cfg.strategy.buffer_periods} periods a point, {rig:.0f} s of rig time) at {level:g} N, against the model's "
        "branches (as above) and its critical points. The issue's bars: the isola one closed branch, its span within "
        "one grid spacing, its points and the main branch's within 3 %; critical points within 0.15 Hz and 3 %.")
    add("")
    add("| GP | fit [s] | isolas | isola [Hz] | model's isola [Hz] | main X_f error med / max | isola X_f error med / max | "
        "saddle (Hz, N; error) | minimum (Hz, N; error) |")
    add("|---|---|---|---|---|---|---|---|---|")

    for local in (False, True):
        t0 = time.perf_counter()
        man = fit_scurves(scurves, local=local)
        fit = time.perf_counter() - t0
        c = man.frc(level)
        cp = man.critical_points()
        cells = ["local" if local else "one", f"{fit:.1f}", str(c.isolas)]
        if c.isolas:
            cells += _pieces(c, 1 + int(np.nonzero(c.branch_closed[1:])[0][0]), got)
        else:
            cells += ["-", "-", _errors(branch_amplitude_errors(c, 0, got.curves[0])), "-"]
        for kind in (0, 1):
            def cell(j):
                text = f"{cp.frequency_hz[j]:.3f}, {cp.force_amplitude[j]:.4g}"
                m = _model_point(ref, kind, cp.frequency_hz[j])
                if m is not None:
                    text += (f" ({cp.frequency_hz[j] - ref.frequency_hz[m]:+.3f} Hz, "
                             f"{100 * (cp.force_amplitude[j] / ref.force_amplitude[m] - 1):+.1f} %)")
                return text
            cells.append("; ".join(cell(j) for j in np.nonzero(cp.kind == kind)[0]) or "-")
        add("| " + " | ".join(cells) + " |")
    add("")


TARGET_PACE = 20.0   # the targets run 20 times faster than real time
HELIC_RATE = 8000.0  # Hz: helic-daq's preset nearest above the configs' 5 kHz


def _dialect_config(base, dialect: str, tmp: Path):
    """(the config file, `cbc target serve`'s extra arguments) of ``base`` through ``dialect``: the
    cbc one as it is, or a helic-daq StandardProgram at HELIC_RATE in device units."""
    import sys

    import yaml

    sys.path.insert(0, str(ROOT))
    from tests.test_helic import CHANNELS, REST

    d, extra = base.resolved(), ()
    if dialect == "helic-standard":
        d["target"] = {"device": "helic-standard", "channels": CHANNELS, "actuator_gain": 8.0}
        d["experiment"]["sample_rate"] = HELIC_RATE
        extra = ("--sample-rate", int(HELIC_RATE), "--rest-reading", REST)
    path = tmp / f"{base.name}-{dialect}.yaml"
    path.write_text(yaml.safe_dump(d))
    return path, extra


def target_folds_figures(add, tmp: Path, systems: dict):
    """Each folds config by `cbc run --target` through both dialects: the critical points against
    the model's, the rig time against the grid's."""
    from cbc_cli.config import load_config
    from tests.helpers import served_target

    add(f"Each folds config by `cbc run --target` through both dialects (pace {TARGET_PACE:g}, as above): the "
        "critical points against the model's. The issue's bars: within 0.05 Hz and 1 %.")
    add("")
    add("| config | dialect | isola born (error) | branches join (error) | rig time [s] | of the grid's |")
    add("|---|---|---|---|---|---|")
    for name, (ref, rig) in systems.items():
        base = load_config(ROOT / "configs" / f"{name}.yaml")
        for dialect in ("cbc", "helic-standard"):
            path, extra = _dialect_config(base, dialect, tmp)
            with served_target(path, TARGET_PACE, *extra) as address:
                cp, spent = _run_folds(path, tmp / f"{name}-{dialect}.h5", "--target", address)
            cells = [name, dialect]
            for kind in (1, 0):
                k = np.nonzero(cp["kind"] == kind)[0] if cp is not None else []
                j = _model_point(ref, kind, cp["frequency_hz"][k[0]]) if len(k) else None
                if j is None:
                    cells.append("not found")
                    continue
                k = int(k[0])
                cells.append(f"{cp['frequency_hz'][k]:.3f} Hz, {cp['force_amplitude'][k]:.4g} N "
                             f"({cp['frequency_hz'][k] - ref.frequency_hz[j]:+.3f} Hz, "
                             f"{100 * (cp['force_amplitude'][k] / ref.force_amplitude[j] - 1):+.2f} %)")
            cells += [f"{spent:.0f}", f"{spent / rig:.2f}"]
            add("| " + " | ".join(cells) + " |")
    add("")


def target_figures(add, tmp: Path, systems: dict):
    """Each seeded arclength config through `cbc target serve` on loopback: the cbc dialect (the
    LMS on the target) and a helic-daq StandardProgram (device units, the host's harmonic
    cancellation, at 8 kHz), against the model's branches; rig time against the grid's.
    ``systems``: name -> (the grid's rig time [s], the model's branches at the run's force)."""
    from cbc_cli.config import load_config
    from cbc_cli.strategies import get_curve
    from tests.helpers import served_target
    from tests.test_helic import REST

    add(f"Each seeded arclength config through `cbc target serve` on loopback at pace {TARGET_PACE:g}: the cbc "
        "dialect (the LMS on the target, the config's 5 kHz) and a helic-daq StandardProgram (laser in mm with a "
        f"{REST:g} mm standoff, force in V, 8 N/V, the host's harmonic cancellation, at {HELIC_RATE:.0f} Hz), scored as "
        "above. The issue's bars: the main branch and the isola (closed) within 3 %, through both dialects.")
    add("")
    add("| config | dialect | status | isola closed | isola [Hz] | model's isola [Hz] | main X_f error med / max | "
        "isola X_f error med / max | points | rig time [s] | of the grid's | wall [s] |")
    add("|---|---|---|---|---|---|---|---|---|---|---|---|")
    notes = []
    for name, (rig, got) in systems.items():
        base = load_config(ROOT / "configs" / f"{name}.yaml")
        for dialect in ("cbc", "helic-standard"):
            path, extra = _dialect_config(base, dialect, tmp)
            cfg = load_config(path)
            rate = cfg.experiment.sample_rate
            t0 = time.perf_counter()
            with served_target(path, TARGET_PACE, *extra) as address:
                curve = get_curve("arclength").run(cfg.with_target(address).with_sample_rate(rate))
            wall = time.perf_counter() - t0
            cells = [name, dialect, curve.status]
            closed = curve.branch_closed is not None and curve.branch_closed.size == 2 and bool(curve.branch_closed[1])
            if curve.branch is not None and int(curve.branch.max()) >= 1:
                cells += [str(closed)] + _pieces(curve, 1, got)
            else:
                cells += [str(closed), "-", "-", "-", "-"]
            cells += [str(curve.points), f"{curve.experiment_time_s:.0f}", f"{curve.experiment_time_s / rig:.2f}", f"{wall:.0f}"]
            add("| " + " | ".join(cells) + " |")
            if curve.status != "complete":
                notes.append(f"- {name} through {dialect}: {curve.message}")
    add("")
    if notes:
        add("Why the runs that did not complete ended:")
        add("")
        for line in notes:
            add(line)
        add("")
