"""Swept CBC's sweep correction: the force a growing amplitude needs, removed to first order."""

import math

import numpy as np
import pytest
import yaml

from cbc_cli import tasks
from cbc_cli.config import load_config, parse_config
from cbc_cli.manifold import amplitude_rate, fit_scurves, sweep_corrected
from cbc_cli.reference.harmonic_balance import Model, frc

from .helpers import CONFIGS, beam_config

M, C, K, K3 = 1.0, 2 * 0.0035 * 2 * math.pi * 78.3, (2 * math.pi * 78.3) ** 2, 3e11


class ExactManifold:
    """The steady F_p, F_q of the cubic beam mode (first harmonic, closed form)."""

    frequency_range_ = (76.0, 91.0)

    def predict(self, f, x):
        w = 2 * math.pi * np.asarray(f)
        return (K - M * w**2) * x + 0.75 * K3 * x**3, C * w * x


def test_correction_removes_the_ramp_force_of_one_mode_exactly():
    # x = A(t) sin(wt) with A' = rate: m x'' + c x' adds c A' in phase and 2 m w A' in
    # quadrature; the correction takes both out with the manifold's derivatives in w
    f = np.array([76.0, 80.0, 83.25, 88.0, 91.0])
    x = np.array([1e-5, 1e-4, 3e-4, 5e-4, 6e-4])
    rate = np.full(5, 4e-5)
    p0, q0 = ExactManifold().predict(f, x)
    w = 2 * math.pi * f
    p, q = sweep_corrected(ExactManifold(), f, x, p0 + C * rate, q0 + 2 * M * w * rate, rate)
    # central differences of a quadratic in w are exact: only round-off remains
    assert np.allclose(p, p0, rtol=1e-9, atol=1e-9)
    assert np.allclose(q, q0, rtol=1e-9, atol=1e-12)


def test_swept_points_grow_at_the_sweep_rate():
    cfg = beam_config("swept", amplitude_stop=5e-4)
    s = tasks.run_scurve(cfg, 0)
    rate = amplitude_rate(s)
    # after the start-up (the LMS and the ramp's first periods) X_f follows X*_f = eta t
    late = rate[s.points // 4:]
    assert np.median(late) == pytest.approx(4e-5, rel=0.01)
    stepped = tasks.run_scurve(beam_config("stepped"), 0)
    assert not amplitude_rate(stepped).any()  # steady points: nothing to correct


@pytest.fixture(scope="module")
def hsh_swept():
    """Eq. 26 under swept CBC at Table 3's eta on 16 frequencies: the paper's case where the
    ramp's inertia 2 m w eta = 0.040 N is 6.7 % of the 0.6 N forcing."""
    data = yaml.safe_load(load_config(CONFIGS / "paper" / "hsh-swept.yaml").to_yaml())
    data.pop("output")
    cfg = parse_config(data)
    curves = [tasks.run_scurve(cfg, i) for i in range(len(cfg.experiment.frequency_list))]
    fr = cfg.experiment.frequency_list
    ref = frc(Model.from_config(cfg), 0.6, (min(fr), max(fr)), harmonics=9, stability=False)  # the peak only
    return curves, ref


def test_corrected_swept_frc_peak_is_within_one_percent(hsh_swept):
    curves, ref = hsh_swept
    peak = ref.response_amplitude.max()
    man = fit_scurves(curves)
    raw = man.as_recorded_.frc(0.6).response_amplitude.max() / peak - 1
    assert fit_scurves(curves, sweep_correction=False).frc(0.6).response_amplitude.max() / peak - 1 == raw
    fixed = man.frc(0.6).response_amplitude.max() / peak - 1
    print(f"peak error: as recorded {raw:+.2%}, corrected {fixed:+.2%}")
    assert man.sweep_corrected_
    # first-order prediction of the raw error: -2 m w eta / F0 = -6.7 % at 80 Hz
    assert raw == pytest.approx(-2 * M * 2 * math.pi * 80.5 * 4e-5 / 0.6, abs=0.01)
    # the correction leaves second-order terms (eta / (w X) ~ 3e-4) and the GP's error
    assert abs(fixed) < 0.01


def test_cli_records_whether_swept_points_were_corrected(tmp_path):
    import h5py
    from typer.testing import CliRunner

    from cbc_cli.cli import app
    from cbc_cli.store import ResultsWriter

    cfg = beam_config("swept", frequencies=(77.0, 78.5, 80.0, 81.5), amplitude_stop=2.5e-4)
    peaks = {}
    for flag in ([], ["--no-sweep-correction"]):
        h5 = tmp_path / f"swept{len(flag)}.h5"
        w = ResultsWriter(h5, cfg.to_yaml())
        for i in range(4):
            w.commit(i, tasks.run_scurve(cfg, i))
        res = CliRunner().invoke(app, ["manifold", str(h5), "--force", "0.3", *flag])
        assert res.exit_code == 0, res.output
        assert ("swept points corrected" in res.output) == (not flag)
        with h5py.File(h5) as f:
            assert bool(f["manifold"].attrs["sweep_corrected"]) == (not flag)
            peaks[bool(flag)] = f["frc/0/response_amplitude"][()].max()
    # the correction raises the peak (its size is tested on eq. 26 above): F0 / (F0 - 2 m w eta)
    # = +15 % at 0.3 N, 79.4 Hz if the four S-curves held the peak exactly
    assert peaks[False] / peaks[True] - 1 > 0.05


def test_correction_holds_for_six_modes():
    # six-mode beam (Table 2) under swept CBC at Table 3's eta: the manifold's own frequency
    # derivatives stand for D'(iw) of all six modes; the corrected peak must land on the
    # six-mode model's (near mode 3 the others add little to D': a correction with mode 3's
    # mass alone gave -0.07 % here)
    data = yaml.safe_load(load_config(CONFIGS / "beam-six-modes-stepped.yaml").to_yaml())
    data["strategy"] = {"type": "swept", "amplitude_start": 1e-5, "amplitude_stop": 5e-4, "sweep_rate": 4e-5}
    data["experiment"]["frequencies"] = list(np.linspace(76.0, 91.0, 16))
    data.pop("output", None)
    cfg = parse_config(data)
    curves = [tasks.run_scurve(cfg, i) for i in range(16)]
    peak = frc(Model.from_config(cfg), 0.6, (76.0, 91.0), harmonics=7, stability=False).response_amplitude.max()
    man = fit_scurves(curves)
    raw = man.as_recorded_.frc(0.6).response_amplitude.max() / peak - 1
    fixed = man.frc(0.6).response_amplitude.max() / peak - 1
    print(f"six modes, 0.6 N: as recorded {raw:+.2%}, corrected {fixed:+.2%}")
    assert raw < -0.03          # the bias is there (measured -4.1 %)
    assert abs(fixed) < 0.01    # and gone to the GP's accuracy (measured -0.36 %)
