"""Every branch of an FRC kept apart (issue 40, item 1, the manifold's side).

The manifold is fitted to a synthetic response surface whose level sets are known: a Duffing
mode (20 Hz, 1 %, k3 = 1e9 N/m^3) whose quadrature force has a ridge across its backbone at
X_b = 1.2 mm (the shape a modal interaction gives: the force along the backbone rises there and
falls again), so that between the valley's force beyond the ridge and the ridge's crest the FRC
has a closed piece, an isola, above the main branch. The reference is the analytic surface's
own contour on a 2000 x 2000 grid (contourpy), independent of the GP; the S-curves are
sampled 0.15 Hz apart, as the issue's grid. Without the ridge (a single mode) nothing is
reported."""

import csv

import contourpy
import h5py
import numpy as np
import pytest

from cbc_cli.manifold import ResponseManifold
from cbc_cli.store import Results, write_results

from .helpers import CONFIGS, shipped

M, FN, ZETA, K3 = 1.0, 20.0, 0.01, 1.0e9
K = M * (2 * np.pi * FN) ** 2
C = 2 * ZETA * np.sqrt(K * M)
XB, RIDGE, WF, WX = 1.2e-3, 300.0, 0.8, 0.3e-3
FB = np.sqrt((K + 0.75 * K3 * XB ** 2) / M) / (2 * np.pi)      # the backbone's frequency at X_b
SPACING = 0.15                                                   # [Hz] between S-curves
FREQS = np.arange(19.0, 25.0, SPACING)
AMPS = np.linspace(2e-5, 2.4e-3, 40)


def components(f, x, ridge=RIDGE, wf=WF, wx=WX, slope=0.0):
    """(F_p, F_q) [N] of the one-harmonic Duffing, a ridge of quadrature force across the backbone
    (``wf`` [Hz] and ``wx`` [m] wide, its crest at X_b + slope (f - f_b): a diagonal one with a slope)."""
    w = 2 * np.pi * f
    p = (K - M * w * w) * x + 0.75 * K3 * x ** 3
    q = C * w * x + ridge * x * np.exp(-((f - FB) / wf) ** 2 - ((x - XB - slope * (f - FB)) / wx) ** 2)
    return p, q


def reference_pieces(level, ridge=RIDGE, **shape):
    ff, xx = np.linspace(FREQS[0], FREQS[-1], 2000), np.linspace(AMPS[0], AMPS[-1], 2000)
    F, X = np.meshgrid(ff, xx)
    lines = contourpy.contour_generator(ff, xx, np.hypot(*components(F, X, ridge, **shape)),
                                        line_type="Separate").lines(level)
    return [ln for ln in lines if len(ln) > 3]


@pytest.fixture(scope="module")
def surfaces():
    F, X = np.meshgrid(FREQS, AMPS, indexing="ij")
    out = {}
    for ridge in (RIDGE, 0.0):
        p, q = components(F, X, ridge)
        out[ridge] = ResponseManifold().fit(F.ravel(), X.ravel(), p.ravel(), q.ravel())
    return out


@pytest.mark.parametrize("level", [0.6, 0.7])
def test_the_isola_is_one_closed_branch_apart_from_the_main_one(surfaces, level):
    frc = surfaces[RIDGE].frc(level)
    ref = reference_pieces(level)
    ref_closed = [ln for ln in ref if np.allclose(ln[0], ln[-1])]
    ref_main = [ln for ln in ref if not np.allclose(ln[0], ln[-1])]
    assert len(ref_closed) == 1 and len(ref_main) == 1          # the analytic surface's topology
    assert frc.branches == 2 and list(frc.branch_closed) == [False, True] and frc.isolas == 1
    # contiguous pieces, the main one first; the isola's last point is its first
    assert np.array_equal(frc.branch, np.sort(frc.branch))
    iso = frc.piece(1)
    f, x = frc.frequency_hz[iso], frc.response_amplitude[iso]
    assert (f[0], x[0]) == (f[-1], x[-1])
    # its frequency and amplitude span within one S-curve spacing and 3 % of the reference's
    ring = ref_closed[0]
    assert abs(f.min() - ring[:, 0].min()) <= SPACING and abs(f.max() - ring[:, 0].max()) <= SPACING
    assert abs(x.max() / ring[:, 1].max() - 1) <= 0.03 and abs(x.min() / ring[:, 1].min() - 1) <= 0.03
    # every point of both pieces on the analytic level set within 3 % in force
    err = np.abs(np.hypot(*components(frc.frequency_hz, frc.response_amplitude)) / level - 1)
    assert err.max() <= 0.03, err.max()
    # no join: along each piece consecutive points are close; the pieces never meet
    cell = np.array([SPACING, AMPS[1] - AMPS[0]])
    for b in range(frc.branches):
        sl = frc.piece(b)
        steps = np.hypot(*(np.diff(np.column_stack([frc.frequency_hz[sl], frc.response_amplitude[sl]]), axis=0) / cell).T)
        assert steps.max() < 3.0, (b, steps.max())
    main = frc.piece(0)
    gap = np.min(np.hypot((frc.frequency_hz[main][:, None] - f[None, :]) / cell[0],
                          (frc.response_amplitude[main][:, None] - x[None, :]) / cell[1]))
    assert gap > 1.0
    # the main branch's peak is the main branch's, not the isola's
    peak_x, peak_f = frc.branch_peaks()
    assert abs(peak_x[0] / ref_main[0][:, 1].max() - 1) <= 0.03 and peak_x[1] > peak_x[0]


@pytest.mark.parametrize("level", [0.2, 0.6, 0.7, 1.0])
def test_a_single_mode_has_no_isola(surfaces, level):
    """At 1 N the peak passes the largest amplitude sampled: the level set leaves the data at
    the top and the FRC is two open pieces, as the reference's; never an isola."""
    frc = surfaces[0.0].frc(level)
    ref = reference_pieces(level, 0.0)
    assert all(not np.allclose(ln[0], ln[-1]) for ln in ref)
    assert frc.isolas == 0 and not frc.branch_closed.any() and frc.branches == len(ref)


def test_the_file_the_csv_and_cbc_check_keep_the_pieces_apart(tmp_path, surfaces):
    from typer.testing import CliRunner

    from cbc_cli.cli import app
    from cbc_cli.csvio import write_frc_csv
    from cbc_cli.manifold import ManifoldReport, write_manifold

    man = surfaces[RIDGE]
    frc = man.frc(0.65)
    out = tmp_path / "m.h5"
    write_results(out, Results(shipped("beam-cubic-stepped").to_yaml(), {}))
    write_manifold(out, ManifoldReport(man, [frc], man.fold_locus(), {}, 0.0, 0.0))
    with h5py.File(out, "r") as f:
        assert sorted(f["manifold/critical_points/kind"][()].tolist()) == [0, 1]
        g = f["frc/0"]
        assert np.array_equal(g["branch"][()], frc.branch) and int(g.attrs["isolas"]) == 1
        assert list(g.attrs["branch_closed"]) == [False, True]
        np.testing.assert_allclose(g.attrs["branch_peak_amplitude"], frc.branch_peaks()[0])
    res = CliRunner().invoke(app, ["check", str(out)])
    assert res.exit_code == 0, res.output
    with h5py.File(out, "a") as f:                     # pieces out of order: one line
        b = f["frc/0/branch"][()]
        f["frc/0/branch"][...] = b[::-1]
    res = CliRunner().invoke(app, ["check", str(out)])
    assert res.exit_code == 1 and "contiguous and numbered" in res.output
    (path,) = write_frc_csv(tmp_path / "csv", [frc])
    rows = list(csv.DictReader(path.open()))
    assert {r["branch"] for r in rows} == {"0", "1"} and len(rows) == frc.frequency_hz.size


def _analytic_critical(start, **shape):
    """The analytic surface's critical point nearest ``start``: scipy's root finder on its gradient
    (central differences of the closed form), independent of the grid, the GP and the Newton here."""
    from scipy.optimize import root

    def F(v):
        return np.hypot(*components(v[0], v[1], **shape))

    def grad(v, h=(1e-5, 1e-9)):
        return np.array([(F([v[0] + h[0], v[1]]) - F([v[0] - h[0], v[1]])) / (2 * h[0]),
                         1e-3 * (F([v[0], v[1] + h[1]]) - F([v[0], v[1] - h[1]])) / (2 * h[1])])

    sol = root(grad, start, method="hybr", options={"xtol": 1e-12})
    assert sol.success
    return sol.x[0], sol.x[1], float(F(sol.x))


def test_the_surfaces_critical_points_and_the_force_range_of_its_isola(surfaces):
    """The ridge makes a saddle on the backbone (the branches join there) and a minimum beyond it
    (the isola is born there): both found, within 0.15 Hz and 3 % (the issue's bars; measured
    5e-4 Hz and 0.06 %) of the analytic surface's, classified right; the isola exists between their
    forces, which the FRCs above confirm (an isola at 0.6 and 0.7 N); the single mode has none."""
    from cbc_cli.progress import critical_point_lines

    cp = surfaces[RIDGE].critical_points()
    assert sorted(cp.kind.tolist()) == [0, 1]
    for k in range(len(cp)):
        f, x, F = _analytic_critical([cp.frequency_hz[k], cp.response_amplitude[k]])
        assert abs(cp.frequency_hz[k] - f) <= 0.15 and abs(cp.response_amplitude[k] / x - 1) <= 0.03
        assert abs(cp.force_amplitude[k] / F - 1) <= 0.03
    born, joins = cp.force_amplitude[cp.kind == 1][0], cp.force_amplitude[cp.kind == 0][0]
    assert born < 0.6 < 0.7 < joins
    assert surfaces[RIDGE].frc(0.5 * (born + joins)).isolas == 1
    assert surfaces[RIDGE].frc(born - 0.03).isolas == 0 and surfaces[RIDGE].frc(joins + 0.03).isolas == 0
    lines = critical_point_lines(cp)
    assert any(line.startswith("isola born at 21.25 Hz") for line in lines), lines
    assert any(line.startswith(f"an isola exists from {born:.4g} N to {joins:.4g} N") for line in lines), lines
    assert len(surfaces[0.0].critical_points()) == 0


def test_a_minimum_along_a_long_flat_valley_from_a_candidate_cells_away():
    """analysis.critical on a closed form with the shape of the wide two-mode structure's isola
    valley: 20 um across X_f, climbing 0.56 mm/Hz, its floor's force rising only 0.49 N/Hz^2 along
    it. The grid only seeds: here its values are the surface's shifted 4 cells along the valley,
    as a GP's gridded mean misplaces the gradient's zero contours where they cross at a shallow
    angle (on the measured surface Newton's first step was 4.4 cells, which a cap of 2 cells once
    refused: the minimum was lost). The one minimum is the surface's own, to 1e-6 Hz."""
    from cbc_cli.analysis.critical import MINIMUM, critical_points

    f0, x0, F0, climb, a, across = 31.34, 1.32e-3, 0.42, 0.56e-3, 0.49, 0.05 / 2e-5 ** 2

    def gradient(f, x):
        f, x = np.asarray(f, float), np.asarray(x, float)
        u = x - x0 - climb * (f - f0)
        return (F0 + a * (f - f0) ** 2 + across * u ** 2, 2 * a * (f - f0) - 2 * across * u * climb, 2 * across * u)

    fg, xg = np.linspace(30.5, 32.2, 161), np.linspace(1e-5, 2e-3, 161)
    shift = 4 * (fg[1] - fg[0])
    G, X = np.meshgrid(fg, xg)
    cp = critical_points(fg, xg, gradient(G - shift, X - climb * shift)[0], gradient)
    assert cp.kind.tolist() == [MINIMUM]
    assert abs(cp.frequency_hz[0] - f0) < 1e-6 and abs(cp.response_amplitude[0] - x0) < 1e-9
    assert abs(cp.force_amplitude[0] - F0) < 1e-9


def test_a_gp_ripples_pair_of_critical_points_is_dropped_and_a_real_pair_kept():
    """manifold._without_ripples: a saddle and a minimum 0.0014 N apart where the GP's standard
    deviation is 0.01-0.02 N (the 23-S-curve grid's, measured at 20.1 Hz beside the backbone) are a
    ripple, both dropped; the isola's saddle and minimum 0.0145 N apart at std 0.003 N are kept."""
    from cbc_cli.analysis.critical import CriticalPoints
    from cbc_cli.manifold import _without_ripples

    cp = CriticalPoints(np.array([20.1149, 20.1424, 20.4671, 20.7106]), np.array([0.4627e-3, 0.5542e-3, 0.7812e-3, 0.9892e-3]),
                        np.array([0.02663, 0.02527, 0.11979, 0.10526]), np.array([0, 1, 0, 1], dtype=np.int8))
    kept = _without_ripples(cp, np.array([0.0101, 0.0206, 0.0032, 0.0030]), np.array([0.0122, 1e-5]))
    np.testing.assert_array_equal(kept.frequency_hz, [20.4671, 20.7106])
    assert kept.kind.tolist() == [0, 1]


def test_a_branch_is_scored_against_its_polyline_not_its_points():
    """reference.scoring.branch_amplitude_errors against a model branch through a lower fold
    (f = 30.545 Hz + 1.6 Hz/mm^2 (X_f - 0.54 mm)^2, the wide two-mode structure's) given by points
    50 um apart along X_f: points on the fold itself score within the chord's own error, 8e-5
    (the nearest of the branch's points alone scored them up to 7.9 % off); on a flat part, a
    point 2 % above the branch scores 2 %."""
    from types import SimpleNamespace

    from cbc_cli.reference.scoring import branch_amplitude_errors

    x = np.arange(0.30e-3, 0.90e-3 + 1e-12, 50e-6)
    ref = SimpleNamespace(frequency_hz=30.545 + 1.6e6 * (x - 0.54e-3) ** 2, response_amplitude=x)
    xs = np.linspace(0.31e-3, 0.89e-3, 300)                     # on the true fold, between its points
    on = SimpleNamespace(frequency_hz=30.545 + 1.6e6 * (xs - 0.54e-3) ** 2, response_amplitude=xs,
                         branch=np.zeros(xs.size, int))
    err = branch_amplitude_errors(on, 0, ref)
    # the chord's sagitta over 50 um is 1.6 Hz/mm^2 (25 um)^2 = 1e-3 Hz: 0.1 of the metric's 0.01 Hz
    assert err.max() < 1e-3, err.max()
    flat = SimpleNamespace(frequency_hz=np.linspace(27.0, 30.0, 31), response_amplitude=np.full(31, 1e-4))
    above = SimpleNamespace(frequency_hz=np.array([28.03, 29.51]), response_amplitude=np.full(2, 1.02e-4),
                            branch=np.zeros(2, int))
    np.testing.assert_allclose(branch_amplitude_errors(above, 0, flat), 0.02, rtol=1e-9)


NARROW = dict(wf=0.35, wx=0.12e-3, slope=0.5e-3)   # a ridge 0.35 Hz and 0.12 mm wide, diagonal: 0.5 mm/Hz


def test_local_gps_blend_to_one_and_follow_a_sharp_diagonal_ridge():
    """cbc_cli.gp.LocalGaussianProcess on a closed form sampled on 12 lines 1/11 apart: a flat
    plane with a Gaussian ridge 0.04 wide (a third of the lines' spacing) running diagonally. The
    blend's weights are a partition of unity (a constant is reproduced to 1e-9 between the data);
    between the lines the local GPs' mean is within 10 % of the ridge's height of the closed form
    along the ridge's crest, where one stationary GP on the same points is off by more than half
    the ridge (measured: below 0.1 % against 79-102 %: each window's rotated kernel lies along the
    ridge); the blended gradient is the mean's central difference to 1e-4."""
    from cbc_cli.gp import GaussianProcess, LocalGaussianProcess, _optimised_kernel

    def truth(z):
        return 0.2 * z[:, 0] + 0.1 * z[:, 1] + np.exp(-0.5 * ((z[:, 1] - 0.3 - 0.5 * z[:, 0]) / 0.04) ** 2)

    g0, g1 = np.meshgrid(np.linspace(0, 1, 12), np.linspace(0, 1, 41), indexing="ij")
    z = np.column_stack([g0.ravel(), g1.ravel()])
    start = np.log([1.0, 0.5, 0.5, 1e-6])
    shortest = (1 / 11, 2 / 40)
    const = LocalGaussianProcess((0.25, 0.25), 0, 0, 100, shortest).fit(z, np.full(z.shape[0], 3.0) +
                                                                        1e-12 * z[:, 0], start)
    between = np.column_stack([np.linspace(0.04, 0.96, 23), np.linspace(0.33, 0.77, 23)])
    assert np.max(np.abs(const.mean(between) - 3.0)) < 1e-9
    local = LocalGaussianProcess((0.25, 0.25), 0, 0, 60, shortest).fit(z, truth(z), start)
    one = GaussianProcess(_optimised_kernel(start, z, truth(z), 0, 0)).fit(z, truth(z))
    crest = np.column_stack([(np.arange(11) + 0.5) / 11, 0.3 + 0.5 * (np.arange(11) + 0.5) / 11])
    err_local = np.max(np.abs(local.mean(crest) - truth(crest)))
    err_one = np.max(np.abs(one.mean(crest) - truth(crest)))
    assert err_local < 0.1 and err_one > 0.5, (err_local, err_one)
    m, grad = local.mean(between, gradient=True)
    h = 1e-6
    for d in range(2):
        step = np.zeros(2)
        step[d] = h
        fd = (local.mean(between + step) - local.mean(between - step)) / (2 * h)
        assert np.max(np.abs(grad[:, d] - fd)) < 1e-4 * max(1.0, np.max(np.abs(fd)))


@pytest.mark.slow   # 20-30 s: make bench runs it; the blend and the rotated kernel are tested above
def test_local_gps_hold_a_narrow_diagonal_ridge():
    """A ridge 0.35 Hz and 0.12 mm wide whose crest climbs 0.5 mm/Hz (as a modal interaction's
    valley runs across the S-curves), sampled 0.15 Hz apart: local GPs (ResponseManifold(local=True))
    hold the isola at 0.6 N as one closed piece, its span within 0.05 Hz of the analytic surface's
    contour (measured 0.025 Hz) and the analytic surface's force at every point within 3 % of F0
    (measured 1.4 %: the issue's bar is 3 % in amplitude, and on the isola's steep sides an
    amplitude error is a far smaller share than the force's); the isola's birth (the minimum) and
    where it joins (the saddle on the backbone) within 0.15 Hz and 3 % (the issue's bars; measured
    0.004 Hz and 0.09 %, 0.035 Hz and 0.55 %) of scipy's root on the analytic gradient. Not asserted:
    the ridge's crest, a maximum, comes out 4.2 % low in force (0.01 Hz off), and a second saddle
    2.4 % high; on the same ridge without its slope every critical point is within 0.004 Hz and 0.1 %.
    (One stationary GP reports no isola here: its one length scale in X_f is the flat part's.)"""
    F, X = np.meshgrid(FREQS, AMPS, indexing="ij")
    p, q = components(F, X, **NARROW)
    man = ResponseManifold(local=True).fit(F.ravel(), X.ravel(), p.ravel(), q.ravel())
    c = man.frc(0.6)
    closed = [ln for ln in reference_pieces(0.6, **NARROW) if np.allclose(ln[0], ln[-1])]
    assert c.isolas == 1 and len(closed) == 1
    sl = c.piece(1 + int(np.nonzero(c.branch_closed[1:])[0][0]))
    f, x = c.frequency_hz[sl], c.response_amplitude[sl]
    assert abs(f.min() - closed[0][:, 0].min()) <= 0.05 and abs(f.max() - closed[0][:, 0].max()) <= 0.05
    assert np.max(np.abs(np.hypot(*components(f, x, **NARROW)) / 0.6 - 1)) <= 0.03
    cp = man.critical_points()
    born = int(np.nonzero(cp.kind == 1)[0][-1])                  # the isola's birth, beyond the ridge
    joins = int(np.nonzero(cp.kind == 0)[0][-1])                 # where it joins, on the backbone
    for k in (born, joins):   # the bars: 0.15 Hz and 3 %
        fa, xa, Fa = _analytic_critical([cp.frequency_hz[k], cp.response_amplitude[k]], **NARROW)
        assert abs(cp.frequency_hz[k] - fa) <= 0.15 and abs(cp.force_amplitude[k] / Fa - 1) <= 0.03, (k, fa, Fa)
        assert abs(cp.response_amplitude[k] / xa - 1) <= 0.03
    assert cp.force_amplitude[born] < 0.6 < cp.force_amplitude[joins]


def test_a_rotated_kernel_finds_a_diagonal_features_axes():
    """The rotated RBF's likelihood gradient (written out, the angle's included) is right: the
    optimum on samples of sin(3 (z0 + z1)) has the short length scale along (1, 1) - the angle
    45 deg within 1 deg - and the central-difference gradient of the log likelihood there is zero
    in every free hyperparameter."""
    import math

    from cbc_cli.gp import Kernel, _optimised_kernel, _squared_distances

    rng = np.random.default_rng(0)
    z = rng.uniform(0, 1, (40, 2))
    y = np.sin(3 * (z[:, 0] + z[:, 1])) + 0.01 * rng.normal(size=40)
    theta = np.array([0.1, math.log(0.3), math.log(0.6), math.log(1e-3), 0.4])
    k = _optimised_kernel(theta, z, y, 0, 0, rotated=True)
    assert abs(math.degrees(k.angle) - 45.0) < 1.0 and k.length_scale[0] < 0.1 * k.length_scale[1]

    def lml(t):
        kk = Kernel(t)
        yn = (y - y.mean()) / y.std()
        u = kk.transform(z)
        gram = kk.constant * np.exp(-0.5 * _squared_distances(u, u)) + (kk.noise_level + 1e-10) * np.eye(40)
        return -0.5 * yn @ np.linalg.solve(gram, yn) - np.log(np.diag(np.linalg.cholesky(gram))).sum()

    free = [j for j in range(5) if j != 2]                      # l2 sits at its bound (y is constant along it)
    grad = [(lml(k.theta + h) - lml(k.theta - h)) / 2e-6 for h in np.eye(5)[free] * 1e-6]
    assert np.max(np.abs(grad)) < 1e-2, grad


# ----------------------------------------------------------------------------- the model's side

TWO_MODE = {"modes": [{"natural_frequency": 20.0, "damping_ratio": 0.005, "modal_mass": 1.0},
                      {"natural_frequency": 61.0, "damping_ratio": 0.005, "modal_mass": 1.0}],
            "nonlinearity": [{"type": "polynomial_stiffness", "coefficients": {3: 1.4e9}}]}


def _model(system):
    from cbc_cli.config import parse_config
    from cbc_cli.reference.harmonic_balance import Model

    return Model.from_config(parse_config({
        "name": "two-mode", "system": system, "controller": {"kp": 0.0, "kd": 50.0},
        "strategy": {"type": "stepped", "amplitude_start": 1e-5, "amplitude_stop": 3e-3, "amplitude_step": 1e-5},
        "experiment": {"frequencies": [20.0], "sample_rate": 5000.0, "harmonics": 5}}))


def test_the_model_converges_through_a_3_to_1_interaction_at_15_harmonics():
    """Modes at 20 and 61 Hz, a cubic at the drive point: the backbone's third harmonic meets the
    second mode. Before, harmonic balance stopped on 21 of 71 such S-curves (19-22.5 Hz, to 3 mm);
    warm starts along the amplitude (secant, sub-steps) and along the frequency solve every point.
    Each is checked against the same equations evaluated on twice the time samples (an AFT grid
    of its own) and against 21 harmonics (the truncation)."""
    from cbc_cli.reference.branches import surface
    from cbc_cli.reference.harmonic_balance import HarmonicBalance, scurve

    model = _model(TWO_MODE)
    freqs, amps = np.linspace(21.0, 22.5, 16), np.linspace(1e-5, 3e-3, 150)
    F, X, failed = surface(model, freqs, amps, 15)
    assert failed == 0 and np.all(np.isfinite(F))
    fine = HarmonicBalance(model, 15, n_time=1024)
    for i, j in ((5, 140), (11, 149), (15, 90)):
        r = fine.residual(X[i, j], 2 * np.pi * freqs[i])
        assert np.max(np.abs(r[fine.nf])) <= 1e-8 * F[i, j]
        assert abs(np.hypot(r[1], r[2]) / F[i, j] - 1) <= 1e-10
    r21 = scurve(model, freqs[11], amps, harmonics=21, strict=False)
    assert r21.failed == 0
    assert np.max(np.abs(F[11] / r21.force_amplitude - 1)) <= 1e-6


def test_every_branch_of_the_models_frc_and_no_false_isola():
    """The model's FRC at a force as its pieces: the beam's single mode is one open branch (the
    continuation from the span's low end; every crossing of the S-curve grid lies on it); on the
    two-mode structure the grid's crossings that a continuation runs back onto the main branch
    are that branch again (counted), never an isola. Every point holds the force."""
    from cbc_cli.reference.branches import frc_branches
    from cbc_cli.reference.harmonic_balance import HarmonicBalance

    beam = _model({"mass": 1.0, "natural_frequency": 78.3, "damping_ratio": 0.0035,
                   "nonlinearity": [{"type": "polynomial_stiffness", "coefficients": {3: 3.0e11}}]})
    got = frc_branches(beam, 1.0, (76.0, 90.0), 6e-4, harmonics=7, frequencies=21, amplitudes=41)
    assert len(got.curves) == 1 and got.closed == [False] and got.isolas == 0 and got.seeds > 0
    two = _model(TWO_MODE)
    got = frc_branches(two, 0.3, (19.0, 23.0), 3e-3, harmonics=9, frequencies=31, amplitudes=61, stability=False)
    assert got.isolas == 0 and got.failed == 0 and len(got.curves) == 1
    hb = HarmonicBalance(two, 9)
    f, x, fh, _, branch = got.joined()
    for k in range(0, f.size, 17):
        r = hb.residual(x[k], 2 * np.pi * f[k])
        assert abs(np.hypot(r[1], r[2]) / 0.3 - 1) <= 1e-8 and np.max(np.abs(r[hb.nf])) <= 1e-8


def _model_critical_points(model, nf, na, harmonics=9, span=(19.5, 21.5), top=1.6e-3):
    from cbc_cli.reference.branches import surface
    from cbc_cli.reference.critical import model_critical_points

    fg, ag = np.linspace(*span, nf), np.linspace(top / na, top, na)
    F, X, _ = surface(model, fg, ag, harmonics)
    return model_critical_points(model, fg, ag, F, X, harmonics)


def test_the_models_critical_points_on_harmonic_balance():
    """The two-mode structure's surface has one minimum (an isola born above the main resonance)
    and one saddle (it joins the main branch), refined on harmonic balance along the S-curves'
    valley: the same on two grids to 1e-6 Hz and 1e-7 of force (a convergence study: the grid only
    seeds), and at 9 harmonics within 1e-6 of 15 (the config's). Their forces bound the isola
    (next test)."""
    from cbc_cli.reference.harmonic_balance import Model

    model = Model.from_config(shipped("two-mode-isola"))
    a = _model_critical_points(model, 21, 41)
    b = _model_critical_points(model, 31, 61)
    assert sorted(a.kind.tolist()) == [0, 1] and sorted(b.kind.tolist()) == [0, 1]
    assert np.max(np.abs(a.frequency_hz - b.frequency_hz)) < 1e-6
    assert np.max(np.abs(a.force_amplitude / b.force_amplitude - 1)) < 1e-7
    lo, sad = int(np.nonzero(a.kind == 1)[0][0]), int(np.nonzero(a.kind == 0)[0][0])
    assert 20.6 < a.frequency_hz[lo] < 20.9 and 20.3 < a.frequency_hz[sad] < 20.6
    assert a.force_amplitude[lo] < 0.11 < a.force_amplitude[sad]            # the isola at 0.11 N between
    assert a.response_amplitude[lo] > a.response_amplitude[sad]
    c = _model_critical_points(model, 21, 41, harmonics=15)
    assert np.max(np.abs(c.force_amplitude / a.force_amplitude - 1)) < 1e-6


def test_the_shipped_two_mode_structures_isola_by_the_model_and_in_time():
    """configs/two-mode-isola.yaml: the model's FRC at 0.11 N has a closed branch above the main
    resonance, none at 0.10 N (below the surface's minimum) nor at 0.125 N (past the saddle, where it
    has joined the main branch). Checked in time, independently of harmonic balance: integrating
    the structure (RK4, its two modes) from the isola's stable orbit, it stays on the isola for 200
    periods; from rest, at the same frequency and force, it settles on the main branch's small
    response. Two orbits at one forcing: the isola is detached, and no sweep from rest finds it."""
    from cbc_cli.kernels.openloop import integrate_forced_modal
    from cbc_cli.nonlinearity import pack
    from cbc_cli.reference.branches import frc_branches
    from cbc_cli.reference.harmonic_balance import Model

    from cbc_cli.reference.critical import _extremum_along_x, _Surface

    model = Model.from_config(shipped("two-mode-isola"))
    kw = dict(harmonics=9, frequencies=41, amplitudes=61)
    cp = _model_critical_points(model, 21, 41)
    f_min, f_sad = cp.force_amplitude[cp.kind == 1][0], cp.force_amplitude[cp.kind == 0][0]
    # the critical points bound the isola's forces: none just below the minimum, none just past the saddle
    assert frc_branches(model, 0.99 * f_min, (19.5, 21.5), 1.6e-3, stability=False, **kw).isolas == 0
    assert frc_branches(model, 1.01 * f_sad, (19.5, 21.5), 1.6e-3, stability=False, **kw).isolas == 0
    got = frc_branches(model, 0.11, (19.5, 21.5), 1.6e-3, **kw)
    assert got.isolas == 1 and got.closed == [False, True]
    iso, main = got.curves[1], got.curves[0]
    assert 20.55 <= iso.frequency_hz.min() < iso.frequency_hz.max() <= 21.0
    # its tips are folds at 0.11 N: there the valley floor of the S-curve (its minimum along X_f,
    # by Brent's method, not by the continuation) is 0.11 N - the whole isola, not cut at its seed
    surface = _Surface(model, 9, lambda f, x: None)
    for tip in (iso.frequency_hz.min(), iso.frequency_hz.max()):
        k = int(np.argmin(np.abs(iso.frequency_hz - tip)))
        x = iso.response_amplitude[k]
        floor = _extremum_along_x(surface, tip, 0.97 * x, 1.03 * x, 1, None)[1]
        assert abs(floor / 0.11 - 1.0) < 2e-3, (tip, floor)
    assert iso.response_amplitude.min() > main.response_amplitude.max()       # above the main resonance
    assert iso.stable.any() and not iso.stable.all()                          # a stable side and an unstable one
    k = int(np.argmax(np.where(iso.stable, iso.response_amplitude, -np.inf)))  # its stable orbit's top
    f, X, Fh = iso.frequency_hz[k], iso.response_harmonics[k], iso.force_harmonics[k]
    omega = 2 * np.pi * f
    poly, terms = pack(model.terms)
    modal = np.array(model.modes, dtype=float)
    q, v = np.zeros(2), np.zeros(2)
    for j, (m, c, kk) in enumerate(model.modes):        # the modal state of the orbit at t = 0
        for h in range(1, (X.size - 1) // 2 + 1):
            A = model.dynamic_stiffness(h * omega) * complex(X[2 * h], -X[2 * h - 1]) / complex(kk - m * (h * omega) ** 2,
                                                                                             c * h * omega)
            q[j] += A.real
            v[j] += (1j * h * omega * A).real
    force = np.ascontiguousarray(Fh, dtype=float)
    period, steps = 2 * np.pi / omega, 400

    def peak_after(q, v, periods):
        t = 0.0
        for _ in range(periods):
            integrate_forced_modal(q, v, t, period, steps, force, omega, modal, poly, terms)
            t += period
        peak = 0.0
        for _ in range(20):
            integrate_forced_modal(q, v, t, period / 20, steps // 20, force, omega, modal, poly, terms)
            t += period / 20
            peak = max(peak, abs(q.sum()))
        return peak

    on_isola = peak_after(q.copy(), v.copy(), 200)
    from_rest = peak_after(np.zeros(2), np.zeros(2), 1500)
    x1 = np.hypot(X[1], X[2])
    assert abs(on_isola / x1 - 1) < 0.15, (on_isola, x1)             # the drive point's peak, harmonics included
    assert from_rest < 0.5 * iso.response_amplitude.min(), (from_rest, iso.response_amplitude.min())


def test_cbc_reference_writes_every_branch_of_a_two_mode_structure(tmp_path):
    """`cbc reference --force` on several modes: /frc/<j> with the isola as its own closed branch
    at 0.11 N (none past the saddle: the test above, at 0.125 N); the layout checked; the summary
    names the isola."""
    from typer.testing import CliRunner

    from cbc_cli.cli import app

    out = tmp_path / "ref.h5"
    res = CliRunner().invoke(app, ["reference", str(CONFIGS / "two-mode-isola.yaml"), "--force", "0.11",
                                   "-o", str(out), "--points", "10", "--harmonics", "9"])
    assert res.exit_code == 0, res.output
    assert "1 isola(s)" in res.output and "isola 20.5" in res.output and "(closed)" in res.output
    with h5py.File(out, "r") as f:
        a = f["frc/0"]
        assert int(a.attrs["isolas"]) == 1 and list(a.attrs["branch_closed"]) == [False, True]
        iso = a["branch"][()] == 1
        fr = a["frequency_hz"][()][iso]
        assert 20.55 <= fr.min() and fr.max() <= 21.0
        assert a["stable"][()][iso].any() and not a["stable"][()][iso].all()
        cp = f["reference/critical_points"]
        assert sorted(cp["kind"][()].tolist()) == [0, 1]
    assert "isola born at 20.7" in res.output and "branches join at 20.4" in res.output
    assert "an isola exists from 0.1056 N to 0.1205 N" in res.output
    res = CliRunner().invoke(app, ["check", str(out)])
    assert res.exit_code == 0, res.output


# ----------------------------------------------------------------------------- folds through them


def test_fold_curves_critical_points_from_a_closed_form_sequence():
    """strategies.folds.fold_critical_points on fold points whose force follows closed forms in
    frequency: along the lower folds (S-curve minima) a minimum of the force (an isola born, +1) at
    20.73 Hz and a maximum (branches join, 0) at 20.43 Hz, each the vertex of a parabola;
    along the upper folds a maximum (-1); a monotone curve and a one-sided extreme at a curve's end
    give none. The saddle's vertex is the parabola's through three points, the minimum's and the
    maximum's the weighted least-squares one through five (exact on a parabola either way); the
    force's standard error propagated from the points' force_std, smaller through five."""
    from cbc_cli.strategies.folds import fold_critical_points

    f = np.linspace(20.2, 21.1, 19)
    lower = np.where(f > 20.55, 0.1056 + 0.2 * (f - 20.73) ** 2, 0.1205 - 0.3 * (f - 20.43) ** 2)
    upper = 0.9 - 0.5 * (f - 20.9) ** 2
    d = {"frequency_hz": np.concatenate([f, f]), "response_amplitude": np.concatenate([1e-3 * f / 20, 5e-4 * f / 20]),
         "force_amplitude": np.concatenate([lower, upper]), "force_std": np.full(38, 0.004),
         "kind": np.array([-1] * 19 + [1] * 19, dtype=np.int8)}
    cp = fold_critical_points(d)
    assert sorted(cp["kind"].tolist()) == [-1, 0, 1]
    # each the vertex of its fitted parabola: exact where the closed form is one
    for kind, fv, Fv in ((1, 20.73, 0.1056), (0, 20.43, 0.1205), (-1, 20.9, 0.9)):
        k = int(np.nonzero(cp["kind"] == kind)[0][0])
        assert abs(cp["frequency_hz"][k] - fv) < 1e-9 and abs(cp["force_amplitude"][k] - Fv) < 1e-12
    assert np.all((cp["force_std"] > 0.0) & (cp["force_std"] < 0.004 * np.sqrt(3)))
    std = {int(k): v for k, v in zip(cp["kind"], cp["force_std"])}
    assert std[1] < std[0] and std[-1] < std[0]
    mono = dict(d, force_amplitude=np.concatenate([np.linspace(0.2, 0.1, 19), np.linspace(0.9, 0.5, 19)]))
    assert fold_critical_points(mono)["kind"].size == 0
    # beside a curve's end, one point a little off (0.006 N against force_std 0.008 N) is no
    # extremum: the curve does not rise away from it beyond the scatter on the end's side; with
    # force_std 0.001 N the same point is one, a maximum of the data
    bump = np.linspace(0.42, 0.45, 10)
    bump[8] += 0.006
    near_end = dict(d, frequency_hz=f[:10] + 11.0, force_amplitude=bump, response_amplitude=d["response_amplitude"][:10],
                    force_std=np.full(10, 0.008), kind=np.full(10, -1, dtype=np.int8))
    assert fold_critical_points(near_end)["kind"].size == 0
    assert fold_critical_points(dict(near_end, force_std=np.full(10, 0.001)))["kind"].tolist() == [0]


@pytest.mark.parametrize("name, span, printed", [
    ("two-mode-isola-folds", (19.5, 21.5), ("isola born at 20.7", "branches join at 20.4")),
    ("two-mode-wide-isola-folds", (29.5, 33.0), ("isola born at 31.3", "branches join at 30.8"))])
def test_the_shipped_two_mode_folds_locate_the_isolas_birth_and_merge(tmp_path, name, span, printed):
    """configs/<name>.yaml by `cbc run` (both structures): both fold curves followed down in
    frequency, fold points measured halfway about each extremum of the force along them;
    /folds/0/critical_points holds the isola's birth and where it joins (and nothing from the
    points' scatter), printed with their force_std; against the model's (reference.critical, 15
    harmonics): each within 0.05 Hz and 1 % (the issue's bars; measured: the first structure's
    birth 0.008 Hz and +0.59 %, its join 0.016 Hz and +0.2 %; the second's birth 0.018 Hz and
    +0.71 %, its join 0.011 Hz and -0.03 %) and within 2 force_std; the layout checked."""
    from typer.testing import CliRunner

    from cbc_cli.cli import app
    from cbc_cli.reference.harmonic_balance import Model

    out = tmp_path / "folds.h5"
    res = CliRunner().invoke(app, ["run", str(CONFIGS / f"{name}.yaml"), "-o", str(out)])
    assert res.exit_code == 0, res.output
    with h5py.File(out, "r") as f:
        cp = {k: f["folds/0/critical_points"][k][()] for k in f["folds/0/critical_points"]}
    cfg = shipped(name)
    model = _model_critical_points(Model.from_config(cfg), 21, 41, harmonics=15, span=span,
                                   top=cfg.strategy.amplitude_stop * 1.15)
    assert sorted(cp["kind"].tolist()) == [0, 1]
    for kind in (1, 0):
        k = int(np.nonzero(cp["kind"] == kind)[0][0])
        j = int(np.nonzero(model.kind == kind)[0][0])
        assert abs(cp["frequency_hz"][k] - model.frequency_hz[j]) <= 0.05
        assert abs(cp["force_amplitude"][k] - model.force_amplitude[j]) <= 2 * cp["force_std"][k]
        assert abs(cp["force_amplitude"][k] / model.force_amplitude[j] - 1) <= 0.01
    assert printed[0] in res.output and printed[1] in res.output and "+- 0.00" in res.output
    res = CliRunner().invoke(app, ["check", str(out)])
    assert res.exit_code == 0, res.output


def test_the_fold_curve_figure_draws_every_fold_of_a_two_mode_model():
    """plots.plot_fold_curves beneath a two-mode structure's fold curves: the model's folds from
    its S-curve grid (reference.api.reference_folds, as `cbc reference --folds`), not one fold pair
    per frequency (which stopped the plot where harmonic balance failed at 31.4 Hz, 1.78 mm); each
    drawn point a fold of harmonic balance's own S-curve: F_f higher (lower) on both sides of a
    lower (upper) fold at +-0.5 % of X_f."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from cbc_cli.plots import plot_fold_curves
    from cbc_cli.reference.api import reference_folds
    from cbc_cli.reference.harmonic_balance import Model, scurve

    cfg = shipped("two-mode-wide-isola-folds")
    fig, ax = plt.subplots()
    plot_fold_curves(ax, {}, cfg)
    drawn = np.concatenate([ln.get_xydata() for ln in ax.get_lines() if ln.get_label() != "_child"] or [np.zeros((0, 2))])
    plt.close(fig)
    d = reference_folds(cfg, harmonics=5, frequencies=30)["datasets"]
    assert d["frequency_hz"].size >= 20 and {-1, 1} <= set(d["kind"].tolist())
    np.testing.assert_allclose(np.sort(drawn[:, 1]), np.sort(d["force_amplitude"]))
    model = Model.from_config(cfg)
    for k in np.linspace(0, d["frequency_hz"].size - 1, 4).round().astype(int):
        x = d["response_amplitude"][k]
        F = scurve(model, d["frequency_hz"][k], x * np.array([0.995, 1.0, 1.005]), harmonics=5).force_amplitude
        assert (F[0] - F[1]) * (F[2] - F[1]) > 0 and np.sign(F[0] - F[1]) == -d["kind"][k], (k, F)


def _shipped_model():
    from cbc_cli.reference.harmonic_balance import Model

    return Model.from_config(shipped("two-mode-isola"))


def test_cbc_reference_folds_on_several_modes(tmp_path):
    """`cbc reference --folds` on the two-mode structure: every fold of its S-curves (several
    pairs where the modes interact) instead of stopping where harmonic balance from a cold start
    did not converge; the lower folds' force along the valley has its minimum at the surface's
    minimum (the critical point, written beside them) to 0.1 % (the grid's frequencies 0.065 Hz
    apart: a parabola's floor moves 0.2 % of the valley's depth); the layout checked."""
    from typer.testing import CliRunner

    from cbc_cli.cli import app

    out = tmp_path / "folds.h5"
    res = CliRunner().invoke(app, ["reference", str(CONFIGS / "two-mode-isola.yaml"), "--folds", "--points", "10",
                                   "--harmonics", "9", "-o", str(out)])
    assert res.exit_code == 0, res.output
    assert "the cusp is not computed" in res.output and "isola born at 20.73 Hz" in res.output
    with h5py.File(out, "r") as f:
        g, cp = f["folds/0"], f["reference/critical_points"]
        kind, fr, force = g["kind"][()], g["frequency_hz"][()], g["force_amplitude"][()]
        low = (kind == -1) & (fr > 20.55) & (fr < 20.95)
        born = cp["kind"][()] == 1
        assert abs(force[low].min() / cp["force_amplitude"][()][born][0] - 1) < 1e-3
    assert CliRunner().invoke(app, ["check", str(out)]).exit_code == 0
