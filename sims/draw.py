"""Pictures of a map's geometry: free space W, reflex vertices, inflection rays, bitangents, the convex
partition, the RVG and the MVG neighbourhood of a region (DESIGN §2, the thesis' Figs. 3.1–3.2).

Nothing here touches matplotlib's global state: figures are built with :class:`matplotlib.figure.Figure`
and rendered by :class:`~matplotlib.backends.backend_agg.FigureCanvasAgg`, so importing this module
never selects a backend and works headless. :func:`plot_map` draws onto an existing Axes, so later
code can overlay Ω-borders, S sets or trajectories on the same picture; :func:`draw_map` makes the
figure, sizes it to the map and writes the PNG.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import shapely
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import LineCollection, PatchCollection
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch, PathPatch
from matplotlib.patches import Polygon as MplPolygon
from matplotlib.path import Path as MplPath
from shapely.geometry import Polygon
from shapely.geometry.polygon import orient

from precompute.build import MapGeometry
from precompute.errors import PeJaxError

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

    handles: list = []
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
        ax.legend(handles=handles, loc="upper center", bbox_to_anchor=(0.5, -0.06 if _is_wide(ax) else -0.04),
                  ncol=min(len(handles), 5 if _is_wide(ax) else 3), fontsize=_chrome_fontsize(ax) - 2,
                  frameon=False, handlelength=2.6, columnspacing=1.5)
    return ax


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
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=DPI, bbox_inches="tight", pad_inches=0.08, format="png")
    return out
