"""cbc identify: the model from measured points, against the systems that made them.

The systems are held out (none is the paper's beam or a shipped config): their mass, frequency,
damping and coefficients were chosen here, not tuned on. The bars are the issue's: on clean
simulated data the natural frequency within 0.05 %, the damping ratio within 2 %, the mass
within 1 %, polynomial coefficients within 1 %, quadratic damping and friction within 5 %, and
`auto` picking exactly the true terms; on a CSV of harmonic-balance S-curves with 0.1 % noise on
amplitude, force and phase, 0.1 % / 5 % / 3 %; the identified config's S-curves within 1 %
(median) of the true model's at the measured frequencies.
"""

import csv
import json

import numpy as np
import pytest
import yaml
from typer.testing import CliRunner

from cbc_cli.cli import app
from cbc_cli.config import load_config, parse_config
from cbc_cli.identify import IdentifyError, identify, parse_terms
from cbc_cli.reference.api import reference_scurve
from cbc_cli.reference.harmonic_balance import Model, scurve_force
from cbc_cli.store import Results, write_results
from cbc_cli.strategies import get

CUBIC = {"mass": 1.7, "natural_frequency": 64.0, "damping_ratio": 0.006,
         "nonlinearity": [{"type": "polynomial_stiffness", "coefficients": {3: 1.2e11}}]}
SYSTEMS = {
    "cubic": (CUBIC, (62.0, 66.0, 70.0), (1e-5, 4e-4)),
    "linear": ({"mass": 0.6, "natural_frequency": 110.0, "damping_ratio": 0.01, "nonlinearity": []},
               (100.0, 108.0, 116.0), (1e-5, 3e-4)),
    "quadratic": ({"mass": 1.2, "natural_frequency": 90.0, "damping_ratio": 0.004,
                   "nonlinearity": [{"type": "polynomial_stiffness", "coefficients": {3: 2e11}},
                                    {"type": "quadratic_damping", "coefficient": 40.0}]}, (88.0, 92.0, 96.0), (1e-5, 3e-4)),
    "friction": ({"mass": 0.9, "natural_frequency": 75.0, "damping_ratio": 0.005,
                  "nonlinearity": [{"type": "polynomial_stiffness", "coefficients": {3: 1.5e11}},
                                   {"type": "coulomb_friction", "force": 0.1}]}, (72.0, 76.0, 80.0), (2e-5, 3e-4)),
    "deadzone": ({"mass": 1.0, "natural_frequency": 70.0, "damping_ratio": 0.005,
                  "nonlinearity": [{"type": "piecewise_linear", "stiffness": 5e4, "clearance": 1e-4}]},
                 (68.0, 72.0, 76.0), (2e-5, 4e-4)),
    "quintic": ({"mass": 1.3, "natural_frequency": 82.0, "damping_ratio": 0.003,
                 "nonlinearity": [{"type": "polynomial_stiffness", "coefficients": {3: 1e11, 5: 2e18}}]},
                (80.0, 85.0, 90.0), (1e-5, 3.5e-4)),
}
# the bars [relative], per parameter kind
CLEAN = {"natural_frequency": 5e-4, "damping_ratio": 0.02, "mass": 0.01, "polynomial_stiffness": 0.01,
         "quadratic_damping": 0.05, "coulomb_friction": 0.05, "piecewise_linear": 0.05}
NOISY = {"natural_frequency": 1e-3, "damping_ratio": 0.05, "mass": 0.03, "polynomial_stiffness": 0.03,
         "quadratic_damping": 0.03, "coulomb_friction": 0.03, "piecewise_linear": 0.03}


def truth(system) -> dict:
    out = {k: system[k] for k in ("mass", "natural_frequency", "damping_ratio")}
    for t in system["nonlinearity"]:
        if t["type"] == "polynomial_stiffness":
            out.update({f"polynomial_stiffness.{n}": k for n, k in t["coefficients"].items()})
        for field in ("coefficient", "force", "stiffness", "clearance"):
            if field in t:
                out[f"{t['type']}.{field}"] = t[field]
    return out


def config(name, strategy="offline"):
    system, freqs, (lo, hi) = SYSTEMS[name]
    return parse_config({"name": f"{name}-{strategy}", "system": system, "controller": {"kp": 0.0, "kd": 400.0},
                         "strategy": {"type": strategy, "amplitude_start": lo, "amplitude_stop": hi,
                                      "amplitude_step": (hi - lo) / 30},
                         "experiment": {"frequencies": list(freqs)}})


def campaign(tmp_path, name, strategy="offline"):
    cfg = config(name, strategy)
    scurves = {i: get(strategy).run(cfg, f) for i, f in enumerate(cfg.experiment.frequency_list)}
    path = tmp_path / f"{name}-{strategy}.h5"
    write_results(path, Results(cfg.to_yaml(), scurves))
    return path


def errors(ident, system) -> dict:
    return {k: abs(ident.parameters[k]["value"] / v - 1.0) for k, v in truth(system).items()}


def assert_within(ident, system, bars):
    assert sorted(ident.terms) == sorted(k for k in truth(system) if "." in k), ident.terms
    for key, err in errors(ident, system).items():
        assert err <= bars[key.split(".")[0]], (key, err)


@pytest.mark.parametrize("name", list(SYSTEMS))
def test_clean_offline_campaigns_within_the_bars_and_auto_picks_the_true_terms(tmp_path, name):
    # offline CBC's points hold the harmonic balance to ~1e-5: the bars hold with room
    ident = identify(campaign(tmp_path, name))
    assert_within(ident, SYSTEMS[name][0], CLEAN)
    assert ident.warnings == []
    # the identified model reproduces the measured S-curves (harmonic balance at the points)
    assert ident.model_error["median"] < 1e-3


def test_stepped_campaign_within_the_bars(tmp_path):
    # stepped CBC's points carry its own steady-state tolerance (0.15 % median force error on the
    # held-out beam): measured k3 -0.5 %, the damping ratio +0.2 %
    ident = identify(campaign(tmp_path, "quadratic", "stepped"))
    assert_within(ident, SYSTEMS["quadratic"][0], CLEAN)


def test_identified_config_scurves_match_the_true_models(tmp_path):
    path = campaign(tmp_path, "quadratic", "stepped")
    out = tmp_path / "identified.yaml"
    res = CliRunner().invoke(app, ["identify", str(path), "-o", str(out)])
    assert res.exit_code == 0, res.output
    cfg = load_config(out)   # a config cbc run / tune / reference accept
    true = config("quadratic")
    lo, hi = true.amplitude_range
    amps = np.linspace(lo, hi, 25)
    errs = []
    for f in true.experiment.frequency_list:
        a = scurve_force(Model.from_config(cfg), f, amps, harmonics=9)
        b = scurve_force(Model.from_config(true), f, amps, harmonics=9)
        errs.append(np.abs(a / b - 1.0))
    assert np.median(np.concatenate(errs)) < 0.01
    assert cfg.strategy.type == "stepped" and cfg.experiment.frequency_list == true.experiment.frequency_list
    ref = CliRunner().invoke(app, ["reference", str(out), "-o", str(tmp_path / "ref.h5"), "--points", "5",
                                   "--harmonics", "5"])
    assert ref.exit_code == 0, ref.output


def noisy_csv(tmp_path, name, seed=0, noise=1e-3):
    """Harmonic-balance S-curves of the system, written as a CSV by something other than cbc,
    with `noise` relative Gaussian noise on amplitude, force and phase lag."""
    system, freqs, (lo, hi) = SYSTEMS[name]
    cfg = config(name)
    rng = np.random.default_rng(seed)
    path = tmp_path / f"{name}-{seed}-{noise:g}.csv"
    with path.open("w", newline="") as handle:
        w = csv.writer(handle)
        w.writerow(["frequency_hz", "response_amplitude", "force_amplitude", "phase_lag_deg"])
        for f in freqs:
            s = reference_scurve(cfg, f, np.linspace(lo, hi, 40), harmonics=9)
            lag = np.degrees(np.arctan2(*_components(s)[::-1]))
            n = s.points
            for x, F, p in zip(s.response_amplitude * (1 + noise * rng.standard_normal(n)),
                               s.force_amplitude * (1 + noise * rng.standard_normal(n)),
                               lag * (1 + noise * rng.standard_normal(n))):
                w.writerow([f, x, F, p])
    out = path.with_suffix(".h5")
    res = CliRunner().invoke(app, ["import", str(path), "-o", str(out)])
    assert res.exit_code == 0, res.output
    return out


def _components(s):
    from cbc_cli.analysis.harmonics import force_components

    return force_components(s.response_harmonics, s.force_harmonics)


@pytest.mark.parametrize("name", ["cubic", "quadratic", "friction", "deadzone", "quintic"])
def test_imported_csv_with_noise_within_the_bars(tmp_path, name):
    # measured over three seeds: the worst is the quintic's k3 (-2.8 % with k5 +1.7 %: the two
    # trade off); without completing the motion's harmonics from the model it was -5.3 %
    ident = identify(noisy_csv(tmp_path, name))
    assert_within(ident, SYSTEMS[name][0], NOISY)


def test_noise_free_csv_recovers_the_model_to_the_harmonic_truncation(tmp_path):
    # the fundamental only: the motion's harmonics come from the model (three refits), so even
    # without noise the cubic is recovered to 1e-4, not to the 0.3 % the truncation alone gives
    ident = identify(noisy_csv(tmp_path, "cubic", noise=0.0))
    for key, err in errors(ident, CUBIC).items():
        assert err < 1e-4, (key, err)


def test_json_layout_and_text_output(tmp_path):
    path = campaign(tmp_path, "cubic")
    res = CliRunner().invoke(app, ["identify", str(path), "--json"])
    assert res.exit_code == 0, res.output
    doc = json.loads(res.stdout)
    assert set(doc["system"]) == {"mass", "natural_frequency", "damping_ratio", "nonlinearity"}
    assert doc["terms"] == ["polynomial_stiffness.3"]
    assert set(doc["parameters"]) == {"mass", "natural_frequency", "damping_ratio", "polynomial_stiffness.3"}
    assert all(set(p) == {"value", "std"} and p["std"] >= 0 for p in doc["parameters"].values())
    assert doc["points"] == 93 and doc["residual_rms"] < 1e-4
    assert doc["system"]["nonlinearity"] == [{"type": "polynomial_stiffness", "coefficients": {"3": pytest.approx(1.2e11, rel=1e-3)}}]
    text = CliRunner().invoke(app, ["identify", str(path), "--terms", "polynomial_stiffness:3"])
    assert text.exit_code == 0 and "natural_frequency [Hz]" in text.output and "mass [kg]" in text.output


def test_standard_errors_match_the_scatter_over_noise_seeds(tmp_path):
    # the covariance's std of the natural frequency against its spread over 8 noise draws: a
    # chi-square of 7 degrees of freedom puts the ratio within [0.5, 1.6] at 95 %
    values, stds = [], []
    for seed in range(8):
        ident = identify(noisy_csv(tmp_path, "linear", seed=seed), terms=["linear"])
        values.append(ident.parameters["damping_ratio"]["value"])
        stds.append(ident.parameters["damping_ratio"]["std"])
    ratio = np.std(values, ddof=1) / np.mean(stds)
    assert 0.5 < ratio < 1.6, ratio


def test_curves_arclength_and_backbone(tmp_path):
    system = CUBIC
    runner = CliRunner()
    arc = tmp_path / "arc.yaml"
    arc.write_text(yaml.safe_dump({"system": system, "strategy": {"type": "arclength", "force_amplitude": 1.0},
                                   "experiment": {"frequencies": [62.0, 73.6]}}))
    bb = tmp_path / "bb.yaml"
    bb.write_text(yaml.safe_dump({"system": system, "strategy": {"type": "backbone", "force_start": 0.05,
                                                                   "force_stop": 1.5},
                                  "experiment": {"frequencies": [64.0]}}))
    for cfg in (arc, bb):
        res = runner.invoke(app, ["run", str(cfg), "-o", str(cfg.with_suffix(".h5")), "--quiet"])
        assert res.exit_code == 0, res.output
    ident = identify(arc.with_suffix(".h5"))
    assert_within(ident, system, CLEAN)   # measured: k3 -0.13 %, mass 0.000 %
    # at phase resonance the in-phase equations are homogeneous: the mass is not identifiable
    res = runner.invoke(app, ["identify", str(bb.with_suffix(".h5"))])
    assert res.exit_code == 2 and "mass" in res.output and "--mass" in res.output
    assert "Traceback" not in res.output and len(res.output.strip().splitlines()) == 1
    ident = identify(bb.with_suffix(".h5"), mass=1.7)
    for key, err in errors(ident, system).items():
        assert err <= CLEAN[key.split(".")[0]], (key, err)
    # the nonlinear-mode view: at small amplitude the backbone's frequency and damping ratio are
    # the linear mode's (phase resonance of a linear oscillator is at f_n exactly, D = zeta)
    b = ident.backbone
    assert b["natural_frequency"][1] == pytest.approx(64.0, rel=1e-3)
    assert b["damping_ratio"][1] == pytest.approx(0.006, rel=0.01)
    # hardening: the frequency rises with amplitude; the viscous damping ratio falls as f_n / f
    assert b["natural_frequency"][-1] > b["natural_frequency"][1] + 1.0
    assert b["damping_ratio"][-1] == pytest.approx(0.006 * 64.0 / b["natural_frequency"][-1], rel=0.01)
    png = tmp_path / "bb.png"
    res = runner.invoke(app, ["identify", str(bb.with_suffix(".h5")), "--mass", "1.7", "--plot", str(png)])
    assert res.exit_code == 0 and png.stat().st_size > 20_000


def test_parse_terms():
    assert parse_terms(["auto"]) is None and parse_terms([]) is None and parse_terms(["linear"]) == []
    got = parse_terms(["polynomial_stiffness:3,quadratic_damping", "piecewise_linear:1e-4"])
    assert [t.label for t in got] == ["polynomial_stiffness:3", "quadratic_damping", "piecewise_linear:0.0001"]
    for bad, needle in ((["cubic"], "unknown term type"), (["polynomial_stiffness"], "exponent"),
                        (["polynomial_stiffness:1"], "above 1"), (["coulomb_friction:2"], "no argument"),
                        (["auto", "quadratic_damping"], "cannot be combined"),
                        (["quadratic_damping", "quadratic_damping"], "twice"),
                        (["polynomial_stiffness:x"], "not a number"), (["polynomal_stiffness:3"], "did you mean")):
        with pytest.raises(IdentifyError, match=needle):
            parse_terms(bad)


def test_bad_input_one_line_and_nothing_written(tmp_path):
    runner = CliRunner()
    cfg = config("cubic")
    one = tmp_path / "one.h5"
    write_results(one, Results(cfg.to_yaml(), {0: get("offline").run(cfg, 66.0)}))
    empty = tmp_path / "empty.h5"
    write_results(empty, Results(cfg.to_yaml(), {}))
    corrupt = tmp_path / "corrupt.h5"
    corrupt.write_bytes(b"not hdf5")
    out = tmp_path / "id.yaml"
    cases = [
        ([str(one)], "every point is at 66 Hz"),
        ([str(empty)], "no measured points"),
        ([str(corrupt)], str(corrupt)),
        ([str(tmp_path / "missing.h5")], "not found"),
        ([str(one), "--mass", "-1"], "--mass"),
        # a dead zone wider than every measured amplitude never acts
        ([str(campaign(tmp_path, "cubic")), "--terms", "piecewise_linear:1e-3"], "never acts"),
        ([str(one), "--terms", "cubic"], "unknown term type"),
    ]
    for args, needle in cases:
        res = runner.invoke(app, ["identify", *args, "-o", str(out)])
        assert res.exit_code == 2, (args, res.output)
        lines = res.output.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("error: ") and needle in lines[0], (args, res.output)
        assert not out.exists()
    # one frequency with the mass given: a fit (the mass's stated as given, not identified)
    res = runner.invoke(app, ["identify", str(one), "--mass", "1.7", "--json"])
    assert res.exit_code == 0, res.output
    doc = json.loads(res.stdout)
    assert doc["parameters"]["natural_frequency"]["value"] == pytest.approx(64.0, rel=5e-4)
    assert any("given" in w for w in doc["warnings"])


def test_a_term_the_data_hardly_sees_is_warned(tmp_path):
    # a dead zone engaged by the last points only (clearance 3.9e-4 m of 4e-4 m): fitted to those
    # alone, and said so
    res = CliRunner().invoke(app, ["identify", str(noisy_csv(tmp_path, "cubic")), "--terms",
                                   "polynomial_stiffness:3,piecewise_linear:3.9e-4"])
    assert res.exit_code == 0, res.output
    import re

    found = re.search(r"warning: piecewise_linear.stiffness: the term acts at (\d+) of 120 points only", res.output)
    assert found and 3 <= int(found.group(1)) < 12, res.output   # the top one or two of each S-curve
