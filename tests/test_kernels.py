"""Kernels against independent references: closed forms, direct sums, exact discretisation."""

import math
import os
from pathlib import Path

import numpy as np
import pytest
from scipy.linalg import expm

from cbc_cli.config import parse_config
from cbc_cli.kernels.fourier import fourier_fit, gram_matrix, lms_filter, zoh_correct
from cbc_cli.kernels.plant import nonlinear_force_array, simulate_open_loop
from cbc_cli.nonlinearity import REGISTRY, pack, total_force
from cbc_cli.strategies import get as get_strategy
from cbc_cli.rig import SimulatedRig

from .helpers import beam_config, linear_beam_config

H = 5


def band_limited(theta, coefficients):
    x = np.full_like(theta, coefficients[0])
    for k in range(1, (coefficients.size - 1) // 2 + 1):
        x += coefficients[2 * k - 1] * np.sin(k * theta) + coefficients[2 * k] * np.cos(k * theta)
    return x


@pytest.mark.parametrize("frequency", [81.7, 83.25, 80.0])
def test_fourier_fit_exact_for_fractional_period(frequency):
    # fs / f = 122.4 samples for 81.7 Hz: not a whole number; exactness to 1e-9 is the issue's
    # bound, float64 rounding of ~120-term sums gives ~1e-15
    rng = np.random.default_rng(3)
    coefficients = rng.normal(size=2 * H + 1)
    delta = 2 * math.pi * frequency / 10000.0
    n = int(math.ceil(10000.0 / frequency))
    theta0 = 0.37
    samples = band_limited(theta0 + delta * np.arange(n), coefficients)
    fitted = fourier_fit(samples, theta0, delta, H)
    assert np.max(np.abs(fitted - coefficients)) / np.max(np.abs(coefficients)) < 1e-9


def test_fourier_fit_equals_dft_on_whole_period():
    # 125 samples of 80 Hz at 10 kHz: a whole period, where least squares must equal the DFT
    rng = np.random.default_rng(4)
    x = rng.normal(size=125)
    delta = 2 * math.pi / 125
    spectrum = np.fft.rfft(x) / 125
    expected = np.empty(2 * H + 1)
    expected[0] = spectrum[0].real
    expected[1::2] = -2 * spectrum[1:H + 1].imag
    expected[2::2] = 2 * spectrum[1:H + 1].real
    assert np.allclose(fourier_fit(x, 0.0, delta, H), expected, rtol=0, atol=1e-13)


def test_gram_matrix_closed_form_matches_direct_sum():
    delta, n, theta0 = 2 * math.pi * 81.7 / 10000, 123, 1.1
    theta = theta0 + delta * np.arange(n)
    q = np.column_stack([np.ones(n)] + [f(k * theta) for k in range(1, H + 1) for f in (np.sin, np.cos)])
    gram = np.zeros((2 * H + 1, 2 * H + 1))
    gram_matrix(theta0, delta, n, H, gram)
    assert np.allclose(gram, q.T @ q, rtol=0, atol=1e-10 * n)


def test_lms_weights_converge_to_fourier_coefficients():
    # a noise-free signal in the span of the basis: the weight error decays as exp(-mu n / 2)
    # (autocorrelation 1/2 of each sine/cosine); 60000 samples at mu = 1e-3 give e^-30
    rng = np.random.default_rng(5)
    coefficients = rng.normal(size=2 * H + 1) * 1e-4
    delta = 2 * math.pi * 81.7 / 10000
    samples = band_limited(delta * np.arange(60000), coefficients)
    weights = np.zeros(2 * H + 1)
    history = lms_filter(samples, 0.0, delta, H, 1e-3, weights)
    assert np.max(np.abs(weights - coefficients)) < 1e-10 * np.max(np.abs(coefficients)) * 1e3
    # and the error at the LMS time constant 2/mu is about e^-1 of the initial one
    err_tau = np.max(np.abs(history[2000] - coefficients)[1:]) / np.max(np.abs(coefficients[1:]))
    assert 0.1 < err_tau < 0.6


def test_zoh_correction_is_the_staircase_fundamental():
    # the staircase holding samples of sin(w t) has, over one period, the fundamental
    # exp(-i delta/2) sinc(delta/2): integrate the staircase exactly and compare
    delta = 2 * math.pi / 125
    t = np.arange(125)
    samples = np.sin(delta * t)
    coefficients = fourier_fit(samples, 0.0, delta, H)
    zoh_correct(coefficients, delta, H)
    # exact projection of the staircase onto sin and cos over the period
    lo, hi = delta * t, delta * (t + 1)
    s = np.sum(samples * (np.cos(lo) - np.cos(hi))) / math.pi
    c = np.sum(samples * (np.sin(hi) - np.sin(lo))) / math.pi
    assert coefficients[1] == pytest.approx(s, abs=1e-13)
    assert coefficients[2] == pytest.approx(c, abs=1e-13)


@pytest.mark.parametrize("name", sorted(REGISTRY))
def test_kernel_nonlinearity_matches_numpy_formula(name):
    examples = {
        "polynomial_stiffness": {"type": name, "coefficients": {2: 1e8, 3: -2e11, 4: 1e14, 2.5: 3e9}},
        "piecewise_linear": {"type": name, "stiffness": 3e4, "clearance": 3e-4},
        "quadratic_damping": {"type": name, "coefficient": 20.0},
        "coulomb_friction": {"type": name, "force": 0.5},
    }
    cfg = parse_config({
        "system": {"mass": 1.0, "stiffness": 1.0, "damping": 0.1, "nonlinearity": [examples[name]]},
        "strategy": {"amplitude_start": 1e-5, "amplitude_stop": 1e-3},
        "experiment": {"frequencies": [80.0]},
    })
    terms = cfg.system.nonlinearity
    rng = np.random.default_rng(6)
    x = rng.uniform(-1e-3, 1e-3, 2000)
    v = rng.uniform(-0.5, 0.5, 2000)
    x[:3] = [0.0, 3e-4, -3e-4]
    v[:3] = [0.0, 0.0, 0.0]
    poly, rows = pack(terms)
    expected = total_force(terms, x, v)
    got = nonlinear_force_array(x, v, poly, rows)
    assert np.allclose(got, expected, rtol=1e-12, atol=1e-15 * np.max(np.abs(expected)))


@pytest.mark.parametrize("coefficients", [{3: 3e11}, {1: 5e3, 5: 1e17}, {2: 1e8, 7: -1e22, 1.5: 2e6}, {4: 0.0}])
def test_packed_polynomial_matches_numpy_formula(coefficients):
    # the packed Horner runs over the exponents lo..hi present only (x |x|^(lo-1) times it):
    # against the numpy sum of k_n |x|^n sgn(x) with every term, gaps and a zero included
    cfg = parse_config({
        "system": {"mass": 1.0, "stiffness": 1.0, "damping": 0.1,
                   "nonlinearity": [{"type": "polynomial_stiffness", "coefficients": coefficients}]},
        "strategy": {"amplitude_start": 1e-5, "amplitude_stop": 1e-3},
        "experiment": {"frequencies": [80.0]},
    })
    terms = cfg.system.nonlinearity
    x = np.random.default_rng(7).uniform(-1e-3, 1e-3, 2000)
    x[:2] = [0.0, -0.0]
    poly, rows = pack(terms)
    expected = total_force(terms, x, np.zeros_like(x))
    got = nonlinear_force_array(x, np.zeros_like(x), poly, rows)
    assert np.allclose(got, expected, rtol=1e-12, atol=1e-15 * max(np.max(np.abs(expected)), 1e-300))
    assert got[0] == 0.0


def exact_zoh_linear(mass, damping, stiffness, dt):
    """Exact discretisation of the linear plant under a zero-order-hold force."""
    a = np.array([[0.0, 1.0], [-stiffness / mass, -damping / mass]])
    b = np.array([[0.0], [1.0 / mass]])
    big = np.zeros((3, 3))
    big[:2, :2] = a * dt
    big[:2, 2:] = b * dt
    e = expm(big)
    return e[:2, :2], e[:2, 2]


def test_rk4_fourth_order_against_exact_discretisation():
    # linear beam mode, random ZOH force: RK4 with 1, 2, 4 substeps against expm; the error
    # must fall by 2^4 = 16 per halving (fitted slope within 0.3 of 4)
    m, c, k = 1.0, 3.44, 2.42e5
    dt = 1e-4
    phi, gamma = exact_zoh_linear(m, c, k, dt)
    rng = np.random.default_rng(7)
    force = rng.normal(size=3000)
    z = np.zeros(2)
    exact = [z]
    for f in force:
        z = phi @ z + gamma * f
        exact.append(z)
    exact = np.array(exact)
    poly, rows = pack([])
    errors = []
    for sub in (1, 2, 4):
        xs, vs = simulate_open_loop(0.0, 0.0, force, dt, sub, m, c, k, poly, rows)
        errors.append(np.max(np.abs(xs - exact[:, 0])) / np.max(np.abs(exact[:, 0])))
    slope = np.polyfit(np.log([1, 0.5, 0.25]), np.log(errors), 1)[0]
    assert abs(slope - 4.0) < 0.3
    assert errors[0] < 1e-5


def sampled_pd_steady_state(config, frequency, amplitude):
    """Exact steady state of the sampled PD loop on the linear plant (uncorrected reference).

    z_{i+1} = Phi z_i + Gamma f_i, f_i = kp (x*_i - x_i) + kd (v*_i - v_i); with
    z_i = Re(Z e^{i w t_i}) and x* = X*1s sin(wt): Z = (e^{i delta} - Phi + Gamma K)^-1 Gamma K R.
    """
    s = config.system
    dt = 1.0 / config.experiment.sample_rate
    phi, gamma = exact_zoh_linear(s.mass, s.linear_damping, s.linear_stiffness, dt)
    w = 2 * math.pi * frequency
    gain = np.array([[config.controller.kp, config.controller.kd]])
    r = np.array([-1j * amplitude, w * amplitude])
    lhs = np.exp(1j * w * dt) * np.eye(2) - phi + gamma[:, None] @ gain
    z = np.linalg.solve(lhs, gamma * (gain @ r)[0])
    f_samples = (gain @ (r - z))[0]
    return z[0], f_samples


@pytest.mark.parametrize("frequency", [76.0, 78.3, 83.25])
def test_linear_pd_loop_settles_to_sampled_data_steady_state(frequency):
    # tolerance 1e-6: RK4 at w dt <= 0.1 is accurate to ~1e-7 (test above), the steady-state
    # test leaves a transient below tol_convergence / X ~ 1e-8 after the waits
    cfg = linear_beam_config(frequency)
    amplitude = 2e-4
    rig = SimulatedRig(cfg, frequency)
    rig.reference[0] = amplitude
    seg = rig.run(0, 400)  # uncorrected
    x = seg.x[-1]
    z0, f_samples = sampled_pd_steady_state(cfg, frequency, amplitude)
    got = complex(x[2], -x[1])  # X1c - i X1s
    assert abs(got - z0) / abs(z0) < 1e-6
    # the force acting on the plant (ZOH-corrected) obeys the continuous dynamic stiffness
    # F = (k - m w^2 + i c w) X; the residual, relative to the stiffness force k|X|, is the RK4
    # frequency error (w h)^4/120 ~ 1e-7 plus the sampling images' alias: bound 1e-6
    s = cfg.system
    w = 2 * math.pi * frequency
    f = seg.f[-1]
    force = complex(f[2], -f[1])
    dyn = s.linear_stiffness - s.mass * w**2 + 1j * s.linear_damping * w
    assert abs(force - dyn * got) / (s.linear_stiffness * abs(got)) < 1e-6


def test_plant_step_halving_leaves_scurve_unchanged():
    # the integrator is converged: halving the RK4 step changes the identified forces by
    # < 1e-4 relative, 100x below the 1 % identification tolerance
    cfg = beam_config("stepped", amplitude_stop=4.0e-4, amplitude_step=4e-5)
    base = SimulatedRig(cfg, 83.25).substeps
    a = get_strategy("stepped").run(cfg, 83.25, substeps=base)
    b = get_strategy("stepped").run(cfg, 83.25, substeps=2 * base)
    assert a.points == b.points
    rel = np.abs(a.force_amplitude / b.force_amplitude - 1)
    assert np.max(rel) < 1e-4


def test_numba_cache_is_keyed_by_every_kernel_source(tmp_path):
    # numba keys a cached function by its own file; a change to plant.py (inlined into
    # loop.advance) must still select a fresh cache, so the directory carries a hash of all
    import shutil
    import subprocess
    import sys

    import cbc_cli.kernels._cache as kernels
    from numba.core import config

    src = Path(kernels.__file__).parent
    assert config.CACHE_DIR.endswith(f"kernels-{kernels.sources_hash()}")
    copy = tmp_path / "kernels"
    shutil.copytree(src, copy, ignore=shutil.ignore_patterns("__pycache__"))
    assert kernels.sources_hash(copy) == kernels.sources_hash()
    (copy / "plant.py").write_text((copy / "plant.py").read_text() + "\n# changed\n")
    assert kernels.sources_hash(copy) != kernels.sources_hash()
    # $NUMBA_CACHE_DIR, when set, is the base
    out = subprocess.run([sys.executable, "-c", "import cbc_cli.kernels.loop; from numba.core import config; print(config.CACHE_DIR)"],
                         capture_output=True, text=True, env={**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "nc")})
    assert out.stdout.strip() == str(tmp_path / "nc" / f"kernels-{kernels.sources_hash()}")


def test_kernel_point_is_the_mean_of_the_last_buffer_periods():
    # the kernel's identified point (period_means) against numpy's mean of the same history
    # rows: a sum of n terms in another order differs by at most (n - 1) eps sum|terms| / n
    from cbc_cli.kernels import loop, status

    cfg = beam_config("stepped")
    rig = SimulatedRig(cfg, 83.25)
    buffer = cfg.strategy.buffer_periods
    for amplitude in (1e-4, 2e-4, 3e-4):
        rig.reference[0] = amplitude
        seg = rig.wait_steady(loop.MODE_LMS)
        assert seg.status == status.STEADY and seg.periods >= buffer
        x, f, reference = seg.point()
        for got, rows in ((x, seg.x[-buffer:]), (f, seg.f[-buffer:]), (np.array([reference]), seg.reference[-buffer:, None])):
            bound = (buffer - 1) * np.finfo(float).eps * np.abs(rows).sum(axis=0) / buffer
            assert np.all(np.abs(got - rows.mean(axis=0)) <= bound)
    assert seg.clipped == 0 and seg.saturated.sum() == 0
