"""matplotlib figures: S-curves (Fig. 11), invasiveness history (Fig. 12), FRCs (Fig. 14)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def _model_config(results):
    from .config import parse_config, safe_load

    try:
        return parse_config(safe_load(results.config_yaml))
    except Exception:  # a foreign or imported file: no model to overlay
        return None


def plot_scurves(ax, scurves, config=None, reference=True, label_strategy=False):
    """F_f [N] against X_f [mm] for each S-curve; the harmonic-balance model dashed."""
    cmap = plt.get_cmap("viridis")
    n = max(len(scurves), 1)
    for j, (i, s) in enumerate(sorted(scurves.items())):
        if not s.points:
            continue
        color = cmap(j / max(n - 1, 1))
        label = f"{s.strategy}" if label_strategy else f"{s.frequency_hz:.4g} Hz"
        ax.plot(s.response_amplitude * 1e3, s.force_amplitude, ".-", ms=3, lw=1, color=color, label=label)
        if reference and config is not None:
            from .reference.api import reference_scurve

            amps = np.linspace(s.response_amplitude.min(), s.response_amplitude.max(), 200)
            ref = reference_scurve(config, s.frequency_hz, amps, harmonics=max(7, config.experiment.harmonics))
            ax.plot(ref.response_amplitude * 1e3, ref.force_amplitude, "--", color="k", lw=0.8,
                    label="harmonic balance" if j == 0 else None)
    ax.set_xlabel("response amplitude $X_f$ [mm]")
    ax.set_ylabel("force amplitude $F_f$ [N]")
    ax.grid(alpha=0.3)


def plot_history(ax, scurves, most=4):
    """max|F_nf| [N] against experiment time [s] for up to ``most`` S-curves (log scale)."""
    keys = sorted(scurves)
    if len(keys) > most:
        keys = [keys[j] for j in np.linspace(0, len(keys) - 1, most).round().astype(int)]
    for i in keys:
        s = scurves[i]
        h = s.history
        if h is None or not h.time.size:
            continue
        ax.semilogy(h.time, np.maximum(h.invasiveness, 1e-12), lw=0.8, label=f"{s.strategy} {s.frequency_hz:.4g} Hz")
    ax.set_xlabel("experiment time [s]")
    ax.set_ylabel(r"invasiveness max$|F_{nf}|$ [N]")
    ax.grid(alpha=0.3, which="both")


def plot_results(results, out: Path, reference: bool = True) -> list[Path]:
    """S-curves and invasiveness history of a results file, side by side, in one PNG."""
    config = _model_config(results)
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.8))
    scurves = results.scurves
    plot_scurves(axes[0], scurves, config, reference=reference)
    axes[0].set_title("S-curves")
    if len(scurves) <= 12:
        axes[0].legend(fontsize=7)
    plot_history(axes[1], scurves)
    axes[1].set_title("invasiveness per period")
    axes[1].legend(fontsize=7)
    fig.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=120)
    plt.close(fig)
    return [out]
