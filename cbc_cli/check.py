"""``cbc check``: a results file against the results layout (docs/reference/results.md), every departure one line.

The layout is the contract with tools outside the repository, so this checker is as strict as
the design: required attributes and datasets, their shapes (``(n,)``, ``(n, 2H+1)``, one ``n``
per group), types, the relations between them (X_f = hypot(X1s, X1c), max|F_nf| from the force
harmonics, non-decreasing times, a sweep's direction), the stored config, and no names the
layout and its documented extensions do not define. A file still being written (its S-curves
linked from a journal) is checked through the links.
"""

from __future__ import annotations

import math
from pathlib import Path

import h5py
import numpy as np

from .store import JOURNAL_ATTR, ResultsError, journal_directory, open_results

STATUSES = ("complete", "diverged", "interrupted")
SCURVE_1D = ("response_amplitude", "force_amplitude", "reference_amplitude", "invasiveness", "time")
SCURVE_2D = ("response_harmonics", "force_harmonics")
SCURVE_EXTRA_1D = ("corrections", "converged", "saturated", "steady_state_indicator")
HISTORY = ("time", "reference_amplitude", "response_amplitude", "invasiveness")
FRC_1D = ("frequency_hz", "response_amplitude", "stable")
HARMONIC_DATASETS = ("harmonic_amplitude", "harmonic_phase_lag_deg")   # a lock on harmonic k > 1
FRC_MEASURED_1D = ("phase_lag_deg", "time")   # /frc/<j> written by a pll or arclength run
STABILITY = ("floquet_multipliers", "stable_from_data")   # with stability: (Third round)
BACKBONE_1D = ("frequency_hz", "response_amplitude", "force_amplitude", "phase_lag_deg", "time")
RUN_ATTRS = ("strategy", "status", "experiment_time_s", "wall_time_s")
TOP_LEVEL = ("scurves", "sweeps", "frc", "backbone", "manifold", "folds", "compare", "reference")
COMPARE_ATTRS = ("experiment_time_s",)
FOLD_POINT = ("frequency_hz", "response_amplitude", "force_amplitude")
FOLD_CURVE = FOLD_POINT + ("force_std", "kind", "time")
NOT_SIMULATED = ("harmonic_balance", "imported")  # S-curves with no simulated rig behind them
RELATIVE_TOLERANCE = 1e-9  # the derived datasets are computed from the harmonics in float64


def _text(v) -> str:
    return v.decode() if isinstance(v, bytes) else str(v)


class _Checker:
    def __init__(self, path: Path):
        self.path = path
        self.problems: list[str] = []
        self.harmonics = None   # H of the stored config, when it is a simulation config
        self.strategies = set()

    def problem(self, where: str, text: str) -> None:
        self.problems.append(f"{where}: {text}")

    # -- helpers --------------------------------------------------------------------------
    def attr_number(self, g, where, name, positive=False, required=True):
        if name not in g.attrs:
            if required:
                self.problem(where, f"attribute '{name}' missing")
            return None
        v = g.attrs[name]
        try:
            x = float(v)
        except (TypeError, ValueError):
            self.problem(where, f"attribute '{name}' is not a number ({v!r})")
            return None
        if not math.isfinite(x) or (positive and x <= 0) or x < 0:
            self.problem(where, f"attribute '{name}' = {x:g} must be finite and {'> 0' if positive else '>= 0'}")
        return x

    def attr_text(self, g, where, name, allowed=None, required=True):
        if name not in g.attrs:
            if required:
                self.problem(where, f"attribute '{name}' missing")
            return None
        v = g.attrs[name]
        if not isinstance(v, (str, bytes)):
            self.problem(where, f"attribute '{name}' is not text ({type(v).__name__})")
            return None
        t = _text(v)
        if allowed is not None and t not in allowed:
            self.problem(where, f"attribute '{name}' is '{t}', not one of {', '.join(allowed)}")
        return t

    def vector(self, g, where, name, n=None, kind="float", required=True):
        """A 1-D dataset; returns its values (None when absent or malformed)."""
        if name not in g:
            if required:
                self.problem(where, f"dataset '{name}' missing")
            return None
        d = g[name]
        if not isinstance(d, h5py.Dataset):
            self.problem(f"{where}/{name}", "is a group, want a dataset")
            return None
        if d.ndim != 1:
            self.problem(f"{where}/{name}", f"shape {d.shape}, want (n,)")
            return None
        if n is not None and d.shape[0] != n:
            self.problem(f"{where}/{name}", f"{d.shape[0]} rows, the group's other datasets have {n}")
        ok = {"float": np.issubdtype(d.dtype, np.floating),
              "bool": d.dtype == np.bool_ or np.issubdtype(d.dtype, np.integer),
              "int": np.issubdtype(d.dtype, np.integer) or np.issubdtype(d.dtype, np.floating)}[kind]
        if not ok:
            self.problem(f"{where}/{name}", f"dtype {d.dtype}, want {kind}")
            return None
        return d[()]

    def matrix(self, g, where, name, n, width=None, required=True):
        if name not in g:
            if required:
                self.problem(where, f"dataset '{name}' missing")
            return None
        d = g[name]
        if not isinstance(d, h5py.Dataset) or d.ndim != 2 or d.shape[1] % 2 != 1 or (n is not None and d.shape[0] != n):
            self.problem(f"{where}/{name}", f"shape {getattr(d, 'shape', '?')}, want (n, 2H+1) with n = {n}")
            return None
        if width is not None and d.shape[1] != width:
            self.problem(f"{where}/{name}", f"{d.shape[1]} columns, want 2H+1 = {width} "
                                            f"(H = {(width - 1) // 2} of the stored config)")
        if not np.issubdtype(d.dtype, np.floating):
            self.problem(f"{where}/{name}", f"dtype {d.dtype}, want float")
            return None
        return d[()]

    def unknown(self, g, where, known):
        for name in g:
            if name not in known:
                self.problem(where, f"'{name}' is not part of the layout")

    def first_length(self, g, names):
        for name in names:
            if name in g and isinstance(g[name], h5py.Dataset) and g[name].ndim == 1:
                return g[name].shape[0]
        return None

    def non_decreasing(self, values, where):
        if values is not None and values.size > 1 and np.any(np.diff(values) < 0):
            self.problem(where, "not non-decreasing")

    def hypot_of(self, amplitude, harmonics, where, name):
        if amplitude is None or harmonics is None or harmonics.shape[0] != amplitude.shape[0] or harmonics.shape[1] < 3:
            return
        want = np.hypot(harmonics[:, 1], harmonics[:, 2])
        if not np.allclose(amplitude, want, rtol=RELATIVE_TOLERANCE, atol=0.0, equal_nan=True):
            self.problem(where, f"{name} is not hypot(_1s, _1c) of its harmonics")

    def tracked_harmonic(self, c, where, m, x, force) -> tuple:
        """A lock on harmonic k > 1 (attr ``harmonic``): attr ``subharmonic`` and the datasets
        ``harmonic_amplitude`` [m] and ``harmonic_phase_lag_deg`` [deg] (m,), consistent with the
        harmonics. Returns the names it knows."""
        if "harmonic" not in c.attrs:
            return ()
        k = c.attrs["harmonic"]
        if not isinstance(k, (int, np.integer)) or k < 1:
            self.problem(f"{where}.harmonic", f"{k!r} is not a harmonic (an integer >= 1)")
            return HARMONIC_DATASETS
        self.attr_number(c, where, "subharmonic", positive=True)
        nu = int(c.attrs.get("subharmonic", 1)) if isinstance(c.attrs.get("subharmonic", 1), (int, np.integer)) else 1
        a = self.vector(c, where, "harmonic_amplitude", m)
        lag = self.vector(c, where, "harmonic_phase_lag_deg", m)
        if x is not None and x.shape[1] < 2 * k + 1:
            self.problem(f"{where}.harmonic", f"harmonic {k} is above the {(x.shape[1] - 1) // 2} of response_harmonics")
        elif x is not None and a is not None and a.shape[0] == x.shape[0]:
            from .analysis.harmonics import harmonic_amplitude, harmonic_phase_lag_deg, subharmonic_lag_deg

            if not np.allclose(a, harmonic_amplitude(x, k), rtol=RELATIVE_TOLERANCE, atol=0.0, equal_nan=True):
                self.problem(f"{where}/harmonic_amplitude", f"is not hypot(_{k}s, _{k}c) of its harmonics")
            if force is not None and lag is not None and lag.shape[0] == force.shape[0] and force.shape[1] >= 2 * nu + 1:
                want = subharmonic_lag_deg(x, force, nu)[0] if nu > 1 else harmonic_phase_lag_deg(x, force, k)
                d = np.remainder(lag - want + 180.0, 360.0) - 180.0
                if not np.all(np.abs(d) < 1e-6):
                    what = (f"the base component's lag behind the forcing phase over {nu}" if nu > 1 else
                            f"harmonic {k}'s lag behind {k} times the force's phase")
                    self.problem(f"{where}/harmonic_phase_lag_deg", f"is not {what}")
        return HARMONIC_DATASETS

    # -- groups -----------------------------------------------------------------------------
    def root(self, f):
        for name in ("cbc_version", "config", "created"):
            self.attr_text(f, "/", name)
        if "config" in f.attrs and isinstance(f.attrs["config"], (str, bytes)):
            from .config import ConfigError, parse_config, safe_load

            try:
                data = safe_load(_text(f.attrs["config"]))
            except Exception as exc:  # noqa: BLE001 - any YAML failure is the problem reported
                self.problem("/", f"attribute 'config' is not YAML ({exc.__class__.__name__})")
                return
            if isinstance(data, dict) and "imported_from" in data:
                return
            try:
                cfg = parse_config(data)
            except ConfigError as exc:
                self.problem("/", f"attribute 'config' is not a valid config ({exc})")
                return
            self.harmonics = cfg.experiment.harmonics

    def scurve(self, g, where):
        self.attr_number(g, where, "frequency_hz", positive=True)
        self.attr_number(g, where, "experiment_time_s")
        self.attr_number(g, where, "wall_time_s")
        self.attr_text(g, where, "status", STATUSES)
        strategy = self.attr_text(g, where, "strategy") or ""
        self.attr_text(g, where, "message", required=False)
        self.strategies.add(strategy)
        simulated = strategy not in NOT_SIMULATED
        n = self.first_length(g, SCURVE_1D)
        values = {}
        for name in SCURVE_1D:
            values[name] = self.vector(g, where, name, n,
                                       required=not (name == "reference_amplitude" and strategy == "harmonic_balance"))
        width = 2 * self.harmonics + 1 if (self.harmonics and simulated) else None
        x = self.matrix(g, where, "response_harmonics", n, width)
        fh = self.matrix(g, where, "force_harmonics", n, width)
        if x is not None and fh is not None and x.shape[1] != fh.shape[1]:
            self.problem(where, f"response_harmonics has {x.shape[1]} columns, force_harmonics {fh.shape[1]}")
        self.hypot_of(values["response_amplitude"], x, where, "response_amplitude")
        self.hypot_of(values["force_amplitude"], fh, where, "force_amplitude")
        if simulated and fh is not None and values["invasiveness"] is not None and fh.shape[0] == n and n:
            from .analysis.harmonics import invasiveness

            if not np.allclose(values["invasiveness"], invasiveness(fh), rtol=RELATIVE_TOLERANCE, atol=0.0):
                self.problem(where, "invasiveness is not max|F_nf| of force_harmonics (harmonics 0 and 2..H)")
        for name in ("response_amplitude", "force_amplitude"):
            v = values[name]
            if v is not None and not np.all(np.isfinite(v)):
                self.problem(f"{where}/{name}", "holds non-finite values")
        self.non_decreasing(values["time"], f"{where}/time")
        if strategy == "offline" and "corrections" not in g:
            self.problem(where, "dataset 'corrections' missing (offline S-curves record their corrections)")
        if strategy != "offline" and "corrections" in g:
            self.problem(where, f"dataset 'corrections' belongs to offline S-curves, not {strategy}")
        for name in SCURVE_EXTRA_1D:
            self.vector(g, where, name, n, kind="float" if name in ("corrections", "steady_state_indicator") else "int",
                        required=False)
        if "history" in g:
            h = g["history"]
            hw = f"{where}/history"
            if not isinstance(h, h5py.Group):
                self.problem(hw, "is a dataset, want a group")
            else:
                m = self.first_length(h, HISTORY)
                for name in HISTORY:
                    v = self.vector(h, hw, name, m)
                    if name == "time":
                        self.non_decreasing(v, f"{hw}/time")
                self.unknown(h, hw, HISTORY)
        self.stability(g, where, n)
        self.samples(g, where, n)
        self.unknown(g, where, SCURVE_1D + SCURVE_2D + SCURVE_EXTRA_1D + STABILITY + ("history", "samples"))
        return n or 0

    def samples(self, g, where, n):
        """`samples/` (Fourth round): x and f (n, P) float32, one row a point's last steady period
        NaN-padded, and attr sample_rate_hz > 0."""
        if "samples" not in g:
            return
        sw = f"{where}/samples"
        s = g["samples"]
        if not isinstance(s, h5py.Group):
            self.problem(sw, "is a dataset, want a group")
            return
        self.attr_number(s, sw, "sample_rate_hz", positive=True)
        shapes = []
        for name in ("x", "f"):
            d = s.get(name)
            if not isinstance(d, h5py.Dataset):
                self.problem(sw, f"dataset '{name}' missing")
            elif d.ndim != 2 or (n is not None and d.shape[0] != n):
                self.problem(f"{sw}/{name}", f"shape {d.shape}, want (n, P) with n = {n}")
            elif d.dtype != np.float32:
                self.problem(f"{sw}/{name}", f"dtype {d.dtype}, want float32")
            else:
                shapes.append(d.shape)
        if len(shapes) == 2 and shapes[0] != shapes[1]:
            self.problem(sw, f"x is {shapes[0]}, f {shapes[1]}: want one shape")
        self.unknown(s, sw, ("x", "f"))

    def stability(self, g, where, n):
        """Stability from data (Third round): floquet_multipliers (n, d) complex, largest modulus
        first, NaN-padded; stable_from_data (n,) int8 in {-1, 0, 1}; both or neither."""
        present = [name for name in STABILITY if name in g]
        if not present:
            return
        if len(present) == 1:
            self.problem(where, f"'{present[0]}' without '{({*STABILITY} - {present[0]}).pop()}'")
            return
        d = g["floquet_multipliers"]
        if not isinstance(d, h5py.Dataset) or d.ndim != 2 or (n is not None and d.shape[0] != n):
            self.problem(f"{where}/floquet_multipliers", f"shape {getattr(d, 'shape', '?')}, want (n, d) with n = {n}")
        elif not np.issubdtype(d.dtype, np.complexfloating):
            self.problem(f"{where}/floquet_multipliers", f"dtype {d.dtype}, want complex")
        else:
            mod = np.abs(d[()])
            filled = np.nan_to_num(mod, nan=-1.0)
            if np.any(np.diff(filled, axis=1) > 1e-12 * np.maximum(filled[:, :-1], 1.0)):
                self.problem(f"{where}/floquet_multipliers", "not ordered by modulus, largest first (NaN last)")
        v = self.vector(g, where, "stable_from_data", n, kind="int")
        if v is not None and not np.isin(v, (-1, 0, 1)).all():
            self.problem(f"{where}/stable_from_data", "values other than 1, 0, -1")

    def sweeps(self, g):
        for name in g:
            where = f"/sweeps/{name}"
            if name not in ("up", "down"):
                self.problem("/sweeps", f"'{name}' is not part of the layout (up, down)")
                continue
            s = g[name]
            self.attr_number(s, where, "force_amplitude", positive=True)
            self.attr_number(s, where, "rate_hz_per_s", positive=True)
            m = self.first_length(s, ("frequency_hz", "response_amplitude"))
            f = self.vector(s, where, "frequency_hz", m)
            self.vector(s, where, "response_amplitude", m)
            if f is not None and f.size > 1:
                d = np.diff(f)
                if (name == "up" and np.any(d < 0)) or (name == "down" and np.any(d > 0)):
                    self.problem(f"{where}/frequency_hz", f"does not sweep {name}")
            self.unknown(s, where, ("frequency_hz", "response_amplitude"))

    def run_attrs(self, g, where):
        self.attr_text(g, where, "strategy")
        self.attr_text(g, where, "status", STATUSES)
        self.attr_number(g, where, "experiment_time_s")
        self.attr_number(g, where, "wall_time_s")

    def frc(self, g):
        for name in g:
            where = f"/frc/{name}"
            if not name.isdigit():
                self.problem(where, "group names are 0, 1, 2, ...")
            c = g[name]
            self.attr_number(c, where, "force_amplitude", positive=True)
            measured = "strategy" in c.attrs
            m = self.first_length(c, FRC_1D)
            for d in FRC_1D:
                self.vector(c, where, d, m, kind="bool" if d == "stable" else "float")
            self.vector(c, where, "amplitude_std", m, required=False)
            self.branches(c, where, m)
            known = FRC_1D + ("amplitude_std", "response_harmonics", "force_harmonics", "branch")
            # harmonics: optional for a model's or a manifold's FRC, required for a measured one
            x = self.matrix(c, where, "response_harmonics", m, required=measured)
            fh = self.matrix(c, where, "force_harmonics", m, required=measured)
            known += self.tracked_harmonic(c, where, m, x, fh)
            self.hypot_of(c["response_amplitude"][()] if "response_amplitude" in c else None, x, where,
                          "response_amplitude")
            if measured:
                self.run_attrs(c, where)
                for d in FRC_MEASURED_1D:
                    v = self.vector(c, where, d, m)
                    if d == "time" and "branch" not in c:   # by branches: in order along each, not in time
                        self.non_decreasing(v, f"{where}/time")
                known += FRC_MEASURED_1D + ("force_amplitude_measured",) + STABILITY
                self.vector(c, where, "force_amplitude_measured", m, required=False)
                self.stability(c, where, m)
                if "folds" in c:
                    self.fold_points(c["folds"], f"{where}/folds", FOLD_POINT)
                self.samples(c, where, m)
                known += ("folds", "samples")
            self.unknown(c, where, known)

    def branches(self, c, where, m):
        """An FRC's pieces (optional): ``branch`` (m,) integer, each piece's points contiguous and the
        pieces numbered 0, 1, ... in order; attrs ``branch_closed`` (b,), ``isolas`` (the closed
        pieces but the main one) and the per-piece peaks ``branch_peak_amplitude``,
        ``branch_peak_frequency_hz`` (b,) when present."""
        if "branch" not in c:
            return
        b = self.vector(c, where, "branch", m, kind="int")
        if b is None or not b.size:
            return
        if not np.issubdtype(np.asarray(b).dtype, np.integer):
            self.problem(f"{where}/branch", f"dtype {b.dtype}, want an integer type")
            return
        order = b[np.r_[True, b[1:] != b[:-1]]]
        if not np.array_equal(order, np.arange(order.size)):
            self.problem(f"{where}/branch", "the pieces must be contiguous and numbered 0, 1, ... in order")
            return
        n = order.size
        closed = c.attrs.get("branch_closed")
        if closed is None:
            self.problem(where, "attribute 'branch_closed' missing (branch is present)")
            return
        closed = np.atleast_1d(np.asarray(closed)).astype(bool)
        if closed.size != n:
            self.problem(f"{where}.branch_closed", f"{closed.size} values for {n} pieces")
            return
        if "isolas" in c.attrs and int(c.attrs["isolas"]) != int(closed[1:].sum()):
            self.problem(f"{where}.isolas", f"{int(c.attrs['isolas'])}, but {int(closed[1:].sum())} closed pieces apart "
                                            "from the main branch")
        f, x = c["frequency_hz"][()], c["response_amplitude"][()]
        for k in np.nonzero(closed)[0]:
            sel = b == k
            if sel.sum() >= 2 and not np.allclose([f[sel][0], x[sel][0]], [f[sel][-1], x[sel][-1]],
                                                  rtol=1e-6, atol=0.0):
                self.problem(f"{where}/branch", f"piece {k} is marked closed but its last point is not its first")
        for name in ("branch_peak_amplitude", "branch_peak_frequency_hz"):
            if name in c.attrs and np.atleast_1d(c.attrs[name]).size != n:
                self.problem(f"{where}.{name}", f"{np.atleast_1d(c.attrs[name]).size} values for {n} pieces")

    def backbone(self, g):
        where = "/backbone"
        self.run_attrs(g, where)
        m = self.first_length(g, BACKBONE_1D)
        for d in BACKBONE_1D:
            v = self.vector(g, where, d, m)
            if d == "time":
                self.non_decreasing(v, f"{where}/time")
        x = self.matrix(g, where, "response_harmonics", m)
        fh = self.matrix(g, where, "force_harmonics", m, required=False)
        self.hypot_of(g["response_amplitude"][()] if "response_amplitude" in g else None, x, where,
                      "response_amplitude")
        self.stability(g, where, m)
        self.samples(g, where, m)
        self.unknown(g, where, BACKBONE_1D + ("response_harmonics", "force_harmonics", "samples") + STABILITY
                     + self.tracked_harmonic(g, where, m, x, fh))

    def manifold(self, g):
        where = "/manifold"
        for name in ("in_phase_kernel", "quadrature_kernel"):
            self.attr_text(g, where, name)
        self.attr_number(g, where, "points", positive=True)
        f = self.vector(g, where, "frequency_hz")
        x = self.vector(g, where, "response_amplitude")
        for name in ("force_amplitude", "force_std"):
            if name not in g:
                self.problem(where, f"dataset '{name}' missing")
            elif f is not None and x is not None and g[name].shape != (x.size, f.size):
                self.problem(f"{where}/{name}", f"shape {g[name].shape}, want (response_amplitude, frequency_hz) "
                                                f"= {(x.size, f.size)}")
        if "fold_curve" in g:
            self.fold_points(g["fold_curve"], f"{where}/fold_curve", FOLD_POINT + ("kind",), kind=True)
        if "critical_points" in g:
            self.critical_points(g["critical_points"], f"{where}/critical_points")
        self.unknown(g, where, ("frequency_hz", "response_amplitude", "force_amplitude", "force_std", "fold_curve",
                                "critical_points"))

    def critical_points(self, g, where, extra=()):
        """Critical points of a response surface: frequency_hz, response_amplitude, force_amplitude,
        kind (+1 minimum, 0 saddle, -1 maximum), one length."""
        self.fold_points(g, where, FOLD_POINT + ("kind",), extra=extra)
        if "kind" in g and not np.all(np.isin(g["kind"][()], (-1, 0, 1))):
            self.problem(f"{where}/kind", "values other than +1, 0 and -1")

    def fold_points(self, g, where, names, kind=False, extra=()):
        """Fold points: the 1-D datasets ``names`` of one length (and kind in +1 / -1)."""
        m = self.first_length(g, names)
        for name in names:
            self.vector(g, where, name, m, kind="int" if name == "kind" else "float")
        if kind and "kind" in g and not np.all(np.isin(g["kind"][()], (-1, 1))):
            self.problem(f"{where}/kind", "values other than +1 and -1")
        self.unknown(g, where, tuple(names) + tuple(extra))
        return m

    def folds(self, g):
        """/folds/<j>/: one continuous fold curve each (docs/reference/results.md)."""
        for name in g:
            where = f"/folds/{name}"
            if not name.isdigit():
                self.problem(where, "group names are 0, 1, 2, ...")
            c = g[name]
            self.run_attrs(c, where)
            self.attr_text(c, where, "message")
            for a in ("cusp_frequency_hz", "cusp_force"):
                if a not in c.attrs:
                    self.problem(where, f"attribute '{a}' missing")
            # ordered along the curve, through the cusp: ``time`` (when each was measured) need not grow
            m = self.fold_points(c, where, FOLD_CURVE, kind=True, extra=("samples", "critical_points"))
            self.samples(c, where, m)
            if "critical_points" in c:   # located by the experiment: with force_std
                self.critical_points(c["critical_points"], f"{where}/critical_points", extra=("force_std",))
                self.vector(c["critical_points"], f"{where}/critical_points", "force_std",
                            c["critical_points"]["kind"].shape[0] if "kind" in c["critical_points"] else None)

    def compare(self, g, scurves):
        self.attr_text(g, "/compare", "table_markdown")
        for name in g:
            where = f"/compare/{name}"
            c = g[name]
            if "scurves" in c.attrs:
                idx = np.atleast_1d(c.attrs["scurves"])
                missing = [int(i) for i in idx if int(i) not in scurves]
                if missing:
                    self.problem(where, f"attribute 'scurves' names S-curves not in the file: {missing}")
            elif name not in ("pll", "arclength", "backbone"):
                self.problem(where, "attribute 'scurves' missing")
            for a in COMPARE_ATTRS:
                self.attr_number(c, where, a)


def check_file(path) -> tuple[list[str], str]:
    """(problems, summary) of one results file. A missing, unreadable or foreign file raises
    ResultsError (one line): there is no layout to check."""
    path = Path(path)
    chk = _Checker(path)
    counts = []
    with open_results(path) as f:
        ours = any(a in f.attrs for a in ("cbc_version", "config")) or any(t in f for t in ("scurves", "frc", "backbone"))
        if not ours:
            raise ResultsError(f"{path}: not a cbc_cli results file (no cbc_version or config attribute, "
                               "no /scurves, /frc or /backbone)")
        chk.root(f)
        for name in f:
            if name not in TOP_LEVEL:
                chk.problem("/", f"'{name}' is not part of the layout")
        scurves = {}
        if "scurves" in f:
            grp = f["scurves"]
            for name in grp:
                where = f"/scurves/{name}"
                if not name.isdigit():
                    chk.problem(where, "group names are 0, 1, 2, ...")
                try:
                    g = grp[name]
                except KeyError:
                    link = grp.get(name, getlink=True)
                    target = getattr(link, "filename", "?")
                    chk.problem(where, f"links to {target}, which is missing (a partial run keeps its S-curves in "
                                       f"{journal_directory(path).name}/ beside the file)")
                    continue
                scurves[int(name) if name.isdigit() else name] = chk.scurve(g, where)
            counts.append(f"{len(scurves)} S-curve(s), {sum(scurves.values())} points")
        elif "frc" not in f and "backbone" not in f:
            chk.problem("/", "no /scurves, and no /frc or /backbone measured directly")
        if "sweeps" in f:
            chk.sweeps(f["sweeps"])
            counts.append("sweeps " + "+".join(sorted(f["sweeps"])))
        if "frc" in f:
            chk.frc(f["frc"])
            counts.append(f"{len(f['frc'])} FRC(s)")
        if "backbone" in f:
            chk.backbone(f["backbone"])
            counts.append(f"backbone of {f['backbone']['frequency_hz'].shape[0] if 'frequency_hz' in f['backbone'] else 0} points")
        if "manifold" in f:
            chk.manifold(f["manifold"])
            counts.append("manifold")
        if "folds" in f:
            chk.folds(f["folds"])
        if "reference" in f:
            g = f["reference"]
            if "critical_points" in g:
                chk.critical_points(g["critical_points"], "/reference/critical_points")
            chk.unknown(g, "/reference", ("critical_points",))
            counts.append(f"{g['critical_points']['kind'].shape[0] if 'critical_points' in g else 0} critical point(s) "
                          "of the model")
        if "compare" in f:
            chk.compare(f["compare"], scurves)
            counts.append(f"comparison of {len(f['compare'])} strategies")
        if JOURNAL_ATTR in f.attrs:
            counts.append(f"being written or interrupted: S-curves linked from {journal_directory(path).name}/")
    return [f"{path}: {p}" for p in chk.problems], ", ".join(counts)
