"""Rig realism: six-mode beam, sensor noise and quantisation, delay, saturation, noise floor."""

import numpy as np
import pytest
import yaml
from typer.testing import CliRunner

from cbc_cli.cli import app
from cbc_cli.config import load_config, parse_config
from cbc_cli.reference.harmonic_balance import Model, frc, scurve
from cbc_cli.results import SCurve
from cbc_cli.strategies import get

from .helpers import BEAM_SYSTEM, CONFIGS, beam_config

F = 83.25


def six_mode_config(**changes):
    cfg = load_config(CONFIGS / "beam-six-modes-stepped.yaml")
    if changes:
        cfg = cfg.with_strategy(cfg.strategy.type, **changes)
    return cfg


def force_error(config, s, harmonics=9):
    ref = scurve(Model.from_config(config), s.frequency_hz, s.response_amplitude, harmonics=harmonics)
    return np.abs(s.force_amplitude / ref.force_amplitude - 1), ref


def unstable(config, s):
    """Points where the model's S-curve falls (dF/dX < 0): open-loop unstable."""
    model = Model.from_config(config)
    up = scurve(model, s.frequency_hz, s.response_amplitude * (1 + 1e-4)).force_amplitude
    down = scurve(model, s.frequency_hz, s.response_amplitude * (1 - 1e-4)).force_amplitude
    return up < down


def test_one_mode_modal_config_is_the_single_mode_bit_for_bit():
    single = beam_config("stepped")
    modal_system = {"modes": [{"natural_frequency": 78.3, "damping_ratio": 0.0035, "modal_mass": 1.0}],
                    "nonlinearity": BEAM_SYSTEM["nonlinearity"]}
    modal = beam_config("stepped", system=modal_system)
    a = get("stepped").run(single, F)
    b = get("stepped").run(modal, F)
    for name in SCurve.dataset_names():
        x, y = getattr(a, name), getattr(b, name)
        if x is not None:
            assert np.array_equal(x, y), name


@pytest.mark.parametrize("strategy, system", [("stepped", "cubic"), ("offline", "cubic"), ("swept", "cubic"),
                                              ("uncorrected", "cubic"), ("stepped", "quadratic-cubic")])
def test_ideal_rig_kernels_are_the_general_kernel(strategy, system, monkeypatch):
    # the ideal one-mode rig runs a kernel compiled without the hardware's branches and the
    # modal integrator: the same arithmetic in the same order as the general kernel, so every
    # dataset to the bit. A lone k3 x^3 is evaluated without the polynomial's loop, which lets the
    # compiler group the fast-math sums differently: the same orbits to rounding (the loop is
    # attracting, so a last-bit difference stays one: 1e-12 of the largest response [m] or force
    # [N], whichever the dataset is made of; the Fig. 10 indicator and max|F_nf| are small
    # differences of those, so their rounding is that of the coefficients)
    from cbc_cli.kernels import loop
    from cbc_cli.rig import SimulatedRig

    sys_ = BEAM_SYSTEM if system == "cubic" else {
        **BEAM_SYSTEM, "nonlinearity": [{"type": "polynomial_stiffness", "coefficients": {2: 2e7, 3: 3.0e11}}]}
    cfg = beam_config(strategy, system=sys_, **({"sweep_rate": 3e-5} if strategy == "swept" else {}))
    fast_kernel = loop.advance_ideal_cubic if system == "cubic" else loop.advance_ideal
    assert SimulatedRig(cfg, F)._advance is fast_kernel
    fast = get(strategy).run(cfg, F)
    monkeypatch.setattr(loop, "is_ideal", lambda *args: False)
    assert SimulatedRig(cfg, F)._advance is loop.advance
    general = get(strategy).run(cfg, F)
    assert fast.points > 10 and fast.status == "complete"
    pairs = [(getattr(fast, n), getattr(general, n), n) for n in SCurve.dataset_names()]
    pairs.append((fast.history.response_amplitude, general.history.response_amplitude, "history"))
    for x, y, name in pairs:
        if x is None:
            continue
        if system == "cubic":
            scale = fast.force_amplitude.max() if name.startswith(("force", "invasiveness")) else (
                fast.response_amplitude.max())
            assert np.allclose(x, y, rtol=1e-12, atol=1e-12 * scale, equal_nan=True), name
        else:
            assert np.array_equal(x, y, equal_nan=True), name


def test_hardware_or_modes_select_the_general_kernel():
    from cbc_cli.kernels import loop
    from cbc_cli.rig import SimulatedRig

    ideal = beam_config("stepped")
    cases = {"six modes": six_mode_config(), "noise": beam_config("stepped", experiment={"measurement_noise": 1e-8}),
             "delay": ideal.model_copy(update={"rig": ideal.rig.model_copy(update={"delay_samples": 1})}),
             "amplifier": ideal.model_copy(update={"rig": ideal.rig.model_copy(
                 update={"amplifier_gain": 10.0, "voltage_limit": 5.0})})}
    assert SimulatedRig(ideal, F)._advance is loop.advance_ideal_cubic
    for what, cfg in cases.items():
        assert SimulatedRig(cfg, F)._advance is loop.advance, what


@pytest.fixture(scope="module")
def six_mode_run():
    cfg = six_mode_config()
    return cfg, get("stepped").run(cfg, F)


def test_six_mode_stepped_matches_six_mode_harmonic_balance(six_mode_run):
    cfg, s = six_mode_run
    assert s.status == "complete" and s.points == 50
    err, _ = force_error(cfg, s)
    assert np.median(err) < 0.01  # the bound; measured 0.46 %
    assert unstable(cfg, s).sum() >= 5


def test_modal_interaction_is_visible_against_the_single_mode_model(six_mode_run):
    # the other five modes add residual flexibility at 83 Hz: the single-mode model of mode 3
    # misplaces the S-curve by several percent (measured: 5.3 % median, 28 % max)
    cfg, s = six_mode_run
    single = beam_config("stepped")
    err_single, _ = force_error(single, s)
    err_six, _ = force_error(cfg, s)
    assert np.median(err_single) > 0.03
    assert np.median(err_single) > 5 * np.median(err_six)


@pytest.mark.slow   # 17 s: make bench runs it (make test keeps under 10 minutes on a cold cache)
def test_six_mode_frc_has_folds_and_floquet_stability():
    model = Model.from_config(six_mode_config())
    curve = frc(model, 1.0, (80.0, 90.0), harmonics=5)
    d = np.diff(curve.frequency_hz)
    turns = np.nonzero(np.sign(d[1:]) != np.sign(d[:-1]))[0] + 1
    assert len(turns) == 2
    assert curve.stable[: turns[0] - 1].all() and curve.stable[turns[1] + 2:].all()
    assert not curve.stable[turns[0] + 2: turns[1] - 1].any()


@pytest.mark.parametrize("strategy", ["stepped", "offline"])
def test_vibrometer_noise_keeps_unstable_branch_points_accurate(strategy):
    # displacement noise 1e-8 m (a laser vibrometer): the steady-state floor (~1e-9 m) stays
    # far below tol_convergence, and the unstable-branch points stay within 2 % (median)
    cfg = beam_config(strategy, experiment={"measurement_noise": 1e-8, "seed": 2})
    s = get(strategy).run(cfg, F, seed=2)
    assert s.status == "complete" and s.converged.all()
    err, _ = force_error(cfg, s)
    mid = unstable(cfg, s)
    assert mid.sum() >= 5
    assert np.median(err[mid]) < 0.02


def run_cli(tmp_path, cfg, name):
    path = tmp_path / f"{name}.yaml"
    path.write_text(cfg.to_yaml())
    out = tmp_path / f"{name}.h5"
    res = CliRunner().invoke(app, ["run", str(path), "-o", str(out), "--workers", "1"])
    from cbc_cli.store import read_results

    return res, read_results(out).scurves[0] if out.exists() else None


def test_noise_above_tolerance_warns_and_auto_tolerance_converges(tmp_path):
    # noise 5e-6 m puts the indicator's floor (~6e-7 m) above tol_convergence = 2e-7 m: each
    # wait runs out its budget; the run warns instead of hanging, and 'auto' converges
    noisy = beam_config("stepped", amplitude_stop=1e-4, experiment={"measurement_noise": 5e-6, "seed": 4})
    res, s = run_cli(tmp_path, noisy, "noisy")
    assert res.exit_code == 0, res.output
    assert "below the noise floor" in res.output
    assert (s.converged == 0).sum() >= 5
    auto = noisy.with_strategy("stepped", tol_convergence="auto")
    res2, s2 = run_cli(tmp_path, auto, "auto")
    assert res2.exit_code == 0 and "below the noise floor" not in res2.output
    assert s2.converged.all()
    assert s2.experiment_time_s < 0.2 * s.experiment_time_s
    err, _ = force_error(auto, s2)
    assert np.median(err) < 0.05


def curve_change(reference: SCurve, other: SCurve):
    """|F_other(X) / F_reference(X) - 1| at the other curve's X_f (reference interpolated)."""
    f_ref = np.interp(other.response_amplitude, reference.response_amplitude, reference.force_amplitude)
    inside = (other.response_amplitude >= reference.response_amplitude[0]) & (
        other.response_amplitude <= reference.response_amplitude[-1])
    return np.abs(other.force_amplitude[inside] / f_ref[inside] - 1)


@pytest.fixture(scope="module")
def ideal_curve():
    return get("stepped").run(beam_config("stepped"), F)


@pytest.mark.parametrize("rig", [{"delay_samples": 1},
                                 {"adc_bits": 16, "displacement_range": 1e-3, "velocity_range": 1.0}])
def test_one_sample_delay_and_16_bit_adc_change_the_scurve_little(ideal_curve, rig):
    cfg = parse_config({**yaml.safe_load(beam_config("stepped").to_yaml()), "rig": rig})
    s = get("stepped").run(cfg, F)
    assert s.status == "complete"
    change = curve_change(ideal_curve, s)
    print(rig, f"median change {np.median(change):.2e}, max {change.max():.2e}")
    assert np.median(change) < 0.005


def test_saturation_is_detected_and_reported(tmp_path):
    # 160 N/V (the paper's shaker) and a 20 mV limit: 3.2 N, below the 11 N the S-curve needs
    cfg = parse_config({**yaml.safe_load(beam_config("stepped").to_yaml()),
                        "rig": {"amplifier_gain": 160.0, "voltage_limit": 0.02}})
    res, s = run_cli(tmp_path, cfg, "sat")
    assert s.saturated.sum() > 0
    assert np.all(s.saturated[s.force_amplitude < 2.0] == 0)  # no clipping while the force is small
    assert "amplifier saturated on" in res.output


def test_offline_is_the_slowest_strategy_on_the_six_mode_rig():
    # on the noise-free single mode, swept at the paper's rate is slowest (its ramp, 12.4 s, is
    # longer than offline's 10.7 s of waits); with six modes and rig hardware the corrections
    # converge slower and offline is the slowest, as on the paper's rig (Table 4)
    from cbc_cli.compare import run_strategy

    cfg = load_config(CONFIGS / "beam-six-modes-rig.yaml")
    times = {name: run_strategy(cfg, name)[0][0].experiment_time_s
             for name in ("offline", "stepped", "swept", "uncorrected")}
    assert times["offline"] == max(times.values())
    assert times["offline"] > 1.3 * times["swept"]


@pytest.fixture(scope="module")
def six_mode_sweeps():
    from cbc_cli.reference.sweeps import sweeps_up_down

    cfg = six_mode_config()
    return sweeps_up_down(cfg, 1.0, span=(76.0, 91.0)), frc(Model.from_config(cfg), 1.0, (76.0, 91.0), harmonics=7,
                                                            stability=False)   # the branches by the turns only


def test_six_mode_sweeps_jump_at_the_six_mode_folds(six_mode_sweeps):
    # the same reading as the single-mode sweeps (tests/test_strategies.py): the up-sweep
    # drops a little past the upper fold with the fold's amplitude, the down-sweep jumps up
    # at the lower fold; the other modes move both folds (83.9 and 80.1 Hz here)
    from .test_strategies import branches

    (up, down), ref = six_mode_sweeps
    (fu, xu), _, (fl, xl) = branches(ref)
    a = up.response_amplitude
    peak = np.maximum.accumulate(a)
    j = int(np.nonzero(a < 0.5 * peak)[0][0])
    assert up.frequency_hz[j] == pytest.approx(fu[-1], abs=0.5)
    assert peak[j] == pytest.approx(xu[-1], rel=0.03)
    d = down.response_amplitude
    rise = d[100:] / d[:-100]
    k = int(np.argmax(rise))
    assert rise[k] > 1.5
    assert down.frequency_hz[k] == pytest.approx(fl[0], abs=0.5)
    # away from the folds a 0.1 Hz/s sweep is quasi-steady: on the model's stable branch
    for sweep, (fb, xb), f0 in ((up, (fl, xl), 90.0), (down, (fu, xu), 77.0)):
        order = np.argsort(fb)
        i = int(np.argmin(np.abs(sweep.frequency_hz - f0)))
        assert sweep.response_amplitude[i] == pytest.approx(np.interp(f0, fb[order], xb[order]), rel=0.01)
