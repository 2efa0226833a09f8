"""Reflex vertices, their local frames, inflection rays, bitangents and the convex partition (definitions §2).

All functions take a validated :class:`~precompute.mapio.MapSpec` (rings normalised so that free
space lies on the left of every ring) and work in float64 with the tolerances of
:mod:`precompute.tolerances`.
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np
import shapely
from shapely.geometry import LineString, Polygon

from precompute.errors import GeometryError
from precompute.machine import usable_cores
from precompute.mapio import MapSpec
from precompute.tolerances import Tolerances

SECTOR_A, SECTOR_M, SECTOR_B, SECTOR_OUTSIDE = 0, 1, 2, 3
SECTOR_NAMES = ("A", "M", "B", "outside")


def cross(a, b):
    """z-component of the 2-D cross product, broadcasting over leading axes."""
    a, b = np.asarray(a), np.asarray(b)
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def unit(v):
    v = np.asarray(v, dtype=np.float64)
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


@dataclass(frozen=True)
class ReflexVertex:
    """A reflex vertex v of W with its local frame (definitions §2).

    ``e_a`` and ``e_b`` are the unit directions of the incident edges, ordered so that sweeping
    counter-clockwise from e_a to e_b passes through the interior (``sweep`` > π). Going ccw the
    directions e_a, −e_b, −e_a, e_b cut the interior near v into sectors A = [e_a, −e_b],
    M = [−e_b, −e_a] and B = [−e_a, e_b].
    """

    index: int
    xy: np.ndarray  # (2,)
    ring: int  # 0 = exterior, k = hole k
    ring_index: int
    prev_xy: np.ndarray  # (2,) neighbour along the ring before v; the edge v→prev is e_b
    next_xy: np.ndarray  # (2,) neighbour after v; the edge v→next is e_a
    e_a: np.ndarray  # (2,)
    e_b: np.ndarray  # (2,)
    sweep: float  # ccw angle from e_a to e_b through the interior, in (π, 2π)

    def angle_of(self, direction) -> np.ndarray:
        """ccw angle in [0, 2π) of ``direction`` (..., 2) measured from e_a."""
        d = np.asarray(direction, dtype=np.float64)
        ang = np.arctan2(cross(self.e_a, d), d @ self.e_a)
        return np.mod(ang, 2 * np.pi)

    def sector_of(self, direction, angle_tol: float = 1e-9) -> np.ndarray:
        """Sector (SECTOR_A/M/B, or SECTOR_OUTSIDE) of directions (..., 2) leaving v.

        Boundaries are closed; a direction on a boundary goes to the sector listed first in
        A, M, B order (e.g. −e_b belongs to A).
        """
        th = self.angle_of(direction)
        th = np.where(th > 2 * np.pi - angle_tol, 0.0, th)
        a_end = self.sweep - np.pi
        out = np.full(th.shape, SECTOR_OUTSIDE, dtype=np.int64)
        out = np.where(th <= self.sweep + angle_tol, SECTOR_B, out)
        out = np.where(th <= np.pi + angle_tol, SECTOR_M, out)
        out = np.where(th <= a_end + angle_tol, SECTOR_A, out)
        return out


@dataclass(frozen=True)
class InflectionRay:
    """ρ_a (along −e_a) or ρ_b (along −e_b) from a reflex vertex, clipped at the first boundary hit."""

    vertex: int
    which: str  # "a" or "b"
    start: np.ndarray  # (2,) the reflex vertex
    end: np.ndarray  # (2,) first boundary point hit

    @property
    def direction(self) -> np.ndarray:
        return unit(self.end - self.start)

    @property
    def length(self) -> float:
        return float(np.linalg.norm(self.end - self.start))


@dataclass(frozen=True)
class Bitangent:
    """Reflex vertices i < j that see each other with their edges on one closed side of line ij."""

    i: int
    j: int
    is_polygon_edge: bool
    ext_i: np.ndarray | None  # (2, 2) extension beyond v_i, None if it runs along the boundary
    ext_j: np.ndarray | None  # (2, 2) extension beyond v_j
    length: float


def boundary_edges(spec: MapSpec) -> np.ndarray:
    """All edges of ∂W as (E, 2, 2) [start, end], each ring traversed with W on the left."""
    segs = [np.stack([r, np.roll(r, -1, axis=0)], axis=1) for r in spec.rings]
    return np.concatenate(segs, axis=0)


def reflex_vertices(spec: MapSpec) -> list[ReflexVertex]:
    """Reflex vertices of free space (interior angle > π), in ring order, exterior first."""
    out: list[ReflexVertex] = []
    for k, ring in enumerate(spec.rings):
        prev = np.roll(ring, 1, axis=0)
        nxt = np.roll(ring, -1, axis=0)
        turn = cross(ring - prev, nxt - ring)
        for i in np.flatnonzero(turn < 0):  # a right turn with W on the left is reflex
            e_a = unit(nxt[i] - ring[i])
            e_b = unit(prev[i] - ring[i])
            sweep = float(np.mod(np.arctan2(cross(e_a, e_b), e_a @ e_b), 2 * np.pi))
            out.append(
                ReflexVertex(
                    index=len(out),
                    xy=ring[i].copy(),
                    ring=k,
                    ring_index=int(i),
                    prev_xy=prev[i].copy(),
                    next_xy=nxt[i].copy(),
                    e_a=e_a,
                    e_b=e_b,
                    sweep=sweep,
                )
            )
    return out


def first_boundary_hit(origin, direction, edges: np.ndarray, tol: Tolerances) -> tuple[np.ndarray, float]:
    """First point of ∂W hit by the ray origin + t·direction, t > tol.length.

    ``edges`` is (E, 2, 2). An edge collinear with the ray counts from its nearer end. Returns the
    point and t (``direction`` is normalised first).
    """
    o = np.asarray(origin, dtype=np.float64)
    d = unit(direction)
    a, b = edges[:, 0], edges[:, 1]
    ab = b - a
    ao = a - o
    denom = cross(d, ab)
    ab_len = np.linalg.norm(ab, axis=1)
    parallel = np.abs(denom) <= tol.angle * ab_len
    with np.errstate(divide="ignore", invalid="ignore"):
        t = cross(ao, ab) / denom
        s = cross(ao, d) / denom
    s_tol = tol.length / np.maximum(ab_len, tol.length)
    t_cross = np.where(~parallel & (s >= -s_tol) & (s <= 1 + s_tol) & (t > tol.length), t, np.inf)
    # collinear edges: the nearer end that lies ahead
    on_line = parallel & (np.abs(cross(ao, d)) <= tol.length)
    ta, tb = ao @ d, (b - o) @ d
    ahead = np.where(ta > tol.length, ta, np.inf)
    ahead = np.minimum(ahead, np.where(tb > tol.length, tb, np.inf))
    near = np.minimum(ta, tb)
    # if the ray starts inside a collinear edge, it runs along the boundary from the start
    ahead = np.where(near <= tol.length, np.where(np.maximum(ta, tb) > tol.length, tol.length, np.inf), ahead)
    t_line = np.where(on_line, ahead, np.inf)
    t_all = np.minimum(t_cross, t_line)
    k = int(np.argmin(t_all))
    t_hit = float(t_all[k])
    if not np.isfinite(t_hit):
        raise GeometryError(f"the ray from ({o[0]:.9g}, {o[1]:.9g}) along ({d[0]:.6g}, {d[1]:.6g}) never meets the map boundary")
    return o + t_hit * d, t_hit


def inflection_rays(spec: MapSpec, reflex: list[ReflexVertex], edges: np.ndarray) -> list[InflectionRay]:
    """Two rays per reflex vertex: ρ_a then ρ_b."""
    rays = []
    for v in reflex:
        for which, e in (("a", v.e_a), ("b", v.e_b)):
            end, _ = first_boundary_hit(v.xy, -e, edges, spec.tol)
            rays.append(InflectionRay(vertex=v.index, which=which, start=v.xy, end=end))
    return rays


#: From this many segments on, :func:`segments_inside` splits them over threads, one per core.
THREADED_FROM = 50_000


def segments_inside(spec: MapSpec, starts: np.ndarray, ends: np.ndarray, grown=None) -> np.ndarray:
    """Whether each segment starts[k]→ends[k] lies in the closed map W. (K, 2), (K, 2) → (K,) bool.

    shapely releases the GIL, so long lists are split over the cores. Each thread tests against its
    own prepared copy of W (an exact WKB copy): GEOS may build a prepared geometry's indexes on first
    use, and shapely does not promise that one prepared geometry may be used by threads at once."""
    if grown is None:
        grown = grown_polygon(spec)
    cores = usable_cores()
    segs = np.stack([starts, ends], axis=1)
    if len(segs) < THREADED_FROM or cores < 2:
        return shapely.covers(grown, shapely.linestrings(segs))
    parts = np.array_split(segs, cores)

    def test(k: int) -> np.ndarray:
        own = grown if k == 0 else shapely.from_wkb(shapely.to_wkb(grown))
        shapely.prepare(own)
        return shapely.covers(own, shapely.linestrings(parts[k]))

    with ThreadPoolExecutor(cores) as pool:
        return np.concatenate(list(pool.map(test, range(cores))))


def grown_polygon(spec: MapSpec) -> Polygon:
    """W grown by the inside tolerance (so the boundary counts as inside), prepared for fast tests."""
    g = spec.polygon.buffer(spec.tol.inside_growth, join_style="mitre")
    shapely.prepare(g)
    return g


def _along_boundary(v: ReflexVertex, direction: np.ndarray, tol: Tolerances) -> bool:
    """Whether a ray leaving reflex vertex v along ``direction`` runs along one of its edges."""
    for e in (v.e_a, v.e_b):
        if abs(cross(e, direction)) <= tol.angle and float(e @ direction) > 0:
            return True
    return False


def bitangents(spec: MapSpec, reflex: list[ReflexVertex], edges: np.ndarray, grown=None) -> list[Bitangent]:
    """All bitangents (definitions §2), polygon edges between two reflex vertices included."""
    tol = spec.tol
    n = len(reflex)
    if n < 2:
        return []
    xy = np.array([v.xy for v in reflex])
    nb = np.array([[v.prev_xy, v.next_xy] for v in reflex])  # (n, 2, 2)
    ii, jj = np.triu_indices(n, k=1)
    d = unit(xy[jj] - xy[ii])  # (P, 2)

    def one_side(at, other_dir):
        # both edges at vertex `at` on one closed side of the line through it along other_dir
        w = unit(nb[at] - xy[at][:, None, :])  # (P, 2, 2)
        c = cross(other_dir[:, None, :], w)  # (P, 2)
        pos = (c > tol.angle).any(axis=1)
        neg = (c < -tol.angle).any(axis=1)
        return ~(pos & neg)

    ok = one_side(ii, d) & one_side(jj, -d)
    cand = np.flatnonzero(ok)
    vis = segments_inside(spec, xy[ii[cand]], xy[jj[cand]], grown)
    out = []
    for k in cand[vis]:
        i, j = int(ii[k]), int(jj[k])
        vi, vj = reflex[i], reflex[j]
        dij = d[k]
        ring_len = len(spec.rings[vi.ring])
        is_edge = vi.ring == vj.ring and (vi.ring_index - vj.ring_index) % ring_len in (1, ring_len - 1)
        exts = []
        for v, dirn in ((vi, -dij), (vj, dij)):
            if _along_boundary(v, dirn, tol):
                exts.append(None)
            else:
                end, _ = first_boundary_hit(v.xy, dirn, edges, tol)
                exts.append(np.stack([v.xy, end]))
        out.append(
            Bitangent(
                i=i,
                j=j,
                is_polygon_edge=bool(is_edge),
                ext_i=exts[0],
                ext_j=exts[1],
                length=float(np.linalg.norm(vj.xy - vi.xy)),
            )
        )
    return out


def _restore_exact_points(faces: np.ndarray, spec: MapSpec, rays, bitans, grid: float) -> np.ndarray:
    """Put the polygon's vertices and the rays' boundary end points back where they were before snap
    rounding moved them (by up to half a grid cell), so the regions tile W itself, not a snapped copy."""
    exact = [*spec.rings, np.array([r.end for r in rays]).reshape(-1, 2)]
    exact += [e[1][None] for b in bitans for e in (b.ext_i, b.ext_j) if e is not None]
    exact = np.concatenate(exact)
    table = {tuple(k): p for k, p in zip(np.round(exact / grid).astype(np.int64), exact)}
    coords = shapely.get_coordinates(faces)
    keys = np.round(coords / grid).astype(np.int64)
    for i, k in enumerate(map(tuple, keys)):
        p = table.get(k)
        if p is not None:
            coords[i] = p
    return shapely.set_coordinates(faces.copy(), coords)


def convex_partition(
    spec: MapSpec, rays: list[InflectionRay], bitans: list[Bitangent], reflex: list[ReflexVertex]
) -> list[Polygon]:
    """Faces of the arrangement of ∂W, the inflection rays and the bitangent lines, inside W.

    The linework is noded by snap rounding (``unary_union(grid_size=...)``) before polygonize, so no
    face is lost (shapely issue 1736). Faces come out as polygons with ccw exterior rings.
    """
    tol = spec.tol
    lines = [LineString(np.vstack([r, r[:1]])) for r in spec.rings]
    lines += [LineString([r.start, r.end]) for r in rays]
    for b in bitans:
        lines.append(LineString([reflex[b.i].xy, reflex[b.j].xy]))
        for e in (b.ext_i, b.ext_j):
            if e is not None:
                lines.append(LineString(e))
    noded = shapely.unary_union(lines, grid_size=tol.snap_grid)
    faces = shapely.get_parts(shapely.polygonize(shapely.get_parts(noded)))
    if len(faces) == 0:
        return []
    reps = shapely.point_on_surface(faces)
    inside = shapely.contains(spec.polygon, reps)
    areas = shapely.area(faces)
    perims = shapely.length(faces)
    # sliver rule: faces thinner than the snap grid are noding debris, not regions
    keep = inside & (2 * areas / np.maximum(perims, tol.length) >= tol.snap_grid)
    faces = _restore_exact_points(faces[keep], spec, rays, bitans, tol.snap_grid)
    regions = [shapely.geometry.polygon.orient(f, 1.0) for f in faces]
    # a stable order: by centroid x, then y
    order = sorted(range(len(regions)), key=lambda k: (round(regions[k].centroid.x, 9), round(regions[k].centroid.y, 9)))
    return [regions[k] for k in order]
