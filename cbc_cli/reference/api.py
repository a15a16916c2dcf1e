"""Python API of the reference: harmonic-balance S-curves and FRCs of a config's model.

Used by ``cbc reference``, by the tests, and by ``cbc compare`` / ``cbc manifold`` to overlay
and score. S-curves are written in the same /scurves/<i>/ layout as ``cbc run`` (strategy
``harmonic_balance``), so every reader of results reads references too.
"""

from __future__ import annotations

import math
import time

import numpy as np

from ..results import SCurve
from .harmonic_balance import DEFAULT_HARMONICS, Model, backbone, frc, harmonic_backbone, scurve, subharmonic_branch


def reference_frc(config, force_amplitude: float, span_hz, harmonics: int = DEFAULT_HARMONICS, stability=True):
    """The model's FRC at ``force_amplitude`` [N] across ``span_hz`` with Floquet stability
    (``stability="sparse"``: sampled and bisected, for figures)."""
    return frc(Model.from_config(config), force_amplitude, span_hz, harmonics=harmonics, stability=stability)


def reference_backbone(config, amplitude_range, points: int = 60, harmonics: int = DEFAULT_HARMONICS):
    """The model's phase-resonance backbone over response amplitudes ``amplitude_range`` [m] (the
    mode nearest the config's first frequency): a ReferenceCurve, force_amplitude the force that
    holds each point at 90 deg."""
    lo, hi = amplitude_range
    amplitudes = np.geomspace(lo, hi, points) if lo > 0 and hi / lo > 20 else np.linspace(lo, hi, points)
    m, c, k = config.system.mode_at(config.experiment.frequency_list[0])
    return backbone(Model.from_config(config), amplitudes, (k / m) ** 0.5 / (2 * np.pi), harmonics=harmonics)


def reference_harmonic_backbone(config, forces, harmonics: int = DEFAULT_HARMONICS):
    """The model's backbone of the k:1 superharmonic resonance (k = strategy.harmonic) at each
    force [N]: the orbit where the response's harmonic k lags k times the force's phase by 90 deg
    (harmonic_balance.harmonic_backbone)."""
    h = config.strategy.harmonic
    m, c, k = config.system.mode_at(h * config.experiment.frequency_list[0])
    return harmonic_backbone(Model.from_config(config), forces, (k / m) ** 0.5 / (2 * np.pi), h, harmonics=harmonics)


def reference_scurve(config, frequency_hz: float, amplitudes, harmonics: int = DEFAULT_HARMONICS,
                     strict: bool = True) -> SCurve:
    """The model's S-curve at the response amplitudes ``amplitudes`` [m] as an SCurve (``strict``
    False: a point harmonic balance cannot solve is NaN, as in reference.harmonic_balance.scurve)."""
    start = time.perf_counter()
    ref = scurve(Model.from_config(config), frequency_hz, amplitudes, harmonics=harmonics, strict=strict)
    n = ref.response_amplitude.size
    return SCurve(
        frequency_hz=float(frequency_hz), strategy="harmonic_balance", status="complete",
        experiment_time_s=0.0, wall_time_s=time.perf_counter() - start,
        response_amplitude=ref.response_amplitude, force_amplitude=ref.force_amplitude,
        reference_amplitude=np.full(n, np.nan), invasiveness=np.zeros(n), time=np.zeros(n),
        response_harmonics=ref.response_harmonics, force_harmonics=ref.force_harmonics,
    )


FOLD_FREQUENCIES = 40    # frequencies of the model's fold curve across the span


def fold_span(config) -> tuple:
    """The frequencies [Hz] the model's fold curve spans: a folds config's [frequency_stop,
    frequency_start]; else the config's frequencies (its first +-3 % if one)."""
    s = config.strategy
    if s.type == "folds":
        return min(s.frequency_start, s.frequency_stop), max(s.frequency_start, s.frequency_stop)
    freqs = config.experiment.frequency_list
    return (min(freqs), max(freqs)) if len(freqs) > 1 else (0.97 * freqs[0], 1.03 * freqs[0])


def reference_folds(config, harmonics: int = DEFAULT_HARMONICS, frequencies: int = FOLD_FREQUENCIES,
                    grids=None) -> dict:
    """The model's fold curve as the /folds/<j>/ group (docs/reference/results.md): one continuous
    curve, the upper folds (kind +1) from the span's top down to the cusp, then the lower folds
    (-1) back up; force_std 0 (the model's). ``grids``: a :class:`_Grids` of the model, shared."""
    from .folds import fold_curve

    start = time.perf_counter()
    lo, hi = fold_span(config)
    model = Model.from_config(config)
    if model.modes:    # several modes: S-curves with several fold pairs, from the model's S-curve grid
        grids = grids or _Grids(model, harmonics)
        return _every_fold(grids, (lo, hi), config.amplitude_range[1], start)
    c = fold_curve(model, np.linspace(lo, hi, frequencies), config.amplitude_range, harmonics)
    upper = np.nonzero(c.kind == 1)[0]
    lower = np.nonzero(c.kind == -1)[0]
    order = np.r_[upper[np.argsort(-c.frequency_hz[upper], kind="stable")],
                  lower[np.argsort(c.frequency_hz[lower], kind="stable")]].astype(int)
    n = order.size
    cusp = "" if np.isfinite(c.cusp_frequency_hz) else "no cusp within the span"
    return {"attrs": {"strategy": "harmonic_balance", "status": "complete", "experiment_time_s": 0.0,
                      "wall_time_s": time.perf_counter() - start, "message": cusp,
                      "cusp_frequency_hz": c.cusp_frequency_hz, "cusp_force": c.cusp_force},
            "datasets": {"frequency_hz": c.frequency_hz[order], "response_amplitude": c.response_amplitude[order],
                         "force_amplitude": c.force_amplitude[order], "force_std": np.zeros(n),
                         "kind": c.kind[order].astype(np.int8), "time": np.zeros(n)}}


def write_reference(config, out, harmonics: int = DEFAULT_HARMONICS, points: int = 100,
                    force_levels=(), with_backbone: bool = False, with_folds: bool = False) -> str:
    """Write the model's S-curves (and FRCs at ``force_levels`` [N], and the backbone over the
    config's amplitude range) to ``out``; return a summary."""
    from ..store import Results, replace_groups, write_frc, write_results

    amplitudes = np.linspace(*config.amplitude_range, points)
    curves = {i: reference_scurve(config, f, amplitudes, harmonics)
              for i, f in enumerate(config.experiment.frequency_list)}
    write_results(out, Results(config.to_yaml(), curves, {"reference_harmonics": harmonics}))
    lines = [f"wrote {out}: {len(curves)} harmonic-balance S-curve(s), H = {harmonics}"]
    model = Model.from_config(config)
    grids = _Grids(model, harmonics)   # the model's S-curve grids, each computed once for all that use it
    if force_levels:
        span = _span(config)
        curves_frc = []
        for level in force_levels:
            if config.strategy.subharmonic > 1:   # the 1:nu subharmonic branch, from the run's start frequency
                c = reference_subharmonic(config, level, span, harmonics)
                curves_frc.append((level, c))
                lines.append(_subharmonic_line(c, level, config.strategy.subharmonic))
                continue
            if model.modes:      # several modes may interact: every branch, isolas included
                c, more = _every_branch(model, level, span, config.amplitude_range[1], harmonics, grids)
            else:                # one mode, stiffness terms and viscous damping: one branch
                c, more = frc(model, level, span, harmonics=harmonics), []
            tracked = _track_harmonic(c, config.strategy.harmonic) if config.strategy.harmonic != 1 else []
            curves_frc.append((level, c))
            main = np.asarray(getattr(c, "branch", np.zeros(c.frequency_hz.size))) == 0
            peak = int(np.argmax(np.where(main, c.response_amplitude, -np.inf)))
            lines.append(
                f"FRC at {level:g} N: {c.frequency_hz.size} points, peak X_f = {c.response_amplitude[peak]:.4g} m "
                f"at {c.frequency_hz[peak]:.4g} Hz, {int((~c.stable).sum())} unstable point(s)"
                + (f", {c.isolas} isola(s)" if getattr(c, "isolas", 0) else "")
            )
            lines += tracked + more
        write_frc(out, curves_frc)
    if model.modes and (force_levels or with_folds):
        lines += write_critical_points(config, out, harmonics, grids)
    if with_backbone and config.strategy.harmonic != 1:
        lines += _write_harmonic_backbone(config, out, harmonics, min(points, HARMONIC_BACKBONE_POINTS))
    elif with_backbone:
        bb = reference_backbone(config, config.amplitude_range, points, harmonics)
        n = bb.frequency_hz.size
        data = {"frequency_hz": bb.frequency_hz, "response_amplitude": bb.response_amplitude,
                "force_amplitude": bb.force_amplitude, "phase_lag_deg": bb.phase_lag_deg, "time": np.zeros(n),
                "response_harmonics": bb.response_harmonics, "force_harmonics": bb.force_harmonics}
        replace_groups(out, {"backbone": {"attrs": {"strategy": "harmonic_balance", "status": "complete",
                                                    "experiment_time_s": 0.0, "wall_time_s": 0.0},
                                          "datasets": data}})
        lines.append(f"backbone (90 deg): {n} points, X_f {bb.response_amplitude[0]:.4g} to "
                     f"{bb.response_amplitude[-1]:.4g} m, {bb.frequency_hz[0]:.5g} to {bb.frequency_hz[-1]:.5g} Hz, "
                     f"force {bb.force_amplitude[0]:.4g} to {bb.force_amplitude[-1]:.4g} N")
    if with_folds:
        group = reference_folds(config, harmonics, grids=grids)
        replace_groups(out, {"folds/0": group})
        d, a = group["datasets"], group["attrs"]
        cusp = (f"cusp at {a['cusp_frequency_hz']:.5g} Hz and {a['cusp_force']:.4g} N"
                if math.isfinite(a["cusp_frequency_hz"]) else a["message"] or "no cusp within the span")
        lines.append(f"fold curve: {d['kind'].size} fold points ({int((d['kind'] == 1).sum())} upper, "
                     f"{int((d['kind'] == -1).sum())} lower) over {fold_span(config)[0]:.4g}-{fold_span(config)[1]:.4g} Hz, "
                     f"{cusp}")
    return "\n".join(lines)


def reference_subharmonic(config, force_amplitude, span_hz, harmonics: int = DEFAULT_HARMONICS):
    """The model's 1:nu subharmonic branch (nu = strategy.subharmonic) at ``force_amplitude`` [N]
    across the forcing span [Hz], found at the config's start frequency (harmonic_balance.
    subharmonic_branch), with the base component's amplitude and lag beside it."""
    from ..analysis.harmonics import subharmonic_lag_deg

    nu = config.strategy.subharmonic
    c = subharmonic_branch(Model.from_config(config), force_amplitude, span_hz, nu,
                           config.experiment.frequency_list[0], harmonics=harmonics)
    c.harmonic, c.subharmonic = 1, nu
    c.harmonic_amplitude = c.response_amplitude
    c.harmonic_phase_lag_deg = subharmonic_lag_deg(c.response_harmonics, c.force_harmonics, nu)[0]
    return c


def _subharmonic_line(c, level, nu) -> str:
    fold = int(np.argmin(c.frequency_hz))
    return (f"1:{nu} subharmonic branch at {level:g} N: {c.frequency_hz.size} points, its fold at "
            f"{c.frequency_hz[fold]:.5g} Hz (X_1/{nu} = {c.response_amplitude[fold]:.4g} m), "
            f"{int(c.stable.sum())} stable, {int((~c.stable).sum())} unstable")


HARMONIC_BACKBONE_POINTS = 30   # a superharmonic backbone's forces at most (an FRC is traced at each)


def _track_harmonic(curve, k: int) -> list:
    """Give a model's FRC the tracked harmonic's amplitude and lag (a k:1 superharmonic
    resonance's, written beside it); the line of its peak and of its phase resonance."""
    from ..analysis.harmonics import harmonic_amplitude, harmonic_phase_lag_deg

    curve.harmonic = k
    curve.harmonic_amplitude = a = harmonic_amplitude(curve.response_harmonics, k)
    curve.harmonic_phase_lag_deg = lag = harmonic_phase_lag_deg(curve.response_harmonics, curve.force_harmonics, k)
    j = int(np.argmax(a))
    line = f"  harmonic {k}: peak X_{k} = {a[j]:.4g} m at {curve.frequency_hz[j]:.5g} Hz"
    cross = np.nonzero((lag[:-1] - 90.0) * (lag[1:] - 90.0) <= 0.0)[0]
    if cross.size:
        i = int(cross[0])
        share = (90.0 - lag[i]) / (lag[i + 1] - lag[i])
        line += f", phi_{k} = 90 deg at {curve.frequency_hz[i] + share * (curve.frequency_hz[i + 1] - curve.frequency_hz[i]):.5g} Hz"
    return [line]


def _write_harmonic_backbone(config, out, harmonics, points) -> list:
    """/backbone/ of a k:1 superharmonic resonance: harmonic k at 90 deg at each force of the
    config's backbone (force_start to force_stop), or of a tenth to the whole of a pll's force."""
    from ..analysis.harmonics import harmonic_amplitude
    from ..store import replace_groups

    s, k = config.strategy, config.strategy.harmonic
    lo, hi = (s.force_start, s.force_stop) if s.type == "backbone" else (0.1 * s.force_amplitude, s.force_amplitude)
    bb = reference_harmonic_backbone(config, np.linspace(min(lo, hi), max(lo, hi), points), harmonics)
    n = bb.frequency_hz.size
    a = harmonic_amplitude(bb.response_harmonics, k)
    data = {"frequency_hz": bb.frequency_hz, "response_amplitude": bb.response_amplitude,
            "force_amplitude": bb.force_amplitude, "phase_lag_deg": bb.phase_lag_deg, "time": np.zeros(n),
            "response_harmonics": bb.response_harmonics, "force_harmonics": bb.force_harmonics,
            "harmonic_amplitude": a, "harmonic_phase_lag_deg": np.full(n, 90.0)}
    replace_groups(out, {"backbone": {"attrs": {"strategy": "harmonic_balance", "status": "complete",
                                                "experiment_time_s": 0.0, "wall_time_s": 0.0,
                                                "harmonic": k, "subharmonic": 1}, "datasets": data}})
    return [f"backbone of the {k}:1 superharmonic resonance (phi_{k} = 90 deg): {n} points, force "
            f"{bb.force_amplitude[0]:.4g} to {bb.force_amplitude[-1]:.4g} N, X_{k} {a[0]:.4g} to {a[-1]:.4g} m, "
            f"{bb.frequency_hz[0]:.5g} to {bb.frequency_hz[-1]:.5g} Hz"]


def _every_fold(grids, span, top, start):
    """The /folds/<j>/ group of a model with several modes: every fold of its S-curves on the
    CRITICAL_GRID grid (reference.critical.model_fold_points), the upper folds (+1) by falling
    frequency, then the lower (-1) by rising; no cusp computed (a single mode's)."""
    from .critical import model_fold_points

    fg, ag, F, X, _ = grids.grid(span, top, CRITICAL_GRID)
    d = model_fold_points(grids.model, fg, ag, F, X, grids.harmonics, valleys=grids.valleys(span, top))
    upper, lower = np.nonzero(d["kind"] == 1)[0], np.nonzero(d["kind"] == -1)[0]
    order = np.r_[upper[np.argsort(-d["frequency_hz"][upper], kind="stable")],
                  lower[np.argsort(d["frequency_hz"][lower], kind="stable")]].astype(int)
    n = order.size
    return {"attrs": {"strategy": "harmonic_balance", "status": "complete", "experiment_time_s": 0.0,
                      "wall_time_s": time.perf_counter() - start,
                      "message": "several modes: every fold of the S-curve grid; the cusp is not computed",
                      "cusp_frequency_hz": math.nan, "cusp_force": math.nan},
            "datasets": {**{k: v[order] for k, v in d.items()}, "force_std": np.zeros(n), "time": np.zeros(n)}}


class _Grids:
    """The model's S-curve grids (reference.branches.surface_grid) and their refined valleys
    (reference.critical.refined_valleys), each computed once by span, amplitude and shape: the FRCs
    at every force share one, the critical points and the folds another."""

    def __init__(self, model, harmonics):
        self.model, self.harmonics = model, harmonics
        self._grids, self._valleys = {}, {}
        self.last_seconds = 0.0     # the time the last call of grid() took [s] (0: already computed)

    def grid(self, span, top, shape):
        from .branches import surface_grid

        key = (tuple(map(float, span)), float(top), tuple(shape))
        start = time.perf_counter()
        if key not in self._grids:
            self._grids[key] = surface_grid(self.model, span, top, self.harmonics, shape)
        self.last_seconds = time.perf_counter() - start
        return self._grids[key]

    def valleys(self, span, top):
        """The refined valleys of the CRITICAL_GRID grid."""
        from .critical import refined_valleys

        key = (tuple(map(float, span)), float(top))
        if key not in self._valleys:
            fg, ag, F, X, _ = self.grid(span, top, CRITICAL_GRID)
            self._valleys[key] = refined_valleys(self.model, fg, ag, F, X, self.harmonics)
        return self._valleys[key]


def _span(config) -> tuple:
    """The config's frequency span [Hz] (its one frequency +-10 % if one; a subharmonic run's from
    its start to frequency_stop, 5 % wider)."""
    freqs = config.experiment.frequency_list
    if config.strategy.subharmonic > 1:
        lo, hi = sorted((freqs[0], config.strategy.frequency_stop))
        return 0.95 * lo, 1.05 * hi
    return (min(freqs), max(freqs)) if len(freqs) > 1 else (0.9 * freqs[0], 1.1 * freqs[0])


def write_critical_points(config, out, harmonics: int = DEFAULT_HARMONICS, grids=None) -> list:
    """/reference/critical_points/ of a model with several modes (reference.critical), over the
    config's span and amplitude range; returns the summary's lines. ``grids``: a :class:`_Grids`
    of the model, shared."""
    from ..progress import critical_point_lines
    from ..store import replace_groups
    from .critical import model_critical_points

    start = time.perf_counter()
    grids = grids or _Grids(Model.from_config(config), harmonics)
    span, top = _span(config), config.amplitude_range[1]
    fg, ag, F, X, _ = grids.grid(span, top, CRITICAL_GRID)
    points = model_critical_points(grids.model, fg, ag, F, X, harmonics, valleys=grids.valleys(span, top))
    data = points.as_datasets()
    replace_groups(out, {"reference/critical_points": {"datasets": data}}, whole=False)
    lines = [f"  {line}" for line in critical_point_lines(points)] or ["  no critical point of the response surface"]
    return ["critical points of the model's response surface (harmonic balance, "
            f"{time.perf_counter() - start:.1f} s):"] + lines


CRITICAL_GRID = (31, 61)   # the S-curve grid the model's critical points start from (frequencies, amplitudes)


def _every_branch(model, level, span, amplitude_max, harmonics, grids=None):
    """The model's FRC at ``level`` [N] as its pieces (reference.branches), joined for /frc/<j>
    with ``branch``, and the lines naming each isola. ``grids``: a :class:`_Grids` of the model,
    whose S-curve grid every force shares."""
    from types import SimpleNamespace

    from .branches import GRID_AMPLITUDES, GRID_FREQUENCIES, frc_branches

    grid = grids.grid(span, amplitude_max, (GRID_FREQUENCIES, GRID_AMPLITUDES)) if grids is not None else None
    got = frc_branches(model, level, span, amplitude_max, harmonics=harmonics, grid=grid)
    seconds = got.wall_time_s + (grids.last_seconds if grids is not None else 0.0)   # its grid's, if made here
    f, x, fh, stable, branch = got.joined()
    amp = np.hypot(x[:, 1], x[:, 2])
    peaks_x = np.array([c.response_amplitude.max() for c in got.curves])
    peaks_f = np.array([c.frequency_hz[int(np.argmax(c.response_amplitude))] for c in got.curves])
    curve = SimpleNamespace(frequency_hz=f, response_amplitude=amp, stable=stable, response_harmonics=x,
                            force_harmonics=fh, branch=branch, branch_closed=np.array(got.closed, dtype=bool),
                            isolas=got.isolas, branch_peak_amplitude=peaks_x, branch_peak_frequency_hz=peaks_f)
    lines = [f"  isola {c.frequency_hz.min():.3f}-{c.frequency_hz.max():.3f} Hz, {c.response_amplitude.min() * 1e3:.4g}-"
             f"{c.response_amplitude.max() * 1e3:.4g} mm (closed), {int((~c.stable).sum())} of {c.stable.size} points "
             "unstable" for c, closed in zip(got.curves[1:], got.closed[1:]) if closed]
    if got.failed:
        lines.append(f"  {got.failed} point(s) of the {got.grid[2].size}-point S-curve grid did not converge")
    lines.append(f"  every branch from the model's S-curve grid in {seconds:.1f} s")
    return curve, lines
