"""Offline, stepped, swept, uncorrected on the paper's beam cubic (Table 4, Figs. 11, 12, 14)."""


import h5py
import numpy as np
import pytest
from typer.testing import CliRunner

from cbc_cli.cli import app
from cbc_cli.compare import score_scurve
from cbc_cli.reference.harmonic_balance import Model, frc
from cbc_cli.reference.sweeps import sweeps_up_down
from cbc_cli.strategies import get

from .helpers import assert_layout, CONFIGS, beam_config

F = 83.25


@pytest.fixture(scope="module")
def runs():
    """All four strategies to 7e-4 m, where |X3| exceeds 1 % of X_f (above X_f ~ 5.4e-4 m)."""
    out = {}
    for name in ("offline", "stepped", "swept", "uncorrected"):
        cfg = beam_config(name, amplitude_stop=7e-4)
        s = get(name).run(cfg, F)
        force_err, x3_err = score_scurve(Model.from_config(cfg), s)
        out[name] = (cfg, s, force_err, x3_err)
    return out


def test_all_complete(runs):
    for name, (_, s, _, _) in runs.items():
        assert s.status == "complete", name


def test_offline_is_the_slowest_strategy_that_waits(runs):
    # its corrections cost waits: paper 32 s against stepped 18 s (ratio 1.8)
    t = {k: v[1].experiment_time_s for k, v in runs.items()}
    assert t["offline"] > 1.3 * t["stepped"]
    assert t["offline"] > t["uncorrected"]
    assert runs["offline"][1].corrections.sum() > 0


def test_swept_time_is_the_ramp(runs):
    # the swept experiment time is the ramp (stop - start) / eta plus one initial settle
    cfg, s, _, _ = runs["swept"]
    st = cfg.strategy
    ramp = (st.amplitude_stop - st.amplitude_start) / st.sweep_rate
    assert ramp < s.experiment_time_s < ramp + 1.0
    assert s.points == pytest.approx(ramp * F, abs=2)  # one point per period


def test_invasiveness_ordering(runs):
    inv = {k: v[1].invasiveness.max() for k, v in runs.items()}
    assert inv["offline"] <= 1.5 * inv["stepped"]
    assert inv["stepped"] * 10 <= inv["uncorrected"]
    # measured here: the slow ramp lets the LMS track better than a step jolts it
    assert inv["swept"] < inv["stepped"]


def test_offline_corrections_meet_the_tolerance(runs):
    cfg, s, _, _ = runs["offline"]
    st = cfg.strategy
    met = (s.invasiveness < st.tol_invasiveness_abs) | (s.invasiveness / s.force_amplitude < st.tol_invasiveness_rel)
    assert np.all(met[s.converged == 1])
    assert s.corrections.shape == (s.points,)
    assert np.all(s.corrections <= st.max_corrections)


def test_force_error_against_model(runs):
    assert np.median(runs["offline"][2]) < 0.01
    assert np.median(runs["stepped"][2]) < 0.01
    assert np.median(runs["swept"][2]) < 0.05


def test_swept_error_shrinks_when_the_rate_halves(runs):
    cfg, s, err, _ = runs["swept"]
    slow = beam_config("swept", amplitude_stop=7e-4, sweep_rate=cfg.strategy.sweep_rate / 2)
    err_slow, _ = score_scurve(Model.from_config(slow), get("swept").run(slow, F))
    assert np.median(err_slow) < 0.75 * np.median(err)
    assert np.max(err_slow) < 0.75 * np.max(err)


def test_third_harmonic_matches_model_when_noninvasive(runs):
    # where |X3| > 1 % of X_f: offline and stepped within 10 % (measured < 1 %); the uncorrected
    # controller damps the 3rd harmonic (kd * 3w against k - 9 m w^2) and is off by more
    for name in ("offline", "stepped"):
        x3 = runs[name][3]
        assert x3.size >= 10 and np.max(x3) < 0.10, name
    assert np.median(runs["uncorrected"][3]) > 2 * np.median(runs["stepped"][3])
    assert np.median(runs["uncorrected"][3]) > 0.02


def test_history_has_one_row_per_period(runs):
    for name, (_, s, _, _) in runs.items():
        rows = s.history.time.size
        assert rows == pytest.approx(s.experiment_time_s * F, abs=1.5), name
        assert np.all(np.diff(s.history.time) > 0)


@pytest.fixture(scope="module")
def sweeps():
    cfg = beam_config("stepped", frequencies=(76.0, 91.0))
    model = Model.from_config(cfg)
    return sweeps_up_down(cfg, 1.0), frc(model, 1.0, (76.0, 91.0), harmonics=7)


def branches(ref):
    """Upper-stable, unstable and lower-stable branches of an FRC with two folds."""
    d = np.diff(ref.frequency_hz)
    t1, t2 = np.nonzero(np.sign(d[1:]) != np.sign(d[:-1]))[0][:2] + 1
    f, x = ref.frequency_hz, ref.response_amplitude
    return (f[:t1 + 1], x[:t1 + 1]), (f[t1:t2 + 1][::-1], x[t1:t2 + 1][::-1]), (f[t2:], x[t2:])


def test_sweep_up_jumps_down_after_the_peak(sweeps):
    # the jump takes tens of cycles (decay time 1 / (zeta w) ~ 50 cycles): compare the peak
    # with the level 200 cycles later, and locate the peak at the model's upper fold
    # a sweep lags the steady state, so the drop comes a little past the fold: locate it as
    # the first cycle below half the running maximum
    (up, down), ref = sweeps
    a = up.response_amplitude
    peak = np.maximum.accumulate(a)
    j = int(np.nonzero(a < 0.5 * peak)[0][0])
    assert a[min(j + 200, a.size - 1)] < peak[j] / 4
    (fu, xu), _, _ = branches(ref)
    assert up.frequency_hz[j] == pytest.approx(fu[-1], abs=0.5)
    assert peak[j] == pytest.approx(xu[-1], rel=0.03)


def test_sweep_down_jumps_up_at_the_lower_fold(sweeps):
    (up, down), ref = sweeps
    a = down.response_amplitude
    rise = a[100:] / a[:-100]
    j = int(np.argmax(rise))
    assert rise[j] > 1.5
    _, _, (fl, xl) = branches(ref)
    assert down.frequency_hz[j] == pytest.approx(fl[0], abs=0.5)


def test_sweeps_never_reach_the_unstable_branch(sweeps):
    # where the unstable branch is >= 20 % away from both stable branches, neither sweep
    # comes within 10 % of it: open-loop testing cannot see what CBC identifies there
    (up, down), ref = sweeps
    (fu, xu), (fm, xm), (fl, xl) = branches(ref)
    upper = np.interp(fm, fu, xu)
    lower = np.interp(fm, fl, xl)
    apart = (np.abs(xm / upper - 1) > 0.2) & (np.abs(xm / lower - 1) > 0.2)
    assert apart.sum() >= 10
    for sw in (up, down):
        order = np.argsort(sw.frequency_hz)
        near = np.interp(fm[apart], sw.frequency_hz[order], sw.response_amplitude[order])
        assert np.all(np.abs(near / xm[apart] - 1) > 0.1), sw.direction


def test_cbc_compare_writes_table_and_groups(tmp_path):
    out = tmp_path / "c.h5"
    res = CliRunner().invoke(app, ["compare", str(CONFIGS / "beam-cubic-stepped.yaml"), "-o", str(out),
                                   "--strategies", "stepped,swept,uncorrected"])
    assert res.exit_code == 0, res.output
    assert "| stepped |" in res.output and "Swept CBC matches stepped CBC's median force error" in res.output
    assert_layout(out)
    with h5py.File(out) as f:
        assert set(f["compare"]) == {"stepped", "swept", "uncorrected"}
        assert "| swept |" in f["compare"].attrs["table_markdown"]
        assert sorted({f[f"scurves/{i}"].attrs["strategy"] for i in f["scurves"]}) == ["stepped", "swept", "uncorrected"]
    assert out.with_suffix(".md").read_text().startswith("# beam-cubic-stepped")


def test_cbc_sweep_writes_sweep_groups(tmp_path):
    out = tmp_path / "s.h5"
    res = CliRunner().invoke(app, ["sweep", str(CONFIGS / "beam-cubic-manifold.yaml"), "--force", "1.0",
                                   "--rate", "0.5", "-o", str(out)])
    assert res.exit_code == 0, res.output
    with h5py.File(out) as f:
        for d in ("up", "down"):
            g = f[f"sweeps/{d}"]
            assert g.attrs["force_amplitude"] == 1.0 and g.attrs["rate_hz_per_s"] == 0.5
            assert g["frequency_hz"].shape == g["response_amplitude"].shape
        assert np.all(np.diff(f["sweeps/up/frequency_hz"][()]) > 0)
        assert np.all(np.diff(f["sweeps/down/frequency_hz"][()]) < 0)
    assert_layout(out)
