"""The figures of a sweep: the escape probability against Vp/Ve with its Wilson intervals
(:func:`plot_escape_probability`, ``escape_probability.png``), the time to escape of the escaped
trajectories against Vp/Ve (:func:`plot_escape_time`, ``escape_time.png``) and the Kaplan–Meier
survival of the time to escape (:func:`plot_survival`, ``survival.png``). matplotlib's object API only (Figure and
FigureCanvasAgg, never pyplot), written to a temporary name and renamed.

matplotlib is imported when a figure is made, not with this module: the command line's parser and a
sweep without plots do without it.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from sims.stats import kaplan_meier
from sims.sweep.plan import ratio_key, spread

DPI = 150
_PAIR_COLOURS = ("#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#8c564b", "#e377c2", "#17becf",
                 "#7f7f7f", "#bcbd22")
_PAIR_MARKERS = ("o", "s", "^", "D", "v", "P", "X", "*", "<", ">")
_RATIO_STYLES = ("-", "--", "-.", ":")
#: The survival plot draws every ratio up to this many (more would not be told apart), else this
#: many spread over the sweep, and names the ones it leaves out.
SURVIVAL_CURVES = 8
#: Escape-time quantiles of a point with fewer escapes than this are drawn hollow: few to go on.
FEW_ESCAPES = 10


def _figure(w: float, h: float):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(w, h), dpi=DPI, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _save(fig, path: Path) -> None:
    tmp = path.with_name(path.name + f".{os.getpid()}.tmp")
    fig.savefig(tmp, dpi=DPI, format="png")
    os.replace(tmp, path)


def plot_escape_probability(rows: list[dict], out: Path, critical: dict | None = None) -> None:
    """Escape probability against Vp/Ve, one line per (evader, pursuer) pair with its Wilson 95 %
    interval as a band and, dotted, the share of type-1 escapes (the rest are type 2); the
    environment-only critical ratio as a dashed vertical line."""
    fig = _figure(7.5, 4.8)
    ax = fig.add_subplot()
    pairs = list(dict.fromkeys((r["evader"], r["pursuer"]) for r in rows))
    for i, (e, p) in enumerate(pairs):
        mine = sorted((r for r in rows if (r["evader"], r["pursuer"]) == (e, p)), key=lambda r: r["ratio"])
        x = np.array([r["ratio"] for r in mine])
        y = np.array([r["escape_prob"] for r in mine])
        lo = np.array([r["ci_low"] for r in mine])
        hi = np.array([r["ci_high"] for r in mine])
        c = _PAIR_COLOURS[i % len(_PAIR_COLOURS)]
        ax.fill_between(x, lo, hi, color=c, alpha=0.18, linewidth=0, step=None)
        if len(x) == 1:  # a band needs two ratios: show the interval as an error bar
            ax.errorbar(x, y, yerr=[y - lo, hi - y], color=c, capsize=4, linewidth=1)
        ax.plot(x, y, color=c, marker=_PAIR_MARKERS[i % len(_PAIR_MARKERS)], markersize=4, linewidth=1.6,
                label=f"{e} vs {p}")
        if all(r.get("escape_prob_type1") is not None for r in mine):  # rows of sweeps before escape kinds lack it
            ax.plot(x, [r["escape_prob_type1"] for r in mine], color=c, linestyle=":", linewidth=1.4,
                    label=f"{e} vs {p}: type-1 escapes (no reflex vertex rounded)")
    xs = [r["ratio"] for r in rows]
    note = None
    if critical is not None:
        cr = critical.get("ratio")
        if cr is not None and cr > 0:
            ax.axvline(cr, color="black", linestyle="--", linewidth=1.2,
                       label=f"critical Vp/Ve = {cr:.3g} (environment only: some Ω-border empty below)")
        elif cr == 0:
            note = "no Ω-border empties at any Vp/Ve (no environment-only critical ratio)"
        else:
            note = f"some Ω-border is empty even at Vp/Ve = {critical.get('below'):g}"
    if note:
        ax.text(0.01, 0.02, note, transform=ax.transAxes, fontsize=8, color="0.3")
    span = max(xs) - min(xs)
    pad = 0.04 * span if span > 0 else 0.1 * max(xs)
    lo_x = min(xs) - pad
    if critical is not None and critical.get("ratio"):
        lo_x = min(lo_x, critical["ratio"] - pad)
    ax.set_xlim(lo_x, max(xs) + pad)
    top = max(r["ci_high"] for r in rows)
    ax.set_ylim(-0.01 if top < 0.6 else -0.02, 1.02 if top >= 0.6 else min(1.02, 1.2 * top + 0.02))
    ax.set_xlabel("speed ratio Vp/Ve (pursuer speed / evader speed, dimensionless)")
    r0 = rows[0]
    ax.set_ylabel(f"escape probability by t = {r0['horizon']:g}  (fraction of N)")
    ax.set_title(f"{r0['map']}: escape probability vs Vp/Ve  (N = {r0['n']} per point, T = {r0['steps']} steps "
                 f"× dt {r0['dt']:g}, seed {r0['seed']})", fontsize=10)
    ax.grid(True, color="0.9", linewidth=0.6)
    ax.legend(fontsize=8, loc="best", title="evader vs pursuer (band: Wilson 95 % interval)", title_fontsize=8)
    _save(fig, out)


def plot_escape_time(rows: list[dict], out: Path) -> None:
    """Time to escape against Vp/Ve over the escaped trajectories only (conditional on escape): per
    (evader, pursuer) pair the median with its 25–75 % quantile band (summary.csv's
    ``median_escape_time``, ``q25_escape_time``, ``q75_escape_time``); hollow markers where fewer than
    :data:`FEW_ESCAPES` escaped, no marker where none did."""
    from matplotlib.lines import Line2D

    fig = _figure(7.5, 4.8)
    ax = fig.add_subplot()
    pairs = list(dict.fromkeys((r["evader"], r["pursuer"]) for r in rows))
    val = lambda r, k: np.nan if r.get(k) is None else float(r[k])  # noqa: E731
    handles, top = [], 0.0
    for i, (e, p) in enumerate(pairs):
        mine = sorted((r for r in rows if (r["evader"], r["pursuer"]) == (e, p)), key=lambda r: r["ratio"])
        x = np.array([r["ratio"] for r in mine])
        med = np.array([val(r, "median_escape_time") for r in mine])
        lo = np.array([val(r, "q25_escape_time") for r in mine])
        hi = np.array([val(r, "q75_escape_time") for r in mine])
        few = np.array([0 < r["escaped"] < FEW_ESCAPES for r in mine])
        c = _PAIR_COLOURS[i % len(_PAIR_COLOURS)]
        mk = _PAIR_MARKERS[i % len(_PAIR_MARKERS)]
        ax.fill_between(x, lo, hi, color=c, alpha=0.18, linewidth=0)
        solo = np.isfinite(med) & ~np.isfinite(np.r_[np.nan, med[:-1]]) & ~np.isfinite(np.r_[med[1:], np.nan])
        if solo.any():  # a band needs two neighbouring points: an isolated one shows its band as an error bar
            ax.errorbar(x[solo], med[solo], yerr=[med[solo] - lo[solo], hi[solo] - med[solo]], color=c, capsize=4,
                        linewidth=1, linestyle="none")
        ax.plot(x, med, color=c, linewidth=1.6)
        ax.plot(x[~few], med[~few], color=c, marker=mk, markersize=5, linestyle="none")
        ax.plot(x[few], med[few], color=c, marker=mk, markersize=5, linestyle="none", markerfacecolor="white")
        handles.append(Line2D([], [], color=c, marker=mk, markersize=5, linewidth=1.6, label=f"{e} vs {p}"))
        if np.isfinite(hi).any():
            top = max(top, float(np.nanmax(hi)))
    if handles:
        handles.append(Line2D([], [], color="0.4", marker="o", markersize=5, linestyle="none", markerfacecolor="white",
                              label=f"hollow: fewer than {FEW_ESCAPES} escaped"))
    r0 = rows[0]
    horizon = float(r0["horizon"])
    if not top:
        ax.text(0.5, 0.5, "no trajectory escaped at any Vp/Ve of the sweep", transform=ax.transAxes, ha="center",
                va="center", fontsize=10, color="0.3")
    xs = [r["ratio"] for r in rows]
    span = max(xs) - min(xs)
    pad = 0.04 * span if span > 0 else 0.1 * max(xs)
    ax.set_xlim(min(xs) - pad, max(xs) + pad)
    ax.set_ylim(0, min(horizon, 1.25 * top) if top else horizon)
    ax.set_xlabel("speed ratio Vp/Ve (pursuer speed / evader speed, dimensionless)")
    ax.set_ylabel(f"time to escape t  (steps × dt; horizon {horizon:g})")
    ax.set_title(f"{r0['map']}: time to escape vs Vp/Ve, over the escaped trajectories only\n"
                 f"N = {r0['n']} per point, T = {r0['steps']} steps × dt {r0['dt']:g}; no point where none escaped "
                 "(escape_probability.png)", fontsize=9)
    ax.grid(True, color="0.9", linewidth=0.6)
    if top:
        ax.legend(handles=handles, fontsize=8, loc="best", title_fontsize=8,
                  title="evader vs pursuer: median, band 25–75 %")
    _save(fig, out)


def survival_ratios(ratios: Sequence[float]) -> list[float]:
    """The ratios the survival plot draws: all of them, or :data:`SURVIVAL_CURVES` spread over them."""
    return spread(list(ratios), SURVIVAL_CURVES)


def _left_out(all_ratios, shown) -> str:
    """'' when every ratio is drawn, else a clause naming those left out (the first six and a count)."""
    gone = [r for r in all_ratios if r not in set(shown)]
    if not gone:
        return ""
    names = ", ".join(ratio_key(r) for r in gone[:6]) + (f" and {len(gone) - 6} more" if len(gone) > 6 else "")
    return f"\n{len(shown)} of {len(shown) + len(gone)} ratios drawn; left out: Vp/Ve = {names} (all in summary.csv)"


def plot_survival(curves: dict, out: Path, *, map_name: str, n: int, horizon: float,
                  all_ratios: Sequence[float] | None = None) -> None:
    """Kaplan–Meier survival of the time to escape, censored at the horizon T·dt: one panel per
    (evader, pursuer) pair, one line per ratio (``curves[(e, p)] = [(ratio, times, escaped), ...]``;
    :func:`survival_ratios` chooses them). ``all_ratios``: the sweep's ratios; the title names those
    without a curve."""
    pairs = list(curves)
    cols = min(len(pairs), 3)
    rows_ = math.ceil(len(pairs) / cols)
    fig = _figure(4.2 * cols + 0.6, 3.4 * rows_ + 0.6)
    axes = fig.subplots(rows_, cols, squeeze=False, sharex=True, sharey=True)
    ratios = sorted({r for lst in curves.values() for r, _, _ in lst})
    from matplotlib import colormaps

    cmap = colormaps["viridis"]
    colour = {r: cmap(0.85 * i / max(len(ratios) - 1, 1)) for i, r in enumerate(ratios)}
    km = {pr: [(r, ev, *kaplan_meier(t, ev)[:2]) for r, t, ev in sorted(curves[pr], key=lambda c: c[0])]
          for pr in pairs}
    low = min(float(ks.min()) for lst in km.values() for _, _, _, ks in lst)
    bottom = 0.0 if low < 0.5 else math.floor((low - 0.05) * 10) / 10  # room for the curves, 0 when it matters
    for k, (e, p) in enumerate(pairs):
        ax = axes[k // cols][k % cols]
        for r, ev, kt, ks in km[(e, p)]:
            x = np.concatenate([kt, [horizon]])
            y = np.concatenate([ks, [ks[-1]]])
            ax.step(x, y, where="post", color=colour[r], linestyle=_RATIO_STYLES[ratios.index(r) % 4],
                    linewidth=1.6, label=f"Vp/Ve = {ratio_key(r)}  ({int(ev.sum())}/{len(ev)} escaped)")
        ax.set_title(f"{e} vs {p}", fontsize=10)
        ax.set_xlim(0, horizon)
        ax.set_ylim(bottom - 0.02 * (1 - bottom), 1 + 0.02 * (1 - bottom))
        ax.grid(True, color="0.9", linewidth=0.6)
        ax.legend(fontsize=7, loc="lower left")
        if k // cols == rows_ - 1 or k + cols >= len(pairs):
            ax.set_xlabel("time t since start (time units: steps × dt)")
            ax.tick_params(labelbottom=True)
        if k % cols == 0:
            ax.set_ylabel("P(no escape by t)  (Kaplan–Meier)")
    for k in range(len(pairs), rows_ * cols):
        axes[k // cols][k % cols].set_visible(False)
    axis = "" if bottom == 0 else f"; y axis from {bottom:g}"
    missing = _left_out(all_ratios, ratios) if all_ratios is not None else ""
    fig.suptitle(f"{map_name}: Kaplan–Meier survival of the time to escape (N = {n} per curve, censored at "
                 f"T·dt = {horizon:g}{axis}){missing}", fontsize=11 if not missing else 10)
    _save(fig, out)
