"""Trajectories on the map: K trajectories of a run drawn over the convex partition, coloured by
outcome (:func:`draw_trajectories`), and exported as GeoJSON LineStrings with their results as
properties (:func:`trajectories_geojson`) and as a tidy per-step table (:func:`step_table`).

The paths come from a run's traces (``pe_jax.simulate.run(..., traces=...)`` or traces.parquet of
``pe-jax simulate --trace-stride K``, read by :func:`sims.figures.load_traces`) or, without traces,
from rerunning just the chosen trajectories (:func:`sims.figures.run_traced`: a trajectory's start
and noise depend on its index alone, so the rerun is the run's own trajectory).

Outcomes (docs/step.md "Escape accounting"): an escape of ``escape_kind`` type2 went around a
reflex vertex (thesis §5.1), type1 touched none (it crossed a partition line far from the
vertices of the region entered); the rest kept strong mutual visibility for all T steps.
"""

from __future__ import annotations

import json
import math
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import matplotlib as mpl
import numpy as np
from matplotlib.lines import Line2D
from matplotlib.patches import Patch
from matplotlib.patches import Polygon as MplPolygon

import pe_jax
from precompute.build import MapGeometry
from precompute.errors import PeJaxError
from sims.draw import _label_reflex, _new_figure, _save, add_legend, plot_map
from sims.stats import run_record, starts_label

#: How many trajectories draw_trajectories picks when not told which.
MAX_TRAJECTORIES = 6
#: The most a picture (and a file name carrying their numbers) takes.
MOST_TRAJECTORIES = 24
#: The outcomes, in the order pictures and legends list them, with their colour maps (one hue
#: each, the trajectories of one outcome in its shades) and legend words.
OUTCOMES = {
    "type2": ("RdPu", "escaped, type 2 (went around a reflex vertex)"),
    "type1": ("Oranges", "escaped, type 1 (crossed a partition line, no reflex vertex)"),
    "escaped": ("Greys", "escaped (kind not recorded)"),
    "none": ("Blues", "not escaped"),
}


# ----------------------------------------------------------------------------------------------
# which trajectories


def outcomes(results: dict) -> np.ndarray:
    """Each trajectory's outcome: "type2", "type1" (its escape kind), "escaped" (a table without
    escape kinds) or "none". → (n,) str"""
    esc = np.asarray(results["escaped"]).astype(bool)
    kind = np.asarray(results.get("escape_kind", np.full(len(esc), "")), dtype=str)
    out = np.where(np.isin(kind, ("type1", "type2")), kind, "escaped")
    return np.where(esc, out, "none")


def pick_trajectories(results: dict, k: int = MAX_TRAJECTORIES) -> np.ndarray:
    """At most ``k`` trajectory numbers showing the run's outcomes: the slots go round-robin over
    the outcomes that occur (escaped type 2, escaped type 1, not escaped), so each gets about k/3
    and an outcome with fewer members leaves its slots to the others; within an outcome they are
    spread evenly from the quickest escape to the slowest (not escaped: from the least min slack,
    the closest call, to the largest), the first pick being the quickest (the closest call).
    Deterministic. → (≤ k,) int, grouped by outcome in that order."""
    k = int(k)
    if not 1 <= k <= MOST_TRAJECTORIES:
        raise PeJaxError(f"pick 1..{MOST_TRAJECTORIES} trajectories for a picture, not {k}")
    out = outcomes(results)
    n = len(out)
    key = {"none": np.asarray(results.get("min_slack", np.zeros(n)), dtype=np.float64)}
    esc_key = np.asarray(results["escape_step"], dtype=np.float64)
    groups = []
    for name in OUTCOMES:
        members = np.flatnonzero(out == name)
        if len(members):
            order = np.lexsort((members, key.get(name, esc_key)[members]))  # ties by index
            groups.append(members[order])
    share = [0] * len(groups)
    left = min(k, n)
    while left:
        for g, members in enumerate(groups):
            if left and share[g] < len(members):
                share[g] += 1
                left -= 1
    picked = []
    for members, m in zip(groups, share):
        if m:
            at = np.unique(np.round(np.linspace(0, len(members) - 1, m)).astype(np.int64))
            picked.append(members[at])
    return np.concatenate(picked) if picked else np.zeros(0, dtype=np.int64)


def parse_indices(text: str) -> list[int]:
    """'3,17,250' → [3, 17, 250] (distinct whole numbers ≥ 0)."""
    try:
        ids = [int(x) for x in str(text).split(",") if x.strip()]
    except ValueError:
        raise PeJaxError(f"'{text}' is not comma-separated trajectory numbers, e.g. 3,17,250") from None
    if not ids or any(i < 0 for i in ids) or len(set(ids)) != len(ids):
        raise PeJaxError(f"'{text}': give distinct trajectory numbers ≥ 0, e.g. 3,17,250")
    if len(ids) > MOST_TRAJECTORIES:
        raise PeJaxError(f"'{text}': at most {MOST_TRAJECTORIES} trajectories in one picture")
    return ids


# ----------------------------------------------------------------------------------------------
# the paths


@dataclass(frozen=True)
class TrajectoryPaths:
    """The chosen trajectories of a run, each from its start to its escape (or its last step).

    ``indices`` (k,) trajectory numbers; ``E``, ``P``: k arrays (m_i, 2) of positions at steps
    ``steps[i]`` (m_i,) (0, the traced steps up to the end, and the end itself when it was not
    traced); ``results``: the k rows of the run's result columns; ``rows``: per trajectory the
    traced rows up to its end (each column (r_i,), step included); ``stride``: steps between traced
    rows (1 after a rerun); ``source``: "traces" or "rerun"; ``dt``; ``metadata``: the run's
    provenance (:func:`run_metadata`), which the GeoJSON export records."""

    indices: np.ndarray
    E: list
    P: list
    steps: list
    results: dict
    rows: list
    stride: int
    source: str
    dt: float = math.nan
    metadata: dict = field(default_factory=dict)

    @property
    def outcome(self) -> np.ndarray:
        return outcomes(self.results)


def run_metadata(geom: MapGeometry, spec=None) -> dict:
    """The provenance simulate's summary.json records for a run of ``spec`` on the map
    (:func:`sims.stats.provenance`, the map's source, the seed and the parameters); without a spec,
    the map and the pe-jax version."""
    if spec is None:
        return {"map": geom.spec.name, "map_sha256": geom.spec.sha256, "pe_jax_version": pe_jax.__version__}
    return run_record(spec, geom.spec)


def trajectory_paths(geom: MapGeometry, results: dict, indices, *, traces: dict | None = None, spec=None,
                     tensors=None) -> TrajectoryPaths:
    """The paths of trajectories ``indices`` of a run (see :func:`draw_trajectories` for
    ``results``, ``traces``, ``spec``, ``tensors``): from ``traces`` when given, else by rerunning
    just those trajectories with a trace every step (:func:`sims.figures.run_traced`)."""
    n = len(np.asarray(results["escaped"]))
    idx = np.asarray(indices, dtype=np.int64).reshape(-1)
    bad = idx[(idx < 0) | (idx >= n)]
    if not len(idx) or len(bad):
        raise PeJaxError(f"trajectories {bad.tolist() or '(none)'}: the run has trajectories 0..{n - 1}")
    res = {c: np.asarray(v)[idx] for c, v in results.items()}
    if traces is not None:
        m_rows = np.asarray(traces["E_x"]).shape
        if len(m_rows) != 2 or m_rows[0] != n:
            raise PeJaxError(f"the traces hold {m_rows[0] if m_rows else 0} trajectories, the results {n}")
        if "step" not in traces and not (spec is not None and spec.trace_stride):
            raise PeJaxError("traces without a 'step' column need the run's spec (its trace_stride)")
        tr = {c: np.asarray(v)[idx] for c, v in traces.items()}
        stride = spec.trace_stride if spec is not None else 0
        source = "traces"
    else:
        if spec is None:
            raise PeJaxError("without traces the trajectories are rerun: give the run's spec")
        from sims.figures import run_traced

        if tensors is None:
            from pe_jax.simulate import cached_tensors

            tensors, _ = cached_tensors(geom, spec.vp, spec.ve, field=spec.geodesic == "field")
        rerun, _, _, tr = run_traced(geom, tensors, spec, idx)
        differ = idx[np.asarray(rerun["escape_step"]) != np.asarray(res["escape_step"])]
        if len(differ):  # another device or version: draw what the rerun gives, and say so
            warnings.warn(f"rerun trajectories {differ.tolist()} escape at other steps than the results say "
                          "(another device, float width or pe-jax version?); drawing the rerun", stacklevel=2)
        res = rerun
        stride = 1
        source = "rerun"
    # traced steps: the "step" column, else k, 2k, … (traces written before step 0 was traced)
    m = np.asarray(tr["E_x"]).shape[1]
    steps = np.asarray(tr["step"], dtype=np.int64)[0] if "step" in tr else stride * np.arange(1, m + 1)
    tr = {c: v for c, v in tr.items() if c not in ("step", "time")}
    moved = steps[steps > 0]
    stride = int(np.diff(np.r_[0, moved]).max()) if len(moved) else 1
    T = spec.steps if spec is not None else int(steps[-1]) if len(steps) else 0
    Es, Ps, Ss, rows = [], [], [], []
    for j in range(len(idx)):
        esc = int(res["escape_step"][j])
        last = esc if esc >= 0 else T
        keep = (steps <= last) & (steps > 0)  # a step-0 trace row is the start, added below
        st = np.concatenate([[0], steps[keep]])
        E = np.stack([np.r_[res["E0_x"][j], tr["E_x"][j][keep]], np.r_[res["E0_y"][j], tr["E_y"][j][keep]]], -1)
        P = np.stack([np.r_[res["P0_x"][j], tr["P_x"][j][keep]], np.r_[res["P0_y"][j], tr["P_y"][j][keep]]], -1)
        if st[-1] != last:  # the end (escape or step T) between traced rows: the final state is it
            st = np.r_[st, last]
            E = np.vstack([E, [res["E_x"][j], res["E_y"][j]]])
            P = np.vstack([P, [res["P_x"][j], res["P_y"][j]]])
        Es.append(E.astype(np.float64))
        Ps.append(P.astype(np.float64))
        Ss.append(st)
        within = steps <= last
        rows.append({"step": steps[within], **{c: np.asarray(v[j])[within] for c, v in tr.items()}})
    meta = run_metadata(geom, spec)
    return TrajectoryPaths(indices=idx, E=Es, P=Ps, steps=Ss, results=res, rows=rows, stride=stride, source=source,
                           dt=spec.dt if spec is not None else math.nan, metadata=meta)


# ----------------------------------------------------------------------------------------------
# the picture


def _shades(paths: TrajectoryPaths) -> list:
    """One colour per trajectory: its outcome's hue, the trajectories of one outcome in its shades."""
    out = paths.outcome
    colours = [None] * len(out)
    for name, (cmap, _) in OUTCOMES.items():
        members = np.flatnonzero(out == name)
        levels = np.linspace(0.9, 0.6, len(members)) if len(members) > 1 else [0.8]
        for j, lv in zip(members, levels):
            colours[j] = mpl.colormaps[cmap](lv)
    return colours


def draw_trajectories(geom: MapGeometry, results: dict, out_path: str | Path, *, traces: dict | None = None,
                      spec=None, indices=None, max_trajectories: int = MAX_TRAJECTORIES, tensors=None,
                      paths=None, title: str | None = None, labels: bool | None = None) -> Path:
    """Draw trajectories of one run over the map's convex partition and write the picture.

    ``results``: the run's per-trajectory columns (``pe_jax.simulate.run``'s return, or a
    trajectories table read back), n rows, row i = trajectory i. ``traces``: the (n, m) arrays
    ``run(..., traces=...)`` filled or :func:`sims.figures.load_traces` read (any stride; with a
    stride > 1 the paths are polylines through every traced step). Without ``traces`` the chosen
    trajectories are rerun with a trace every step, which needs ``spec`` (the run's
    :class:`pe_jax.spec.RunSpec`; ``tensors``, the run's map tensors, are built or read from the
    cache when not given). ``spec`` also names the title's parameters.

    Which trajectories: ``indices`` (trajectory numbers), or by default at most
    ``max_trajectories`` of them picked by :func:`pick_trajectories`: a mix of the three outcomes
    (escaped type 2, escaped type 1, not escaped), slots shared round-robin among the outcomes that
    occur, within an outcome spread from the quickest escape to the slowest (not escaped: from the
    least min slack, the closest call, to the largest).

    Drawn: the partition (:func:`sims.draw.plot_map`, no rays), each trajectory's evader path solid
    and pursuer path dashed in its outcome's colour (shades of one hue per outcome tell the
    trajectories apart), both starts hollow and numbered (evader circle, pursuer square), each
    escape point a cross with its escape region shaded; a legend of the outcomes with their
    trajectory numbers, and a title naming the map, Vp/Ve, evader, pursuer and seed. ``labels``:
    number the reflex vertices (default: on maps of at most 60 regions).
    Paths end at the escape step (after it the kernel's state is frozen).

    ``paths``: a :class:`TrajectoryPaths` already made by :func:`trajectory_paths` (then
    ``traces``/``spec``/``indices`` are not consulted for the paths). The picture's format is
    the extension's (.png, .jpg, .pdf, .svg). → the path written.
    """
    if paths is None:
        if indices is None:
            indices = pick_trajectories(results, max_trajectories)
        paths = trajectory_paths(geom, results, indices, traces=traces, spec=spec, tensors=tensors)
    if len(paths.indices) > MOST_TRAJECTORIES:
        raise PeJaxError(f"{len(paths.indices)} trajectories: at most {MOST_TRAJECTORIES} in one picture")
    fig, ax = _new_figure(geom, None)
    # lines and markers grow with the figure, so a 36-inch office58 still reads when scaled to a screen
    grow = float(np.clip(math.sqrt(fig.get_figwidth() / 8.0), 1.0, 2.2))
    lw, ms = 1.7 * grow, 7.0 * grow
    handles: list = []
    plot_map(ax, geom, rays=False, bitangent_extensions=False, scenarios=False, legend=False, title=False,
             handles=handles)
    if labels or (labels is None and geom.num_regions <= 60):  # numbers crowd a dense map's corridors
        _label_reflex(ax, geom, geom.num_regions > 60)
    colours = _shades(paths)
    out = paths.outcome
    for j, i in enumerate(paths.indices):
        c, E, P = colours[j], paths.E[j], paths.P[j]
        ax.plot(P[:, 0], P[:, 1], color=c, lw=0.75 * lw, ls=(0, (3, 1.6)), alpha=0.9, zorder=11)
        ax.plot(E[:, 0], E[:, 1], "-", color=c, lw=lw, alpha=0.95, zorder=12, solid_capstyle="round")
        ax.plot(*P[0], "s", ms=0.85 * ms, mfc="white", mec=c, mew=1.4 * grow, zorder=13)
        ax.plot(*E[0], "o", ms=ms, mfc="white", mec=c, mew=1.4 * grow, zorder=13)
        ax.plot(*P[-1], "s", ms=0.75 * ms, color=c, mec="white", mew=0.6, zorder=13.5)
        if out[j] == "none":
            ax.plot(*E[-1], "o", ms=0.85 * ms, color=c, mec="white", mew=0.6, zorder=13.5)
        else:
            reg = int(paths.results["escape_region"][j]) if "escape_region" in paths.results else -1
            if 0 <= reg < geom.num_regions:
                ax.add_patch(MplPolygon(np.asarray(geom.regions[reg].exterior.coords), closed=True, facecolor=c,
                                        alpha=0.12, edgecolor=c, lw=1.1 * grow, zorder=1.4))
            ax.plot(*E[-1], "X", ms=1.5 * ms, color=c, mec="black", mew=0.7, zorder=14)
        for xy, size in ((E[0], 6.5), (P[0], 5.5)):  # both starts carry the number: which P is whose
            ax.annotate(str(int(i)), xy=xy, xytext=(0.9 * ms, 0.9 * ms), textcoords="offset points",
                        fontsize=size * grow, color="black", fontweight="bold", ha="center", va="center",
                        zorder=15, bbox=dict(boxstyle="round,pad=0.15", fc="white", ec=c, lw=0.8, alpha=0.85))
    kinds = [Patch(facecolor=mpl.colormaps[cmap](0.75), edgecolor="none",
                   label=f"{words}: {', '.join(str(int(i)) for i in paths.indices[out == name])}")
             for name, (cmap, words) in OUTCOMES.items() if (out == name).any()]
    handles = kinds + handles
    every = "" if paths.stride == 1 else f" (traced every {paths.stride} steps)"
    handles += [
        Line2D([], [], color="#333333", lw=1.7, label=f"evader path{every}"),
        Line2D([], [], color="#333333", lw=1.3, ls=(0, (3, 1.6)), label="pursuer path"),
        Line2D([], [], ls="", marker="o", ms=7, mfc="white", mec="#333333", mew=1.4,
               label="evader start (numbered: the trajectory)"),
        Line2D([], [], ls="", marker="s", ms=6, mfc="white", mec="#333333", mew=1.4, label="pursuer start (numbered)"),
        Line2D([], [], ls="", marker="o", ms=6, color="#333333", mec="white",
               label="where E ● and P ■ are at step T (P: or at the escape)"),
        Line2D([], [], ls="", marker="X", ms=9, color="#888888", mec="black", mew=0.7,
               label="escape point (its escape region shaded)"),
    ]
    ax.set_title(title if title is not None else trajectories_title(geom, paths, spec, results),
                 fontsize=float(np.clip(6.0 + fig.get_figwidth() / 5.0, 9.0, 13.0)))
    add_legend(ax, handles)
    return _save(fig, out_path)


def trajectories_title(geom: MapGeometry, paths: TrajectoryPaths, spec=None, results: dict | None = None) -> str:
    """"map: trajectories 3, 17 of 128 — evader vs pursuer, Vp/Ve, seed" and a line of the run's
    parameters and outcomes."""
    n = len(np.asarray(results["escaped"])) if results is not None else None
    ids = ", ".join(str(int(i)) for i in paths.indices)
    text = f"{geom.spec.name}: trajectories {ids}" + (f" of {n}" if n else "")
    if spec is not None:
        text += (f" — {spec.evader} evader vs {spec.pursuer} pursuer, Vp/Ve = {spec.vp / spec.ve:.4g}, "
                 f"seed {spec.seed}\nΔt = {spec.dt:g}, T = {spec.steps} steps, {spec.geodesic} geodesics"
                 + (", guard eq. 3.1" if spec.guard == "eq31" else "") + f", starts {starts_label(spec)}")
    else:
        text += "\n"
    if results is not None:
        out = outcomes(results)
        esc = int((out != "none").sum())
        kinds = ", ".join(f"{int((out == k).sum())} type {k[-1]}" for k in ("type2", "type1") if (out == k).any())
        text += f"; the run: {esc} of {len(out)} escaped" + (f" ({kinds})" if kinds else "")
    if paths.source == "rerun":
        text += "; paths rerun"
    return text


# ----------------------------------------------------------------------------------------------
# exports


def _json_value(v):
    """A NumPy scalar as JSON: NaN and ±inf (no JSON numbers) become null."""
    v = v.item() if hasattr(v, "item") else v
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


def trajectories_geojson(paths: TrajectoryPaths, metadata: dict | None = None) -> dict:
    """A GeoJSON FeatureCollection: one LineString Feature per trajectory and player (evader, then
    pursuer), its coordinates the path from the start to the escape or step T in map units; its
    properties the trajectory's result columns (NaN and inf as null) and "trajectory", "player",
    "outcome", "steps" (the step of each vertex) and "stride". The collection's "metadata" member
    (``metadata``, by default the paths', :func:`run_metadata`) records the map hash, parameters, seed and
    version, with "trajectories" and "paths_from" ("traces" or "rerun")."""
    feats = []
    out = paths.outcome
    for j, i in enumerate(paths.indices):
        props = {c: _json_value(np.asarray(v)[j]) for c, v in paths.results.items()}
        for player, xy in (("evader", paths.E[j]), ("pursuer", paths.P[j])):
            feats.append({"type": "Feature", "geometry": {"type": "LineString", "coordinates": xy.tolist()},
                          "properties": {"trajectory": int(i), "player": player, "outcome": str(out[j]),
                                         "steps": paths.steps[j].tolist(), "stride": paths.stride, **props}})
    meta = dict(paths.metadata if metadata is None else metadata)
    meta.update(trajectories=[int(i) for i in paths.indices], paths_from=paths.source)
    return {"type": "FeatureCollection", "metadata": meta, "features": feats}


def write_geojson(paths: TrajectoryPaths, out_path: str | Path, metadata: dict | None = None) -> Path:
    """:func:`trajectories_geojson` written to ``out_path`` (the parent directory is made)."""
    out = Path(out_path)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(trajectories_geojson(paths, metadata), indent=None, allow_nan=False) + "\n")
    return out


def step_table(paths: TrajectoryPaths) -> dict[str, np.ndarray]:
    """A tidy view of the chosen trajectories' traces: one row per trajectory and traced step up to
    its escape (the frozen rows after it left out), with "t" (step·Δt), the players' coordinates,
    the most urgent threat decoded ("threat" 2v + δ as traced, "threat_vertex" v and
    "threat_direction" ccw/cw; −1 and "" without one), t_e, t_pe, "margin" t_e − t_pe (< 0: the
    evader reaches v first), "s_empty" and "slack" as the traces hold them. Per-trajectory results
    stay in the trajectories table (join on "trajectory"). → columns of equal length"""
    cols: dict[str, list] = {}
    for j, i in enumerate(paths.indices):
        r = paths.rows[j]
        m = len(r["step"])
        threat = np.asarray(r["threat"], dtype=np.int64)
        has = threat >= 0
        row = {"trajectory": np.full(m, int(i), dtype=np.int64), "step": np.asarray(r["step"], dtype=np.int64),
               "t": np.round(np.asarray(r["step"], dtype=np.float64) * paths.dt, 12)}  # 0.15, not 0.15000000000000002
        row.update({c: np.asarray(r[c]) for c in ("E_x", "E_y", "P_x", "P_y")})
        row.update(threat=threat, threat_vertex=np.where(has, threat // 2, -1),
                   threat_direction=np.where(has, np.array(["ccw", "cw"])[threat % 2], ""))
        t_e, t_pe = (np.asarray(r[c], dtype=np.float64) for c in ("t_e", "t_pe"))
        with np.errstate(invalid="ignore"):
            row.update(t_e=t_e, t_pe=t_pe, margin=t_e - t_pe)
        if "s_empty" in r:
            row["s_empty"] = np.asarray(r["s_empty"]).astype(bool)  # traces read back hold it as a number
        if "slack" in r:
            row["slack"] = np.asarray(r["slack"], dtype=np.float64)
        for c, v in row.items():
            cols.setdefault(c, []).append(v)
    return {c: np.concatenate(v) for c, v in cols.items()}
