"""Pictures of simulation runs: the threat times t_e(t), t_pe(t) of the most urgent threat (the
thesis' Fig. 4.3), the S set over the map at chosen steps of one run (Figs. 6.1 / 6.4) and an
animated GIF of a run.

Like :mod:`sims.draw`, nothing here touches matplotlib's global state (figures are
:class:`~matplotlib.figure.Figure` objects rendered by ``FigureCanvasAgg``).

JAX is imported by the functions that run the kernel (the S set, :func:`run_one`) and pyarrow by the
table reader, so that plotting threat times needs neither.

The S set is evaluated with the kernel's own function (:func:`pe_jax.kernel.s_set_evaluation`), so the shaded area is
exactly the set the simulated pursuer chooses from (in the run's geodesic mode), not a re-derivation.

Which S set a panel shows: at step k ≥ 1 the pursuer moved from P_{k−1} to a candidate in
S(E_k, P_{k−1}) (it knows the evader's next position, definitions §5; the threats are those of P_{k−1}'s
regions), so panel k shades S(E_k, P_{k−1}) and P_k should lie inside it unless the step was S-empty;
panel 0 shades S(E_0, P_0).
"""

from __future__ import annotations

import dataclasses
import math
import warnings
from pathlib import Path

import numpy as np
import shapely
from matplotlib.animation import PillowWriter
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch, PathPatch

from precompute.build import MapGeometry
from precompute.errors import PeJaxError
from precompute.omega import compute_omega
from sims.draw import (DPI, STYLE, _label_reflex, _polygon_path, _save, figure_size, plot_map,
                       plot_omega)

#: Colours of this module's overlays (the map's own come from sims.draw.STYLE).
FIG_STYLE = {
    "t_e": STYLE["evader"],
    "t_pe": STYLE["pursuer"],
    "gap": "#555555",
    "escape": "#e08214",
    "s_set": "#fdb863",
    "s_edge": "#b35806",
    "s_empty": "#d7191c",
}

#: Grid points along the map's longer side for the S-set shading.
S_GRID = 300
#: Grid points are evaluated in chunks of this many, and fewer points padded up to the first of
#: S_BUCKETS that holds them: a few fixed sizes, so the jitted core compiles a few times at most.
S_CHUNK = 8192
S_BUCKETS = (64, 1024)


# ----------------------------------------------------------------------------------------------
# traces: loading and the threat-time picture


def load_traces(path: str | Path) -> dict[str, np.ndarray]:
    """The traces written by ``pe-jax simulate --trace-stride K`` (traces.parquet or traces.csv)
    as (n, m) arrays keyed like ``pe_jax.simulate.run``'s ``traces`` (E_x, E_y, P_x, P_y, threat,
    t_e, t_pe), plus "step" and "time" (n, m). Rows are ordered by trajectory, then step."""
    path = Path(path)
    if not path.exists():
        raise PeJaxError(f"no traces file {path} (pe-jax simulate --trace-stride K writes one)")
    cols = _read_table(path)
    for need in ("trajectory", "step", "E_x", "t_e", "t_pe", "threat"):
        if need not in cols:
            raise PeJaxError(f"{path} has no column '{need}': is it a traces file of pe-jax simulate?")
    traj = np.asarray(cols["trajectory"], dtype=np.int64)
    step = np.asarray(cols["step"], dtype=np.int64)
    ids = np.unique(traj)
    steps = np.unique(step)
    n, m = len(ids), len(steps)
    if n * m != len(traj):
        raise PeJaxError(f"{path}: {len(traj)} rows are not one row per trajectory ({n}) and step ({m})")
    order = np.lexsort((step, traj))
    out = {}
    for c, v in cols.items():
        if c == "trajectory":
            continue
        arr = np.asarray(v)[order].reshape(n, m)
        out[c] = arr.astype(np.int64) if c in ("step", "threat") else arr.astype(np.float64)
    if "time" not in out:
        out["time"] = out["step"].astype(np.float64) * np.nan
    return out


def load_escape_steps(path: str | Path) -> np.ndarray:
    """The escape step of every trajectory (−1 none) from trajectories.parquet / .csv. → (n,)"""
    cols = _read_table(Path(path))
    if "escape_step" not in cols:
        raise PeJaxError(f"{path} has no column 'escape_step': is it a trajectories file of pe-jax simulate?")
    esc = np.asarray(cols["escape_step"], dtype=np.int64)
    if "trajectory" in cols:
        esc = esc[np.argsort(np.asarray(cols["trajectory"]), kind="stable")]
    return esc


def _read_table(path: Path) -> dict[str, np.ndarray]:
    if not path.exists():
        raise PeJaxError(f"no such file: {path}")
    if path.suffix == ".csv":
        data = np.genfromtxt(path, delimiter=",", names=True, dtype=None, encoding="utf-8")
        data = np.atleast_1d(data)
        return {name: np.asarray(data[name]) for name in data.dtype.names}
    import pyarrow.parquet as pq

    table = pq.read_table(path)
    return {name: table.column(name).to_numpy() for name in table.column_names}


def _trace_times(traces: dict, dt: float, stride: int) -> np.ndarray:
    """Time of each trace column. → (m,)"""
    m = traces["t_e"].shape[1]
    if "time" in traces and np.isfinite(np.asarray(traces["time"], dtype=float)).all():
        return np.asarray(traces["time"], dtype=np.float64)[0]
    if "step" in traces:
        return np.asarray(traces["step"], dtype=np.float64)[0] * dt
    return (np.arange(1, m + 1) * stride) * dt


def _trace_steps(traces: dict, stride: int) -> np.ndarray:
    m = traces["t_e"].shape[1]
    if "step" in traces:
        return np.asarray(traces["step"], dtype=np.int64)[0]
    return np.arange(1, m + 1) * stride


def threat_name(flat: int) -> str:
    """Flattened threat index 2v + δ → "v ccw" / "v cw" ("none" for −1)."""
    if flat < 0:
        return "none"
    return f"{flat // 2} {('ccw', 'cw')[flat % 2]}"


def plot_threat_times(traces: dict, dt: float, out_path: str | Path, *, trajectory: int | None = None,
                      escape_step=None, stride: int = 1, title: str | None = None,
                      quantiles: tuple[float, float] = (0.1, 0.9)) -> Path:
    """The thesis' Fig. 4.3 from a run's traces: t_e(t) = d(E_t, v)/Ve and t_pe(t) = d(P_t, ρ)/Vp of
    the most urgent threat (v, δ) over time, and below them the margin t_e − t_pe (the evader can
    escape when it is negative) and which threat is the most urgent (one trajectory) or how many
    trajectories are still surveilled (all of them).

    ``traces``: (n, m) arrays as ``pe_jax.simulate.run(..., traces=...)`` fills them or
    :func:`load_traces` reads them (with "step"/"time" the time axis comes from them; otherwise
    column j is step (j+1)·``stride``). ``trajectory=i`` draws trajectory i; ``None`` draws the median
    over the trajectories with a ``quantiles`` band (10–90 % by default). ``escape_step`` (n,), the
    run's "escape_step" result (−1 none), marks escapes with vertical lines; rows after a
    trajectory's escape repeat the frozen state and are left out of the band. Times with no threat
    (inf) are left out too (one trajectory: a gap in the curve).
    """
    t_e = np.asarray(traces["t_e"], dtype=np.float64)
    t_pe = np.asarray(traces["t_pe"], dtype=np.float64)
    threat = np.asarray(traces["threat"], dtype=np.int64)
    if t_e.ndim != 2 or t_e.shape != t_pe.shape:
        raise PeJaxError(f"traces must be (n, m) arrays; got t_e {t_e.shape}, t_pe {t_pe.shape}")
    n, m = t_e.shape
    if m == 0:
        raise PeJaxError("the traces are empty (run with trace_stride > 0 and steps ≥ trace_stride)")
    times = _trace_times(traces, dt, stride)
    steps = _trace_steps(traces, stride)
    esc = np.full(n, -1, dtype=np.int64) if escape_step is None else np.asarray(escape_step, dtype=np.int64).reshape(-1)
    if len(esc) != n:
        raise PeJaxError(f"escape_step has {len(esc)} entries for {n} traced trajectories")
    # live[i, j]: row j of trajectory i is a real state (at or before its escape step)
    live = (esc[:, None] < 0) | (steps[None, :] <= esc[:, None])

    fig = Figure(figsize=(8.0, 6.4), dpi=DPI, layout="constrained")
    FigureCanvasAgg(fig)
    ax, ax_gap, ax_low = fig.subplots(3, 1, sharex=True, gridspec_kw={"height_ratios": [3.0, 1.6, 1.0]})
    handles = []
    if trajectory is not None:
        i = int(trajectory)
        if not 0 <= i < n:
            raise PeJaxError(f"trajectory {i}: the traces hold trajectories 0..{n - 1}")
        keep = live[i]
        te = np.where(keep & np.isfinite(t_e[i]), t_e[i], np.nan)
        tp = np.where(keep & np.isfinite(t_pe[i]), t_pe[i], np.nan)
        ax.plot(times, te, color=FIG_STYLE["t_e"], lw=1.6, label="$t_e$ = d(E, v) / Ve")
        ax.plot(times, tp, color=FIG_STYLE["t_pe"], lw=1.6, ls="--", label="$t_{pe}$ = d(P, ρ(v, δ)) / Vp")
        ax_gap.plot(times, te - tp, color=FIG_STYLE["gap"], lw=1.3)
        _shade_negative(ax_gap, times, te - tp)
        names = sorted({int(k) for k in threat[i][keep] if k >= 0})
        levels = {k: r for r, k in enumerate(names)}
        y = np.array([levels.get(int(k), np.nan) if ok else np.nan for k, ok in zip(threat[i], keep)])
        ax_low.step(times, y, where="post", color="#333333", lw=1.4)
        ax_low.set_yticks(range(len(names)), [threat_name(k) for k in names], fontsize=7)
        ax_low.set_ylim(-0.6, max(len(names) - 0.4, 0.6))
        ax_low.set_ylabel("most urgent\nthreat (v, δ)", fontsize=8)
        if esc[i] >= 0:
            _mark_escapes(ax, ax_gap, ax_low, [esc[i] * _dt_of(times, steps, dt)], handles, one=True)
        head = f"trajectory {i}"
    else:
        lo_q, hi_q = quantiles
        ok = live & np.isfinite(t_e) & np.isfinite(t_pe)
        stats = {}
        cnt = ok.sum(axis=0)
        with np.errstate(invalid="ignore"):
            gap = np.where(ok, t_e - t_pe, np.nan)
        for name, arr in (("t_e", t_e), ("t_pe", t_pe), ("gap", gap)):
            a = np.where(ok, arr, np.nan)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN columns (everyone escaped)
                q = np.nanquantile(a, [lo_q, 0.5, hi_q], axis=0)
            q[:, cnt == 0] = np.nan
            stats[name] = q
        band = f"{int(round(100 * lo_q))}–{int(round(100 * hi_q))} %"
        for name, colour, ls, label in (("t_e", FIG_STYLE["t_e"], "-", "$t_e$ = d(E, v) / Ve"),
                                        ("t_pe", FIG_STYLE["t_pe"], "--", "$t_{pe}$ = d(P, ρ(v, δ)) / Vp")):
            lo, med, hi = stats[name]
            ax.fill_between(times, lo, hi, color=colour, alpha=0.18, lw=0)
            ax.plot(times, med, color=colour, lw=1.6, ls=ls, label=f"{label}: median")
        handles.append(Patch(facecolor="#888888", alpha=0.35, label=f"{band} of the trajectories"))
        lo, med, hi = stats["gap"]
        ax_gap.fill_between(times, lo, hi, color=FIG_STYLE["gap"], alpha=0.2, lw=0)
        ax_gap.plot(times, med, color=FIG_STYLE["gap"], lw=1.3)
        _shade_negative(ax_gap, times, med)
        alive = live.sum(axis=0)
        threatened = ok.sum(axis=0)
        ax_low.plot(times, alive, color="#333333", lw=1.4, label="surveilled (not escaped)")
        ax_low.plot(times, threatened, color="#888888", lw=1.2, ls=":", label="… and threatened")
        ax_low.set_ylim(0, n * 1.08 + 0.5)
        ax_low.set_ylabel("trajectories", fontsize=8)
        ax_low.legend(fontsize=7, loc="lower left", frameon=False, ncol=2)
        tes = esc[esc >= 0] * _dt_of(times, steps, dt)
        if len(tes):
            _mark_escapes(ax, ax_gap, ax_low, tes, handles, one=False, total=n)
        head = (f"median over {n} trajectories, band {band}\n"
                "(rows after a trajectory's escape and times without a threat left out)")
    ax.set_ylabel("time to the threat", fontsize=9)
    ax_gap.set_ylabel("$t_e - t_{pe}$", fontsize=9)
    ax_gap.axhline(0.0, color="black", lw=0.7)
    ax_low.set_xlabel("t (simulated time)", fontsize=9)
    for a in (ax, ax_gap, ax_low):
        a.tick_params(labelsize=8)
        a.grid(True, lw=0.4, alpha=0.5)
    h0, _ = ax.get_legend_handles_labels()
    fig.legend(handles=h0 + handles, fontsize=8, loc="outside lower center", ncol=2, frameon=False)
    ax_gap.text(0.995, 0.04, "below 0: the evader reaches v before the pursuer reaches ρ",
                transform=ax_gap.transAxes, ha="right", va="bottom", fontsize=7, color="#7f0000")
    ax.set_xlim(min(0.0, float(times[0])), float(times[-1]))
    fig.suptitle(title if title is not None else f"most urgent threat over time — {head}", fontsize=10)
    return _save(fig, out_path)


def _dt_of(times: np.ndarray, steps: np.ndarray, dt: float) -> float:
    """Seconds per step, from the trace columns when they say (loaded files), else ``dt``."""
    if len(steps) and steps[-1] > 0 and np.isfinite(times[-1]):
        return float(times[-1] / steps[-1])
    return float(dt)


def _shade_negative(ax: Axes, times, gap) -> None:
    g = np.asarray(gap, dtype=float)
    neg = np.isfinite(g) & (g < 0)
    if neg.any():
        ax.fill_between(times, g, 0.0, where=neg, color="#d7191c", alpha=0.25, lw=0, interpolate=True)


def _mark_escapes(ax, ax_gap, ax_low, times, handles, *, one: bool, total: int = 1) -> None:
    times = np.asarray(times, dtype=float)
    alpha = 1.0 if one else float(np.clip(3.0 / math.sqrt(len(times)), 0.15, 0.8))
    for a in (ax, ax_gap, ax_low):
        a.vlines(times, 0, 1, transform=a.get_xaxis_transform(), colors=FIG_STYLE["escape"], lw=1.2,
                 alpha=alpha, zorder=0.5)
    label = (f"escape at t = {times[0]:.3g}" if one else
             f"escapes ({len(times)} of {total}; median t = {np.median(times):.3g})")
    handles.append(Line2D([], [], color=FIG_STYLE["escape"], lw=1.2, label=label))


# ----------------------------------------------------------------------------------------------
# the S set on a grid


_S_CORE = None


def _s_core(t, cfg, prm, E, P, pts):
    """region_ok (N,) and min slack (N,) of the points ``pts`` (N, 2) for S(E, P): the kernel's
    :func:`pe_jax.kernel.s_set_evaluation`, jitted (``cfg`` static; built on first use)."""
    global _S_CORE
    if _S_CORE is None:
        import jax

        import pe_jax.kernel as K

        _S_CORE = jax.jit(K.s_set_evaluation, static_argnums=0)
    return _S_CORE(cfg, prm, t, E, P, pts)


def free_space(tensors) -> shapely.Polygon:
    """W rebuilt from MapTensors' boundary edges (the face of their arrangement with the largest
    outer ring; its holes are W's holes)."""
    edges = np.asarray(tensors.edges, dtype=np.float64)
    faces = list(shapely.get_parts(shapely.polygonize(shapely.linestrings(edges))))
    if not faces:
        raise PeJaxError("the tensors' boundary edges enclose no area")
    return max(faces, key=lambda f: shapely.Polygon(f.exterior).area)


def s_set_values(tensors_device, cfg, prm, E, P, X, Y, *, polygon=None):
    """What :func:`s_set_mask` decides from: (inside W, region_ok, min slack), each shaped like X."""
    X = np.asarray(X, dtype=np.float64)
    Y = np.asarray(Y, dtype=np.float64)
    if X.shape != Y.shape:
        raise PeJaxError(f"X and Y must have one shape; got {X.shape} and {Y.shape}")
    W = free_space(tensors_device) if polygon is None else polygon
    inside = np.asarray(shapely.intersects_xy(W, X, Y), dtype=bool)  # W is closed: boundary points count
    dtype = np.asarray(tensors_device.reflex_xy).dtype
    pts = np.stack([X.reshape(-1), Y.reshape(-1)], axis=-1).astype(dtype)
    E = np.asarray(E, dtype=dtype).reshape(2)
    P = np.asarray(P, dtype=dtype).reshape(2)
    # steps and the trace stride do not enter the S set: one compiled core serves every run length
    cfg = dataclasses.replace(cfg, steps=1, trace_stride=0)
    n = len(pts)
    chunk = next(b for b in S_BUCKETS + (S_CHUNK,) if b >= n or b == S_CHUNK)
    region_ok = np.zeros(n, dtype=bool)
    slack = np.full(n, -np.inf)
    for a in range(0, n, chunk):
        block = pts[a : a + chunk]
        k = len(block)
        if k < chunk:  # pad to the fixed size so the core compiles once
            block = np.concatenate([block, np.repeat(block[-1:], chunk - k, axis=0)])
        ok, sl = _s_core(tensors_device, cfg, prm, E, P, block)
        region_ok[a : a + k] = np.asarray(ok)[:k]
        slack[a : a + k] = np.asarray(sl, dtype=np.float64)[:k]
    shape = X.shape
    return inside, region_ok.reshape(shape) & inside, np.where(inside, slack.reshape(shape), -np.inf)


def s_set_mask(tensors_device, cfg, prm, E, P, X, Y, *, polygon=None) -> np.ndarray:
    """S(E, P) on the grid X, Y (meshgrid arrays): p is in S iff some region of p is MVG-adjacent to
    some region of E and the least slack d(E, v)·Vp/Ve − d(p, Ω(v, δ)) over the threats of P's
    regions admissible from E is ≥ −tol (definitions §5, docs/step.md step 3). Computed with the kernel's
    own functions (in ``cfg.geodesic``'s mode), jitted and vmapped over the points; points outside W
    (shapely, on the host; ``polygon`` is W, rebuilt from the tensors' edges when not given) are
    False. ``tensors_device``, ``cfg``, ``prm`` as :func:`pe_jax.simulate.kernel_setup` returns them.
    → bool array shaped like X."""
    inside, region_ok, slack = s_set_values(tensors_device, cfg, prm, E, P, X, Y, polygon=polygon)
    return region_ok & (slack >= -float(prm.tol))


def grid_over(geom: MapGeometry, n: int = S_GRID) -> tuple[np.ndarray, np.ndarray]:
    """A square grid over W's bounding box with ``n`` points on its longer side. → X, Y (ny, nx)"""
    x0, y0, x1, y1 = geom.spec.polygon.bounds
    h = max(x1 - x0, y1 - y0) / (n - 1)
    xs = np.linspace(x0, x1, max(2, int(round((x1 - x0) / h)) + 1))
    ys = np.linspace(y0, y1, max(2, int(round((y1 - y0) / h)) + 1))
    return np.meshgrid(xs, ys)


# ----------------------------------------------------------------------------------------------
# running one trajectory


def paths_from_traces(traces: dict, E0, P0) -> tuple[np.ndarray, np.ndarray]:
    """Per-step traces (stride 1) and the starts (n, 2) → E_path, P_path (n, T+1, 2). Traces that
    begin at step 0 (their "step" column says so) hold the starts already."""
    E = np.stack([traces["E_x"], traces["E_y"]], axis=-1).astype(np.float64)
    P = np.stack([traces["P_x"], traces["P_y"]], axis=-1).astype(np.float64)
    step = np.asarray(traces.get("step", np.ones((1, 1))))
    if step.size and step.reshape(len(step), -1)[0, 0] == 0:
        return E, P
    E0 = np.asarray(E0, dtype=np.float64).reshape(-1, 1, 2)
    P0 = np.asarray(P0, dtype=np.float64).reshape(-1, 1, 2)
    return np.concatenate([E0, E], axis=1), np.concatenate([P0, P], axis=1)


def run_traced(geom: MapGeometry, tensors, run_spec, indices=None):
    """Rerun trajectories ``indices`` of ``run_spec`` (default: all its n; keep them few) with a trace
    every step. A trajectory's start and noise depend on its index alone
    (:func:`pe_jax.simulate.run`), so these are the run's own trajectories, whatever n is.

    → (results, E_paths, P_paths, traces) for the k trajectories in the order given: results (k rows
    of the result columns) and traces ((k, m) arrays, m the traced steps) as
    :func:`pe_jax.simulate.run` returns and fills them, E_paths and P_paths (k, T+1, 2) the
    positions from the start through every step."""
    from pe_jax.simulate import SEGMENTS, run

    spec = dataclasses.replace(run_spec, trace_stride=1)
    spec.validate()
    idx = np.arange(spec.n) if indices is None else np.asarray(indices, dtype=np.int64).reshape(-1)
    bad = idx[(idx < 0) | (idx >= spec.n)]
    if len(bad) or not len(idx):
        raise PeJaxError(f"trajectories {bad.tolist() or '(none)'}: the run has trajectories 0..{spec.n - 1}")
    todo = np.unique(idx)
    # runs of consecutive indices, each one batch padded to the longest: one shape, one compilation;
    # the time scan in segments as `pe-jax simulate` runs it (the same numbers, bit for bit), so a
    # process that simulated a batch of that shape reuses its compilation
    spans = np.split(todo, np.flatnonzero(np.diff(todo) > 1) + 1)
    pad = max(len(s) for s in spans)
    parts, tparts = [], []
    for s in spans:
        tr: dict = {}
        parts.append(run(geom, tensors, spec, traces=tr, lo=int(s[0]), hi=int(s[-1]) + 1, pad_to=pad,
                         segments=SEGMENTS))
        tparts.append(tr)
    back = np.searchsorted(todo, idx)  # rows of the sorted runs in the order asked for
    results = {c: np.concatenate([r[c] for r in parts])[back] for c in parts[0]}
    traces = {c: np.concatenate([t[c] for t in tparts])[back] for c in tparts[0]}
    # the run's own starts, as the results record them (float64, before the kernel's cast)
    E0 = np.stack([results["E0_x"], results["E0_y"]], axis=-1)
    P0 = np.stack([results["P0_x"], results["P0_y"]], axis=-1)
    E_path, P_path = paths_from_traces(traces, E0, P0)
    return results, E_path, P_path, traces


def run_one(geom: MapGeometry, tensors, run_spec, *, which: int = 0):
    """Run ``run_spec`` (its n trajectories; keep n small) with a trace every step.

    → (results, E_path, P_path, traces): results and traces as :func:`pe_jax.simulate.run` returns
    and fills them (all n trajectories), E_path and P_path (T+1, 2) the positions of trajectory
    ``which`` from the start (drawn exactly as ``run`` draws it) through every step."""
    if not 0 <= which < run_spec.n:
        raise PeJaxError(f"which={which}: the run has trajectories 0..{run_spec.n - 1}")
    results, E_path, P_path, traces = run_traced(geom, tensors, run_spec)
    return results, E_path[which], P_path[which], traces


def figure_name(kind: str, trajectories=None, ext: str = ".png") -> str:
    """The file name of a picture or export of a run directory, carrying the trajectory numbers it
    shows: ``figure_name("snapshots", 3)`` → "snapshots-t3.png", ``figure_name("trajectories",
    [3, 17], ".geojson")`` → "trajectories-t3-17.geojson", ``figure_name("threat_times")`` (all
    trajectories) → "threat_times.png"."""
    if trajectories is None:
        return f"{kind}{ext}"
    ids = [int(trajectories)] if np.ndim(trajectories) == 0 else [int(i) for i in trajectories]
    return f"{kind}-t{'-'.join(str(i) for i in ids)}{ext}"


# ----------------------------------------------------------------------------------------------
# snapshots and the animation


class _Scene:
    """What the snapshot panels and the animation frames share: the kernel set-up, the Ω-borders,
    the grid, W."""

    def __init__(self, geom: MapGeometry, tensors, run_spec, grid: int):
        from pe_jax.simulate import kernel_setup

        self.geom = geom
        self.spec = run_spec
        self.t, self.cfg, self.prm, _ = kernel_setup(geom, tensors, run_spec)
        self.omega = compute_omega(geom, run_spec.vp / run_spec.ve)
        self.X, self.Y = grid_over(geom, grid)
        self.W = geom.spec.polygon
        self.clip = _polygon_path(self.W)
        self.inside = np.asarray(shapely.intersects_xy(self.W, self.X, self.Y), dtype=bool)

    def mask(self, E, P) -> np.ndarray:
        return s_set_mask(self.t, self.cfg, self.prm, E, P, self.X, self.Y, polygon=self.W)

    def point(self, E, P, p) -> tuple[bool, float]:
        """Whether p is in S(E, P), and its min slack (+inf: unconstrained)."""
        _, ok, slack = s_set_values(self.t, self.cfg, self.prm, E, P, np.array([p[0]]), np.array([p[1]]),
                                    polygon=self.W)
        return bool(ok[0] and slack[0] >= -float(self.prm.tol)), float(slack[0])

    def note(self, E_path, P_path, k: int) -> str:
        """How P_k relates to the S set it was chosen from (nothing at k = 0)."""
        if k == 0:
            return ""
        inside, slack = self.point(*self.s_pair(E_path, P_path, k), P_path[k])
        sl = "unconstrained" if math.isinf(slack) else f"min slack {slack:+.3g}"
        return (f"P$_{{{k}}}$ ∈ S ({sl})" if inside else f"S-empty step: P$_{{{k}}}$ ∉ S ({sl})")

    def s_pair(self, E_path, P_path, k: int):
        """(E, P) of the S set at step k: S(E_k, P_{k−1}), or S(E_0, P_0) at k = 0."""
        return E_path[k], P_path[max(k - 1, 0)]

    def shade(self, ax: Axes, mask: np.ndarray) -> list:
        """The S set as a filled area clipped to W; returns the artists."""
        if not mask.any():
            return []
        clip = PathPatch(self.clip, transform=ax.transData, facecolor="none", edgecolor="none")
        f = mask.astype(float)
        cs = ax.contourf(self.X, self.Y, f, levels=[0.5, 1.5], colors=[FIG_STYLE["s_set"]], alpha=0.6, zorder=1.5)
        cl = ax.contour(self.X, self.Y, f, levels=[0.5], colors=[FIG_STYLE["s_edge"]], linewidths=0.9, zorder=1.6)
        cs.set_clip_path(clip)
        cl.set_clip_path(clip)
        arts = [cs, cl]
        if _thin(mask):  # a set about one grid cell thin (e.g. a stretch of an Ω-border): contours miss it
            arts.append(ax.scatter(self.X[mask], self.Y[mask], s=5, color=FIG_STYLE["s_edge"], lw=0, zorder=6.8))
        return arts


def _thin(mask: np.ndarray) -> bool:
    """Whether fewer than a quarter of the set's grid points have all four neighbours in it."""
    m = np.pad(mask, 1)
    interior = mask & m[:-2, 1:-1] & m[2:, 1:-1] & m[1:-1, :-2] & m[1:-1, 2:]
    return interior.sum() < 0.25 * mask.sum()


def _draw_paths(ax: Axes, E_path, P_path, k: int, ms: float = 9.0) -> list:
    """Trajectories up to step k, the starts hollow, the current positions as labelled discs."""
    arts = []
    for path, colour, letter in ((E_path, STYLE["evader"], "E"), (P_path, STYLE["pursuer"], "P")):
        arts += ax.plot(path[: k + 1, 0], path[: k + 1, 1], "-", color=colour, lw=1.6, alpha=0.85, zorder=13)
        arts += ax.plot([path[0, 0]], [path[0, 1]], "o", ms=ms * 0.75, mfc="white", mec=colour, mew=1.6, zorder=13.5)
        arts += ax.plot([path[k, 0]], [path[k, 1]], "o", ms=ms, color=colour, mec="white", mew=0.8, zorder=14)
        arts.append(ax.text(path[k, 0], path[k, 1], letter, color="white", fontsize=ms * 0.65, fontweight="bold",
                            ha="center", va="center", zorder=15))
    return arts


def _status(results, which: int, k: int, dt: float) -> str:
    esc = int(np.asarray(results["escape_step"])[which]) if results is not None else -1
    if 0 <= esc <= k:
        return f" — escaped at step {esc}"
    return ""


def _legend_handles(s_empty_any: bool) -> list:
    h = [
        Patch(facecolor=FIG_STYLE["s_set"], alpha=0.6, edgecolor=FIG_STYLE["s_edge"],
              label="S set: where the pursuer keeps every admissible threat covered (dots: thinner than the grid)"),
        Line2D([], [], color=STYLE["evader"], lw=1.6, marker="o", ms=6, mfc=STYLE["evader"],
               label="evader E, its path"),
        Line2D([], [], color=STYLE["pursuer"], lw=1.6, marker="o", ms=6, mfc=STYLE["pursuer"],
               label="pursuer P, its path"),
        Line2D([], [], ls="", marker="o", ms=6, mfc="white", mec="#333333", mew=1.4, label="start"),
    ]
    if s_empty_any:
        h.append(Patch(facecolor="none", edgecolor=FIG_STYLE["s_empty"], lw=1.5,
                       label="S-empty step: no candidate of the pursuer was in S"))
    return h


def _panel_columns(k: int, aspect: float) -> int:
    """Columns for k panels of a map of width/height ``aspect``: a whole figure near 1.5 : 1 with
    few empty cells (at most 4 columns; wide maps stack)."""
    if aspect > 2.2:
        return 1
    best = None
    for c in range(1, min(k, 4) + 1):
        r = math.ceil(k / c)
        score = abs(math.log(c * aspect / r / 1.5)) + 0.35 * (r * c - k)
        if best is None or score < best[0]:
            best = (score, c)
    return best[1]


def draw_snapshots(geom: MapGeometry, tensors, run_spec, E_path, P_path, steps, out_path: str | Path, *,
                   results=None, which: int = 0, grid: int = S_GRID, cols: int | None = None,
                   title: str | None = None) -> Path:
    """One panel per step k in ``steps`` (the thesis' Figs. 6.1 / 6.4): the map with its regions and
    Ω-borders at Vp/Ve, the paths of E and P up to step k and the S set S(E_k, P_{k−1}) shaded
    (evaluated by :func:`s_set_mask` on a grid of ``grid`` points along the longer side). E_path,
    P_path (T+1, 2) from :func:`run_one`; ``results`` (its first return) adds escape notes."""
    E_path = np.asarray(E_path, dtype=np.float64)
    P_path = np.asarray(P_path, dtype=np.float64)
    if E_path.ndim != 2 or E_path.shape[1] != 2 or E_path.shape != P_path.shape:
        raise PeJaxError(f"E_path and P_path must be (T+1, 2) arrays; got {E_path.shape}, {P_path.shape}")
    T = len(E_path) - 1
    steps = [int(k) for k in steps]
    if not steps:
        raise PeJaxError("draw_snapshots needs at least one step")
    bad = [k for k in steps if not 0 <= k <= T]
    if bad:
        raise PeJaxError(f"steps {bad} are outside the run's 0..{T}")
    scene = _Scene(geom, tensors, run_spec, grid)
    w, h = figure_size(geom)
    k_n = len(steps)
    if cols is None:
        cols = _panel_columns(k_n, w / h)
    rows = math.ceil(k_n / cols)
    scale = min(0.55, 13.0 / (cols * w))
    pw, ph = w * scale, h * scale
    fig = Figure(figsize=(cols * pw, rows * (ph + 0.6) + 1.1), dpi=DPI, layout="constrained")
    FigureCanvasAgg(fig)
    axes = np.atleast_1d(fig.subplots(rows, cols, squeeze=False)).ravel()
    any_empty = False
    omega_h: list = []
    for ax, k in zip(axes, steps):
        E, P = scene.s_pair(E_path, P_path, k)
        mask = scene.mask(E, P)
        plot_map(ax, geom, rays=False, bitangent_extensions=False, scenarios=False, legend=False, title=False)
        _label_reflex(ax, geom, geom.num_regions > 60)
        omega_h = plot_omega(ax, scene.omega, state_labels=False)
        scene.shade(ax, mask)
        _draw_paths(ax, E_path, P_path, k, ms=9.0 if pw > 3.5 else 7.0)
        frac = 100.0 * mask.sum() / max(int(scene.inside.sum()), 1)
        size = (f"{frac:.0f} % of W" if frac >= 1 else f"{frac:.2g} % of W" if mask.any() else "no grid point")
        pair = "S(E$_0$, P$_0$)" if k == 0 else f"S(E$_{{{k}}}$, P$_{{{k - 1}}}$)"
        note = scene.note(E_path, P_path, k)
        ax.set_title(f"step {k}, t = {k * run_spec.dt:.3g}{_status(results, which, k, run_spec.dt)}\n"
                     f"{pair}: {size}" + (f"; {note}" if note else ""), fontsize=8)
        if note.startswith("S-empty"):
            any_empty = True
            for sp in ax.spines.values():
                sp.set_edgecolor(FIG_STYLE["s_empty"])
                sp.set_linewidth(2.0)
    for ax in axes[k_n:]:
        ax.set_visible(False)
    handles = _legend_handles(any_empty) + omega_h
    fig.legend(handles=handles, loc="outside lower center", ncol=min(3, len(handles)), fontsize=7.5, frameon=False)
    spec = run_spec
    fig.suptitle(title if title is not None else
                 f"{geom.spec.name}: {spec.evader} evader vs {spec.pursuer} pursuer, Vp/Ve = {spec.vp / spec.ve:.4g}, "
                 f"Δt = {spec.dt:g} ({spec.geodesic} geodesics); Ω-borders green", fontsize=10)
    return _save(fig, out_path)


#: The least width of a GIF frame (px): a map with its S set and paths stays readable on a screen.
GIF_MIN_WIDTH = 800


def gif_width(aspect: float) -> int:
    """Frame width (px) for a map of width/height ``aspect``: GIF_MIN_WIDTH for a squarish map, up to
    twice that for a long one (office58's 6 : 1 gets 1600 px), so its height is not a sliver."""
    return int(round(GIF_MIN_WIDTH * float(np.clip(math.sqrt(max(aspect, 1.0)), 1.0, 2.0))))


def animate(geom: MapGeometry, tensors, run_spec, E_path, P_path, out_path: str | Path, every: int = 2, *,
            results=None, which: int = 0, grid: int = 120, fps: int = 8, width_px: int | None = None,
            dpi: int = 100) -> Path:
    """An animated GIF of one run: every ``every``-th step (and the last) with the S set
    S(E_k, P_{k−1}) shaded on a coarse grid, the paths so far and the Ω-borders. Frames are
    ``width_px`` wide (default :func:`gif_width`: at least GIF_MIN_WIDTH = 800 px, wider for wide
    maps), at ``dpi`` (fonts and lines keep their size in points); a 120-point grid. Needs Pillow."""
    try:
        import PIL  # noqa: F401
    except ImportError as e:
        raise PeJaxError("animate writes GIFs with Pillow, which is not installed: pip install pillow") from e

    E_path = np.asarray(E_path, dtype=np.float64)
    P_path = np.asarray(P_path, dtype=np.float64)
    if E_path.ndim != 2 or E_path.shape != P_path.shape or E_path.shape[1] != 2:
        raise PeJaxError(f"E_path and P_path must be (T+1, 2) arrays; got {E_path.shape}, {P_path.shape}")
    if every < 1:
        raise PeJaxError(f"every must be ≥ 1, got {every}")
    T = len(E_path) - 1
    esc = int(np.asarray(results["escape_step"])[which]) if results is not None else -1
    last = esc if esc >= 0 else T
    frames = list(range(0, last + 1, every))
    if frames[-1] != last:
        frames.append(last)
    scene = _Scene(geom, tensors, run_spec, grid)
    w, h = figure_size(geom)
    width_in = (gif_width(w / h) if width_px is None else int(width_px)) / dpi
    fig = Figure(figsize=(width_in, width_in * h / w + 0.45), dpi=dpi, layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    plot_map(ax, geom, rays=False, bitangent_extensions=False, scenarios=False, legend=False, title=False)
    plot_omega(ax, scene.omega, state_labels=False)
    out = Path(out_path)
    out.parent.mkdir(parents=True, exist_ok=True)
    writer = PillowWriter(fps=fps)
    arts: list = []
    with writer.saving(fig, str(out), dpi):
        for k in frames:
            for a in arts:
                a.remove()
            E, P = scene.s_pair(E_path, P_path, k)
            mask = scene.mask(E, P)
            arts = scene.shade(ax, mask) + _draw_paths(ax, E_path, P_path, k, ms=8.0)
            note = f" — escaped at step {esc}" if 0 <= esc <= k else (
                " — S-empty step" if scene.note(E_path, P_path, k).startswith("S-empty") else "")
            ax.set_title(f"{geom.spec.name}, Vp/Ve = {run_spec.vp / run_spec.ve:.3g}: step {k}, "
                         f"t = {k * run_spec.dt:.3g}{note}", fontsize=8)
            writer.grab_frame()
    return out
