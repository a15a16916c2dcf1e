"""matplotlib figures: S-curves (Fig. 11), invasiveness history (Fig. 12), FRCs (Fig. 14)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def _save(fig, out) -> Path:
    """Write a figure as PNG (creating the folder) and free it."""
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(out, dpi=120)
    plt.close(fig)
    return out


STRATEGY_COLORS = {"uncorrected": "tab:red", "offline": "tab:blue", "stepped": "tab:green",
                   "swept": "tab:orange", "imported": "tab:purple"}
MODEL_COLOR = "0.35"  # the harmonic-balance model: thin, grey, dashed where unstable
SWEEP_COLORS = {"up": "tab:cyan", "down": "tab:purple"}
FRC_COLORS = ("tab:blue", "tab:red", "tab:green", "tab:brown", "tab:olive")   # manifold FRCs, one per force
RAW_SWEPT_COLOR = "tab:pink"   # swept CBC as recorded (no sweep correction)


def plot_scurves(ax, scurves, config=None, reference=True, label_strategy=False):
    """F_f [N] against X_f [mm] for each S-curve; the harmonic-balance model dashed (Fig. 11)."""
    cmap = plt.get_cmap("viridis")
    n = max(len(scurves), 1)
    freqs = [s.frequency_hz for s in scurves.values()] or [0.0]
    norm = plt.Normalize(min(freqs), max(freqs) if max(freqs) > min(freqs) else min(freqs) + 1.0)
    drawn_reference = set()
    for j, (i, s) in enumerate(sorted(scurves.items())):
        if not s.points:
            continue
        color = STRATEGY_COLORS.get(s.strategy, "tab:blue") if label_strategy or n == 1 else cmap(norm(s.frequency_hz))
        label = f"{s.strategy} {s.frequency_hz:.4g} Hz" if label_strategy else f"{s.frequency_hz:.4g} Hz"
        ax.plot(s.response_amplitude * 1e3, s.force_amplitude, ".-", ms=3, lw=1, color=color, label=label, zorder=3)
        mark_unstable_from_data(ax, s, s.response_amplitude * 1e3, s.force_amplitude, first=j == 0)
        if reference and config is not None and s.frequency_hz not in drawn_reference:
            from .reference.api import reference_scurve

            drawn_reference.add(s.frequency_hz)
            amps = np.linspace(s.response_amplitude.min(), s.response_amplitude.max(), 200)
            # a point harmonic balance cannot solve (where modes interact) is a gap, not the plot's end
            ref = reference_scurve(config, s.frequency_hz, amps, harmonics=max(7, config.experiment.harmonics),
                                   strict=False)
            ax.plot(ref.response_amplitude * 1e3, ref.force_amplitude, "--", color=MODEL_COLOR, lw=0.8, zorder=2,
                    label="harmonic balance" if len(drawn_reference) == 1 else None)
    if not label_strategy and n > 1:   # the frequency of each S-curve, by its colour
        mappable = plt.cm.ScalarMappable(norm=norm, cmap=cmap)
        ax.figure.colorbar(mappable, ax=ax, label="frequency [Hz]", pad=0.01)
    ax.set_xlabel("response amplitude $X_f$ [mm]")
    ax.set_ylabel("force amplitude $F_f$ [N]")
    ax.grid(alpha=0.3)


UNSTABLE_DATA_COLOR = "crimson"   # points whose Floquet multipliers, estimated from data, leave the unit circle


def mark_unstable_from_data(ax, run, xs, ys, first=True) -> None:
    """A cross on each point that stability from data labels unstable (stable_from_data = 0), and a
    small grey ring on each it could not estimate (-1), when the run has the estimate."""
    labels = getattr(run, "stable_from_data", None)
    if labels is None or not len(labels):
        return
    labels = np.asarray(labels)
    xs, ys = np.asarray(xs), np.asarray(ys)
    bad = labels == 0
    if bad.any():
        ax.plot(xs[bad], ys[bad], "x", ms=6, mew=1.6, color=UNSTABLE_DATA_COLOR, zorder=4,
                label="unstable (Floquet multipliers from data)" if first else None)
    none = labels < 0
    if none.any():
        ax.plot(xs[none], ys[none], "o", ms=6, mfc="none", mew=0.8, color="0.5", zorder=4,
                label="stability not estimated" if first else None)


def plot_history(ax, scurves, most=4, by_strategy=False):
    """max|F_nf| [N] against experiment time [s] for up to ``most`` S-curves (log scale, Fig. 12).

    With ``by_strategy`` one curve per strategy (its first S-curve), in the strategy's colour.
    """
    keys = sorted(scurves)
    if by_strategy:
        first = {}
        for i in keys:
            first.setdefault(scurves[i].strategy, i)
        keys = list(first.values())
    elif len(keys) > most:
        keys = [keys[j] for j in np.linspace(0, len(keys) - 1, most).round().astype(int)]
    for i in keys:
        s = scurves[i]
        h = s.history
        if h is None or not h.time.size:
            continue
        color = STRATEGY_COLORS.get(s.strategy) if by_strategy else None
        ax.semilogy(h.time, np.maximum(h.invasiveness, 1e-12), lw=0.8, color=color,
                    label=f"{s.strategy} {s.frequency_hz:.4g} Hz")
    ax.set_xlabel("experiment time [s]")
    ax.set_ylabel(r"invasiveness max$|F_{nf}|$ [N]")
    ax.grid(alpha=0.3, which="both")


def plot_fold_curves(ax, fold_curves, config=None, reference=True) -> None:
    """Fold curves in the (frequency, force) plane: each /folds/<j> (the upper folds, kind +1,
    filled; the lower, -1, open), the manifold's fold curve, the model's (harmonic balance, five
    harmonics: a figure's accuracy) beneath; each cusp a star. A file whose fold curve is the
    model's own (`cbc reference --folds`) has it drawn once, not computed again."""
    own = any(c.get("strategy") == "harmonic_balance" for c in fold_curves.values())
    if reference and config is not None and not own:
        from .reference.api import reference_folds

        model = reference_folds(config, harmonics=5, frequencies=30)
        d, attrs = model["datasets"], model["attrs"]
        several = bool(config.system.modes)   # every fold of the model's S-curve grid: points, not one line
        for k, style in ((1, "-"), (-1, "--")):
            sel = d["kind"] == k
            f, F = d["frequency_hz"][sel], d["force_amplitude"][sel]
            order = np.argsort(f, kind="stable")
            ax.plot(f[order], F[order], "." if several else style, ms=2.5, color=MODEL_COLOR, lw=1.0,
                    label="model (HB)" if k == 1 else None)
        if np.isfinite(attrs["cusp_frequency_hz"]):
            ax.plot(attrs["cusp_frequency_hz"], attrs["cusp_force"], "*", color=MODEL_COLOR, ms=12)
    for j, (name, c) in enumerate(sorted(fold_curves.items())):
        color = FRC_COLORS[j % len(FRC_COLORS)]
        kind = np.asarray(c.get("kind", np.ones(len(c["frequency_hz"]))))
        label = "manifold" if name.startswith("manifold") else f"{name} ({c['strategy']})"
        for k, face in ((1, color), (-1, "none")):
            sel = kind == k
            ax.plot(c["frequency_hz"][sel], c["force_amplitude"][sel], "o", ms=3.5, mfc=face, mec=color,
                    label=label if k == 1 else None)
        if np.isfinite(c["cusp_frequency_hz"]):
            ax.plot(c["cusp_frequency_hz"], c["cusp_force"], "*", color=color, ms=12, mec="k")
    ax.set_yscale("log")      # the lower folds' forces are a fraction of the upper ones'
    ax.set_xlabel("frequency [Hz]")
    ax.set_ylabel("$F_f$ at the fold [N]")
    ax.set_title("fold curves (filled: upper fold, open: lower; star: cusp)")
    ax.legend(fontsize=7)


def plot_results(results, out: Path, reference: bool = True, fold_curves=None) -> list[Path]:
    """S-curves and invasiveness history of a results file, side by side, in one PNG (and the
    fold curves in the (frequency, force) plane where the file has any)."""
    config = results.model_config()
    fig, axes = plt.subplots(1, 3 if fold_curves else 2, figsize=(18 if fold_curves else 12, 4.8))
    if fold_curves:
        plot_fold_curves(axes[2], fold_curves, config, reference=reference)
    scurves = results.scurves
    several = len({s.strategy for s in scurves.values()}) > 1
    plot_scurves(axes[0], scurves, config, reference=reference, label_strategy=several)
    axes[0].set_title("S-curves")
    if len(scurves) <= 12:
        axes[0].legend(fontsize=7)
    plot_history(axes[1], scurves, by_strategy=several)
    axes[1].set_title("invasiveness per period")
    if axes[1].get_legend_handles_labels()[0]:
        axes[1].legend(fontsize=7)
    else:  # harmonic-balance or imported S-curves have no per-period history
        axes[1].text(0.5, 0.5, "no per-period history in this file", ha="center", va="center",
                     transform=axes[1].transAxes)
    return [_save(fig, out)]


def _runs(mask):
    """(start, stop) index pairs of the runs of equal values in a boolean array."""
    edges = np.nonzero(mask[1:] != mask[:-1])[0] + 1
    bounds = np.concatenate([[0], edges, [mask.size]])
    return [(a, b) for a, b in zip(bounds[:-1], bounds[1:])]


def plot_frc(ax, frequency, amplitude, stable, color, label=None, lw=1.6, zorder=None):
    """Stable parts solid, unstable parts dashed (runs joined so the curve stays continuous)."""
    first = True
    for a, b in _runs(np.asarray(stable, dtype=bool)):
        sl = slice(max(a - 1, 0), b)
        ax.plot(frequency[sl], amplitude[sl] * 1e3, "-" if stable[a] else "--", color=color, lw=lw,
                label=label if first else None, zorder=zorder)
        first = False


def plot_manifold(results, report, out: Path, sweeps=None) -> Path:
    """Fig. 13b and Fig. 14 analogues: the manifold in 3-D with the S-curves, and the FRCs."""
    man = report.manifold
    g = man.grid()
    fig = plt.figure(figsize=(14, 5.6))
    ax3 = fig.add_subplot(1, 2, 1, projection="3d")
    F, X = np.meshgrid(g.frequency_hz, g.response_amplitude * 1e3)
    ax3.plot_surface(F, X, np.ma.masked_invalid(g.force_amplitude), cmap="viridis", alpha=0.55,
                     linewidth=0, antialiased=True, rstride=1, cstride=1)
    for s in results.scurves.values():
        if s.points and s.strategy != "harmonic_balance":
            ax3.plot(np.full(s.points, s.frequency_hz), s.response_amplitude * 1e3, s.force_amplitude,
                     ".", ms=1.5, color="k")
    for c in report.frcs:
        for b in range(c.branches):     # each piece apart: no line joins two branches
            sl = c.piece(b)
            ax3.plot(c.frequency_hz[sl], c.response_amplitude[sl] * 1e3, np.full(sl.stop - sl.start, c.force_amplitude),
                     color="r", lw=1.2)
    ax3.set_xlabel("frequency [Hz]")
    ax3.set_ylabel("$X_f$ [mm]")
    ax3.set_zlabel("$F_f$ [N]")
    ax3.set_title("response manifold (GP over $F_p$, $F_q$) and S-curves")
    ax3.view_init(elev=28, azim=-125)

    ax = fig.add_subplot(1, 2, 2)
    # the model thin and grey beneath, the sweeps next, the measured FRCs on top; no colour twice
    for j, c in enumerate(report.frcs):
        ref = report.reference.get(c.force_amplitude)
        if ref is not None:
            plot_frc(ax, ref.frequency_hz, ref.response_amplitude, ref.stable, MODEL_COLOR,
                     label="harmonic balance (model)" if j == 0 else None, lw=0.8, zorder=1)
    for direction in ("up", "down"):
        sw = (sweeps or {}).get(direction)
        if sw:
            d = sw["datasets"]
            ax.plot(d["frequency_hz"], d["response_amplitude"] * 1e3, lw=0.7, color=SWEEP_COLORS[direction], zorder=2,
                    label=f"open-loop sweep {direction}, {float(sw['attrs'].get('force_amplitude', np.nan)):g} N")
    for j, c in enumerate(report.frcs):
        color = FRC_COLORS[j % len(FRC_COLORS)]
        for b in range(c.branches):     # each piece its own curve; an isola closed on itself
            sl = c.piece(b)
            what = "" if b == 0 else (f", isola {b}" if c.branch_closed[b] else f", branch {b}")
            plot_frc(ax, c.frequency_hz[sl], c.response_amplitude[sl], c.stable[sl], color,
                     label=f"CBC manifold, {c.force_amplitude:g} N" + what if (b == 0 or c.branch_closed[b]) else None,
                     zorder=3)
        lower, upper = man.band(c.force_amplitude)
        for k, piece in enumerate(lower + upper):
            ax.plot(piece[:, 0], piece[:, 1] * 1e3, color=color, lw=0.5, alpha=0.45, zorder=3,
                    label=rf"$\pm 2\sigma$, {c.force_amplitude:g} N" if k == 0 else None)
        ff, fx = c.folds()
        ax.plot(ff, fx * 1e3, "o", mfc="none", color=color, ms=6, zorder=4, label=f"folds, {c.force_amplitude:g} N")
    ax.set_xlabel("excitation frequency [Hz]")
    ax.set_ylabel("response amplitude $X_f$ [mm]")
    ax.set_title("FRCs: stable solid, unstable dashed")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="upper left")
    return _save(fig, out)


# ----------------------------------------------------------------------------- make paper figures


def paper_scurves(cubic, out, config) -> Path:
    """Fig. 11: the S-curve at 83.25 Hz by each strategy, with the model."""
    fig, ax = plt.subplots(figsize=(7, 4.8))
    for strategy, (s, _, _) in cubic.items():
        ax.plot(s.response_amplitude * 1e3, s.force_amplitude, "-", lw=1.2 if strategy != "swept" else 0.9,
                marker="." if strategy != "swept" else None, ms=3, color=STRATEGY_COLORS[strategy], zorder=3,
                label="no corrections" if strategy == "uncorrected" else strategy)
    s = cubic["stepped"][0]
    from .reference.api import reference_scurve

    amps = np.linspace(s.response_amplitude.min(), s.response_amplitude.max(), 300)
    ref = reference_scurve(config, s.frequency_hz, amps, harmonics=9)
    ax.plot(ref.response_amplitude * 1e3, ref.force_amplitude, "--", color=MODEL_COLOR, lw=1.0, zorder=2, label="model")
    # inset: the resonance, where invasiveness shows (the S-curve's minimum of F_f)
    j = int(np.argmin(np.where(ref.response_amplitude > 0.3 * ref.response_amplitude.max(), ref.force_amplitude, np.inf)))
    x0, f0 = ref.response_amplitude[j] * 1e3, ref.force_amplitude[j]
    ins = ax.inset_axes([0.08, 0.45, 0.38, 0.38])
    for strategy, (sc, _, _) in cubic.items():
        ins.plot(sc.response_amplitude * 1e3, sc.force_amplitude, "-", marker="." if strategy != "swept" else None,
                 ms=3, lw=0.9, color=STRATEGY_COLORS[strategy], zorder=3)
    ins.plot(ref.response_amplitude * 1e3, ref.force_amplitude, "--", color=MODEL_COLOR, lw=0.9, zorder=2)
    ins.set_xlim(x0 - 0.04, x0 + 0.04)
    ins.set_ylim(max(0.0, f0 - 0.6), f0 + 1.0)
    ins.tick_params(labelsize=7)
    ins.set_title("near resonance", fontsize=7)
    ax.set_xlabel("response amplitude $X_f$ [mm]")
    ax.set_ylabel("force amplitude $F_f$ [N]")
    ax.set_title(f"S-curve at {s.frequency_hz:g} Hz")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="lower right")
    return _save(fig, out)


def paper_invasiveness(cubic, out) -> Path:
    """Fig. 12: invasiveness per period at 83.25 Hz for each strategy."""
    fig, ax = plt.subplots(figsize=(7, 4.2))
    for strategy, (s, _, _) in cubic.items():
        h = s.history
        ax.semilogy(h.time, np.maximum(h.invasiveness, 1e-9), lw=0.8, color=STRATEGY_COLORS[strategy],
                    label="no corrections" if strategy == "uncorrected" else strategy)
    ax.set_xlabel("experiment time [s]")
    ax.set_ylabel(r"max$|F_{nf}|$ [N]")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    return _save(fig, out)


def paper_manifold(results, grid, out) -> Path:
    """Fig. 13: (a) the S-curves around mode 3, (b) the interpolated manifold."""
    fg, xg, force = grid
    fig = plt.figure(figsize=(12, 5))
    ax = fig.add_subplot(1, 2, 1)
    cmap = plt.get_cmap("viridis")
    curves = sorted(results.scurves.values(), key=lambda s: s.frequency_hz)
    for j, s in enumerate(curves):
        ax.plot(s.response_amplitude * 1e3, s.force_amplitude, lw=0.9, color=cmap(j / max(len(curves) - 1, 1)))
    ax.set_xlabel("$X_f$ [mm]")
    ax.set_ylabel("$F_f$ [N]")
    ax.set_title("(a) S-curves, stepped CBC, %.0f-%.0f Hz" % (curves[0].frequency_hz, curves[-1].frequency_hz))
    ax.grid(alpha=0.3)
    ax3 = fig.add_subplot(1, 2, 2, projection="3d")
    F, X = np.meshgrid(fg, xg * 1e3)
    ax3.plot_surface(F, X, np.ma.masked_invalid(force), cmap="viridis", alpha=0.8, linewidth=0)
    ax3.set_xlabel("frequency [Hz]")
    ax3.set_ylabel("$X_f$ [mm]")
    ax3.set_zlabel("$F_f$ [N]")
    ax3.set_title("(b) manifold")
    ax3.view_init(elev=28, azim=-125)
    return _save(fig, out)


def paper_frc(system, title, levels, strategies, model, out) -> Path:
    """Figs. 14-18: FRCs of offline, stepped, swept against the model and open-loop sweeps."""
    fig, ax = plt.subplots(figsize=(8, 5))
    for direction, color in SWEEP_COLORS.items():
        f, x = model["sweeps"][direction]
        ax.plot(f, x * 1e3, lw=0.7, color=color, zorder=2, label=f"open-loop sweep {direction} ({levels[0]:g} N)")
    for k, level in enumerate(levels):
        f, x, stable = model["frc"][level]
        plot_frc(ax, f, x, stable, MODEL_COLOR, label="model (harmonic balance)" if k == 0 else None, lw=0.9, zorder=1)
        for st, res in strategies.items():
            got = res["frcs"][level]
            if isinstance(got, str):
                continue
            f, x, stable, (ff, fx) = got
            plot_frc(ax, f, x, stable, STRATEGY_COLORS[st], label=f"{st} CBC" if k == 0 else None, lw=1.4, zorder=3)
            raw = (res.get("frcs_raw") or {}).get(level)
            if raw is not None and not isinstance(raw, str):  # swept without the sweep correction
                ax.plot(raw[0], raw[1] * 1e3, ":", color=RAW_SWEPT_COLOR, lw=1.0, zorder=3,
                        label=f"{st} CBC as recorded (no sweep correction)" if k == 0 else None)
        ax.annotate(f"{level:g} N", xy=(model["frc"][level][0][np.argmax(model["frc"][level][1])],
                                         model["frc"][level][1].max() * 1e3),
                    xytext=(5, 5), textcoords="offset points", fontsize=8)
    ax.set_xlabel("excitation frequency [Hz]")
    ax.set_ylabel("response amplitude $X_f$ [mm]")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="upper left")
    return _save(fig, out)


def plot_frf(config, out, f_min=1.0, f_max=None) -> Path:
    """Drive-point receptance |H(f)| of the linear model (Fig. 8 analogue), log scales."""
    from .reference.harmonic_balance import Model

    model = Model.from_config(config)
    modes = model.modes or ((model.mass, model.damping, model.stiffness),)
    top = max(np.sqrt(k / m) for m, c, k in modes) / (2 * np.pi)
    f = np.geomspace(f_min, f_max or 1.2 * top, 4000)
    H = np.array([1.0 / abs(model.dynamic_stiffness(2 * np.pi * v)) for v in f])
    fig, ax = plt.subplots(figsize=(7.5, 4.2))
    ax.loglog(f, H, lw=1.0, label="drive point, all modes")
    for j, (m, c, k) in enumerate(modes):
        w = 2 * np.pi * f
        ax.loglog(f, 1 / np.abs(k - m * w**2 + 1j * c * w), lw=0.5, alpha=0.6, label=f"mode {j + 1}")
    ax.set_xlabel("frequency [Hz]")
    ax.set_ylabel("receptance |X/F| [m/N]")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7, ncol=2)
    ax.set_title("linear drive-point FRF of the model")
    return _save(fig, out)


# ----------------------------------------------------------------------------- cbc tune


def plot_tune(report, out, grid: int = 9) -> Path:
    """The (kd, mu) plane of ``cbc tune``: the LMS's stable region (below its bound along the
    S-curves), the unfolding and stable bounds of kd with the design margins, contours of the
    predicted experiment time and force error at the recommended waits, the recommendation,
    the configured point and Table 3's (kd = 400 N s/m, mu = 10/fs)."""
    import math

    from .design.tune import KD_STABLE_MARGIN, KD_UNFOLD_MARGIN, MU_MARGIN, SEARCH_MU

    cfg = report.config
    designs = report.designs
    kd_unfold = max(d.kd_min_one_to_one for d in designs.values())
    kd_stable = min(d.kd_stable[1] for d in designs.values())
    kds = np.array(sorted(report.bounds))
    mus = np.array([report.bounds[k] for k in kds])
    fig, ax = plt.subplots(figsize=(8.2, 5.6))
    if kds.size:
        ax.fill_between(kds, 1e-6, np.maximum(mus, 1e-6), color="tab:green", alpha=0.12,
                        label="LMS stable (the least bound along the S-curves)")
        ax.plot(kds, np.maximum(mus, 1e-6), color="tab:green", lw=1.4)
        ax.plot(kds, np.maximum(MU_MARGIN * mus, 1e-6), color="tab:green", lw=0.9, ls="--",
                label=r"$\mu$ margin: a third of the bound")
    ax.axvline(max(kd_unfold, 1e-3), color="tab:red", lw=1.4, label=f"unfolding bound {kd_unfold:.3g} N s/m")
    ax.axvline(KD_UNFOLD_MARGIN * max(kd_unfold, 1e-3), color="tab:red", lw=0.9, ls="--", label="twice the unfolding bound")
    ax.axvline(kd_stable, color="tab:purple", lw=1.4, label=f"loop stable below {kd_stable:.4g} N s/m")
    ax.axvline(KD_STABLE_MARGIN * kd_stable, color="tab:purple", lw=0.9, ls="--", label="half the stable bound")
    rec = report.recommended
    # contours from the search's own predictions (every kd x mu x waits it tried): the least
    # predicted time that meets the target, and the max force error at the recommended waits
    cands = report.candidates
    grid_kd = sorted({c.settings.kd for c in cands})
    if rec is not None and len(grid_kd) >= 2:
        waits = (rec.settings.interval_periods, rec.settings.buffer_periods)
        fractions = sorted(SEARCH_MU)

        def nearest(c):  # the search's fraction of the capped step this candidate's mu came from
            ratio = c.settings.lms_step / (MU_MARGIN * report.bounds[c.settings.kd])
            return int(np.argmin([abs(math.log(ratio / f)) for f in fractions]))

        K, M = np.meshgrid(grid_kd, fractions)
        time_s = np.full(K.shape, np.nan)
        error = np.full(K.shape, np.nan)
        mu_grid = np.full(K.shape, np.nan)
        for c in cands:
            s = c.settings
            bound = report.bounds.get(s.kd, 0)
            if bound <= 0:
                continue
            b_ = nearest(c)
            a_ = grid_kd.index(s.kd)
            mu_grid[b_, a_] = s.lms_step
            if c.meets(report.target):
                time_s[b_, a_] = np.nanmin([time_s[b_, a_], c.time_s])
            if (s.interval_periods, s.buffer_periods) == waits:
                error[b_, a_] = c.summary()["force_error_max"]
        ok = np.isfinite(mu_grid).all(axis=0)
        if ok.sum() >= 2:
            K, mu_grid, time_s, error = K[:, ok], mu_grid[:, ok], time_s[:, ok], error[:, ok]
            if np.isfinite(time_s).sum() >= 4:
                c1 = ax.contour(K, mu_grid, np.ma.masked_invalid(time_s), levels=5, colors="tab:blue", linewidths=0.9)
                ax.clabel(c1, fmt=lambda v: f"{v:.0f} s", fontsize=7)
                ax.plot([], [], color="tab:blue", lw=0.9, label="predicted time to reach the target [s]")
            if np.isfinite(error).sum() >= 4:
                c2 = ax.contour(K, mu_grid, np.ma.masked_invalid(np.log10(np.maximum(error, 1e-9))),
                                levels=np.log10([0.001, 0.002, 0.005, 0.01, 0.02, 0.05]),
                                colors="tab:orange", linewidths=0.8, linestyles="dotted")
                ax.clabel(c2, fmt=lambda v: f"{10 ** v:.1%}", fontsize=7)
                ax.plot([], [], color="tab:orange", lw=0.8, ls="dotted",
                        label=f"predicted max force error (interval {waits[0]}, buffer {waits[1]})")
            ax.plot(K.ravel(), mu_grid.ravel(), ".", ms=2, color="tab:gray", alpha=0.6)
    if rec is not None:
        s = rec.settings
        ax.plot(s.kd, s.lms_step, "*", ms=15, color="k", label=f"recommended: kd {s.kd:.4g}, mu {s.lms_step:.3g}")
    ax.plot(cfg.controller.kd, cfg.lms_step, "o", mfc="none", ms=9, color="tab:gray",
            label=f"configured: kd {cfg.controller.kd:g}, mu {cfg.lms_step:.3g}")
    ax.plot(400.0, 10.0 / cfg.experiment.sample_rate, "s", mfc="none", ms=8, color="tab:brown",
            label="Table 3: kd 400, mu 10/fs")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("derivative gain kd [N s/m]")
    ax.set_ylabel(r"LMS step $\mu$ [-]")
    ax.set_ylim(bottom=max(1e-6, (mus[mus > 0].min() * 0.02) if (mus > 0).any() else 1e-6))
    freqs = sorted(report.contexts)
    ax.set_title(f"{cfg.name}: design plane at {', '.join(f'{f:g}' for f in freqs)} Hz")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7, loc="lower left")
    return _save(fig, out)


# ----------------------------------------------------------------------------- curves measured directly

CURVE_COLORS = {"arclength": "tab:red", "pll": "tab:blue", "backbone": "tab:green", "manifold": "tab:olive"}


def _model_pieces(config, curve, span):
    """The model's FRC at a measured curve's force as (frequency, X_f, stable, phase lag) per piece:
    every branch, isolas included, where the curve was traced by branches on a structure with
    several modes (reference.branches, 9 harmonics: a figure's accuracy); else the one continuation."""
    from .analysis.harmonics import phase_lag_deg
    from .reference.api import _every_branch, reference_frc
    from .reference.harmonic_balance import Model

    model = Model.from_config(config)
    if curve.branch is None or not model.modes:
        ref = reference_frc(config, curve.set_force, span, stability="sparse")
        return [(ref.frequency_hz, ref.response_amplitude, ref.stable, ref.phase_lag_deg)]
    got, _ = _every_branch(model, curve.set_force, span, 1.3 * float(curve.response_amplitude.max()), 9)
    phase = phase_lag_deg(got.response_harmonics, got.force_harmonics)
    return [(got.frequency_hz[sel], got.response_amplitude[sel], got.stable[sel], phase[sel])
            for sel in (got.branch == b for b in np.unique(got.branch))]


def plot_curves(config, curves, out: Path, reference: bool = True, manifold_frcs=()) -> Path:
    """The curves of a pll, backbone or arclength results file: amplitude and phase against
    frequency (and, for a backbone, force against amplitude), the measured points drawn over the
    model's curve (harmonic balance, thin grey: stable solid, unstable dashed) and, for an FRC,
    the open-loop sweeps' jumps and a manifold's FRC at the same force where the file has one."""
    from .reference.api import reference_backbone

    if any(c.subharmonic != 1 for c in curves.values()):
        return plot_subharmonic_curves(config, curves, out, reference)
    if any(c.harmonic != 1 for c in curves.values()):
        return plot_harmonic_curves(config, curves, out, reference)
    backbone = curves.get("backbone")
    fig, axes = plt.subplots(1, 2, figsize=(13, 5))
    ax, axp = axes
    for key, c in sorted(curves.items()):
        if c.kind != "frc" or not c.points:
            continue
        color = CURVE_COLORS.get(c.strategy, "tab:red")
        if reference:
            lo, hi = float(c.frequency_hz.min()), float(c.frequency_hz.max())
            pad = 0.02 * (hi - lo if hi > lo else hi)
            for b, (rf, rx, rs, rp) in enumerate(_model_pieces(config, c, (lo - pad, hi + pad))):
                plot_frc(ax, rf, rx, rs, MODEL_COLOR, lw=0.9,
                         label=f"model FRC (harmonic balance), {c.set_force:g} N" if b == 0 else None)
                axp.plot(rf, rp, color=MODEL_COLOR, lw=0.9, label="model" if b == 0 else None)
            from .reference.sweeps import sweeps_up_down

            for sweep in sweeps_up_down(config, c.set_force, span=(lo - pad, hi + pad)):
                ax.plot(sweep.frequency_hz, sweep.response_amplitude * 1e3, lw=0.7, color=SWEEP_COLORS[sweep.direction],
                        label=f"open-loop sweep {sweep.direction} ({sweep.rate_hz_per_s:g} Hz/s)")
        pieces = c.branch if c.branch is not None else np.zeros(c.points, int)
        for b in np.unique(pieces):   # an arclength run from an S-curve: each piece apart, an isola closed
            sel = pieces == b
            closed = c.branch_closed is not None and bool(c.branch_closed[b])
            plot_frc(ax, c.frequency_hz[sel], c.response_amplitude[sel], c.stable[sel], color, lw=1.4,
                     label=(f"{c.strategy}: {c.points} points, {int(np.sum(~c.stable))} unstable" if b == 0 else
                            f"{c.strategy}: isola {b}" if closed else None))
            axp.plot(c.frequency_hz[sel], c.phase_lag_deg[sel], "o-", ms=3, lw=1.0, color=color,
                     label=c.strategy if b == 0 else None)
        ax.plot(c.frequency_hz[c.stable], c.response_amplitude[c.stable] * 1e3, "o", ms=3, color=color)
        ax.plot(c.frequency_hz[~c.stable], c.response_amplitude[~c.stable] * 1e3, "o", ms=3.5, mfc="white", color=color)
        if c.folds and len(c.folds["frequency_hz"]):
            ax.plot(c.folds["frequency_hz"], np.asarray(c.folds["response_amplitude"]) * 1e3, "x", ms=8, mew=2,
                    color="k", label="folds (measured)")
        mark_unstable_from_data(ax, c, c.frequency_hz, c.response_amplitude * 1e3)
        for frc in manifold_frcs:
            if abs(frc.force_amplitude - c.set_force) <= 1e-9 * c.set_force:
                for b in np.unique(frc.branch):      # each piece its own curve, never joined
                    sel = frc.branch == b
                    plot_frc(ax, frc.frequency_hz[sel], frc.response_amplitude[sel], frc.stable[sel],
                             CURVE_COLORS["manifold"], lw=1.2,
                             label=f"CBC manifold FRC, {frc.force_amplitude:g} N" if b == 0 else None)
    if backbone is not None and backbone.points:
        color = CURVE_COLORS["backbone"]
        if reference:
            ref = reference_backbone(config, (0.8 * backbone.response_amplitude.min(), 1.1 * backbone.response_amplitude.max()))
            ax.plot(ref.frequency_hz, ref.response_amplitude * 1e3, color=MODEL_COLOR, lw=0.9,
                    label="model backbone (harmonic balance, 90 deg)")
            axp.plot(ref.response_amplitude * 1e3, ref.force_amplitude, color=MODEL_COLOR, lw=0.9, label="model")
        ax.plot(backbone.frequency_hz, backbone.response_amplitude * 1e3, "o-", ms=3.5, lw=1.4, color=color,
                label=f"backbone (pll, 90 deg): {backbone.points} points")
        axp.plot(backbone.response_amplitude * 1e3, backbone.force_amplitude, "o-", ms=3.5, lw=1.4, color=color,
                 label="backbone")
        axp.set_xlabel("response amplitude $X_f$ [mm]")
        axp.set_ylabel("force amplitude $F_f$ [N]")
        axp.set_title("force along the backbone")
    else:
        axp.set_xlabel("excitation frequency [Hz]")
        axp.set_ylabel("phase lag of $x$ behind $f$ [deg]")
        axp.set_title("phase lag of the fundamental")
    ax.set_xlabel("excitation frequency [Hz]")
    ax.set_ylabel("response amplitude $X_f$ [mm]")
    ax.set_title(f"{config.name}: measured directly" + (" (unstable: dashed, open markers)" if backbone is None else ""))
    for a in axes:
        a.grid(alpha=0.3)
        a.legend(fontsize=7, loc="best")
    return _save(fig, out)


def plot_harmonic_curves(config, curves, out: Path, reference: bool = True) -> Path:
    """Curves locked on a harmonic k > 1 (a k:1 superharmonic resonance): X_k against frequency and
    phi_k against frequency (an FRC) or X_k against the force (a backbone), over the model's
    (harmonic balance at 15 harmonics: the FRC at the curve's force, the backbone at its forces;
    thin grey, unstable dashed)."""
    from .analysis.harmonics import harmonic_amplitude, harmonic_phase_lag_deg
    from .reference.api import reference_harmonic_backbone
    from .reference.harmonic_balance import Model, frc

    model = Model.from_config(config) if reference else None

    fig, axes = plt.subplots(1, 2, figsize=(13, 5))
    ax, axp = axes
    k = next(c.harmonic for c in curves.values() if c.harmonic != 1)
    backbone = curves.get("backbone")
    for key, c in sorted(curves.items()):
        if c.kind != "frc" or not c.points:
            continue
        color = CURVE_COLORS.get(c.strategy, "tab:blue")
        if reference:
            lo, hi = float(c.frequency_hz.min()), float(c.frequency_hz.max())
            pad = 0.05 * (hi - lo)
            ref = frc(model, c.set_force, (lo - pad, hi + pad), harmonics=15, stability="sparse", max_step=0.02)
            plot_frc(ax, ref.frequency_hz, harmonic_amplitude(ref.response_harmonics, k), ref.stable, MODEL_COLOR,
                     lw=0.9, label=f"model (harmonic balance), {c.set_force:g} N")
            axp.plot(ref.frequency_hz, harmonic_phase_lag_deg(ref.response_harmonics, ref.force_harmonics, k),
                     color=MODEL_COLOR, lw=0.9, label="model")
        plot_frc(ax, c.frequency_hz, c.harmonic_amplitude, c.stable, color, lw=1.4,
                 label=f"{c.strategy} on harmonic {k}: {c.points} points")
        ax.plot(c.frequency_hz, c.harmonic_amplitude * 1e3, "o", ms=3, color=color)
        axp.plot(c.frequency_hz, c.harmonic_phase_lag_deg, "o-", ms=3, lw=1.0, color=color, label=c.strategy)
        axp.axhline(90.0, color="k", lw=0.6, ls=":")
        axp.set_xlabel("excitation frequency [Hz]")
        axp.set_ylabel(f"lag $\\varphi_{k}$ of harmonic {k} behind {k}x the force's phase [deg]")
        axp.set_title(f"phase of harmonic {k} (resonance at 90 deg)")
    if backbone is not None and backbone.points:
        color = CURVE_COLORS["backbone"]
        if reference:
            ref = reference_harmonic_backbone(config, backbone.force_amplitude, harmonics=15)
            xr = harmonic_amplitude(ref.response_harmonics, k)
            lo, hi = float(ref.frequency_hz.min()), float(ref.frequency_hz.max())
            for n, force in enumerate(np.linspace(backbone.force_amplitude.min(), backbone.force_amplitude.max(), 4)[1:]):
                # the model's FRCs the backbone runs through (their unstable sides dashed)
                rf = frc(model, float(force), (lo - 0.2 * (hi - lo), hi + 0.1 * (hi - lo)), harmonics=15,
                         stability="sparse", max_step=0.01)
                plot_frc(ax, rf.frequency_hz, harmonic_amplitude(rf.response_harmonics, k), rf.stable, MODEL_COLOR,
                         lw=0.6, label="model FRCs at three of its forces" if n == 0 else None)
            ax.plot(ref.frequency_hz, xr * 1e3, color=MODEL_COLOR, lw=0.9,
                    label=f"model backbone (harmonic balance, $\\varphi_{k}$ = 90 deg)")
            axp.plot(ref.force_amplitude, xr * 1e3, color=MODEL_COLOR, lw=0.9, label="model")
        ax.plot(backbone.frequency_hz, backbone.harmonic_amplitude * 1e3, "o-", ms=3.5, lw=1.4, color=color,
                label=f"backbone on harmonic {k} ({backbone.strategy}): {backbone.points} points")
        axp.plot(backbone.force_amplitude, backbone.harmonic_amplitude * 1e3, "o-", ms=3.5, lw=1.4, color=color,
                 label="backbone")
        axp.set_xlabel("force amplitude $F_f$ [N]")
        axp.set_ylabel(f"amplitude $X_{k}$ [mm]")
        axp.set_title(f"harmonic {k} along the backbone")
    ax.set_xlabel("excitation frequency [Hz]")
    ax.set_ylabel(f"amplitude $X_{k}$ of harmonic {k} [mm]")
    ax.set_title(f"{config.name}: {k}:1 superharmonic resonance")
    for a in axes:
        a.grid(alpha=0.3)
        a.legend(fontsize=7, loc="best")
    return _save(fig, out)


def plot_subharmonic_curves(config, curves, out: Path, reference: bool = True) -> Path:
    """A 1:nu subharmonic branch: its base component's amplitude X_1/nu and lag phi_1 (modulo
    360/nu) against the forcing frequency, over the model's branch (harmonic balance at 15
    harmonics of the base: its stable side solid, the unstable one dashed)."""
    from .reference.api import reference_subharmonic

    fig, axes = plt.subplots(1, 2, figsize=(13, 5))
    ax, axp = axes
    for key, c in sorted(curves.items()):
        if c.kind != "frc" or not c.points or c.subharmonic == 1:
            continue
        nu = c.subharmonic
        if reference:
            lo, hi = float(c.frequency_hz.min()), float(c.frequency_hz.max())
            span = sorted((config.experiment.frequency_list[0], config.strategy.frequency_stop))
            lo, hi = 0.98 * lo, 1.02 * hi
            try:
                ref = reference_subharmonic(config, c.set_force, (min(lo, span[0]), max(hi, span[1])), 15)
                plot_frc(ax, ref.frequency_hz, ref.response_amplitude, ref.stable, MODEL_COLOR, lw=0.9,
                         label=f"model's 1:{nu} branch (harmonic balance), {c.set_force:g} N")
                for sel, ls in ((ref.stable, "-"), (~ref.stable, "--")):
                    axp.plot(np.where(sel, ref.frequency_hz, np.nan), ref.harmonic_phase_lag_deg, ls, color=MODEL_COLOR,
                             lw=0.9, label="model" if ls == "-" else None)
            except Exception as exc:   # the model has no branch at the start: the figure says so
                ax.text(0.02, 0.02, f"model: {exc}", transform=ax.transAxes, fontsize=7)
        color = CURVE_COLORS["pll"]
        ax.plot(c.frequency_hz, c.harmonic_amplitude * 1e3, "o-", ms=3.5, lw=1.4, color=color,
                label=f"measured (from rest: transfer, then frequency steps): {c.points} points")
        axp.plot(c.frequency_hz, c.harmonic_phase_lag_deg, "o-", ms=3, lw=1.0, color=color, label="measured")
        ax.set_ylabel(f"base component $X_{{1/{nu}}}$ [mm]")
        axp.set_ylabel(f"lag $\\varphi_1$ of the base component (modulo {360 / nu:g}) [deg]")
        ax.set_title(f"{config.name}: 1:{nu} subharmonic branch")
        axp.set_title("phase of the base component")
    for a in axes:
        a.set_xlabel("excitation (forcing) frequency [Hz]")
        a.grid(alpha=0.3)
        a.legend(fontsize=7, loc="best")
    return _save(fig, out)


def plot_identified(ident, config, out) -> Path:
    """``cbc identify --plot``: the measured points over the identified model - F_f against X_f
    with its S-curves, X_f against frequency with its FRC at each measured curve's force, and for
    a backbone its backbone with the amplitude-dependent natural frequency and damping ratio."""
    from .reference.harmonic_balance import HarmonicBalanceError, Model, backbone, frc, scurve

    pts = ident.pts
    model = Model.from_config(config)   # the identified system's
    H = min(max(pts.harmonics, 5), 9)
    kinds = set(pts.kinds)
    panels = [k for k in ("scurve", "frc", "backbone") if k in kinds]
    ncols = len(panels) + (1 if "backbone" in kinds else 0)
    fig, axes = plt.subplots(1, ncols, figsize=(5.2 * ncols, 4.2), squeeze=False)
    axes = list(axes[0])
    title = (f"identified: m {ident.mass:.4g} kg, f_n {ident.natural_frequency:.5g} Hz, zeta {ident.damping_ratio:.4g}\n"
             + (", ".join(ident.terms) if ident.terms else "linear"))
    fig.suptitle(title, fontsize=9)
    X, F, fhz = pts.response_amplitude, pts.force_amplitude, pts.frequency_hz
    for kind, ax in zip(panels, axes):
        groups = [g for g, k in enumerate(pts.kinds) if k == kind]
        if kind == "scurve":
            cmap = plt.get_cmap("viridis")
            freqs = [fhz[pts.group == g][0] for g in groups]
            norm = plt.Normalize(min(freqs), max(freqs) if max(freqs) > min(freqs) else min(freqs) + 1.0)
            for g, f in zip(groups, freqs):
                sel = pts.group == g
                ax.plot(X[sel] * 1e3, F[sel], ".", ms=3, color=cmap(norm(f)), label=f"{f:.4g} Hz" if len(groups) <= 8 else None)
                amps = np.linspace(X[sel].min(), X[sel].max(), 120)
                try:
                    ref = scurve(model, f, amps, harmonics=H)
                    ax.plot(ref.response_amplitude * 1e3, ref.force_amplitude, "-", color=MODEL_COLOR, lw=0.9)
                except HarmonicBalanceError:
                    pass
            ax.set_xlabel("response amplitude $X_f$ [mm]")
            ax.set_ylabel("force amplitude $F_f$ [N]")
            ax.set_title("S-curves: measured (dots), identified model (lines)", fontsize=9)
        else:
            for j, g in enumerate(groups):
                sel = pts.group == g
                color = FRC_COLORS[j % len(FRC_COLORS)]
                ax.plot(fhz[sel], X[sel] * 1e3, "o", ms=3, color=color, mfc="none",
                        label=f"measured {pts.names[g]}")
                try:
                    if kind == "frc":
                        level = float(np.median(F[sel]))
                        c = frc(model, level, (fhz[sel].min(), fhz[sel].max()), harmonics=H, stability="sparse")
                        plot_frc(ax, c.frequency_hz, c.response_amplitude, c.stable, MODEL_COLOR,
                                 label=f"model at {level:.3g} N", lw=1.0)
                    else:
                        amps = np.linspace(X[sel].min(), X[sel].max(), 60)
                        c = backbone(model, amps, fhz[sel][np.argmin(X[sel])], harmonics=H)
                        ax.plot(c.frequency_hz, c.response_amplitude * 1e3, "-", color=MODEL_COLOR, lw=1.0,
                                label="model backbone")
                except HarmonicBalanceError:
                    pass
            ax.set_xlabel("frequency [Hz]")
            ax.set_ylabel("response amplitude $X_f$ [mm]")
            ax.set_title("FRC" if kind == "frc" else "backbone (phase resonance)", fontsize=9)
        ax.grid(alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7)
        elif kind == "scurve":   # too many frequencies to list: a colour bar
            fig.colorbar(plt.cm.ScalarMappable(norm=norm, cmap=cmap), ax=ax, label="frequency [Hz]", pad=0.01)
    if ident.backbone is not None:
        ax = axes[-1]
        b = ident.backbone
        a = np.asarray(b["response_amplitude"]) * 1e3
        ax.plot(a, b["damping_ratio"], "o-", ms=3, color="tab:red", label="damping ratio (measured)")
        ax.set_xlabel("response amplitude $X_f$ [mm]")
        ax.set_ylabel("damping ratio [-]", color="tab:red")
        ax2 = ax.twinx()
        ax2.plot(a, b["natural_frequency"], "s-", ms=3, color="tab:blue", label="natural frequency (measured)")
        ax2.set_ylabel("natural frequency [Hz]", color="tab:blue")
        ax.set_title("amplitude-dependent modal properties", fontsize=9)
        ax.grid(alpha=0.3)
    return _save(fig, out)
