"""Stability from data (stability:): Floquet multipliers of each measured orbit, estimated on the
rig from the recorded response and force, scored against the model linearised about the same
*measured* orbit (its variational equation over one period, harmonic_balance.floquet_multipliers).

Bars (the issue's): on the ideal one-mode rig every point whose true dominant |mu| is more than
0.01 from 1 labelled right, the dominant |mu| within 0.01 (median) and 0.03 (90th percentile),
>= 90 % of points estimated; the fold by mu -> +1 within one step of the geometric fold; at most
30 extra periods per point on average. The systems are held out (not the shipped beam).
"""

import json
import math
import re
import subprocess
import sys

import numpy as np
import pytest
import yaml
from typer.testing import CliRunner

from cbc_cli.cli import app
from cbc_cli.compare import score_stability
from cbc_cli.config import ConfigError, load_config, parse_config
from cbc_cli.reference.harmonic_balance import Model, floquet_multipliers
from cbc_cli.strategies import get
from cbc_cli.strategies.curves import CURVES

from .helpers import CONFIGS, assert_layout, shared_checker_output

HELD = [
    {"mass": 1.7, "natural_frequency": 64.0, "damping_ratio": 0.006,
     "nonlinearity": [{"type": "polynomial_stiffness", "coefficients": {3: 1.2e11}}]},
    {"mass": 0.8, "natural_frequency": 91.0, "damping_ratio": 0.004,
     "nonlinearity": [{"type": "polynomial_stiffness", "coefficients": {3: 1.0e11}},
                      {"type": "quadratic_damping", "coefficient": 10.0}]},
]


def config(system, strategy="stepped", frequencies=(66.0,), stability=None, top=4e-4, step=2e-5, **experiment):
    data = {"name": "held", "system": system, "controller": {"kp": 0.0, "kd": 400.0},
            "strategy": {"type": strategy, "amplitude_start": 1e-5, "amplitude_stop": top, "amplitude_step": step},
            "experiment": {"frequencies": list(frequencies), **experiment}}
    if stability is not None:
        data["stability"] = stability
    return parse_config(data)


def truth(cfg, run, j, frequency_hz):
    mult = floquet_multipliers(Model.from_config(cfg), run.response_harmonics[j], run.force_harmonics[j],
                               2 * math.pi * frequency_hz)
    return float(np.max(np.abs(mult)))


def geometric_folds(s) -> list:
    """Where the S-curve's force turns as X_f grows (dF_f/dX_f changes sign): point indices."""
    d = np.sign(np.diff(s.force_amplitude))
    return [int(j) + 1 for j in np.nonzero(d[1:] != d[:-1])[0]]


@pytest.fixture(scope="module")
def ideal():
    """Held-out one-mode systems on the ideal rig: stepped and offline S-curves with stability."""
    out = []
    for system, freqs in ((HELD[0], (62.0, 66.0)), (HELD[1], (94.0,))):
        for strategy in ("stepped", "offline"):
            cfg = config(system, strategy, freqs, stability={})
            for f in freqs:
                out.append((cfg, get(strategy).run(cfg, f)))
    return out


def test_ideal_rig_labels_and_moduli_within_the_bars(ideal):
    errors, scored, right, estimated, points = [], 0, 0, 0, 0
    for cfg, s in ideal:
        assert s.status == "complete"
        assert s.floquet_multipliers.shape == (s.points, 2) and s.stable_from_data.dtype == np.int8
        for j in range(s.points):
            true = truth(cfg, s, j, s.frequency_hz)
            label = int(s.stable_from_data[j])
            points += 1
            if label >= 0:
                estimated += 1
                errors.append(abs(float(np.nanmax(np.abs(s.floquet_multipliers[j]))) - true))
            if abs(true - 1.0) > 0.01:
                scored += 1
                right += label == int(true <= 1.0)
    # measured here: 150 points, all estimated, 147 scored and labelled right, median 0.0006, p90 0.003
    assert right == scored and scored > 100
    assert estimated >= 0.9 * points
    assert np.median(errors) < 0.01 and np.percentile(errors, 90) < 0.03


def test_the_fold_by_mu_through_plus_one_within_one_step_of_the_geometric_fold(ideal):
    checked = 0
    for cfg, s in ideal:
        found = [b for b in json.loads(s.bifurcations) if b["type"] == "fold"]
        geometric = geometric_folds(s)
        assert len(found) == len(geometric), (s.frequency_hz, found, geometric)
        for b, g in zip(found, geometric):
            assert min(abs(k - g) for k in b["between"]) <= 1, (b, g)
            checked += 1
        # a fold's multiplier is real and crosses +1: the points either side straddle the unit circle
        for b in found:
            a, c = b["between"]
            assert {int(s.stable_from_data[a]), int(s.stable_from_data[c])} == {0, 1}
    assert checked >= 3


def test_extra_rig_time_per_point_at_most_30_periods():
    # the same S-curve with and without the estimate: 20 periods recorded a point; the next
    # point's wait is not longer for it (measured: 15.5 extra periods a point on average)
    plain = config(HELD[0])
    with_stability = config(HELD[0], stability={})
    a = get("stepped").run(plain, 66.0)
    b = get("stepped").run(with_stability, 66.0)
    assert a.points == b.points
    extra = (b.experiment_time_s - a.experiment_time_s) * 66.0 / b.points
    assert 10.0 < extra <= 30.0, extra


def test_arclength_curve_estimates_and_folds(tmp_path):
    cfg = parse_config({"system": HELD[0], "strategy": {"type": "arclength", "force_amplitude": 1.0},
                        "experiment": {"frequencies": [62.0, 73.6]}, "stability": {}})
    c = CURVES["arclength"]().run(cfg)
    assert c.status == "complete" and c.stable_from_data.shape == (c.points,)
    got = score_stability(Model.from_config(cfg), [c])
    assert got.right == got.scored and got.estimated == got.points and got.error_median < 0.01
    folds = [b for b in json.loads(c.bifurcations) if b["type"] == "fold"]
    assert len(folds) == 2
    # against the curve's geometric folds (the frequency's turns): within a step in frequency
    steps = np.abs(np.diff(c.frequency_hz))
    for b, f in zip(sorted(folds, key=lambda b: -b["value"]), sorted(c.folds["frequency_hz"], reverse=True)):
        assert abs(b["value"] - f) <= steps[max(b["between"][0] - 1, 0):b["between"][1] + 1].max()


def test_swept_and_pll_points_are_not_estimated_with_the_reason():
    cfg = config(HELD[0], "swept", stability={}, top=1.5e-4)
    s = get("swept").run(cfg, 66.0)
    assert (s.stable_from_data == -1).all() and "swept CBC records its points during the ramp" in s.message
    pll = parse_config({"system": HELD[0], "strategy": {"type": "pll", "force_amplitude": 0.5, "phase_start": 30.0,
                                                        "phase_stop": 60.0, "phase_step": 10.0},
                        "experiment": {"frequencies": [63.5]}, "stability": {}})
    c = CURVES["pll"]().run(pll)
    assert c.points and (c.stable_from_data == -1).all() and "no controlled reference to perturb" in c.message


def test_bad_points_get_minus_one_with_the_reason_and_the_run_goes_on():
    # a perturbation far below the sensor's noise: every point -1, said so, the S-curve complete
    cfg = config(HELD[0], stability={"perturbation": 1e-4}, top=1e-4, measurement_noise=1e-7)
    s = get("stepped").run(cfg, 66.0)
    assert s.status == "complete" and s.points == 5
    assert (s.stable_from_data == -1).all() and "too small for the noise" in s.message
    assert np.isnan(s.floquet_multipliers).all()
    # too few samples for the model's coefficients: 4 periods of 30 samples (2 kHz at 66 Hz) for
    # 36 coefficients a state (10 samples each wanted)
    cfg = config(HELD[0], stability={"periods": 4}, top=3e-5, sample_rate=2000.0, harmonics=3)
    s = get("stepped").run(cfg, 66.0)
    assert (s.stable_from_data == -1).all() and "too few for" in s.message


def six_mode_rig(frequency_hz, **strategy):
    cfg = load_config(CONFIGS / "beam-six-modes-rig.yaml")
    data = {**yaml.safe_load(cfg.to_yaml()), "stability": {}}
    data["experiment"]["frequencies"] = [frequency_hz]
    data["strategy"].update(strategy)
    return parse_config(data)


def test_the_structure_receptance_finds_the_six_modes_at_small_amplitude():
    # The one-mode model declines the six-mode beam ((x, v) is not its state); the structure's
    # receptance comes from the five smallest-amplitude points by vector fitting. Against the
    # config's modes: measured within 0.8 % in frequency (mode 1, 6.2 Hz, has 1.5 of its periods in
    # a recording), mode 3's damping ratio -11 %; bars 1.5 % and 25 %.
    from cbc_cli.analysis import floquet

    cfg = six_mode_rig(83.25, amplitude_start=1e-5, amplitude_stop=5e-5)
    recorded = []
    original = floquet.receptance

    def spy(recordings, omega):
        recorded.append(original(recordings, omega))
        return recorded[-1]

    floquet.receptance = spy
    try:
        s = get("stepped").run(cfg, 83.25)
    finally:
        floquet.receptance = original
    assert s.status == "complete" and len(recorded) == 1
    modes = recorded[0].modes()
    for mode in cfg.system.modes:
        f, zeta = min(modes, key=lambda m: abs(m[0] - mode.natural_frequency))
        assert abs(f / mode.natural_frequency - 1) < 0.015, (mode, modes)
        if mode.natural_frequency == 78.3:
            assert abs(zeta / mode.damping_ratio - 1) < 0.25, (mode, zeta)
    assert (s.stable_from_data == 1).all()   # small amplitude: the linear beam, stable


def test_six_mode_rig_extra_rig_time_at_most_30_periods():
    """Issue 36: the six-mode rig with vibrometer noise and the default stability: {} at most 30
    extra periods a point (measured at 83.25 Hz: 36.4 before, 27.2 now; 82-86 Hz 25.8-27.2, labels
    91 of 94 right). The cause: each period's move of the reference is a step at theta = 0; its
    force's sin(theta) part leaks into a low mode of the structure pinned by kd at the drive point
    (the per-period mean of x rings at ~10 Hz) to first order in nu / w, the cos(theta) part to
    second order; a move along floquet.quiet_direction drives the force in cos(theta) alone."""
    cfg = six_mode_rig(83.25)
    plain = get("stepped").run(cfg.model_copy(update={"stability": None}), 83.25)
    s = get("stepped").run(cfg, 83.25)
    assert plain.points == s.points == 50
    extra = (s.experiment_time_s - plain.experiment_time_s) * 83.25 / s.points
    assert extra <= 30.0, extra


def test_the_quiet_direction_moves_the_force_in_cosine_and_rings_the_low_mode_less():
    """quiet_direction against the PD law written out: the force kp x* + kd v* of a move along it
    has no sin(theta) part; and on the six-mode rig the per-period mean of x 4-8 periods after a
    recording (the ~10 Hz ringing) at least 5 times smaller than after independent sine and cosine
    moves of the same rms (measured 10x: 1.2e-7 against 1.2e-6 m; the same point, the same noise)."""
    from cbc_cli.analysis import floquet
    from cbc_cli.rig import MODE_LMS
    from cbc_cli.rig.simulated import SimulatedRig

    for kp, kd, w in ((0.0, 400.0, 523.0), (2.0e4, 150.0, 300.0), (-5.0e3, 10.0, 2000.0)):
        a, b = floquet.quiet_direction(kp, kd, w)
        assert math.hypot(a, b) == pytest.approx(1.0)
        # x* = a sin + b cos, v* = w (a cos - b sin): the force's sine coefficient
        assert kp * a - kd * w * b == pytest.approx(0.0, abs=1e-9 * (abs(kp) + kd * w))
    rng = np.random.default_rng(0)
    moves = floquet.perturbations(rng, 20000, 1.0, direction=(0.6, 0.8), across=0.2)
    # the rms over a period of a sin + b cos, sqrt((a^2 + b^2) / 2), is the amplitude asked for
    assert np.sqrt(np.mean(np.sum(moves ** 2, axis=1) / 2)) == pytest.approx(1.0, rel=0.02)
    cfg = six_mode_rig(83.25)

    def ringing(direction, across, size=0.02 * 2e-4):
        rig = SimulatedRig(cfg, 83.25)
        rig.seed(1)
        rig.reference[0] = 2e-4
        rig.tolerance = 0.0
        rig.run(MODE_LMS, 400)
        pert = floquet.perturbations(np.random.default_rng(2), 20, size, direction=direction, across=across)
        rig.record(MODE_LMS, pert)
        return rig.run(MODE_LMS, 8).x[4:, 0].copy()    # the per-period mean of x

    still = ringing(None, 1.0, size=0.0)                 # the same point and noise, not moved
    quiet = floquet.quiet_direction(cfg.controller.kp, cfg.controller.kd, 2 * math.pi * 83.25)
    along = np.abs(ringing(quiet, 0.0) - still).max()
    independent = np.abs(ringing(None, 1.0) - still).max()
    assert independent >= 5.0 * along, (independent, along)


def test_six_mode_rig_with_vibrometer_noise_labels_right():
    # The six-mode bar: the shipped six-mode rig (vibrometer noise 1e-8 m and 1e-5 m/s, a
    # 16-bit ADC, a sample of delay, the amplifier) at 83.25 Hz. The stable points' dominant
    # multiplier is mode 1's (6.2 Hz: |mu| = 0.996, within 0.01 of 1, not scored); the 16 scored are
    # the unstable ones between the folds. Measured: 50 of 50 estimated, 15 of 16 right (the wrong
    # one at true |mu| 1.025, beside the upper fold), |mu| error 0.0049 median, 0.0095 p90.
    cfg = six_mode_rig(83.25)
    s = get("stepped").run(cfg, 83.25)
    got = score_stability(Model.from_config(cfg), [s])
    assert s.status == "complete" and got.estimated == s.points
    assert got.scored >= 10 and got.right >= 0.9 * got.scored, got
    assert got.error_median < 0.01 and got.error_p90 < 0.03
    assert s.floquet_multipliers.shape[1] > 2     # the structure's modes, each with its pair


@pytest.mark.slow
def test_six_mode_rig_at_more_frequencies():
    # 82, 84 and 85 Hz (measured: 20/20, 18/19 at 85 Hz; medians 0.0014-0.0019)
    scored = right = 0
    for f in (82.0, 84.0, 85.0):
        cfg = six_mode_rig(f)
        s = get("stepped").run(cfg, f)
        got = score_stability(Model.from_config(cfg), [s])
        scored, right = scored + got.scored, right + got.right
        assert got.estimated == s.points and got.error_median < 0.01
    assert right >= 0.9 * scored, (right, scored)


def test_config_and_layout(tmp_path):
    for bad, needle in (({"perturbation": 0.0}, "stability.perturbation"), ({"periods": 2}, "stability.periods"),
                        ({"order": 4}, "stability.order")):
        with pytest.raises(ConfigError, match=needle):
            config(HELD[0], stability=bad)
    path = tmp_path / "held.yaml"
    cfg = config(HELD[0], stability={})
    path.write_text(cfg.to_yaml())
    out = tmp_path / "held.h5"
    runner = CliRunner()
    res = runner.invoke(app, ["run", str(path), "-o", str(out), "--quiet"])
    assert res.exit_code == 0, res.output
    assert re.search(r"stability from data: \d+ of 20 unstable, 20 estimated; fold at point", res.output), res.output
    assert_layout(out)
    code, text = shared_checker_output(out)
    assert code == 0, text
    score = runner.invoke(app, ["reference", str(path), "--score", str(out)])
    assert score.exit_code == 0 and re.search(r"labels right at (\d+) of \1 ", score.output), score.output
    png = tmp_path / "held.png"
    assert runner.invoke(app, ["plot", str(out), "-o", str(png)]).exit_code == 0 and png.stat().st_size > 10_000
    plain = tmp_path / "plain.h5"
    write = runner.invoke(app, ["run", str(path), "-o", str(plain), "--quiet"])
    assert write.exit_code == 0
    nothing = runner.invoke(app, ["reference", str(CONFIGS / "beam-cubic-stepped.yaml"), "--score",
                                  str(tmp_path / "missing.h5")])
    assert nothing.exit_code == 2 and nothing.output.startswith("error: ")


def test_through_the_target(tmp_path):
    """The same estimate on a protocol-v3 target (cbc target serve at 5x real time): the rig
    seam's record() over the stream."""
    cfg = config(HELD[0], stability={}, step=4e-5)
    path = tmp_path / "held.yaml"
    path.write_text(cfg.to_yaml())
    server = subprocess.Popen([sys.executable, "-m", "cbc_cli.cli", "target", "serve", str(path), "--port", "0",
                               "--pace", "5"], stdout=subprocess.PIPE, text=True)
    try:
        port = int(re.search(r":(\d+) ", server.stdout.readline()).group(1))
        out = tmp_path / "remote.h5"
        res = CliRunner().invoke(app, ["run", str(path), "--target", f"127.0.0.1:{port}", "-o", str(out), "--quiet"])
        assert res.exit_code == 0, res.output
    finally:
        server.terminate()
        server.wait(10)
    from cbc_cli.store import read_results

    s = read_results(out).scurves[0]
    got = score_stability(Model.from_config(cfg), [s])
    assert got.estimated == got.points and got.right == got.scored and got.error_median < 0.01, got
