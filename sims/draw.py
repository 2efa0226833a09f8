"""Pictures of a map's geometry: free space W, reflex vertices, inflection rays, bitangents, the convex
partition, the RVG and the MVG neighbourhood of a region (definitions §2, the thesis' Figs. 3.1–3.2); the
Ω-borders at a speed ratio (:func:`draw_omega`, Fig. 5.4) and the forward/backward refinement of one
escape path with its reach areas (:func:`draw_steps`, Fig. 5.5; definitions §4).

Nothing here touches matplotlib's global state: figures are built with :class:`matplotlib.figure.Figure`
and rendered by :class:`~matplotlib.backends.backend_agg.FigureCanvasAgg`, so importing this module
never selects a backend and works headless. :func:`plot_map` draws onto an existing Axes, so later
code can overlay Ω-borders, S sets or trajectories on the same picture; :func:`draw_map` makes the
figure, sizes it to the map and writes the PNG.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import shapely
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import LineCollection, PatchCollection
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import FancyArrowPatch, Patch, PathPatch
from matplotlib.patches import Polygon as MplPolygon
from matplotlib.path import Path as MplPath
from matplotlib.transforms import offset_copy
from shapely.geometry import Polygon
from shapely.geometry.polygon import orient

from precompute.build import MapGeometry
from precompute.errors import PeJaxError
from precompute.omega import DIR_INDEX, DIR_NAMES, REACH_TOL, EscapePath, refine_path, state_ray_index

DPI = 150

#: Colours and styles, one place to change them. ρ_a / ρ_b and the MVG shades are told apart by hue
#: and by line style, so the pictures survive greyscale printing.
STYLE = {
    "obstacle": "#4d4d4d",
    "free": "#f6f5ef",
    "region_edge": "#a0a0a0",
    "ray_a": "#e66101",  # orange, dashed
    "ray_b": "#5e3c99",  # purple, dash-dot
    "bitangent_ext": "#1b7f8c",  # teal, dotted
    "rvg": "#1f4fbf",
    "reflex": "#d62728",
    "mvg_self": "#1a9850",
    "mvg_adjacent": "#b8e186",
    "evader": "#d62728",
    "pursuer": "#1f4fbf",
}

# Figure sizing: about MAP_AREA square inches of map for a small partition, growing with the number of
# regions (office58's 301 regions need room for their numbers), the long side at most MAX_SIDE inches;
# long thin maps such as comb or office58 get a wide, short figure.
_MAP_AREA_IN2 = 60.0
_REGIONS_PER_AREA = 30  # regions that fit in _MAP_AREA_IN2
_MAX_AREA_FACTOR = 8.0
_MAX_SIDE_IN = 36.0


def figure_size(geom: MapGeometry) -> tuple[float, float]:
    """Figure size (inches) for ``geom``: the map's aspect ratio, an area that grows with its regions."""
    (x0, x1), (y0, y1) = _limits(geom)
    w, h = x1 - x0, y1 - y0
    area = _MAP_AREA_IN2 * float(np.clip(geom.num_regions / _REGIONS_PER_AREA, 1.0, _MAX_AREA_FACTOR))
    s = math.sqrt(area / (w * h))  # inches per map unit
    s = min(s, _MAX_SIDE_IN / max(w, h))
    return w * s, h * s


def _limits(geom: MapGeometry) -> tuple[tuple[float, float], tuple[float, float]]:
    """Axes limits: the map's bounding box and a thin frame of obstacle around it."""
    x0, y0, x1, y1 = geom.spec.polygon.bounds
    w, h = max(x1 - x0, 1e-9), max(y1 - y0, 1e-9)
    pad = min(0.02 * max(w, h), 0.05 * min(w, h))
    return (x0 - pad, x1 + pad), (y0 - pad, y1 + pad)


def _n(count: int, word: str, plural: str | None = None) -> str:
    """``3 regions``, ``1 region``, ``2 reflex vertices``."""
    return f"{count} " + (word if count == 1 else plural or word + "s")


def _polygon_path(poly: Polygon) -> MplPath:
    """A compound matplotlib path of a polygon with holes (exterior ccw, holes cw: nonzero fill works)."""
    poly = orient(poly, 1.0)
    verts, codes = [], []
    for ring in [poly.exterior, *poly.interiors]:
        xy = np.asarray(ring.coords)
        verts.append(xy)
        codes.append([MplPath.MOVETO] + [MplPath.LINETO] * (len(xy) - 2) + [MplPath.CLOSEPOLY])
    return MplPath(np.concatenate(verts), np.concatenate(codes))


def _points_per_unit(ax: Axes) -> float:
    """Typographic points per map unit on ``ax`` once equal aspect has shrunk its box to fit."""
    fig = ax.figure
    bbox = ax.get_position(original=True)
    w_pt = bbox.width * fig.get_figwidth() * 72.0
    h_pt = bbox.height * fig.get_figheight() * 72.0
    x0, x1 = ax.get_xlim()
    y0, y1 = ax.get_ylim()
    return min(w_pt / max(x1 - x0, 1e-12), h_pt / max(y1 - y0, 1e-12))


def plot_map(
    ax: Axes,
    geom: MapGeometry,
    *,
    mvg_of: int | None = None,
    rvg: bool = False,
    labels: bool = False,
    rays: bool = True,
    bitangent_extensions: bool = True,
    scenarios: bool = True,
    legend: bool = True,
    title: bool | str = True,
    handles: list | None = None,
) -> Axes:
    """Draw the geometry of W onto ``ax`` and return it.

    Layers, bottom to top: obstacles (outside of W and its holes) dark grey, free space light; with
    ``mvg_of=k`` region R_k in a strong colour and every region MVG-adjacent to it (``mvg_mat[k]``,
    i.e. int(conv(R_k ∪ R)) ⊂ W) in a lighter one; the edges of the convex partition thin grey;
    bitangent extensions dotted; inflection rays ρ_a (along −e_a) dashed and ρ_b (along −e_b)
    dash-dotted; with ``rvg=True`` the edges of the reduced visibility graph (after the map's
    ``forbidden_rvg_edges``) as thick blue lines; reflex vertices as red dots; the scenarios'
    evader E (red) and pursuer P (blue). ``labels=True`` numbers the regions at
    :func:`label_points` (font scaled to the region's inscribed circle, so slivers get tiny
    numbers; a number under a scenario marker moves aside) and the reflex vertices, offset into the
    obstacle along the bisector of e_a and e_b.

    The Axes limits, equal aspect and title are set here; call this on a fresh Axes and overlay
    more artists afterwards (zorder ≥ 10 stays above everything drawn here).

    Legend: with ``legend=True`` the map's entries go into a legend below the Axes at once. To add
    an overlay's entries, pass a list as ``handles`` (the map's entries are appended to it) and
    ``legend=False``, extend the list with the overlay's handles (e.g. :func:`plot_omega` returns
    them) and call :func:`add_legend`. With both, the entries already in ``handles`` come first.
    """
    spec = geom.spec
    W = spec.polygon
    n = geom.num_regions
    if mvg_of is not None and not (0 <= int(mvg_of) < n):
        raise PeJaxError(f"mvg_of={mvg_of}: the map has regions 0..{n - 1}")

    xlim, ylim = _limits(geom)
    ax.set_xlim(*xlim)
    ax.set_ylim(*ylim)
    ax.set_aspect("equal")
    ax.set_facecolor(STYLE["obstacle"])  # everything not covered by W reads as obstacle
    ax.tick_params(labelsize=7, length=2)
    ppu = _points_per_unit(ax)
    # Line widths: thinner on maps with many elements so dense partitions stay readable.
    dense = n > 60

    ax.add_patch(PathPatch(_polygon_path(W), facecolor=STYLE["free"], edgecolor="none", zorder=0))

    handles = [] if handles is None else handles
    if mvg_of is not None:
        k = int(mvg_of)
        adj = [j for j in np.flatnonzero(geom.mvg_mat[k]) if j != k]
        ax.add_collection(PatchCollection(
            [MplPolygon(np.asarray(geom.regions[j].exterior.coords)) for j in adj],
            facecolor=STYLE["mvg_adjacent"], edgecolor="none", zorder=1))
        ax.add_patch(MplPolygon(np.asarray(geom.regions[k].exterior.coords),
                                facecolor=STYLE["mvg_self"], edgecolor="none", zorder=1))
        handles += [
            Patch(facecolor=STYLE["mvg_self"], label=f"region {k}"),
            Patch(facecolor=STYLE["mvg_adjacent"], label=f"MVG-adjacent to {k} ({len(adj)})"),
        ]

    ax.add_collection(LineCollection(
        [np.asarray(r.exterior.coords) for r in geom.regions],
        colors=STYLE["region_edge"], linewidths=0.35 if dense else 0.6, zorder=2))
    handles.append(Line2D([], [], color=STYLE["region_edge"], lw=0.8, label=f"region edges ({_n(n, 'region')})"))

    if bitangent_extensions and geom.bitangents:
        ext = [e for b in geom.bitangents for e in (b.ext_i, b.ext_j) if e is not None]
        if ext:
            many = len(ext) > 200
            ax.add_collection(LineCollection(
                ext, colors=STYLE["bitangent_ext"], linestyles=(0, (1, 1.5)),
                linewidths=0.5 if many else 0.9, alpha=0.45 if many else 0.9, zorder=3))
            handles.append(Line2D([], [], color=STYLE["bitangent_ext"], ls=":", lw=1,
                                  label=f"bitangent extensions ({_n(len(geom.bitangents), 'bitangent')})"))

    if rvg and geom.rvg.number_of_edges():
        segs = [np.stack([geom.reflex[u].xy, geom.reflex[w].xy]) for u, w in geom.rvg.edges() if u != w]
        m = len(segs)
        lw, alpha = (2.2, 0.55) if m <= 60 else (1.2, 0.35) if m <= 600 else (0.6, 0.18)
        ax.add_collection(LineCollection(segs, colors=STYLE["rvg"], linewidths=lw, alpha=alpha,
                                         capstyle="round", zorder=4))
        handles.append(Line2D([], [], color=STYLE["rvg"], lw=2.2, alpha=0.6, label=f"RVG edges ({m})"))

    if rays and geom.rays:
        lw = 0.7 if dense else 1.1
        for which, style, ls, sym in (("a", "ray_a", (0, (4, 2)), "ρ_a (along −e_a)"),
                                      ("b", "ray_b", (0, (5, 1.5, 1, 1.5)), "ρ_b (along −e_b)")):
            segs = [np.stack([r.start, r.end]) for r in geom.rays if r.which == which]
            ax.add_collection(LineCollection(segs, colors=STYLE[style], linestyles=ls, linewidths=lw,
                                             zorder=5))
            handles.append(Line2D([], [], color=STYLE[style], ls=ls, lw=1.2, label=f"inflection ray {sym}"))

    if geom.reflex:
        xy = np.array([v.xy for v in geom.reflex])
        ms = 2.5 if dense else 4.5
        ax.plot(xy[:, 0], xy[:, 1], "o", color=STYLE["reflex"], ms=ms, mec="white", mew=0.4, zorder=7)
        handles.append(Line2D([], [], marker="o", ls="", color=STYLE["reflex"], ms=4.5,
                              label=f"reflex vertices ({len(xy)})"))

    if labels:
        avoid = np.array([xy for sc in spec.scenarios for xy in (sc.evader, sc.pursuer)] if scenarios else [],
                         dtype=np.float64).reshape(-1, 2)
        _label_regions(ax, geom, ppu, avoid)
        _label_reflex(ax, geom, dense)

    if scenarios and spec.scenarios:
        several = len(spec.scenarios) > 1
        fs = 6 if dense else 8
        for i, sc in enumerate(spec.scenarios):
            tag = str(i + 1) if several else ""
            for xy, letter, colour in ((sc.evader, "E", STYLE["evader"]), (sc.pursuer, "P", STYLE["pursuer"])):
                ax.plot([xy[0]], [xy[1]], "o", color=colour, ms=fs + 4, mec="white", mew=0.8, zorder=8)
                ax.text(xy[0], xy[1], letter + tag, color="white", fontsize=fs - (1 if tag else 0),
                        fontweight="bold", ha="center", va="center", zorder=9)
        handles += [
            Line2D([], [], marker="o", ls="", color=STYLE["evader"], ms=7,
                   label="evader E" + (" (scenarios 1..)" if several else f" ({spec.scenarios[0].name})")),
            Line2D([], [], marker="o", ls="", color=STYLE["pursuer"], ms=7, label="pursuer P"),
        ]

    if title:
        if isinstance(title, str):
            text = title
        else:
            text = (f"{spec.name}: {_n(geom.num_reflex, 'reflex vertex', 'reflex vertices')}, "
                    f"{_n(len(geom.bitangents), 'bitangent')}, {_n(n, 'region')}, "
                    f"RVG {_n(geom.rvg.number_of_edges(), 'edge')}")
            if mvg_of is not None:
                text += f"\nregions strongly visible from region {int(mvg_of)}"
        ax.set_title(text, fontsize=_chrome_fontsize(ax))

    if legend:
        add_legend(ax, handles)
    return ax


def add_legend(ax: Axes, handles: list, ncol: int | None = None):
    """The legend of :func:`plot_map` (below the Axes, no frame) with the given entries."""
    wide = _is_wide(ax)
    if ncol is None:
        ncol = 5 if wide else 3
    return ax.legend(handles=handles, loc="upper center", bbox_to_anchor=(0.5, -0.06 if wide else -0.04),
                     ncol=max(1, min(len(handles), ncol)), fontsize=_chrome_fontsize(ax) - 2,
                     frameon=False, handlelength=2.6, columnspacing=1.5)


def _chrome_fontsize(ax: Axes) -> float:
    """Title font size: 9 pt on a small figure, up to 13 pt on the 36-inch-wide ones."""
    return float(np.clip(6.0 + ax.figure.get_figwidth() / 5.0, 9.0, 13.0))


def _is_wide(ax: Axes) -> bool:
    fig = ax.figure
    return fig.get_figwidth() > 1.6 * fig.get_figheight()


def label_points(geom: MapGeometry) -> tuple[np.ndarray, np.ndarray]:
    """Where region numbers go: the centre and radius of each region's largest inscribed circle.

    For a convex region this is its most "central" point (better than ``shapely.point_on_surface``
    for the slivers a partition by rays and bitangent lines produces), and the radius says how much
    room a label has. Returns ``(xy (R, 2), radius (R,))``.
    """
    regs = np.array(geom.regions, dtype=object)
    if hasattr(shapely, "maximum_inscribed_circle"):  # shapely ≥ 2.1
        tol = 1e-3 * max(geom.spec.polygon.bounds[2] - geom.spec.polygon.bounds[0], 1.0)
        lines = shapely.maximum_inscribed_circle(regs, tolerance=tol)
        xy = shapely.get_coordinates(shapely.get_point(lines, 0))
        radius = np.asarray(shapely.length(lines), dtype=np.float64)
        # The centre is not unique in rectangles (a room, a comb tooth): prefer the centroid when it
        # has almost as much room, so labels sit in the middle of such regions.
        cen = shapely.centroid(regs)
        ok = shapely.distance(cen, shapely.boundary(regs)) >= 0.8 * radius
        xy[ok] = shapely.get_coordinates(cen)[ok]
        return xy, radius
    pts = shapely.point_on_surface(regs)
    xy = shapely.get_coordinates(pts)
    return xy, np.asarray(shapely.distance(pts, shapely.boundary(regs)), dtype=np.float64)


def _label_regions(ax: Axes, geom: MapGeometry, ppu: float, avoid: np.ndarray | None = None) -> None:
    """Region numbers at :func:`label_points`, the font fitted to the inscribed circle, 3.5–9 pt.

    A label that would sit under one of the ``avoid`` points (the scenario markers) moves up, down,
    left or right by about a marker's size, to the first spot still inside its region.
    """
    xy, radius = label_points(geom)
    clear_pt = 10.0  # a scenario marker's radius plus half a label, in points
    for k, ((x, y), r) in enumerate(zip(xy, radius)):
        d = len(str(k))
        # a d-digit label at f pt is ≈ 0.6·d·f wide and 0.7·f high; let its half-diagonal reach ~1.2 r
        fs = 1.2 * r * ppu / math.hypot(0.3 * d, 0.35)
        fs = float(np.clip(fs, 3.5, 9.0))
        if avoid is not None and len(avoid):
            step = 1.6 * clear_pt / ppu
            region = geom.regions[k]
            for dx, dy in ((0, 0), (0, 1), (0, -1), (-1, 0), (1, 0), (1, 1), (-1, -1), (-1, 1), (1, -1)):
                cx, cy = x + dx * step, y + dy * step
                if (np.hypot(avoid[:, 0] - cx, avoid[:, 1] - cy).min() * ppu >= clear_pt
                        and region.contains(shapely.Point(cx, cy))):
                    x, y = cx, cy
                    break
        ax.text(x, y, str(k), fontsize=fs, ha="center", va="center", color="#222222", zorder=6)


def _label_reflex(ax: Axes, geom: MapGeometry, dense: bool) -> None:
    """Reflex vertex indices, offset from v into the obstacle along the bisector of e_a and e_b."""
    fs = 5 if dense else 7
    off = 6 if dense else 8
    for i, v in enumerate(geom.reflex):
        d = v.e_a + v.e_b  # the obstacle wedge at v is the (< π) angle between e_a and e_b
        nrm = np.linalg.norm(d)
        d = d / nrm if nrm > 1e-12 else np.array([-v.e_a[1], v.e_a[0]])
        ax.annotate(str(i), xy=v.xy, xytext=(off * d[0], off * d[1]), textcoords="offset points",
                    fontsize=fs, color=STYLE["reflex"], fontweight="bold", ha="center", va="center",
                    bbox=dict(boxstyle="round,pad=0.12", fc="white", ec="none", alpha=0.8), zorder=8)


def draw_map(
    geom: MapGeometry,
    out_path: str | Path,
    mvg_of: int | None = None,
    rvg: bool = False,
    labels: bool = False,
    ax: Axes | None = None,
) -> Path:
    """Draw ``geom`` (see :func:`plot_map`) and write a PNG to ``out_path``; return the path.

    Without ``ax`` a new figure of :func:`figure_size` is made (the map's aspect ratio, about
    60 in² for a small partition and more for many regions, at most 36 in long: the 60 × 10
    office58 and the 59 × 6 comb come out wide and short) and saved at 150 dpi with a tight
    bounding box. With ``ax`` the geometry is drawn onto it and its whole figure is saved.
    The parent directory is created; an existing file is overwritten (the CLI asks for --force).
    """
    out = Path(out_path)
    if ax is None:
        fig = Figure(figsize=figure_size(geom), dpi=DPI)
        FigureCanvasAgg(fig)
        # The Axes fill the figure, so the figure size is the map's size; title, ticks and legend
        # lie outside it and the tight bounding box takes them in.
        ax = fig.add_axes((0.0, 0.0, 1.0, 1.0))
    else:
        fig = ax.figure  # savefig picks a PNG-capable canvas itself; the caller's canvas is left alone
    plot_map(ax, geom, mvg_of=mvg_of, rvg=rvg, labels=labels)
    return _save(fig, out)


# ----------------------------------------------------------------------------------------------
# Ω-borders (definitions §4; the thesis' Fig. 5.4) and the refinement of one escape path (Fig. 5.5)

#: Ω pictures: kept parts of the prevention rays thick green, cut parts thin dashed green, empty
#: borders a red × beside their reflex vertex, reach areas in light shades (one hue per source).
OMEGA_STYLE = {
    "kept": "#1a9641",
    "cut": "#1a9641",
    "cycle_back": "#00441b",  # Ω_{n+1} of a cycle, drawn over Ω_1 on the same ray
    "empty": "#d7191c",
    "path": STYLE["rvg"],
    "reach": ("#6baed6", "#fd8d3c", "#9e9ac8", "#f768a1", "#74c476", "#bcbd22"),
}
#: Reach areas are evaluated on a grid of about this many points along the map's longer side.
REACH_GRID = 160


def _mask_runs(mask: np.ndarray, xy: np.ndarray) -> list[np.ndarray]:
    """Maximal runs of kept samples as (2, 2) [first, last] arrays (a lone sample: zero length)."""
    idx = np.flatnonzero(mask)
    if len(idx) == 0:
        return []
    breaks = np.flatnonzero(np.diff(idx) > 1)
    starts = np.concatenate([[idx[0]], idx[breaks + 1]])
    ends = np.concatenate([idx[breaks], [idx[-1]]])
    return [np.array([xy[a], xy[b]]) for a, b in zip(starts, ends)]


def _offset(ax: Axes, dx_pt: float, dy_pt: float):
    """ax.transData shifted by (dx, dy) typographic points: offsets that survive layout changes."""
    return offset_copy(ax.transData, fig=ax.figure, x=dx_pt, y=dy_pt, units="points")


def _draw_border(ax: Axes, runs: list[np.ndarray], colour: str, lw: float, ms: float, zorder: float) -> None:
    """Kept runs as thick lines, lone samples as dots (below the reflex-vertex dots, zorder 7, so a
    border that shrank to its reflex vertex reads as a green disc around the red dot)."""
    lines = [r for r in runs if np.linalg.norm(r[1] - r[0]) > 0]
    dots = np.array([r[0] for r in runs if np.linalg.norm(r[1] - r[0]) == 0]).reshape(-1, 2)
    if lines:
        ax.add_collection(LineCollection(lines, colors=colour, linewidths=lw, capstyle="round", zorder=zorder))
    if len(dots):
        ax.plot(dots[:, 0], dots[:, 1], "o", color=colour, ms=ms, mec="white", mew=0.6, ls="", zorder=zorder + 0.1)


def _mark_empty(ax: Axes, ray, colour: str = OMEGA_STYLE["empty"]) -> None:
    """A red × on the prevention ray 9 pt from its reflex vertex (so the two directions of one vertex
    get two distinct marks)."""
    d = ray.direction
    ax.plot([ray.start[0]], [ray.start[1]], "x", color=colour, ms=9, mew=2.4, ls="", zorder=11,
            transform=_offset(ax, 9 * d[0], 9 * d[1]))


class _RayLabels:
    """Labels beside rays, placed greedily so they do not overlap: each goes to the first of a few
    spots along its ray (either side, its box just clear of the ray) whose box misses the boxes
    placed so far and the reflex vertices with their numbers."""

    SPOTS = (0.6, 0.42, 0.78, 0.28, 0.9, 0.5, 0.7, 0.35)

    def __init__(self, ax: Axes, geom: MapGeometry | None = None):
        self.ax = ax
        self.ppu = _points_per_unit(ax)
        self.boxes: list[tuple[float, float, float, float]] = []  # centre x, y, half width, half height (pt)
        if geom is not None:  # keep clear of the reflex vertices and their numbers (:func:`_label_reflex`)
            off = 6 if geom.num_regions > 60 else 8
            for v in geom.reflex:
                c = v.xy * self.ppu
                self.boxes.append((c[0], c[1], 4.0, 4.0))
                d = v.e_a + v.e_b
                nrm = np.linalg.norm(d)
                d = d / nrm if nrm > 1e-12 else np.array([-v.e_a[1], v.e_a[0]])
                self.boxes.append((c[0] + off * d[0], c[1] + off * d[1], 5.0, 5.0))

    def add(self, ray, text: str, colour: str, fontsize: float, chars: int | None = None) -> None:
        n = np.array([-ray.direction[1], ray.direction[0]])
        hw = 0.31 * fontsize * (len(text) if chars is None else chars) + 2
        hh = 0.65 * fontsize + 1
        gap = 3.0 + abs(n[0]) * hw + abs(n[1]) * hh  # the box just clears a thick line on the ray
        best = None
        for t in self.SPOTS:
            for side in (1.0, -1.0):
                p = ray.start + t * (ray.end - ray.start)
                c = p * self.ppu + side * gap * n
                if all(abs(c[0] - x) >= hw + w or abs(c[1] - y) >= hh + h for x, y, w, h in self.boxes):
                    best = (p, side)
                    break
            if best is not None:
                break
        if best is None:
            best = (ray.start + self.SPOTS[0] * (ray.end - ray.start), 1.0)
        p, side = best
        c = p * self.ppu + side * gap * n
        self.boxes.append((c[0], c[1], hw, hh))
        self.ax.annotate(text, xy=p, xytext=(side * gap * n[0], side * gap * n[1]), textcoords="offset points",
                         fontsize=fontsize, color=colour, ha="center", va="center", zorder=12,
                         bbox=dict(boxstyle="round,pad=0.15", fc="white", ec="none", alpha=0.75))


def _plot_cut_rays(ax: Axes, rays) -> None:
    ax.add_collection(LineCollection([np.stack([r.start, r.end]) for r in rays], colors=OMEGA_STYLE["cut"],
                                     linewidths=1.0, linestyles=(0, (3, 2)), alpha=0.75, zorder=6.4))


def _omega_handles(lw: float, empty: int, single: bool, kept: str = "Ω-border (kept part of the prevention ray)",
                   cut: str = "prevention ray, cut part") -> list:
    h = [
        Line2D([], [], color=OMEGA_STYLE["kept"], lw=lw, solid_capstyle="round", label=kept),
        Line2D([], [], color=OMEGA_STYLE["cut"], lw=1.0, ls=(0, (3, 2)), alpha=0.75, label=cut),
    ]
    if single:
        h.append(Line2D([], [], marker="o", ls="", color=OMEGA_STYLE["kept"], ms=7, mec="white",
                        label="Ω-border of one point"))
    if empty:
        h.append(Line2D([], [], marker="x", ls="", color=OMEGA_STYLE["empty"], ms=8, mew=2.2,
                        label=f"empty Ω-border ({empty}): evader wins from any start"))
    return h


def plot_omega(ax: Axes, result, *, state_labels: bool = True) -> list:
    """Overlay the Ω-borders of ``result`` (:class:`precompute.omega.OmegaResult`) on a map drawn by
    :func:`plot_map` on ``ax``; return the legend handles (pass them to :func:`add_legend`).

    Every prevention ray is drawn thin, dashed and faint; the kept runs of samples over it thick
    green (a run of one sample as a green dot); an empty border as a red × on its ray just beside
    its reflex vertex. ``state_labels`` writes "v ccw" / "v cw" beside each ray.
    """
    geom = result.geom
    dense = geom.num_regions > 60
    lw = 2.0 if dense else 3.4
    ms = 6 if dense else 9
    fs = 5 if dense else 7
    states = sorted(result.masks)
    rays = [geom.rays[state_ray_index(s)] for s in states]
    _plot_cut_rays(ax, rays)
    placer = _RayLabels(ax, geom)
    single = False
    for s, ray in zip(states, rays):
        runs = result.segments(s)
        single |= any(np.linalg.norm(r[1] - r[0]) == 0 for r in runs)
        _draw_border(ax, runs, OMEGA_STYLE["kept"], lw, ms, 6.5)
        if not runs:
            _mark_empty(ax, ray)
        if state_labels:
            placer.add(ray, f"{s[0]} {DIR_NAMES[s[1]]}", "#00441b", fs)
    return _omega_handles(lw, len(result.empty_states()), single)


def omega_title(result) -> str:
    geom = result.geom
    n = len(result.masks)
    k = len(result.empty_states())
    how = f"method {result.method}"
    if result.method == "thesis" and "mode" in result.paths:
        how += f" (paths {result.paths['mode']}, {_n(result.paths.get('total', 0), 'path')})"
    text = (f"{geom.spec.name}: Ω-borders at Vp/Ve = {result.ratio:.4g}, {how}, spacing {result.legs.spacing:.3g}\n"
            f"{k} of {n} Ω-borders empty")
    if k:
        text += ": the evader escapes from any start (thesis §5.3)"
    if result.cap_hit:
        text += " — iteration cap hit"
    return text


def _new_figure(geom: MapGeometry, ax: Axes | None) -> tuple[Figure, Axes]:
    if ax is not None:
        return ax.figure, ax
    fig = Figure(figsize=figure_size(geom), dpi=DPI)
    FigureCanvasAgg(fig)
    return fig, fig.add_axes((0.0, 0.0, 1.0, 1.0))


#: picture formats by file extension (matplotlib's Agg, PDF and SVG backends)
FORMATS = {".png": "png", ".jpg": "jpg", ".jpeg": "jpg", ".pdf": "pdf", ".svg": "svg"}


def picture_format(out_path: str | Path) -> str:
    """The format a picture file's extension names; PeJaxError for any other extension."""
    ext = Path(out_path).suffix.lower()
    if ext not in FORMATS:
        raise PeJaxError(f"{out_path}: pictures are written as {', '.join(FORMATS)}; the extension "
                         f"'{ext or '(none)'}' names none of them")
    return FORMATS[ext]


def _save(fig: Figure, out_path: str | Path) -> Path:
    """Write ``fig`` in the format its file's extension names (a .jpg is a JPEG)."""
    out = Path(out_path)
    fmt = picture_format(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=DPI, bbox_inches="tight", pad_inches=0.08, format=fmt)
    return out


def draw_omega(result, out_path: str | Path, *, rvg: bool = False, labels: bool = False,
               ax: Axes | None = None) -> Path:
    """The map of ``result.geom`` (no inflection rays, no scenario markers; reflex vertices
    numbered) with :func:`plot_omega` on top, titled with Vp/Ve, the method and how many borders are
    empty; written as a PNG like :func:`draw_map`."""
    geom = result.geom
    fig, ax = _new_figure(geom, ax)
    handles: list = []
    plot_map(ax, geom, rvg=rvg, labels=labels, rays=False, bitangent_extensions=False, scenarios=False,
             legend=False, title=omega_title(result), handles=handles)
    if not labels:
        _label_reflex(ax, geom, geom.num_regions > 60)
    handles += plot_omega(ax, result)
    add_legend(ax, handles)
    return _save(fig, out_path)


# -- one path, step by step --------------------------------------------------------------------


def parse_path_vertices(text: str) -> list[int]:
    """``"1,0"`` → [1, 0]; a clear error for anything else."""
    parts = [t.strip() for t in str(text).split(",")]
    try:
        verts = [int(t) for t in parts]
    except ValueError:
        raise PeJaxError(f"--steps {text!r}: give reflex vertex indices separated by commas, e.g. 1,0 "
                         "(end with the first vertex again for a cycle, e.g. 0,1,2,0)") from None
    if len(verts) < 2:
        raise PeJaxError(f"--steps {text}: give at least two reflex vertices; a one-vertex path has "
                         "nothing to refine")
    return verts


def parse_path(geom: MapGeometry, text: str):
    """The escape path named by comma-separated reflex vertex indices (definitions §3).

    Directions follow from the taut legs: the first vertex is rounded in the first leg's departure
    direction, every later one in its arrival direction. A trailing repeat of the first vertex
    (``0,1,2,3,4,0``) makes a cycle. Raises :class:`PeJaxError` for an unknown vertex, consecutive
    vertices not joined by an RVG edge (after the map's ``forbidden_rvg_edges``), or a vertex the
    path does not round in one direction (arrival ≠ departure).
    """
    verts = parse_path_vertices(text)
    spec = f"--steps {','.join(map(str, verts))}"
    n = geom.num_reflex
    for v in verts:
        if not (0 <= v < n):
            have = f"0..{n - 1}" if n else "none"
            raise PeJaxError(f"{spec}: {v} is not a reflex vertex of '{geom.spec.name}' (it has {have}; "
                             "pe-jax draw MAP --labels numbers them)")
    cycle = len(verts) > 2 and verts[-1] == verts[0]
    legs = []
    for u, w in zip(verts, verts[1:]):
        if u == w:
            raise PeJaxError(f"{spec}: vertex {u} follows itself; consecutive vertices must be joined by an RVG edge")
        if not geom.rvg.has_edge(u, w):
            nb = sorted(geom.rvg.neighbors(u))
            raise PeJaxError(f"{spec}: reflex vertices {u} and {w} are not joined by an RVG edge "
                             f"(RVG neighbours of {u}: {', '.join(map(str, nb)) or 'none'})")
        dep, arr = geom.legs[(u, w)]
        if dep is None or arr is None:
            raise PeJaxError(f"{spec}: the RVG edge {u}→{w} is not taut at {u if dep is None else w}")
        legs.append((u, w, dep, arr))
    for (u, w, _, arr), (_, x, dep, _) in zip(legs, legs[1:]):
        if arr != dep:
            raise PeJaxError(f"{spec}: the path does not round vertex {w} in one direction: the leg {u}→{w} "
                             f"arrives {arr} but {w}→{x} leaves {dep} (an escape path must be taut, definitions §3)")
    if cycle:
        u, w, _, arr = legs[-1]
        dep0 = legs[0][2]
        if arr != dep0:
            raise PeJaxError(f"{spec}: the cycle does not close tautly at vertex {w}: the leg {u}→{w} arrives "
                             f"{arr} but the path leaves {w} {dep0}")
    states = [(verts[0], DIR_INDEX[legs[0][2]])] + [(w, DIR_INDEX[arr]) for _, w, _, arr in legs]
    if cycle:
        states = states[:-1]
    return EscapePath(tuple(states), cycle=cycle)


def _sub(k: int) -> str:
    return rf"$\Omega_{{{k}}}$"


@dataclass
class RefinementPanel:
    """One picture of the refinement: the masks (one per path position) and the reach areas drawn,
    each (source position, source mask, radius, label)."""

    title: str
    masks: list
    reach: list


def refinement_panels(path, legs, ratio: float, tol: float,
                      per_step: bool | None = None) -> tuple[list[RefinementPanel], object]:
    """The panels of :func:`draw_steps` and the :class:`~precompute.omega.PathRefinement`.

    Positions 0..m−1 are the path's states (a cycle repeats its first at the end). With
    ``per_step`` (default: an open path of at most 3 vertices) one panel per forward and per
    backward step, from :func:`~precompute.omega.refine_path`'s forward and final masks (a forward
    step i changes only Ω_{i+1}, to its forward value; a backward step only Ω_{i−1}, to its final
    value). Otherwise two panels: after the forward pass, with the reach areas that cut it, and
    after the backward pass, with the reach areas of the backward steps.
    """
    ref = refine_path(path, legs, ratio, tol)
    states = list(path.states) + ([path.states[0]] if path.cycle else [])
    m = len(states)
    d = [legs.vertex_distance[(states[i][0], states[i + 1][0])] for i in range(m - 1)]
    r = [x * ratio for x in d]
    fwd, fin = ref.forward, ref.final
    full = [np.ones(len(x), dtype=bool) for x in fwd]

    if per_step is None:
        per_step = not path.cycle and m <= 3

    def rlabel(src: int, i: int) -> str:
        if not per_step:  # several areas per panel: short labels (the suptitle gives r_i's formula)
            return f"Reach({_sub(src + 1)}, $r_{{{i + 1}}}$ = {r[i]:.3g})"
        return (f"Reach({_sub(src + 1)}, $r_{{{i + 1}}}$ = d({states[i][0]}, {states[i + 1][0]})·Vp/Ve"
                f" = {d[i]:.3g}·{ratio:.3g} = {r[i]:.3g})")

    panels = []
    if per_step and not path.cycle:
        for i in range(m - 1):
            masks = fwd[: i + 2] + full[i + 2 :]
            panels.append(RefinementPanel(
                f"forward step {i + 1}: {_sub(i + 2)} ← {_sub(i + 2)} ∩ Reach({_sub(i + 1)}, $r_{{{i + 1}}}$)",
                masks, [(i, fwd[i], r[i], rlabel(i, i))]))
        for i in range(m - 1, 0, -1):
            masks = fwd[: i - 1] + fin[i - 1 :]
            panels.append(RefinementPanel(
                f"backward step {m - i}: {_sub(i)} ← {_sub(i)} ∩ Reach({_sub(i + 1)}, $r_{{{i}}}$)",
                masks, [(i, fin[i], r[i - 1], rlabel(i, i - 1))]))
    else:
        panels.append(RefinementPanel(
            "after the forward pass" + (" (first round)" if path.cycle else "")
            + f": {_sub('i+1')} ← {_sub('i+1')} ∩ Reach({_sub('i')}, $r_i$)",
            fwd, [(i, fwd[i], r[i], rlabel(i, i)) for i in range(m - 1)]))
        rounds = f" (round {ref.iterations}{', cap hit' if ref.cap_hit else ''})" if path.cycle else ""
        panels.append(RefinementPanel(
            f"after the backward pass{rounds}: {_sub('i-1')} ← {_sub('i-1')} ∩ Reach({_sub('i')}, $r_{{i-1}}$)",
            fin, [(i + 1, fin[i + 1], r[i], rlabel(i + 1, i)) for i in range(m - 1)]))
    return panels, ref


def _reach_grid(geom: MapGeometry, n: int = REACH_GRID) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A square grid over the map's bounding box, about ``n`` points along its longer side, and
    which points lie in W. → X (ny, nx), Y (ny, nx), inside (ny, nx) bool."""
    x0, y0, x1, y1 = geom.spec.polygon.bounds
    h = max(x1 - x0, y1 - y0) / (n - 1)
    xs = np.arange(x0, x1 + 0.5 * h, h)
    ys = np.arange(y0, y1 + 0.5 * h, h)
    X, Y = np.meshgrid(xs, ys)
    inside = shapely.contains_xy(geom.spec.polygon, X, Y) | shapely.intersects_xy(geom.spec.polygon.boundary, X, Y)
    return X, Y, inside


def _euclid_to_segments(P: np.ndarray, A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """Straight-line distance from each point to the nearest of the segments A[k]B[k]. → (P,)."""
    ab = B - A
    L2 = np.maximum((ab * ab).sum(-1), 1e-300)
    t = (((P[:, None] - A[None]) * ab[None]).sum(-1) / L2).clip(0, 1)
    return np.linalg.norm(P[:, None] - (A[None] + t[..., None] * ab[None]), axis=-1).min(axis=1)


def reach_field(geom: MapGeometry, runs: list[np.ndarray], radius: float, X: np.ndarray, Y: np.ndarray,
                inside: np.ndarray, chunk: int = 4096) -> np.ndarray:
    """Geodesic distance from each grid point in W to the nearest kept run (as a segment), where
    it can be ≤ ``radius``; elsewhere the straight-line distance (a lower bound, already > radius).

    Points outside W get the value of an inside neighbour, so a contour at ``radius`` clipped to
    W reaches the walls. The runs are treated as segments (:meth:`Geodesic.to_segments`), which
    is at most half a sample spacing more generous than the samples the masks are computed on.
    """
    F = np.full(X.shape, np.inf)
    if runs:
        A = np.array([s[0] for s in runs])
        B = np.array([s[1] for s in runs])
        pts = np.column_stack([X[inside], Y[inside]])
        eu = _euclid_to_segments(pts, A, B)
        val = eu.copy()
        cand = np.flatnonzero(eu <= radius * (1 + 1e-9) + 1e-12)
        for k in range(0, len(cand), chunk):
            idx = cand[k : k + chunk]
            val[idx] = geom.geodesic.to_segments(pts[idx], A, B)[0].min(axis=1)
        F[inside] = val
    # extend to the grid points just outside W (two rings are enough for the clipped contour)
    known = inside.copy()
    big = 2.0 * radius + geom.spec.tol.scale
    F = np.where(np.isfinite(F), F, big)
    for _ in range(2):
        acc = np.zeros_like(F)
        cnt = np.zeros_like(F)
        for dy, dx in ((0, 1), (0, -1), (1, 0), (-1, 0)):
            src_known = np.roll(known, (dy, dx), axis=(0, 1))
            src_val = np.roll(F, (dy, dx), axis=(0, 1))
            acc += np.where(src_known, src_val, 0.0)
            cnt += src_known
        fill = ~known & (cnt > 0)
        F[fill] = acc[fill] / cnt[fill]
        known |= fill
    return F


def _plot_reach(ax: Axes, X, Y, F, radius: float, colour: str, clip: MplPath) -> None:
    clip_patch = PathPatch(clip, transform=ax.transData, facecolor="none", edgecolor="none")
    if not (F <= radius).any():
        return
    cs = ax.contourf(X, Y, F, levels=[-1.0, radius], colors=[colour], alpha=0.35, zorder=1.5)
    cl = ax.contour(X, Y, F, levels=[radius], colors=[colour], linewidths=1.0, zorder=1.6)
    cs.set_clip_path(clip_patch)
    cl.set_clip_path(clip_patch)


def _plot_path(ax: Axes, geom: MapGeometry, verts: list[int]) -> None:
    for u, w in zip(verts, verts[1:]):
        ax.add_patch(FancyArrowPatch(geom.reflex[u].xy, geom.reflex[w].xy, arrowstyle="-|>", mutation_scale=14,
                                     lw=2.2, color=OMEGA_STYLE["path"], alpha=0.65, shrinkA=5, shrinkB=5, zorder=4))


def plot_refinement_panel(ax: Axes, geom: MapGeometry, path, legs, panel: RefinementPanel, X, Y, inside,
                          *, rvg: bool = False, labels: bool = False) -> list:
    """One panel of :func:`draw_steps` on ``ax``; returns its legend handles."""
    plot_map(ax, geom, rvg=rvg, labels=labels, rays=False, bitangent_extensions=False, scenarios=False,
             legend=False, title=panel.title)
    handles: list = []
    if not labels:
        _label_reflex(ax, geom, geom.num_regions > 60)
    states = list(path.states) + ([path.states[0]] if path.cycle else [])
    m = len(states)
    verts = [v for v, _ in states]
    clip = _polygon_path(geom.spec.polygon)
    reach_h = []
    for src, mask, radius, label in panel.reach:
        # one hue per source Ω_i; a cycle's Ω_{n+1} takes Ω_1's (same state, same ray)
        k = src % (m - 1) if path.cycle else src
        colour = OMEGA_STYLE["reach"][k % len(OMEGA_STYLE["reach"])]
        runs = _mask_runs(mask, legs.samples[state_ray_index(states[src])])
        F = reach_field(geom, runs, radius, X, Y, inside)
        _plot_reach(ax, X, Y, F, radius, colour, clip)
        reach_h.append(Patch(facecolor=colour, alpha=0.45, edgecolor=colour,
                             label=label if runs else label + f": {_sub(src + 1)} is empty"))
    _plot_path(ax, geom, verts)
    rays = [geom.rays[state_ray_index(s)] for s in states]
    _plot_cut_rays(ax, rays)
    placer = _RayLabels(ax, geom)
    single = False
    for i, (s, ray) in enumerate(zip(states, rays)):
        back = path.cycle and i == m - 1
        runs = _mask_runs(panel.masks[i], legs.samples[state_ray_index(s)])
        single |= any(np.linalg.norm(r[1] - r[0]) == 0 for r in runs)
        if back:
            _draw_border(ax, runs, OMEGA_STYLE["cycle_back"], 1.4, 5, 6.55)
        else:
            _draw_border(ax, runs, OMEGA_STYLE["kept"], 3.4, 9, 6.5)
            text = f"{_sub(i + 1)}{' = ' + _sub(m) if path.cycle and i == 0 else ''}  {s[0]} {DIR_NAMES[s[1]]}"
            placer.add(ray, text, "#00441b", 8, chars=(11 if path.cycle and i == 0 else 7) + len(str(s[0])))
        if not runs and not back:
            _mark_empty(ax, ray)
    handles.append(Line2D([], [], color=OMEGA_STYLE["path"], lw=2.2, alpha=0.65, marker=">", ms=5,
                          label="escape path (RVG legs)"))
    handles += _omega_handles(3.4, 0, single, kept=f"{_sub('i')}: current mask (kept samples)",
                              cut="prevention ray of the path, cut part")
    if path.cycle:
        handles.append(Line2D([], [], color=OMEGA_STYLE["cycle_back"], lw=1.4,
                              label=f"{_sub(m)} (back at {states[0][0]}, on the ray of {_sub(1)})"))
    if any(not panel.masks[i].any() for i in range(m - 1 if path.cycle else m)):
        handles.append(Line2D([], [], marker="x", ls="", color=OMEGA_STYLE["empty"], ms=8, mew=2.2,
                              label="empty mask"))
    return handles + reach_h


def _legend_ncol(labels: list[str], fontsize: float, width_pt: float, most: int = 3) -> int:
    """The most columns (≤ ``most``) whose column-major legend fits in ``width_pt``."""
    def length(t: str) -> float:  # rough rendered width in points
        t = re.sub(r"\\Omega_\{([^}]*)\}", r"O\1", t)
        t = re.sub(r"[${}\\]|_", "", t)
        return 0.58 * fontsize * len(t) + (2.4 + 0.8 + 1.2) * fontsize

    for ncol in range(most, 1, -1):
        rows, large = divmod(len(labels), ncol)  # matplotlib's split: the first `large` columns get one more
        cols, k = [], 0
        for c in range(ncol):
            n = rows + (c < large)
            cols.append(labels[k : k + n])
            k += n
        if sum(max((length(t) for t in c), default=0.0) for c in cols) <= width_pt:
            return ncol
    return 1


def draw_steps(geom: MapGeometry, path, legs, ratio: float, out_path: str | Path, *,
               rvg: bool = False, labels: bool = False, per_step: bool | None = None) -> Path:
    """The forward/backward refinement of one escape path (thesis Algorithms 1–3, Fig. 5.5): a
    figure of :func:`refinement_panels`, each showing the path's prevention rays, the current masks
    in green and the reach areas Reach(Ω_i, r_i) shaded; written as a PNG."""
    tol = REACH_TOL * geom.spec.tol.scale
    panels, ref = refinement_panels(path, legs, ratio, tol, per_step=per_step)
    X, Y, inside = _reach_grid(geom)
    w, h = figure_size(geom)
    k = len(panels)
    wide = w > 1.6 * h
    cols = 1 if wide else min(k, 2)
    rows = math.ceil(k / cols)
    scale = 0.62
    entries = 5 + len(panels[0].reach) + path.cycle
    legend_in = 0.3 + 0.17 * math.ceil(entries / max(1, min(3, int(w * scale / 2.2))))
    fig = Figure(figsize=(cols * w * scale, rows * (0.95 * h * scale + legend_in + 0.3) + 0.3), dpi=DPI,
                 layout="constrained")
    FigureCanvasAgg(fig)
    axes = np.atleast_1d(fig.subplots(rows, cols, squeeze=False)).ravel()
    for ax, panel in zip(axes, panels):
        hs = plot_refinement_panel(ax, geom, path, legs, panel, X, Y, inside, rvg=rvg, labels=labels)
        ncol = _legend_ncol([h.get_label() for h in hs], 7, w * scale * 72)
        ax.legend(handles=hs, loc="upper center", bbox_to_anchor=(0.5, -0.05), ncol=ncol, fontsize=7,
                  frameon=False, handlelength=2.4, columnspacing=1.2)
    for ax in axes[len(panels):]:
        ax.set_visible(False)
    fin = ref.final
    states = list(path.states)
    empty = [i for i in range(len(states)) if not fin[i].any()]
    v0, d0 = states[0][0], ("ccw", "cw")[states[0][1]]
    verdict = (f"{_sub(1)} keeps {int(fin[0].sum())} of the {len(fin[0])} samples of the prevention ray of ({v0}, {d0})"
               if fin[0].any() else f"{_sub(1)} is empty: this path alone empties Ω({v0}, {d0})")
    fig.suptitle(f"{geom.spec.name}: refinement of the escape path {path} at Vp/Ve = {ratio:.4g} "
                 f"(spacing {legs.spacing:.3g}), $r_i$ = d($v_i$, $v_{{i+1}}$)·Vp/Ve\n{verdict}"
                 + (f"; {len(empty)} empty mask(s)" if len(empty) > (0 if fin[0].any() else 1) else ""),
                 fontsize=10)
    return _save(fig, out_path)
