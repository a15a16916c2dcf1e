"""S-curves measured on a real rig, as CSV, into the results layout (and back out).

Columns (header row required, any order): ``frequency_hz, response_amplitude,
force_amplitude, phase_lag_deg`` and optionally ``invasiveness``; one row per point. The
phase lag is that of the response behind the fundamental force, so that
F1s = F_f cos(lag), F1c = F_f sin(lag) with the response as phase reference (X1s = X_f,
X1c = 0): exactly the in-phase and quadrature components the manifold fits. Rows are grouped
into S-curves by frequency, in file order.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np

from .analysis.harmonics import phase_lag_deg
from .errors import InputError
from .results import SCurve

REQUIRED = ("frequency_hz", "response_amplitude", "force_amplitude", "phase_lag_deg")
OPTIONAL = ("invasiveness",)


class CsvError(InputError):
    """A CSV problem, naming the file, the line and the column."""


def _number(path, line, column, text) -> float:
    try:
        value = float(text)
    except (TypeError, ValueError):
        raise CsvError(f"{path}:{line}: {column}: {text!r} is not a number") from None
    if not math.isfinite(value):
        raise CsvError(f"{path}:{line}: {column}: must be finite, got {text!r}")
    return value


def read_scurves_csv(path) -> list[SCurve]:
    """Parse the CSV into S-curves (strategy 'imported'); one clear error per bad row."""
    path = Path(path)
    if not path.exists():
        raise CsvError(f"{path}: CSV file not found")
    try:
        handle = path.open(newline="", encoding="utf-8")
    except OSError as exc:
        raise CsvError(f"{path}: cannot read ({exc.strerror})") from None
    with handle:
        reader = csv.reader(handle)
        try:
            header = [h.strip() for h in next(reader)]
        except StopIteration:
            raise CsvError(f"{path}: CSV file is empty") from None
        except (csv.Error, UnicodeDecodeError) as exc:
            raise CsvError(f"{path}:1: not a CSV file ({exc})") from None
        missing = [c for c in REQUIRED if c not in header]
        if missing:
            raise CsvError(f"{path}:1: missing column(s) {', '.join(missing)} (need {', '.join(REQUIRED)})")
        unknown = [c for c in header if c not in REQUIRED + OPTIONAL]
        if unknown:
            raise CsvError(f"{path}:1: unknown column(s) {', '.join(unknown)}")
        index = {c: header.index(c) for c in header}
        groups: dict[float, list] = {}
        try:
            for row in reader:
                line = reader.line_num
                if not row or all(not cell.strip() for cell in row):
                    continue
                if len(row) != len(header):
                    raise CsvError(f"{path}:{line}: {len(row)} fields, the header has {len(header)}")
                vals = {c: _number(path, line, c, row[index[c]].strip()) for c in header}
                if vals["frequency_hz"] <= 0:
                    raise CsvError(f"{path}:{line}: frequency_hz: must be positive, got {vals['frequency_hz']:g}")
                if vals["response_amplitude"] <= 0:
                    raise CsvError(f"{path}:{line}: response_amplitude: must be positive, got {vals['response_amplitude']:g}")
                if vals["force_amplitude"] < 0:
                    raise CsvError(f"{path}:{line}: force_amplitude: must be >= 0, got {vals['force_amplitude']:g}")
                if not -180.0 <= vals["phase_lag_deg"] <= 360.0:
                    raise CsvError(f"{path}:{line}: phase_lag_deg: {vals['phase_lag_deg']:g} is not an angle in degrees")
                groups.setdefault(vals["frequency_hz"], []).append(vals)
        except (csv.Error, UnicodeDecodeError) as exc:
            raise CsvError(f"{path}:{reader.line_num}: not a CSV row ({exc})") from None
    if not groups:
        raise CsvError(f"{path}: no data rows")
    curves = []
    for frequency, rows in groups.items():
        x = np.array([r["response_amplitude"] for r in rows])
        F = np.array([r["force_amplitude"] for r in rows])
        lag = np.radians([r["phase_lag_deg"] for r in rows])
        n = x.size
        xh = np.zeros((n, 3))
        xh[:, 1] = x
        fh = np.zeros((n, 3))
        fh[:, 1] = F * np.cos(lag)
        fh[:, 2] = F * np.sin(lag)
        inv = np.array([r.get("invasiveness", 0.0) for r in rows])
        curves.append(SCurve(
            frequency_hz=float(frequency), strategy="imported", status="complete",
            experiment_time_s=0.0, wall_time_s=0.0, response_amplitude=x, force_amplitude=F,
            reference_amplitude=np.full(n, np.nan), invasiveness=inv, time=np.zeros(n),
            response_harmonics=xh, force_harmonics=fh,
        ))
    return curves


def write_scurves_csv(path, scurves) -> None:
    """The inverse of :func:`read_scurves_csv` (for exporting simulated or imported S-curves)."""
    with Path(path).open("w", newline="", encoding="utf-8") as handle:
        w = csv.writer(handle)
        w.writerow(REQUIRED + OPTIONAL)
        for s in scurves:
            lag = phase_lag_deg(s.response_harmonics, s.force_harmonics)
            for j in range(s.points):
                w.writerow([repr(float(s.frequency_hz)), repr(float(s.response_amplitude[j])),
                            repr(float(s.force_amplitude[j])), repr(float(lag[j])),
                            repr(float(s.invasiveness[j]))])


def write_frc_csv(directory, frcs) -> list[Path]:
    """One CSV per FRC: frequency_hz, response_amplitude, amplitude_std, stable, branch (the piece:
    0 the main branch; a closed piece's last row repeats its first)."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    out = []
    for j, c in enumerate(frcs):
        path = directory / f"frc_{j}_{c.force_amplitude:g}N.csv"
        with path.open("w", newline="", encoding="utf-8") as handle:
            w = csv.writer(handle)
            w.writerow(["frequency_hz", "response_amplitude", "amplitude_std", "stable", "branch"])
            for row in zip(c.frequency_hz, c.response_amplitude, c.amplitude_std, c.stable, c.branch):
                w.writerow([f"{row[0]:.10g}", f"{row[1]:.10g}", f"{row[2]:.6g}", int(row[3]), int(row[4])])
        out.append(path)
    return out


def import_scurves_csv(csv_path, output) -> list:
    """The S-curves of a measured CSV (:func:`read_scurves_csv`) written to the results file ``output``;
    the S-curves returned."""
    import yaml

    from .store import Results, write_results

    curves = read_scurves_csv(csv_path)
    output.parent.mkdir(parents=True, exist_ok=True)
    write_results(output, Results(yaml.safe_dump({"imported_from": str(csv_path)}), dict(enumerate(curves))))
    return curves

