"""Hypothesis strategies for random polygonal maps (used by the property tests).

Every strategy produces a *ring list*: ``[exterior, hole1, ...]``, each ring a list of ``(x, y)``
float tuples without a closing point, exterior counter-clockwise and holes clockwise (the GeoJSON
right-hand rule). The constructions are valid by design, so ``assume`` is hardly ever needed.

The maps are meant to exercise the geometry, not its tolerances:

* non-convex: an orthogonal exterior always has a reflex vertex, a star exterior does unless it is
  drawn without dents (a small share of convex maps stays in the mix, for the trivial case);
* small: at most :data:`MAX_VERTICES` vertices over all rings;
* not degenerate (:func:`is_clean`): every turn at least ~3° away from straight and from a cusp
  (:data:`MIN_TURN_SINE`), every edge at least :data:`MIN_EDGE` and every vertex at least
  :data:`MIN_CLEARANCE` away from the edges not incident to it (any ring), relative to the map's
  scale (the larger side of its bounding box).

The strategies:

* :func:`orthogonal_polygons` — a random polyomino (cells grown one at a time from a seed cell on a
  grid with random column widths and row heights, multiples of 0.25), its enclosed gaps filled, the
  boundary traced; grown by one more cell when it came out a rectangle. At most ``max_cells`` + 1
  cells, so at most 2·(``max_cells`` + 1) + 2 = 18 exterior vertices.
* :func:`star_polygons` — vertices at sorted angles (multiples of 15°, every gap < 180°) with radii in
  [0.3, 1] (multiples of 0.05), then 1..3 pairwise non-adjacent vertices *dented*: pulled towards the
  origin inside the chord of their neighbours, which makes them reflex; coordinates rounded to 4
  decimals; star-shaped w.r.t. the origin.
* :func:`with_holes` — one or two holes placed strictly inside with a clear margin from the exterior
  and from each other, within the vertex budget: axis-aligned rectangles and L shapes (orthogonal
  maps), or small convex polygons and non-convex chevrons (star maps).

:func:`to_geojson` turns a ring list into GeoJSON Feature text and :func:`spec_of` runs it through
``precompute.mapio.parse_map`` so that the production validation path builds the ``MapSpec``.
"""

from __future__ import annotations

import json
import math

import numpy as np
import shapely
from hypothesis import assume
from hypothesis import strategies as st
from shapely.geometry import Polygon

from precompute.mapio import MapSpec, parse_map

Ring = list[tuple[float, float]]
Rings = list[Ring]

#: Vertices over all rings (exterior and holes) of a generated map.
MAX_VERTICES = 20
#: No vertex closer to straight, or to a cusp, than ~3° (|sin| of the turning angle).
MIN_TURN_SINE = 0.05
#: Shortest edge, relative to the map's scale.
MIN_EDGE = 0.02
#: Smallest distance of a vertex from an edge not incident to it (any ring), relative to the scale.
MIN_CLEARANCE = 0.01


# ----------------------------------------------------------------------------------------------
# ring utilities and measures


def signed_area(ring: Ring) -> float:
    a = np.asarray(ring, dtype=np.float64)
    x, y = a[:, 0], a[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(np.roll(x, -1), y))


def oriented(ring: Ring, ccw: bool) -> Ring:
    """The ring turned to the requested orientation."""
    return list(ring) if (signed_area(ring) > 0) == ccw else list(reversed(ring))


def _drop_collinear(ring: Ring) -> Ring:
    """Remove vertices lying exactly on the line of their neighbours (exact for grid coordinates)."""
    pts = list(ring)
    changed = True
    while changed and len(pts) > 3:
        changed = False
        for i in range(len(pts)):
            (ax, ay), (bx, by), (cx, cy) = pts[i - 1], pts[i], pts[(i + 1) % len(pts)]
            if (bx - ax) * (cy - by) - (by - ay) * (cx - bx) == 0:
                del pts[i]
                changed = True
                break
    return pts


def _turn_sines(ring: Ring) -> np.ndarray:
    """Signed sine of the turning angle at each vertex (> 0: a left turn)."""
    a = np.asarray(ring, dtype=np.float64)
    u = a - np.roll(a, 1, axis=0)
    v = np.roll(a, -1, axis=0) - a
    c = u[:, 0] * v[:, 1] - u[:, 1] * v[:, 0]
    return c / (np.linalg.norm(u, axis=1) * np.linalg.norm(v, axis=1))


def min_turn_sine(ring: Ring) -> float:
    """The smallest |sin| of the turning angle over the ring's vertices (0 for collinear triples)."""
    return float(np.min(np.abs(_turn_sines(ring))))


def scale_of(rings: Rings) -> float:
    """The larger side of the map's bounding box (as ``precompute.tolerances`` measures a map)."""
    return float(np.ptp(np.asarray(rings[0], dtype=np.float64), axis=0).max())


def reflex_count(rings: Rings) -> int:
    """Reflex vertices of the free space W (interior angle > π): right turns of the oriented rings
    (W on their left), so every vertex of a convex hole counts."""
    rings = [oriented(r, ccw=k == 0) for k, r in enumerate(rings)]
    return int(sum((_turn_sines(r) < 0).sum() for r in rings))


def exterior_reflex_count(rings: Rings) -> int:
    """Reflex vertices of the exterior ring alone."""
    return int((_turn_sines(oriented(rings[0], ccw=True)) < 0).sum())


def vertex_count(rings: Rings) -> int:
    return sum(len(r) for r in rings)


def min_edge_length(rings: Rings) -> float:
    a = [np.asarray(r, dtype=np.float64) for r in rings]
    return float(min(np.linalg.norm(np.roll(r, -1, axis=0) - r, axis=1).min() for r in a))


def min_clearance(rings: Rings) -> float:
    """The smallest distance of a vertex from an edge of any ring not incident to it."""
    pts, starts, ends, owner_v, owner_e = [], [], [], [], []
    for k, ring in enumerate(rings):
        r = np.asarray(ring, dtype=np.float64)
        n = len(r)
        pts.append(r)
        starts.append(r)
        ends.append(np.roll(r, -1, axis=0))
        owner_v += [(k, i) for i in range(n)]
        owner_e += [(k, i, (i + 1) % n) for i in range(n)]
    p = np.concatenate(pts)[:, None, :]
    a = np.concatenate(starts)[None]
    b = np.concatenate(ends)[None]
    ab = b - a
    t = np.clip(((p - a) * ab).sum(-1) / (ab * ab).sum(-1), 0.0, 1.0)
    d = np.linalg.norm(p - (a + t[..., None] * ab), axis=-1)
    incident = np.array([[kv == ke and iv in (i0, i1) for ke, i0, i1 in owner_e] for kv, iv in owner_v])
    return float(d[~incident].min())


def is_clean(rings: Rings) -> bool:
    """Whether a ring list is far from degenerate (the module's thresholds, relative to its scale)."""
    s = scale_of(rings)
    return (
        min(min_turn_sine(r) for r in rings) >= MIN_TURN_SINE
        and min_edge_length(rings) >= MIN_EDGE * s
        and min_clearance(rings) >= MIN_CLEARANCE * s
    )


def polygon_of(rings: Rings) -> Polygon:
    return Polygon(rings[0], rings[1:])


def to_geojson(rings: Rings, properties: dict | None = None) -> str:
    """GeoJSON Feature text for a ring list (rings closed, as GeoJSON wants)."""
    coords = [[list(p) for p in ring] + [list(ring[0])] for ring in rings]
    feature = {
        "type": "Feature",
        "properties": dict(properties or {}),
        "geometry": {"type": "Polygon", "coordinates": coords},
    }
    return json.dumps(feature)


def spec_of(rings: Rings, name: str = "random", properties: dict | None = None) -> MapSpec:
    """A validated MapSpec built by the production parse path (``parse_map``)."""
    props = {"name": name, **(properties or {})}
    return parse_map(to_geojson(rings, props), fmt="geojson", name=name)


# ----------------------------------------------------------------------------------------------
# (a) orthogonal polygons: random polyominoes on a non-uniform grid

GRID = 5  # cells per side
MAX_CELLS = 7  # a polyomino of n cells has at most 2n + 2 vertices


def _fill_enclosed(cells: set[tuple[int, int]], n: int) -> set[tuple[int, int]]:
    """Add the empty cells not 4-connected to the outside of the (padded) grid.

    After this the cell set is simply connected and has no diagonal pinch points (a pinch would
    enclose one of its two empty cells, which would have been filled)."""
    outside = set()
    stack = [(-1, -1)]
    while stack:
        c = stack.pop()
        if c in outside or c in cells:
            continue
        i, j = c
        if not (-1 <= i <= n and -1 <= j <= n):
            continue
        outside.add(c)
        stack.extend([(i + 1, j), (i - 1, j), (i, j + 1), (i, j - 1)])
    return {(i, j) for i in range(n) for j in range(n) if (i, j) not in outside}


def _trace_cells(cells: set[tuple[int, int]], xs: list[float], ys: list[float]) -> Ring:
    """Trace the outer boundary of a simply connected, pinch-free cell set, ccw, as grid coordinates."""
    # directed unit edges with the cells on their left
    nxt: dict[tuple[int, int], tuple[int, int]] = {}
    for i, j in cells:
        if (i, j - 1) not in cells:
            nxt[(i, j)] = (i + 1, j)  # bottom edge, left to right
        if (i + 1, j) not in cells:
            nxt[(i + 1, j)] = (i + 1, j + 1)  # right edge, upwards
        if (i, j + 1) not in cells:
            nxt[(i + 1, j + 1)] = (i, j + 1)  # top edge, right to left
        if (i - 1, j) not in cells:
            nxt[(i, j + 1)] = (i, j)  # left edge, downwards
    start = min(nxt)
    ring = [start]
    cur = nxt[start]
    while cur != start:
        ring.append(cur)
        cur = nxt[cur]
    assert len(ring) == len(nxt), "cell boundary is not a single simple cycle"
    pts = _drop_collinear([(xs[i], ys[j]) for i, j in ring])
    return oriented(pts, ccw=True)


def _frontier(cells: set[tuple[int, int]]) -> list[tuple[int, int]]:
    return sorted(
        {
            (i + di, j + dj)
            for i, j in cells
            for di, dj in ((1, 0), (-1, 0), (0, 1), (0, -1))
            if 0 <= i + di < GRID and 0 <= j + dj < GRID
        }
        - cells
    )


def _is_rectangle(cells: set[tuple[int, int]]) -> bool:
    i, j = zip(*cells)
    return (max(i) - min(i) + 1) * (max(j) - min(j) + 1) == len(cells)


@st.composite
def orthogonal_polygons(draw, max_cells: int = MAX_CELLS) -> Rings:
    """A random simple orthogonal polygon (no holes) with at least one reflex vertex, at most
    2·(max_cells + 1) + 2 vertices, coordinates multiples of 0.25."""
    widths = draw(st.lists(st.sampled_from([0.5, 0.75, 1.0, 1.25, 1.5, 2.0]), min_size=GRID, max_size=GRID))
    heights = draw(st.lists(st.sampled_from([0.5, 0.75, 1.0, 1.25, 1.5, 2.0]), min_size=GRID, max_size=GRID))
    xs = [0.0] + list(np.cumsum(widths).astype(float))
    ys = [0.0] + list(np.cumsum(heights).astype(float))
    n_cells = draw(st.integers(3, max_cells))
    cells = {(GRID // 2, GRID // 2)}
    while len(cells) < n_cells:
        cells.add(draw(st.sampled_from(_frontier(cells))))
    cells = _fill_enclosed(cells, GRID)
    if _is_rectangle(cells):
        # one more cell along a side longer than one cell: an L or a T, never a rectangle (a
        # rectangle of at most 7 cells in the 5 × 5 grid always has such a side with room beside it)
        grow = [c for c in _frontier(cells) if not _is_rectangle(_fill_enclosed(cells | {c}, GRID))]
        cells = _fill_enclosed(cells | {draw(st.sampled_from(grow))}, GRID)
    ring = _trace_cells(cells, xs, ys)
    # hole filling can in principle add vertices; never seen, but keep the promise
    assume(len(ring) <= 2 * (max_cells + 1) + 2)
    return [ring]


# ----------------------------------------------------------------------------------------------
# (b) star-shaped polygons

ANGLE_STEPS = 24  # 15°
MAX_GAP = 11  # < 180°, so the origin is interior and the polygon is star-shaped w.r.t. it
MAX_STAR_VERTICES = 16
MIN_DENT_RADIUS = 0.15  # a dented vertex stays this far from the origin (× scale)
DENT_DEPTHS = [0.45, 0.55, 0.65, 0.75, 0.85]  # a dent's radius as a fraction of its neighbours' chord


def _max_angular_gap(ring: Ring) -> float:
    th = sorted(math.atan2(y, x) for x, y in ring)
    gaps = [th[k + 1] - th[k] for k in range(len(th) - 1)] + [th[0] + 2 * math.pi - th[-1]]
    return max(gaps)


def _chord_radius(p: np.ndarray, q: np.ndarray, theta: float) -> float:
    """Distance from the origin, along direction theta, to the line through p and q."""
    u = np.array([math.cos(theta), math.sin(theta)])
    d = q - p
    return float((p[0] * d[1] - p[1] * d[0]) / (u[0] * d[1] - u[1] * d[0]))


@st.composite
def star_polygons(
    draw, scale: float = 1.0, max_vertices: int = MAX_STAR_VERTICES, min_dents: int = 1, max_dents: int = 3
) -> Rings:
    """A random star-shaped polygon around the origin with 3..max_vertices vertices, radii in
    [0.3, 1]·scale, min_dents..max_dents of them dented (reflex); with ``min_dents`` ≥ 1 it always
    has a reflex vertex."""
    # the size first, uniform (a set of free size comes out mostly near its minimum)
    size = draw(st.integers(4, max_vertices))
    idx = sorted(draw(st.sets(st.integers(0, ANGLE_STEPS - 1), min_size=size, max_size=size)))
    # close every angular gap of 180° or more by inserting its midpoint
    while True:
        gaps = [((idx[(k + 1) % len(idx)] - idx[k]) % ANGLE_STEPS or ANGLE_STEPS, k) for k in range(len(idx))]
        g, k = max(gaps)
        if g <= MAX_GAP:
            break
        idx = sorted(set(idx) | {(idx[k] + g // 2) % ANGLE_STEPS})
    assume(len(idx) <= max_vertices)
    n = len(idx)
    theta = [2 * math.pi * a / ANGLE_STEPS for a in idx]
    radii = [scale * r / 20.0 for r in draw(st.lists(st.integers(6, 20), min_size=n, max_size=n))]
    # dents: pairwise non-adjacent, so each one's neighbours keep their radii and it stays reflex
    wanted = draw(st.lists(st.integers(0, n - 1), min_size=min_dents, max_size=max_dents, unique=True))
    dents: list[int] = []
    for k in wanted:
        if all(abs(k - j) % n not in (0, 1, n - 1) for j in dents):
            dents.append(k)

    def xy(k: int) -> np.ndarray:
        return np.array([radii[k] * math.cos(theta[k]), radii[k] * math.sin(theta[k])])

    for k in dents:
        rho = _chord_radius(xy(k - 1), xy((k + 1) % n), theta[k])
        r = max(draw(st.sampled_from(DENT_DEPTHS)) * rho, MIN_DENT_RADIUS * scale)
        if r <= 0.9 * rho:
            radii[k] = min(radii[k], r)
    ring = [(round(float(x), 4) + 0.0, round(float(y), 4) + 0.0) for x, y in (xy(k) for k in range(n))]
    # drop vertices that are (nearly) straight; the angular gaps stay below 180°, so the
    # polygon stays star-shaped around the origin
    while len(ring) > 3 and min_turn_sine(ring) < MIN_TURN_SINE:
        k = int(np.argmin(np.abs(_turn_sines(ring))))
        cand = ring[:k] + ring[k + 1 :]
        if _max_angular_gap(cand) >= math.pi - 1e-6:
            break
        ring = cand
    ring = oriented(ring, ccw=True)
    assume(min_turn_sine(ring) >= MIN_TURN_SINE)
    assume(Polygon(ring).is_valid)
    if min_dents:
        assume(exterior_reflex_count([ring]) > 0)
    assume(is_clean([ring]))  # edges and clearances: a guard, never seen to reject
    return [ring]


# ----------------------------------------------------------------------------------------------
# (c) holes

HOLE_VERTICES = {"rect": 4, "ell": 6, "tri": 3, "diamond": 4, "pentagon": 5, "chevron": 4}


def _hole_offsets(kind: str, s: float, rot: int) -> np.ndarray:
    """Vertices (k, 2) of a small hole of half-size s centred at the origin (any orientation).

    ``rect`` and ``ell`` are axis-aligned with corners at multiples of s/2 (and of s for ``ell``);
    ``ell`` and ``chevron`` are not convex."""
    if kind == "rect":
        w, h = s, s * (0.5 if rot % 2 else 1.0)
        return np.array([(-w, -h), (w, -h), (w, h), (-w, h)])
    if kind == "ell":  # an L: the square of half-size s less its quadrant number rot
        pts = np.array([(-s, -s), (s, -s), (s, 0.0), (0.0, 0.0), (0.0, s), (-s, s)])
        for _ in range(rot % 4):
            pts = np.stack([-pts[:, 1], pts[:, 0]], axis=1)  # exact quarter turns
        return pts
    if kind == "chevron":  # an arrowhead: tip, back corner, notch, back corner
        pts = [(s, 0.0), (-s, 0.8 * s), (-0.3 * s, 0.0), (-s, -0.8 * s)]
        t = math.pi / 12 + rot * math.pi / 2
        c, si = math.cos(t), math.sin(t)
        return np.array([(c * x - si * y, si * x + c * y) for x, y in pts])
    if kind == "tri":
        ang = [rot * math.pi / 6 + k * 2 * math.pi / 3 for k in range(3)]
    elif kind == "diamond":
        ang = [k * math.pi / 2 for k in range(4)]
    else:  # pentagon
        ang = [rot * math.pi / 10 + k * 2 * math.pi / 5 for k in range(5)]
    return np.array([(s * math.cos(t), s * math.sin(t)) for t in ang])


@st.composite
def with_holes(
    draw, base, max_holes: int = 2, rect_only: bool = False, step: float = 0.125, max_vertices: int = MAX_VERTICES
) -> Rings:
    """``base`` (a ring-list strategy) with 1..max_holes holes placed strictly inside, as long as
    they fit in ``max_vertices`` vertices over all rings.

    Candidate centres lie on a grid of ``step``; each hole keeps a clear margin from the exterior
    and from the holes before it. With ``rect_only`` the holes are axis-aligned rectangles and L
    shapes whose corners lie on the grid (for orthogonal maps), else small convex polygons and
    chevrons of any orientation.
    """
    rings = draw(base)
    ext = Polygon(rings[0])
    minx, miny, maxx, maxy = ext.bounds
    scale = max(maxx - minx, maxy - miny)
    margin = max(step, 0.03 * scale)
    n_holes = draw(st.integers(1, max_holes))
    holes: list[Ring] = []
    kinds = ["rect", "ell"] if rect_only else ["rect", "tri", "diamond", "pentagon", "chevron"]
    # half-sizes, largest first; a size that does not fit falls back to the smaller ones
    sizes = [3 * step, 2 * step, step] if rect_only else [0.15 * scale, 0.1 * scale, 0.06 * scale, 0.03 * scale]
    xs = np.arange(math.floor(minx / step), math.ceil(maxx / step) + 1) * step
    ys = np.arange(math.floor(miny / step), math.ceil(maxy / step) + 1) * step
    centres = np.stack(np.meshgrid(xs, ys, indexing="ij"), axis=-1).reshape(-1, 2)
    for _ in range(n_holes):
        budget = max_vertices - vertex_count(rings) - sum(len(h) for h in holes)
        fits = [k for k in kinds if HOLE_VERTICES[k] <= budget]
        if not fits:
            break
        kind = draw(st.sampled_from(fits))
        first = draw(st.integers(0, len(sizes) - 1))
        rot = draw(st.integers(0, 3))
        free = ext.buffer(-margin, join_style="mitre")
        for h in holes:
            free = free.difference(Polygon(h).buffer(margin, join_style="mitre"))
        cands: list[Ring] = []
        for s in sizes[first:]:
            offsets = _hole_offsets(kind, s, rot)
            if min_edge_length([[tuple(p) for p in offsets]]) < MIN_EDGE * scale:
                continue
            rings_k = np.round(centres[:, None, :] + offsets[None], 4) + 0.0
            ok = shapely.contains(free, shapely.polygons(rings_k))
            cands = [[(float(x), float(y)) for x, y in r] for r in rings_k[ok]]
            if cands:
                break
        if not cands:
            break
        ring = draw(st.sampled_from(cands))
        holes.append(oriented(ring, ccw=False))
    assume(holes)
    out = [rings[0], *holes]
    assume(is_clean(out))  # the margins make this hold by construction; a guard, not a filter
    return out


# ----------------------------------------------------------------------------------------------
# everything together


def orthogonal_with_holes(max_holes: int = 2):
    # ≤ 6 + 1 cells: ≤ 16 exterior vertices, so that a rectangle hole always fits the budget
    return with_holes(orthogonal_polygons(max_cells=6), max_holes=max_holes, rect_only=True)


def star_with_holes(max_holes: int = 2):
    return with_holes(star_polygons(max_vertices=14), max_holes=max_holes, rect_only=False, step=0.05)


def maps_without_holes():
    # a few star maps without dents: mostly convex, the trivial case of the geometry
    return st.one_of(orthogonal_polygons(), star_polygons(), star_polygons(min_dents=0, max_dents=0))


def maps_with_holes():
    return st.one_of(orthogonal_with_holes(), star_with_holes())


def any_maps():
    """Random polygon maps: orthogonal or star-shaped, with 0, 1 or 2 holes."""
    return st.one_of(maps_without_holes(), maps_with_holes())


__all__ = [
    "MAX_VERTICES",
    "Ring",
    "Rings",
    "any_maps",
    "exterior_reflex_count",
    "is_clean",
    "maps_with_holes",
    "maps_without_holes",
    "min_clearance",
    "min_edge_length",
    "min_turn_sine",
    "oriented",
    "orthogonal_polygons",
    "orthogonal_with_holes",
    "polygon_of",
    "reflex_count",
    "scale_of",
    "signed_area",
    "spec_of",
    "star_polygons",
    "star_with_holes",
    "to_geojson",
    "vertex_count",
    "with_holes",
]
