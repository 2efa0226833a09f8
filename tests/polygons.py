"""Hypothesis strategies for random polygonal maps (used by the property tests).

Every strategy produces a *ring list*: ``[exterior, hole1, ...]``, each ring a list of ``(x, y)``
float tuples without a closing point, exterior counter-clockwise and holes clockwise (the GeoJSON
right-hand rule). The constructions are valid by design, so ``assume`` is hardly ever needed:

* :func:`orthogonal_polygons` — a random polyomino (cells grown one at a time from a seed cell on a
  grid with random column widths and row heights, multiples of 0.25), its enclosed gaps filled, the
  boundary traced. At most 7 grown cells, so at most 2·7 + 2 = 16 exterior vertices.
* :func:`star_polygons` — vertices at sorted angles (multiples of 15°, every gap < 180°) with radii in
  [0.3, 1] (multiples of 0.05), coordinates rounded to 4 decimals; star-shaped w.r.t. the origin.
* :func:`with_holes` — one or two holes (axis-aligned rectangles, or small convex polygons) placed
  strictly inside with a clear margin from the exterior and from each other.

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

MAX_EXTERIOR_VERTICES = 16


# ----------------------------------------------------------------------------------------------
# ring utilities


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


def min_turn_sine(ring: Ring) -> float:
    """The smallest |sin| of the turning angle over the ring's vertices (0 for collinear triples)."""
    a = np.asarray(ring, dtype=np.float64)
    u = a - np.roll(a, 1, axis=0)
    v = np.roll(a, -1, axis=0) - a
    c = u[:, 0] * v[:, 1] - u[:, 1] * v[:, 0]
    return float(np.min(np.abs(c) / (np.linalg.norm(u, axis=1) * np.linalg.norm(v, axis=1))))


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


@st.composite
def orthogonal_polygons(draw) -> Rings:
    """A random simple orthogonal polygon (no holes), ≤ 16 vertices, coordinates multiples of 0.25."""
    widths = draw(st.lists(st.sampled_from([0.5, 0.75, 1.0, 1.25, 1.5, 2.0]), min_size=GRID, max_size=GRID))
    heights = draw(st.lists(st.sampled_from([0.5, 0.75, 1.0, 1.25, 1.5, 2.0]), min_size=GRID, max_size=GRID))
    xs = [0.0] + list(np.cumsum(widths).astype(float))
    ys = [0.0] + list(np.cumsum(heights).astype(float))
    n_cells = draw(st.integers(3, MAX_CELLS))
    cells = {(GRID // 2, GRID // 2)}
    while len(cells) < n_cells:
        frontier = sorted(
            {
                (i + di, j + dj)
                for i, j in cells
                for di, dj in ((1, 0), (-1, 0), (0, 1), (0, -1))
                if 0 <= i + di < GRID and 0 <= j + dj < GRID
            }
            - cells
        )
        cells.add(draw(st.sampled_from(frontier)))
    cells = _fill_enclosed(cells, GRID)
    ring = _trace_cells(cells, xs, ys)
    # hole filling can in principle add vertices; never seen with 7 cells, but keep the promise
    assume(len(ring) <= MAX_EXTERIOR_VERTICES)
    return [ring]


# ----------------------------------------------------------------------------------------------
# (b) star-shaped polygons

ANGLE_STEPS = 24  # 15°
MAX_GAP = 11  # < 180°, so the origin is interior and the polygon is star-shaped w.r.t. it
MIN_TURN_SINE = 0.05  # no vertex closer to straight than ~3°


@st.composite
def star_polygons(draw, scale: float = 1.0) -> Rings:
    """A random star-shaped polygon around the origin with 3..16 vertices, radii in [0.3, 1]·scale."""
    idx = sorted(draw(st.sets(st.integers(0, ANGLE_STEPS - 1), min_size=4, max_size=MAX_EXTERIOR_VERTICES)))
    # close every angular gap of 180° or more by inserting its midpoint
    while True:
        gaps = [((idx[(k + 1) % len(idx)] - idx[k]) % ANGLE_STEPS or ANGLE_STEPS, k) for k in range(len(idx))]
        g, k = max(gaps)
        if g <= MAX_GAP:
            break
        idx = sorted(set(idx) | {(idx[k] + g // 2) % ANGLE_STEPS})
    assume(len(idx) <= MAX_EXTERIOR_VERTICES)
    radii = draw(st.lists(st.integers(6, 20), min_size=len(idx), max_size=len(idx)))
    ring = []
    for a, r in zip(idx, radii):
        th = 2 * math.pi * a / ANGLE_STEPS
        rr = scale * r / 20.0
        ring.append((round(rr * math.cos(th), 4) + 0.0, round(rr * math.sin(th), 4) + 0.0))
    # drop vertices that are (nearly) straight; the angular gaps stay below 180°, so the
    # polygon stays star-shaped around the origin
    while len(ring) > 3 and min_turn_sine(ring) < MIN_TURN_SINE:
        a = np.asarray(ring)
        u = a - np.roll(a, 1, axis=0)
        v = np.roll(a, -1, axis=0) - a
        s = np.abs(u[:, 0] * v[:, 1] - u[:, 1] * v[:, 0]) / (np.linalg.norm(u, axis=1) * np.linalg.norm(v, axis=1))
        k = int(np.argmin(s))
        cand = ring[:k] + ring[k + 1 :]
        if _max_angular_gap(cand) >= math.pi - 1e-6:
            break
        ring = cand
    assume(min_turn_sine(ring) >= MIN_TURN_SINE)
    assume(Polygon(ring).is_valid)
    return [oriented(ring, ccw=True)]


def _max_angular_gap(ring: Ring) -> float:
    th = sorted(math.atan2(y, x) for x, y in ring)
    gaps = [th[k + 1] - th[k] for k in range(len(th) - 1)] + [th[0] + 2 * math.pi - th[-1]]
    return max(gaps)


# ----------------------------------------------------------------------------------------------
# (c) holes


def _hole_offsets(kind: str, s: float, rot: int) -> np.ndarray:
    """Vertices (k, 2), ccw, of a small convex hole of half-size s centred at the origin."""
    if kind == "rect":
        w, h = s, s * (0.5 if rot % 2 else 1.0)
        return np.array([(-w, -h), (w, -h), (w, h), (-w, h)])
    if kind == "tri":
        ang = [rot * math.pi / 6 + k * 2 * math.pi / 3 for k in range(3)]
    elif kind == "diamond":
        ang = [k * math.pi / 2 for k in range(4)]
    else:  # pentagon
        ang = [rot * math.pi / 10 + k * 2 * math.pi / 5 for k in range(5)]
    return np.array([(s * math.cos(t), s * math.sin(t)) for t in ang])


@st.composite
def with_holes(draw, base, max_holes: int = 2, rect_only: bool = False, step: float = 0.125) -> Rings:
    """``base`` (a ring-list strategy) with 1..max_holes holes placed strictly inside.

    Candidate centres lie on a grid of ``step``; each hole keeps a clear margin from the exterior
    and from the holes before it. With ``rect_only`` the holes are axis-aligned rectangles whose
    corners lie on the grid (for orthogonal maps), else small convex polygons of any kind.
    """
    rings = draw(base)
    ext = Polygon(rings[0])
    minx, miny, maxx, maxy = ext.bounds
    scale = max(maxx - minx, maxy - miny)
    margin = max(step, 0.03 * scale)
    n_holes = draw(st.integers(1, max_holes))
    holes: list[Ring] = []
    kinds = ["rect"] if rect_only else ["rect", "tri", "diamond", "pentagon"]
    # half-sizes, largest first; a size that does not fit falls back to the smaller ones
    sizes = [3 * step, 2 * step, step] if rect_only else [0.15 * scale, 0.1 * scale, 0.06 * scale, 0.03 * scale]
    xs = np.arange(math.floor(minx / step), math.ceil(maxx / step) + 1) * step
    ys = np.arange(math.floor(miny / step), math.ceil(maxy / step) + 1) * step
    centres = np.stack(np.meshgrid(xs, ys, indexing="ij"), axis=-1).reshape(-1, 2)
    for _ in range(n_holes):
        kind = draw(st.sampled_from(kinds))
        first = draw(st.integers(0, len(sizes) - 1))
        rot = draw(st.integers(0, 3))
        free = ext.buffer(-margin, join_style="mitre")
        for h in holes:
            free = free.difference(Polygon(h).buffer(margin, join_style="mitre"))
        cands: list[Ring] = []
        for s in sizes[first:]:
            rings_k = np.round(centres[:, None, :] + _hole_offsets(kind, s, rot)[None], 4) + 0.0
            ok = shapely.contains(free, shapely.polygons(rings_k))
            cands = [[(float(x), float(y)) for x, y in r] for r in rings_k[ok]]
            if cands:
                break
        if not cands:
            break
        ring = draw(st.sampled_from(cands))
        holes.append(oriented(ring, ccw=False))
    assume(holes)
    return [rings[0], *holes]


# ----------------------------------------------------------------------------------------------
# everything together


def orthogonal_with_holes(max_holes: int = 2):
    return with_holes(orthogonal_polygons(), max_holes=max_holes, rect_only=True)


def star_with_holes(max_holes: int = 2):
    return with_holes(star_polygons(), max_holes=max_holes, rect_only=False, step=0.05)


def maps_without_holes():
    return st.one_of(orthogonal_polygons(), star_polygons())


def maps_with_holes():
    return st.one_of(orthogonal_with_holes(), star_with_holes())


def any_maps():
    """Random polygon maps: orthogonal or star-shaped, with 0, 1 or 2 holes."""
    return st.one_of(orthogonal_polygons(), star_polygons(), orthogonal_with_holes(), star_with_holes())


__all__ = [
    "Ring",
    "Rings",
    "any_maps",
    "maps_with_holes",
    "maps_without_holes",
    "min_turn_sine",
    "orthogonal_polygons",
    "orthogonal_with_holes",
    "oriented",
    "polygon_of",
    "signed_area",
    "spec_of",
    "star_polygons",
    "star_with_holes",
    "to_geojson",
    "with_holes",
]
