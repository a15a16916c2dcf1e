"""The manifold and identification/stability-from-data figures."""

from __future__ import annotations

import json
import subprocess
import time
from pathlib import Path


from harness import (BEAM, BIN, CBC, ROOT, beam, best_of, outside, process_time, tree_rss_kib,  # noqa: F401
                     write_config)
from cbc_cli.config import parse_config  # noqa: E402,F401
from cbc_cli.strategies import get  # noqa: E402,F401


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
    from cbc_cli.config import load_config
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
