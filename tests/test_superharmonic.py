"""Secondary resonances: the 3:1 superharmonic resonance of a Duffing by a phase-locked loop on
the response's third harmonic (strategy.harmonic), its FRC and its backbone, against the model's
harmonic balance at 15 harmonics (reference.harmonic_balance), which is independent of the rig."""

import math

import numpy as np
import pytest
from typer.testing import CliRunner

from cbc_cli.analysis.harmonics import harmonic_amplitude, harmonic_phase_lag_deg, phase_lag_deg
from cbc_cli.cli import app
from cbc_cli.config import ConfigError, load_config, parse_config
from cbc_cli.reference.harmonic_balance import Model, frc, harmonic_backbone
from cbc_cli.reference.scoring import subharmonic_errors, superharmonic_backbone_errors, superharmonic_frc_errors
from tests.helpers import CONFIGS

runner = CliRunner()
K = 3


@pytest.fixture(scope="module")
def frc_run(tmp_path_factory):
    """configs/duffing-superharmonic.yaml by `cbc run` (81 points, about 1 s warm)."""
    out = tmp_path_factory.mktemp("sup") / "sup.h5"
    res = runner.invoke(app, ["run", str(CONFIGS / "duffing-superharmonic.yaml"), "-o", str(out)])
    assert res.exit_code == 0, res.output
    from cbc_cli.store import read_curves

    return load_config(CONFIGS / "duffing-superharmonic.yaml"), read_curves(out)["frc/0"], out, res.output


@pytest.fixture(scope="module")
def backbone_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("supbb") / "bb.h5"
    res = runner.invoke(app, ["run", str(CONFIGS / "duffing-superharmonic-backbone.yaml"), "-o", str(out)])
    assert res.exit_code == 0, res.output
    from cbc_cli.store import read_curves

    return load_config(CONFIGS / "duffing-superharmonic-backbone.yaml"), read_curves(out)["backbone"], out


# ----------------------------------------------------------------------------- the phase convention


def test_the_harmonic_lag_is_the_closed_form_of_a_signal_and_the_kernel_agrees():
    """x = sum A_j sin(j theta - phi_j) against f = F sin(theta - psi): harmonic k's lag behind k
    times the force's phase is phi_k - k psi (mod 360), by least squares on sampled signals; the
    kernel's per-sample detector (kernels.pll.harmonic_lag) gives the same angle (numba vs numpy)."""
    from cbc_cli.kernels.pll import harmonic_lag

    theta = np.linspace(0.0, 2 * math.pi, 400, endpoint=False)
    rng = np.random.default_rng(3)
    H = 5
    basis = np.column_stack([np.ones_like(theta)] + [g(j * theta) for j in range(1, H + 1) for g in (np.sin, np.cos)])
    for _ in range(20):
        amps, phis, psi = rng.uniform(0.1, 2.0, H), rng.uniform(-math.pi, math.pi, H), rng.uniform(-math.pi, math.pi)
        x = sum(amps[j - 1] * np.sin(j * theta - phis[j - 1]) for j in range(1, H + 1))
        f = 3.0 * np.sin(theta - psi)
        cx, cf = (np.linalg.lstsq(basis, s, rcond=None)[0] for s in (x, f))
        for k in range(1, H + 1):
            want = math.degrees(math.remainder(phis[k - 1] - k * psi, 2 * math.pi))
            got = float(harmonic_phase_lag_deg(cx, cf, k))
            assert abs(math.remainder(math.radians(got - want), 2 * math.pi)) < 1e-9
            assert abs(math.remainder(harmonic_lag(cx, cf, k) - math.radians(got), 2 * math.pi)) < 1e-12
            assert harmonic_amplitude(cx, k) == pytest.approx(amps[k - 1], rel=1e-9)
        assert float(harmonic_phase_lag_deg(cx, cf, 1)) == pytest.approx(float(phase_lag_deg(cx, cf)), abs=1e-9)


# ----------------------------------------------------------------------------- the model's side


def test_the_models_superharmonic_backbone_is_its_frcs_peak_and_converged_in_harmonics():
    """harmonic_backbone at 14 N: phi_3 = 90 deg exactly, on the FRC (its forcing 14 N), at the
    frequency of the FRC's X_3 peak within 1e-4 (the phase resonance and the amplitude peak of a
    superharmonic coincide to a few 1e-5 on a Duffing, refined here by a parabola through the
    finely traced FRC's top points), and 9 and 15 harmonics agree to 1e-6."""
    cfg = load_config(CONFIGS / "duffing-superharmonic.yaml")
    model = Model.from_config(cfg)
    bb15 = harmonic_backbone(model, [14.0], 30.0, K, harmonics=15)
    bb9 = harmonic_backbone(model, [14.0], 30.0, K, harmonics=9)
    assert bb15.frequency_hz[0] == pytest.approx(bb9.frequency_hz[0], rel=1e-6)
    x3 = harmonic_amplitude(bb15.response_harmonics, K)[0]
    assert x3 == pytest.approx(harmonic_amplitude(bb9.response_harmonics, K)[0], rel=1e-6)
    assert bb15.force_amplitude[0] == pytest.approx(14.0, rel=1e-9)
    assert harmonic_phase_lag_deg(bb15.response_harmonics, bb15.force_harmonics, K)[0] == pytest.approx(90.0, abs=1e-6)
    curve = frc(model, 14.0, (10.05, 10.15), harmonics=15, stability=False, max_step=0.005)
    a = harmonic_amplitude(curve.response_harmonics, K)
    j = int(np.argmax(a))
    top = np.polyfit(curve.frequency_hz[j - 2:j + 3], a[j - 2:j + 3], 2)
    peak = -top[1] / (2 * top[0])
    assert abs(peak / bb15.frequency_hz[0] - 1) < 1e-4
    assert np.polyval(top, peak) == pytest.approx(x3, rel=1e-3)


# ----------------------------------------------------------------------------- the experiment


def test_superharmonic_frc_by_pll_on_the_third_harmonic(frc_run):
    """The issue's bars: |X_3| within 2 % median, 5 % max of the model's at the same frequency; the
    phase resonance (phi_3 = 90 deg) within 0.2 % in frequency; at least 60 points. Measured:
    0.14 / 0.63 %, 0.003 %, 81 points, 20 periods a point."""
    cfg, curve, out, output = frc_run
    assert curve.status == "complete", curve.message
    assert curve.harmonic == K and curve.points >= 60
    err, resonance, model_resonance = superharmonic_frc_errors(cfg, curve)
    assert np.median(err) <= 0.02 and err.max() <= 0.05, (np.median(err), err.max())
    lag = curve.harmonic_phase_lag_deg
    assert lag.min() < 15.0 and lag.max() > 165.0         # through the resonance
    assert abs(resonance / model_resonance - 1) <= 0.002
    # the fundamental is off resonance: its lag stays near zero while phi_3 runs through 160 deg
    assert np.all(np.abs(curve.phase_lag_deg) < 5.0)
    assert "harmonic 3: peak X_3" in output and "phase resonance (phi_3 = 90 deg) at 10.1" in output


def test_superharmonic_results_are_checked(frc_run, backbone_run, tmp_path):
    """The results carry attrs harmonic, subharmonic and the tracked harmonic's datasets, which
    cbc check recomputes from the harmonics (and rejects when they disagree)."""
    import h5py

    _, _, out, _ = frc_run
    res = runner.invoke(app, ["check", str(out)])
    assert res.exit_code == 0, res.output
    with h5py.File(out, "r") as f:
        g = f["frc/0"]
        assert g.attrs["harmonic"] == 3 and g.attrs["subharmonic"] == 1
        np.testing.assert_allclose(g["harmonic_amplitude"][()], harmonic_amplitude(g["response_harmonics"][()], 3))
    res = runner.invoke(app, ["check", str(backbone_run[2])])
    assert res.exit_code == 0, res.output
    import shutil

    bad = tmp_path / "bad.h5"       # (a copy: the module's other tests read the run's file)
    shutil.copy(out, bad)
    with h5py.File(bad, "r+") as f:
        f["frc/0/harmonic_amplitude"][0] *= 1.1
    res = runner.invoke(app, ["check", str(bad)])
    assert res.exit_code != 0 and "harmonic_amplitude" in res.output


def test_superharmonic_backbone_by_pll(backbone_run):
    """phi_3 = 90 deg held from 4 to 30 N: the resonance bends by >= 5 %; |X_3| within 2 % median,
    5 % max, and the frequency within 0.2 %, of the model's backbone at each measured force.
    Measured: 5.9 % bend, X_3 0.03 / 0.9 %, frequency 1e-4 / 1e-3 %, 68 periods a point."""
    cfg, curve, _ = backbone_run
    assert curve.status == "complete", curve.message
    assert curve.frequency_hz.max() / curve.frequency_hz.min() - 1 >= 0.05
    ea, ef = superharmonic_backbone_errors(cfg, curve)
    assert np.median(ea) <= 0.02 and ea.max() <= 0.05, (np.median(ea), ea.max())
    assert ef.max() <= 0.002, ef.max()
    np.testing.assert_allclose(curve.harmonic_phase_lag_deg, 90.0, atol=1.0)   # phase_tolerance 1 deg


def test_the_lock_on_a_harmonic_scales_its_gains_and_drops_the_boost():
    """The k-th harmonic's lag answers the frequency k times as strongly: the design's PI gains are
    the fundamental's over k (the same poles), and no step is boosted."""
    from cbc_cli.strategies.pll import pi_gains, pll_design

    cfg = load_config(CONFIGS / "duffing-superharmonic.yaml")
    d = pll_design(cfg)
    m, c, _ = cfg.system.mode_at(30.0)
    kp, ki = pi_gains(c / (2 * m), cfg.lms_step, 1.0 / cfg.experiment.sample_rate)
    assert d["harmonic"] == 3 and d["kp"] == pytest.approx(kp / 3) and d["ki"] == pytest.approx(ki / 3)
    assert d["boost_factor"] == 1.0 and d["boost_periods"] == 0
    assert cfg.strategy.tol_convergence == "auto"   # X_3 spans decades along a curve


# ----------------------------------------------------------------------------- bad input


@pytest.mark.parametrize("change, words", [
    ({"strategy": {"harmonic": 0}}, "strategy.harmonic"),
    ({"strategy": {"harmonic": 9}}, "above experiment.harmonics"),
    ({"strategy": {"type": "stepped", "amplitude_start": 1e-5, "amplitude_stop": 1e-4, "force_amplitude": None,
                   "phase_start": None, "phase_stop": None}}, "only a phase-locked loop"),
])
def test_bad_harmonic_is_one_line(tmp_path, change, words):
    import yaml

    from cbc_cli.config import safe_load

    data = safe_load((CONFIGS / "duffing-superharmonic.yaml").read_text())
    for section, values in change.items():
        for key, v in values.items():
            if v is None:
                data[section].pop(key, None)
            else:
                data[section][key] = v
    with pytest.raises(ConfigError) as exc:
        parse_config(data)
    assert words in str(exc.value) and "\n" not in str(exc.value).strip()
    path, out = tmp_path / "c.yaml", tmp_path / "c.h5"
    path.write_text(yaml.safe_dump(data))
    res = runner.invoke(app, ["run", str(path), "-o", str(out)])
    assert res.exit_code == 2 and "Traceback" not in res.output and not out.exists()


# ----------------------------------------------------------------------------- the 1:3 subharmonic


@pytest.fixture(scope="module")
def subharmonic_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("sub") / "sub.h5"
    res = runner.invoke(app, ["run", str(CONFIGS / "duffing-subharmonic.yaml"), "-o", str(out)])
    assert res.exit_code == 0, res.output
    from cbc_cli.store import read_curves

    return load_config(CONFIGS / "duffing-subharmonic.yaml"), read_curves(out)["frc/0"], out, res.output


def _model_subharmonic(cfg, harmonics=15, stability=True):
    from cbc_cli.reference.harmonic_balance import subharmonic_branch

    s = cfg.strategy
    return subharmonic_branch(Model.from_config(cfg), s.force_amplitude, (31.0, 35.0), s.subharmonic, 34.5,
                              harmonics=harmonics, max_step=0.1, stability=stability)


def _side(curve, upper: bool):
    """(frequency, base amplitude) of the branch's upper or lower side (about its fold), by frequency."""
    fold = int(np.argmin(curve.frequency_hz))      # the curve runs along one side, round the fold, back
    n = curve.frequency_hz.size
    before, after = np.arange(n) < fold, np.arange(n) > fold
    f = 0.5 * (curve.frequency_hz[fold] + min(curve.frequency_hz[before].max(), curve.frequency_hz[after].max()))
    amp = [np.interp(f, *zip(*sorted(zip(curve.frequency_hz[side], curve.response_amplitude[side]))))
           for side in (before, after)]
    sel = (before if amp[0] > amp[1] else after) if upper else (after if amp[0] > amp[1] else before)
    order = np.argsort(curve.frequency_hz[sel])
    return curve.frequency_hz[sel][order], curve.response_amplitude[sel][order], curve.stable[sel][order]


def test_the_models_subharmonic_branch_converges_and_folds():
    """The model's 1:3 branch: 9 and 15 harmonics of the base frequency agree to 1e-5 on the base
    component at 33 Hz, on both sides, and on the fold's frequency to 1e-6; the upper side is
    stable and the lower unstable (Floquet, sampled and bisected where the label changes); each orbit balances a force on harmonic 3 alone, of
    the amplitude held."""
    from cbc_cli.reference.harmonic_balance import HarmonicBalance

    cfg = load_config(CONFIGS / "duffing-subharmonic.yaml")
    b15, b9 = _model_subharmonic(cfg, stability="sparse"), _model_subharmonic(cfg, harmonics=9, stability=False)
    assert 31.5 < b15.frequency_hz.min() < 31.7
    assert abs(b9.frequency_hz.min() / b15.frequency_hz.min() - 1) < 1e-6
    for upper in (True, False):
        f15, a15, s15 = _side(b15, upper)
        f9, a9, _ = _side(b9, upper)
        assert np.interp(33.0, f15, a15) == pytest.approx(np.interp(33.0, f9, a9), rel=1e-5)
        # stability changes at the fold only (the point at the fold itself may take either label)
        assert np.mean(s15[1:] if upper else ~s15[1:]) == 1.0
    hb = HarmonicBalance(Model.from_config(cfg), 15)
    for j in (0, b15.frequency_hz.size // 2, b15.frequency_hz.size - 1):
        r = hb.residual(b15.response_harmonics[j], 2 * math.pi * b15.frequency_hz[j] / 3)
        assert math.hypot(r[5], r[6]) == pytest.approx(100.0, rel=1e-9)
        assert np.max(np.abs(np.delete(r, [5, 6]))) < 1e-8 * 100.0


def test_subharmonic_branch_reached_from_rest_and_followed(subharmonic_run):
    """The issue's bars: reached from rest, the stable branch followed over >= 15 % of its span
    (the model's stable side from its fold to the end of the window it is traced across, 35 Hz,
    where it is still stable: a hardening Duffing's 1:3 branch goes on above), the base component
    within 2 % median / 5 % max of harmonic balance at the same forcing frequency; the transfer's
    rig time stated. Measured: 29 points from 34.5 to 31.7 Hz (83 % of the stable side's
    31.603-34.982 Hz), 0.012 / 0.37 %, the transfer in 56 s of rig time at its first phase, the
    fold between 31.7 and 31.6 Hz (model: 31.603)."""
    cfg, curve, out, output = subharmonic_run
    assert curve.status == "complete" and curve.subharmonic == 3, curve.message
    err, ref = subharmonic_errors(cfg, curve, (31.0, 35.0))
    fold = ref.frequency_hz.min()
    assert np.median(err) <= 0.02 and err.max() <= 0.05, (np.median(err), err.max())
    span = ref.frequency_hz[ref.stable].max() - fold
    assert (curve.frequency_hz.max() - curve.frequency_hz.min()) >= 0.15 * span
    # it ended at the fold: within one step of the model's
    assert abs(curve.frequency_hz.min() - fold) <= cfg.strategy.frequency_step + 1e-9
    assert "transferred onto the 1:3 subharmonic at 34.5 Hz in" in curve.message
    assert "the subharmonic branch ended between" in curve.message
    # phi_1 modulo 120 deg: the copy named, the lag of every point within (-60, 60]
    assert np.all((curve.harmonic_phase_lag_deg > -60.0) & (curve.harmonic_phase_lag_deg <= 60.0))
    assert "copy " in curve.message and "of 3" in curve.message
    res = runner.invoke(app, ["check", str(out)])
    assert res.exit_code == 0, res.output


def test_a_subharmonic_that_does_not_exist_is_not_reached_and_says_so(tmp_path):
    """Below the branch's threshold (3 N) there is no subharmonic orbit at 34.5 Hz
    (the model's scan finds none): every transfer falls back to the force's own response, and the
    run ends as diverged with the attempts named, one line, the file readable."""
    from cbc_cli.config import safe_load
    from cbc_cli.reference.harmonic_balance import HarmonicBalanceError, subharmonic_branch

    data = safe_load((CONFIGS / "duffing-subharmonic.yaml").read_text())
    data["strategy"]["force_amplitude"] = 3.0
    cfg = parse_config(data)
    with pytest.raises(HarmonicBalanceError):
        subharmonic_branch(Model.from_config(cfg), 3.0, (31.0, 35.0), 3, 34.5, harmonics=9, stability=False)
    import yaml

    path, out = tmp_path / "c.yaml", tmp_path / "c.h5"
    path.write_text(yaml.safe_dump(data))
    res = runner.invoke(app, ["run", str(path), "-o", str(out)])
    assert res.exit_code == 1 and "Traceback" not in res.output
    assert "no transfer onto the 1:3 subharmonic branch at 34.5 Hz" in res.output and "6 attempts" in res.output
    assert runner.invoke(app, ["check", str(out)]).exit_code == 0


@pytest.mark.parametrize("change, words", [
    ({"experiment": {"harmonics": 7}}, "experiment.harmonics: 7 harmonics of the base frequency"),
    ({"experiment": {"sample_rate": 300.0}}, "experiment.sample_rate"),
    ({"strategy": {"harmonic": 3}}, "harmonic must be 1"),
    ({"strategy": {"frequency_stop": 34.5}}, "strategy.frequency_stop"),
])
def test_bad_subharmonic_is_one_line(tmp_path, change, words):
    import yaml

    from cbc_cli.config import safe_load

    data = safe_load((CONFIGS / "duffing-subharmonic.yaml").read_text())
    for section, values in change.items():
        data[section].update(values)
    with pytest.raises(ConfigError) as exc:
        parse_config(data)
    assert words in str(exc.value) and "\n" not in str(exc.value).strip()
    path, out = tmp_path / "c.yaml", tmp_path / "c.h5"
    path.write_text(yaml.safe_dump(data))
    res = runner.invoke(app, ["run", str(path), "-o", str(out)])
    assert res.exit_code == 2 and "Traceback" not in res.output and not out.exists()


def test_tune_predicts_the_superharmonic_locks_wait(frc_run):
    """cbc tune on the superharmonic config rehearses stretches of the curve on harmonic 3 (the
    model's lag phi_3 gives each stretch's frequency): the predicted periods a point within a
    factor 2 of what the whole run took (measured: 28 predicted, 20 taken)."""
    from cbc_cli.design.pll import tune_pll

    cfg, curve, _, _ = frc_run
    report = tune_pll(cfg)
    taken = curve.experiment_time_s * float(np.mean(curve.frequency_hz)) / curve.points
    assert report.design["harmonic"] == 3 and 0.5 <= report.predicted_periods_per_point / taken <= 2.0
    res = runner.invoke(app, ["tune", str(CONFIGS / "duffing-subharmonic.yaml")])
    assert res.exit_code == 2 and "strategy.subharmonic" in res.output and "Traceback" not in res.output


def test_the_live_view_serves_the_tracked_component(frc_run, subharmonic_run):
    """cbc view's data: a lock on harmonic 3 carries its harmonic and X_3 (the page plots it), a
    subharmonic branch its nu; both as the file holds them."""
    from cbc_cli.view.data import FileView

    _, curve, out, _ = frc_run
    c = FileView(out).curves()["frc/0"]
    assert c["harmonic"] == 3 and c["subharmonic"] == 1
    np.testing.assert_allclose(c["harmonic_amplitude"], curve.harmonic_amplitude)
    _, sub, out, _ = subharmonic_run
    c = FileView(out).curves()["frc/0"]
    assert c["subharmonic"] == 3 and len(c["harmonic_amplitude"]) == sub.points
