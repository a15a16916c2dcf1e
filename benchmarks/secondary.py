"""Secondary resonances: the shipped superharmonic FRC and backbone and the subharmonic branch, each
by `cbc run` as a whole process and through `cbc target serve` (cbc dialect), against the model's
harmonic balance at 15 harmonics of the base frequency (reference.scoring)."""

from __future__ import annotations

import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np

from harness import CBC, ROOT  # noqa: F401

CONFIGS = ("duffing-superharmonic", "duffing-superharmonic-backbone", "duffing-subharmonic")
PACE = 20.0   # the target's real-time pace
SUBHARMONIC_SPAN = (31.0, 35.0)   # [Hz] the model's branch is traced across


def _score(cfg, curve) -> list:
    """The table's cells of one curve: points, errors, the bar's other figure, rig time, periods a point."""
    from cbc_cli.reference.scoring import subharmonic_errors, superharmonic_backbone_errors, superharmonic_frc_errors

    s = cfg.strategy
    if s.subharmonic > 1:
        err, ref = subharmonic_errors(cfg, curve, SUBHARMONIC_SPAN)
        fold = float(ref.frequency_hz.min())
        top = float(ref.frequency_hz[ref.stable].max())
        covered = (curve.frequency_hz.max() - curve.frequency_hz.min()) / (top - fold)
        other = (f"{100 * covered:.0f} % of the stable side ({fold:.3f}-{top:.3f} Hz); ended at "
                 f"{curve.frequency_hz.min():.2f} Hz")
    elif curve.kind == "backbone":
        err, ef = superharmonic_backbone_errors(cfg, curve)
        other = (f"bend {100 * (curve.frequency_hz.max() / curve.frequency_hz.min() - 1):.1f} %; frequency "
                 f"{100 * np.median(ef):.4f} / {100 * ef.max():.4f} %")
    else:
        err, measured, model = superharmonic_frc_errors(cfg, curve)
        other = f"phi_3 = 90 deg at {measured:.4f} Hz (model {model:.4f}: {100 * (measured / model - 1):+.4f} %)"
    periods = curve.experiment_time_s * float(np.mean(curve.frequency_hz)) / max(curve.points, 1)
    if s.subharmonic > 1:
        periods /= s.subharmonic   # base periods
    return [str(curve.points), f"{100 * np.median(err):.3f} / {100 * err.max():.3f} %", other,
            f"{curve.experiment_time_s:.0f}", f"{periods:.0f}"]


def secondary_figures(add, tmp: Path):
    from cbc_cli.config import load_config
    from cbc_cli.store import read_curves

    add("## Secondary resonances (against harmonic balance at 15 harmonics of the base frequency)")
    add("")
    add("Each shipped config by `cbc run` as a whole process, then through `cbc target serve` (cbc dialect, pace "
        f"{PACE:g}). Errors: the tracked component's amplitude (X_3; a subharmonic's base component X_1/3) against "
        "the model's at the same frequency (FRC, subharmonic) or force (backbone). The issue's bars: 2 % median, "
        "5 % max; the phase resonance within 0.2 %; >= 60 points; a backbone bending >= 5 %; the subharmonic's "
        "stable side followed over >= 15 % of its span. Periods a point: of the forcing (a subharmonic's: of the "
        "base); the primary backbone (configs/beam-cubic-backbone.yaml) takes 27.")
    add("")
    add("| config | route | points | error median / max | and | rig time [s] | periods a point | wall [s] |")
    add("|---|---|---|---|---|---|---|---|")
    for name in CONFIGS:
        cfg = load_config(ROOT / "configs" / f"{name}.yaml")
        out = tmp / f"{name}.h5"
        t0 = time.perf_counter()
        subprocess.run([str(CBC), "run", str(ROOT / "configs" / f"{name}.yaml"), "-o", str(out), "--quiet"],
                       check=False, capture_output=True)
        wall = time.perf_counter() - t0
        curve = next(iter(read_curves(out).values()))
        add(f"| {name} | cbc run | " + " | ".join(_score(cfg, curve)) + f" | {wall:.1f} |")
        if cfg.strategy.subharmonic > 1:
            add(f"| | (the transfer: {curve.message.split(';')[0]}) | | | | | | |")
        t0 = time.perf_counter()
        remote = _through_target(cfg, name)
        wall = time.perf_counter() - t0
        add(f"| {name} | target | " + " | ".join(_score(cfg, remote)) + f" | {wall:.1f} |")
    add("")


def _through_target(cfg, name):
    import sys

    sys.path.insert(0, str(ROOT))
    from cbc_cli.strategies import get_curve
    from tests.helpers import served_target

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / f"{name}.yaml"
        path.write_text(cfg.to_yaml())
        with served_target(path, PACE) as address:
            return get_curve(cfg.strategy.type).run(cfg.with_target(address))
