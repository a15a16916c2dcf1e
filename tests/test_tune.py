"""cbc tune against independent computations (closed forms, scipy's discretisation) and the simulated rig."""

import dataclasses
import json
import math

import numpy as np
import pytest
from typer.testing import CliRunner

from cbc_cli.cli import app
from cbc_cli.config import load_config, parse_config
from cbc_cli.design.sampled import Loop, _Periodic, largest_stable_step, stable_interval
from cbc_cli.design.tune import (Target, context, kd_min_one_to_one, model_scurve, predict, settings_of, simulate,
                                 time_constants, tune)
from cbc_cli.strategies import get

from .helpers import BEAM_STEPPED, BEAM_SYSTEM, beam_config, shipped

runner = CliRunner()
LINEAR = {k: v for k, v in BEAM_SYSTEM.items() if k != "nonlinearity"}


def config(frequency, kd=400.0, delay=0, system=None, **strategy):
    c = beam_config("stepped", frequencies=(frequency,), system=system, **strategy)
    data = c.resolved()
    data["controller"]["kd"] = kd
    data["rig"] = {"delay_samples": delay}
    return parse_config(data)


# ----------------------------------------------------------------------------- unfolding


def test_duffing_unfolds_between_the_papers_gains():
    # Fig. 4: at w = 4 the nondimensional Duffing's S-curve folds for kd = 1 and not for kd = 2
    cfg = shipped("duffing-nondimensional")
    cfg = cfg.with_strategy("stepped", amplitude_stop=5.0)
    scm = model_scurve(cfg, 4.0 / (2 * math.pi))
    kd_min = kd_min_one_to_one(scm, 0.0)
    print(f"nondimensional Duffing, w = 4: kd_min_one_to_one = {kd_min:.4f}")
    assert 1.0 < kd_min < 2.0
    assert np.any(np.diff(scm.reference_amplitude(0.0, 1.0)) < 0)
    assert np.all(np.diff(scm.reference_amplitude(0.0, 2.0)) > 0)


@pytest.mark.parametrize("frequency", [83.25, 90.0])
def test_beam_unfolding_bound_checked_by_simulation(frequency):
    # X*_f runs past the fold region (X_f 2.6e-4..3.5e-4 m at 83.25 Hz, 4.0e-4..5.4e-4 at 90 Hz
    # for 0.8 kd_min): below the bound the identified X_f jumps across the fold, above it it
    # grows point by point. A jump: one step of X_f ten times the median step.
    scm = model_scurve(config(frequency, amplitude_stop=6e-4), frequency)
    kd_min = kd_min_one_to_one(scm, 0.0)
    steps = {}
    for factor in (0.8, 1.25):
        s = get("stepped").run(config(frequency, kd=factor * kd_min, amplitude_stop=8e-4), frequency)
        assert s.status == "complete"
        dx = np.diff(s.response_amplitude)
        steps[factor] = dx.max() / np.median(dx)
    print(f"{frequency} Hz: kd_min {kd_min:.2f} N s/m; largest X_f step / median: {steps}")
    assert steps[0.8] > 10.0 and steps[1.25] < 10.0


# ----------------------------------------------------------------------------- the kd bound


def zoh_oscillator(m, c, k, dt):
    """Closed-form zero-order-hold transition of m x'' + c x' + k x = u (underdamped): Phi, Gamma."""
    wn = math.sqrt(k / m)
    zeta = c / (2 * math.sqrt(k * m))
    wd = wn * math.sqrt(1 - zeta**2)
    sigma = zeta * wn
    e = math.exp(-sigma * dt)
    cs, sn = math.cos(wd * dt), math.sin(wd * dt)
    phi = e * np.array([[cs + sigma / wd * sn, sn / wd], [-wn**2 / wd * sn, cs - sigma / wd * sn]])
    gamma = np.linalg.solve(np.array([[0, 1], [-k / m, -c / m]]), (phi - np.eye(2)) @ np.array([0.0, 1 / m]))
    return phi, gamma


def bound_from_polynomials(num, den, delay):
    """The largest kd > 0 keeping the roots of z^d den(z) + kd num(z) in the unit circle (bisection on
    numpy's polynomial roots: independent of the tool's state-space eigenvalues)."""
    def radius(kd):
        return np.max(np.abs(np.roots(np.polyadd(np.polymul(den, [1.0] + [0.0] * delay), kd * np.asarray(num)))))

    return largest_stable_gain(radius, 200)


def largest_stable_gain(radius, bisections):
    """The largest gain >= 1 with radius(gain) < 1: doubled until unstable, then bisected (plain
    arithmetic bisection, independent of the tool's own search)."""
    lo, hi = 1.0, 2.0
    while radius(hi) < 1.0:
        lo, hi = hi, 2 * hi
    for _ in range(bisections):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if radius(mid) < 1.0 else (lo, mid)
    return lo


@pytest.mark.parametrize("delay", [0, 1])
def test_one_mode_kd_bound_is_the_exact_discrete_time_value(delay):
    cfg = config(83.25, delay=delay)
    m, c, k = cfg.system.modal[0]
    phi, gamma = zoh_oscillator(m, c, k, 1e-4)
    den = [1.0, -np.trace(phi), np.linalg.det(phi)]
    num = [gamma[1], phi[1, 0] * gamma[0] - phi[0, 0] * gamma[1]]  # force -> sampled velocity
    exact = bound_from_polynomials(num, den, delay)
    lo, hi = stable_interval(Loop.from_config(cfg), "kd")
    print(f"one mode, delay {delay}: kd bound {hi:.6g} N s/m, exact {exact:.6g} (2m/dt = {2 * m / 1e-4:g})")
    assert hi == pytest.approx(exact, rel=5e-3)  # the 0.5 %; the two agree to ~1e-9
    assert lo < 0 < hi


@pytest.mark.parametrize("delay", [0, 1])
def test_six_mode_kd_bound_against_scipy_discretisation(delay):
    # scipy's zero-order-hold discretisation of the six modes and the loop assembled here by hand
    # (the transfer-function route is ill-conditioned with six lightly damped modes)
    from scipy.linalg import eigvals
    from scipy.signal import cont2discrete

    cfg = shipped("beam-six-modes-stepped")
    data = cfg.resolved()
    data["rig"] = {"delay_samples": delay}
    cfg = parse_config(data)
    loop = Loop.from_config(cfg)
    a, b = loop.continuous()
    ad, bd, _, _, _ = cont2discrete((a, b[:, None], np.eye(a.shape[0]), np.zeros((a.shape[0], 1))), loop.dt, "zoh")
    n = ad.shape[0]

    def radius(kd):
        if delay == 0:
            m = ad - kd * bd @ loop.cv[None, :]
        else:  # state [s; f_{k-1}]: the command acts one sample late
            m = np.block([[ad, bd], [-kd * loop.cv[None, :], np.zeros((1, 1))]])
        return np.max(np.abs(eigvals(m)))

    lo = largest_stable_gain(radius, 100)
    bound = stable_interval(loop, "kd")[1]
    m_eff = 1.0 / sum(1.0 / row[0] for row in cfg.system.modal)
    print(f"six modes, delay {delay}: kd bound {bound:.6g}, scipy's {lo:.6g}; 2 m_eff/dt = {2 * m_eff / loop.dt:.6g}")
    assert n == 12 and bound == pytest.approx(lo, rel=5e-3)


@pytest.mark.parametrize("case", ["one mode", "one mode, one sample of delay", "six modes"])
def test_kd_bound_by_simulation(case):
    # the linear regime (X*_f <= 3e-5 m): just inside the bound the S-curve completes, just outside
    # the loop runs away
    if case == "six modes":
        base = shipped("beam-six-modes-stepped").with_strategy("stepped", amplitude_stop=3e-5)
    else:
        base = config(83.25, delay=1 if "delay" in case else 0, system=LINEAR, amplitude_stop=3e-5)
    hi = stable_interval(Loop.from_config(base), "kd")[1]
    status = {}
    for factor in (0.98, 1.02):
        data = base.resolved()
        data["controller"]["kd"] = factor * hi
        s = get("stepped").run(parse_config(data), 83.25)
        status[factor] = (s.status, s.points)
    print(f"{case}: kd bound {hi:.5g} N s/m; runs {status}")
    assert status[0.98] == ("complete", 3) and status[1.02][0] == "diverged"


# ----------------------------------------------------------------------------- the LMS


def test_lms_bound_is_exact_where_a_period_holds_whole_samples():
    # 78.125 Hz at 10 kHz: 128 samples a period, so one period's monodromy of plant + LMS is exact
    base = config(78.125, system=LINEAR, amplitude_stop=3e-5)
    loop = Loop.from_config(base)
    mu = largest_stable_step(loop, 78.125, rel=1e-4)
    runs = {}
    for factor in (0.95, 1.05):
        s = get("stepped").run(base.with_strategy("stepped", lms_step=factor * mu), 78.125)
        runs[factor] = (s.status, s.points)
    print(f"78.125 Hz: largest stable mu {mu:.5g}; runs {runs}")
    assert runs[0.95][0] == "complete" and runs[0.95][1] >= 1
    assert runs[1.05] == ("diverged", 0)


def test_jitted_and_numpy_monodromies_agree():
    # two implementations of the loop's map (kernels.design and dense numpy matrices)
    loop = Loop.from_config(config(83.25, delay=2))
    periodic = _Periodic(loop, 83.25, max_periods=4)
    for mu in (0.0, 1e-3, 1.5e-2):
        assert np.allclose(np.sort(periodic.multipliers(mu)), np.sort(periodic.multipliers_numpy(mu)), atol=1e-12)


def test_lms_bound_elsewhere_against_the_simulated_threshold():
    # 83.25 Hz: 120.12 samples a period; the monodromy is taken over 17 periods (2042 samples),
    # exact at 83.2517 Hz. Against the threshold bisected on the simulated rig (first point
    # reached or not) to 0.5 %:
    base = config(83.25, system=LINEAR, amplitude_stop=3e-5)
    mu = largest_stable_step(Loop.from_config(base), 83.25, rel=1e-4)
    lo, hi = 0.9 * mu, 1.1 * mu

    def completes(step):
        return get("stepped").run(base.with_strategy("stepped", lms_step=step), 83.25).status == "complete"

    assert completes(lo) and not completes(hi)
    while hi / lo > 1.005:
        mid = math.sqrt(lo * hi)
        lo, hi = (mid, hi) if completes(mid) else (lo, mid)
    simulated = math.sqrt(lo * hi)
    print(f"83.25 Hz: largest stable mu {mu:.5g} by the monodromy, {simulated:.5g} by simulation "
          f"({mu / simulated - 1:+.2%})")
    assert mu == pytest.approx(simulated, rel=0.02)


def weight_decay_periods(cfg, frequency, harmonic, tau_guess):
    """e-folding time [periods] of harmonic's LMS weight error on the rig: settle, perturb that
    harmonic's weights, follow their distance from the settled ones period by period."""
    from cbc_cli.kernels import loop as kernel
    from cbc_cli.rig import SimulatedRig

    rig = SimulatedRig(cfg, frequency)
    rig.settings[kernel.S_TOL] = 0.0
    rig.reference[0] = 1e-4
    rig.run(kernel.MODE_LMS, int(15 * tau_guess))
    settled = rig.weights.copy()
    idx = [0] if harmonic == 0 else [2 * harmonic - 1, 2 * harmonic]
    rig.weights[idx] += 1e-6
    dist = []
    for _ in range(int(4 * tau_guess)):
        rig.run(kernel.MODE_LMS, 1)
        dist.append(np.linalg.norm(rig.weights[idx] - settled[idx]))
    p = np.arange(1, len(dist) + 1)
    sel = (p >= 0.5 * tau_guess) & (p <= 3 * tau_guess)
    return -1.0 / np.polyfit(p[sel], np.log(np.array(dist)[sel]), 1)[0]


@pytest.mark.parametrize("mu", [3e-4, 1e-3])
def test_lms_time_constants_against_the_weights_decay(mu):
    # the averaged (small-mu) time constants (docs/reference/json.md) against the weights' decay on the rig,
    # one sample of delay. At mu = 3e-4 every harmonic is within the issue's 5 %; at Table 3's
    # 1e-3 the harmonics are within 2 % and the mean within 7 %: the averaging drops the mean's
    # O(mu) coupling to the fundamental (measured +6.3 %)
    f = 83.25
    cfg = config(f, delay=1, system=LINEAR, lms_step=mu)
    _, tau = time_constants(Loop.from_config(cfg), f, mu)
    measured = np.array([weight_decay_periods(cfg, f, k, tau[k]) for k in range(tau.size)])
    rel = measured / tau - 1
    print(f"mu {mu:g}: formula {np.round(tau, 3)} periods, simulated {np.round(measured, 3)}, {np.round(rel, 4)}")
    if mu <= 3e-4:
        assert np.all(np.abs(rel) < 0.05)
    else:
        assert np.all(np.abs(rel[1:]) < 0.05) and abs(rel[0]) < 0.07


# ----------------------------------------------------------------------------- predictions


@pytest.mark.parametrize("name", ["beam-cubic-stepped", "beam-six-modes-rig"])
@pytest.mark.parametrize("strategy", ["stepped", "offline"])
def test_predicted_experiment_time_within_ten_percent(name, strategy):
    cfg = shipped(name)
    f = cfg.experiment.frequency_list[0]
    predicted = predict(context(cfg, f), settings_of(cfg), strategy)
    measured = simulate(cfg, f, strategy)
    print(f"{name} {strategy}: predicted {predicted.experiment_time_s:.2f} s, simulated "
          f"{measured['experiment_time_s']:.2f} s; periods per point {predicted.periods_per_point:.1f} / "
          f"{measured['periods_per_point']:.1f}; max|F_nf| {predicted.invasiveness_max:.3f} / "
          f"{measured['invasiveness_max']:.3f} N")
    assert predicted.experiment_time_s == pytest.approx(measured["experiment_time_s"], rel=0.10)


# ----------------------------------------------------------------------------- the recommendation

# the beam cubic near resonance with one sample of delay, up to 6e-4 m
NEAR_RESONANCE = ("name: near-resonance\n" + BEAM_STEPPED.replace("amplitude_stop: 1.0e-4", "amplitude_stop: 6.0e-4")
                  .replace("[83.25]", "[83.25, 86.0]") + "rig:\n  delay_samples: 1\n")


@pytest.fixture(scope="module")
def tuned(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("tune")
    path = tmp / "near.yaml"
    path.write_text(NEAR_RESONANCE)
    res = runner.invoke(app, ["tune", str(path), "--json", "-o", str(tmp / "tuned.yaml"),
                              "--plot", str(tmp / "plane.png")])
    assert res.exit_code == 0, res.output
    doc = json.loads(res.stdout)
    return tmp, path, doc


def test_json_holds_designs_figures(tuned):
    _, _, doc = tuned
    assert [f["frequency_hz"] for f in doc["frequencies"]] == [83.25, 86.0]
    for f in doc["frequencies"]:
        for key in ("kd_min_one_to_one", "kd_stable", "lms_step_max", "lms_stable", "lms_time_constants_periods",
                    "predicted_time_s"):
            assert key in f, key
        assert len(f["kd_stable"]) == 2 and f["kd_stable"][0] < 0 < f["kd_stable"][1]
        assert len(f["lms_time_constants_periods"]) == 6 and set(f["predicted_time_s"]) == {"stepped", "offline"}
    assert set(doc["recommended"]) == {"kd", "kp", "lms_step", "interval_periods", "buffer_periods"}


def test_recommendation_near_resonance_beats_offline_with_offlines_accuracy(tuned):
    # with one sample of delay, at 83.25 and 86 Hz: the recommended stepped CBC reaches the
    # default target (0.1 % median, 0.5 % max force error, max|F_nf| <= 0.01 N) on the simulated
    # rig in no more time than offline CBC with Table 3's settings
    tmp, path, doc = tuned
    rec = load_config(tmp / "tuned.yaml")
    table3 = load_config(path)
    s = doc["recommended"]
    assert rec.controller.kd == s["kd"] and rec.lms_step == s["lms_step"]
    assert KD_MARGINS_HOLD(doc)
    for f in (83.25, 86.0):
        stepped = simulate(rec, f, "stepped")
        offline = simulate(table3, f, "offline")
        print(f"{f} Hz: recommended stepped {stepped['experiment_time_s']:.2f} s, error "
              f"{stepped['force_error_median']:.2e} / {stepped['force_error_max']:.2e}, max|F_nf| "
              f"{stepped['invasiveness_max']:.4f} N; offline (Table 3) {offline['experiment_time_s']:.2f} s, "
              f"{offline['force_error_median']:.2e} / {offline['force_error_max']:.2e}")
        assert stepped["force_error_median"] <= 1e-3 and stepped["force_error_max"] <= 5e-3
        assert stepped["invasiveness_max"] <= 0.01
        assert stepped["experiment_time_s"] <= offline["experiment_time_s"]


def KD_MARGINS_HOLD(doc):
    # kd at most half the stable bound, at least twice the unfolding bound; mu at most a third of
    # its bound along the whole S-curve at the recommended kd
    s = doc["recommended"]
    kd_min = max(f["kd_min_one_to_one"] for f in doc["frequencies"])
    kd_hi = min(f["kd_stable"][1] for f in doc["frequencies"])
    margins = doc["recommended_margins"]
    print(f"recommended {s}; margins {margins}")
    return 2 * kd_min <= s["kd"] <= 0.5 * kd_hi and s["lms_step"] <= margins["lms_step_max"] / 3


def test_plot_is_written(tuned):
    tmp, _, _ = tuned
    assert (tmp / "plane.png").stat().st_size > 20_000


# ----------------------------------------------------------------------------- bad gains


def test_unstable_and_non_unfolding_gains_are_said_before_simulating(tmp_path):
    for kd, expected in ((12000.0, "above its upper bound 9981.6 N s/m by 20.2%"),
                         (15.0, "does not unfold the S-curve (it needs more than 31.")):
        path = tmp_path / f"kd{kd:g}.yaml"
        path.write_text(NEAR_RESONANCE.replace("kd: 400.0", f"kd: {kd}").replace("[83.25, 86.0]", "[83.25]"))
        res = runner.invoke(app, ["validate", str(path)])
        assert res.exit_code == 0 and expected in res.output, res.output
        res = runner.invoke(app, ["run", str(path), "-o", str(tmp_path / "r.h5"), "--workers", "1", "--force"])
        assert expected in res.output, res.output


def test_tune_says_which_bound_and_still_prints_the_figures(tmp_path):
    path = tmp_path / "bad.yaml"
    path.write_text(NEAR_RESONANCE.replace("kd: 400.0", "kd: 12000.0").replace("[83.25, 86.0]", "[83.25]")
                    .replace("amplitude_stop: 6.0e-4", "amplitude_stop: 4.0e-4"))
    report = tune(load_config(path), Target())
    assert any("above its upper bound 9981.6 N s/m by 20.2%" in w for w in report.warnings)
    d = report.designs[83.25]
    assert d.kd_stable[1] == pytest.approx(9981.56, rel=1e-4) and d.kd_min_one_to_one == pytest.approx(31.47, rel=1e-3)
    assert d.predicted == {} and d.lms_step_max == 0.0  # an unstable loop: no S-curve to predict
    assert report.recommended is not None and report.recommended.settings.kd < 0.5 * d.kd_stable[1]


def test_run_warnings_check_a_long_campaign_at_a_few_frequencies(monkeypatch):
    """cbc run/validate check the unfolding (harmonic balance) at no more than CHECK_FREQUENCIES of
    a campaign's frequencies, its ends included (a 400-frequency campaign spent 13 s there), and
    still name the folding ones: kd = 10 N s/m folds the beam's S-curves above ~81 Hz."""
    import cbc_cli.design.checks as tune_mod
    from cbc_cli.reference.harmonic_balance import HarmonicBalance

    seen = set()
    original = HarmonicBalance.solve_point

    def counting(self, amplitude, omega, guess=None):
        seen.add(round(omega, 9))
        return original(self, amplitude, omega, guess)

    monkeypatch.setattr(HarmonicBalance, "solve_point", counting)
    d = beam_config("stepped", frequencies=list(np.linspace(76.0, 91.0, 50))).resolved()
    d["controller"]["kd"] = 10.0
    cfg = parse_config(d)
    warnings = tune_mod.configured_warnings(cfg)
    assert 2 <= len(seen) <= tune_mod.CHECK_FREQUENCIES
    assert round(2 * math.pi * 91.0, 9) in seen and round(2 * math.pi * 76.0, 9) in seen
    assert any(w.startswith("91 Hz: controller.kd 10 N s/m does not unfold") for w in warnings), warnings


@pytest.mark.parametrize("delay", [0, 2])
def test_transfer_is_the_simulated_linear_loops_steady_state(delay):
    """T(W), batched over frequencies, against the sampled linear loop iterated to steady state
    under the reference x* = e^{iWt} (exact zero-order-hold plant from scipy's expm): the
    transient decays as rho^k, below 1e-12 after the samples taken."""
    from scipy.linalg import expm as scipy_expm

    cfg = shipped("beam-six-modes-stepped")
    loop = dataclasses.replace(Loop.from_config(cfg).with_gains(kd=400.0), delay=delay)
    a, b = loop.continuous()
    n = a.shape[0]
    aug = np.zeros((n + 1, n + 1))
    aug[:n, :n], aug[:n, n] = a, b
    e = scipy_expm(aug * loop.dt)
    phi, gamma = e[:n, :n], e[:n, n]
    rho = loop.spectral_radius()
    samples = int(math.ceil(math.log(1e-12) / math.log(rho)))
    omegas = 2 * math.pi * np.array([[80.0, 160.0], [87.0, 174.0]])
    t = loop.transfer(omegas)
    assert t.shape == omegas.shape
    for w, expected in zip(omegas.ravel(), t.ravel()):
        s = np.zeros(n, dtype=complex)
        line = [0j] * delay
        for k in range(samples):
            ref = np.exp(1j * w * k * loop.dt)
            u = loop.kp * (ref - s[:n // 2].sum()) + loop.kd * (1j * w * ref - s[n // 2:].sum())
            line.append(u)
            s = phi @ s + gamma * line.pop(0)
        x = s[:n // 2].sum() / np.exp(1j * w * samples * loop.dt)
        assert abs(x - expected) < 1e-9 * max(1.0, abs(expected))


def test_run_warns_where_the_lms_cannot_follow_a_harmonic(tmp_path):
    """Two samples of delay on the six-mode beam put Re S(2W) below 0 near 86-88 Hz (the second
    harmonic near mode 4): `cbc validate` names those frequencies, checked at every one."""
    from cbc_cli.design.tune import sensitivity_real_parts

    d = shipped("beam-six-modes-stepped").resolved()
    d["rig"] = {"delay_samples": 2}
    d["experiment"]["frequencies"] = [float(f) for f in np.linspace(70.0, 95.0, 26)]
    cfg = parse_config(d)
    re = sensitivity_real_parts(Loop.from_config(cfg), cfg.experiment.frequency_list)
    bad = [f for f, row in zip(cfg.experiment.frequency_list, re) if (np.delete(row, 1) <= 0).any()]
    assert bad and len(bad) < 10
    path = tmp_path / "delay.yaml"
    path.write_text(cfg.to_yaml())
    res = runner.invoke(app, ["validate", str(path)])
    assert res.exit_code == 0
    for f in bad:
        assert f"{f:g} Hz: Re S <= 0 at harmonic(s)" in res.output, res.output


# the case: the beam (k3 3e11, amplitude to 5e-4 m) with one sample of delay, where the
# plain recommendation waited 20 periods a point (24.4 s for 80 and 84 Hz) against offline's 21.6 s
DELAYED = ("name: delayed\n" + BEAM_STEPPED.replace("amplitude_stop: 1.0e-4", "amplitude_stop: 5.0e-4")
           .replace("[83.25]", "FREQUENCIES") + "rig:\n  delay_samples: 1\n")


def _beats_offline(tmp_path, frequencies, *options):
    path = tmp_path / "delayed.yaml"
    path.write_text(DELAYED.replace("FREQUENCIES", str(list(frequencies))))
    res = runner.invoke(app, ["tune", str(path), "--json", "-o", str(tmp_path / "tuned.yaml"), *options])
    assert res.exit_code == 0, res.output
    doc = json.loads(res.stdout)
    rec, table3 = load_config(tmp_path / "tuned.yaml"), load_config(path)
    times, errors = {"stepped": 0.0, "offline": 0.0}, []
    for f in frequencies:
        stepped = simulate(rec, f, "stepped")
        times["stepped"] += stepped["experiment_time_s"]
        times["offline"] += simulate(table3, f, "offline")["experiment_time_s"]
        errors.append((stepped["force_error_median"], stepped["force_error_max"]))
    print(frequencies, doc["recommended"], times, errors)
    return doc, times, errors


@pytest.mark.slow
def test_secant_recommendation_beats_offline_at_80_and_84_hz(tmp_path):
    """The LMS weights started on the secant through the last two points' (lms_extrapolation) and
    the first two points' wait (first_point_periods): the recommendation reaches offline's accuracy
    (0.1 % median, 0.5 % max force error, max|F_nf| <= 0.01 N) in less time than offline CBC with
    Table 3's settings. Measured: 20.1 s against 21.6 s, 0.0074 % / 0.080 %, max|F_nf| 0.0082 N."""
    doc, times, errors = _beats_offline(tmp_path, (80.0, 84.0))
    assert doc["recommended"]["lms_extrapolation"] is True and doc["recommended"]["first_point_periods"] > 0
    assert times["stepped"] <= times["offline"]
    assert all(m <= 1e-3 and x <= 5e-3 for m, x in errors)
    assert doc["recommended_verified"]["invasiveness_max"] <= 0.01


@pytest.mark.slow
@pytest.mark.parametrize("frequencies", [(78.0, 82.0), (88.0, 90.0)])
def test_force_error_target_beats_offline_at_more_frequencies(tmp_path, frequencies):
    """The issue's measure (force error only, max|F_nf| relaxed to 0.05 N): measured 14.5 s against
    21.3 s at 78/82 Hz and 12.6 s against 14.8 s at 88/90 Hz. With the default max|F_nf| <= 0.01 N
    the recommendation there is slower than offline (37.5 s, 16.9 s): see the closing note."""
    doc, times, errors = _beats_offline(tmp_path, frequencies, "--target-invasiveness", "0.05")
    assert times["stepped"] <= times["offline"]
    assert all(m <= 1e-3 and x <= 5e-3 for m, x in errors)
