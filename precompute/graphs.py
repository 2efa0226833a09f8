"""The region graphs AG and MVG, the reduced visibility graph RVG and taut-leg directions (definitions §2–§3)."""

from __future__ import annotations

import networkx as nx
import numpy as np
import shapely
from shapely.geometry import Polygon

from precompute.errors import MapError
from precompute.geometry import Bitangent, ReflexVertex, boundary_edges, cross, unit
from precompute.mapio import MapSpec

CCW, CW = "ccw", "cw"
DIRECTIONS = (CCW, CW)


def adjacency_graph(regions: list[Polygon], spec: MapSpec) -> nx.Graph:
    """AG: regions sharing a boundary piece of positive length."""
    g = nx.Graph()
    g.add_nodes_from(range(len(regions)))
    if not regions:
        return g
    arr = np.array(regions, dtype=object)
    tree = shapely.STRtree(arr)
    a, b = tree.query(arr, predicate="intersects")
    m = a < b
    a, b = a[m], b[m]
    shared = shapely.length(shapely.intersection(shapely.boundary(arr[a]), shapely.boundary(arr[b])))
    for i, j in zip(a[shared > spec.tol.length], b[shared > spec.tol.length]):
        g.add_edge(int(i), int(j))
    return g


def mutual_visibility_graph(regions: list[Polygon], spec: MapSpec, edges: np.ndarray | None = None) -> nx.Graph:
    """MVG: A ~ B iff int(conv(A ∪ B)) ⊂ W.

    A, B ⊂ W, so int(conv(A ∪ B)) leaves W exactly when some edge of ∂W enters the open hull; that
    is tested by clipping each nearby boundary edge against the hull shrunk by ``tol.length``
    (a Cyrus–Beck clip, vectorised over all (hull, edge) candidates from an STR-tree). Every region
    is adjacent to itself (a self-loop on each node).
    """
    n = len(regions)
    g = nx.Graph()
    g.add_nodes_from(range(n))
    g.add_edges_from((i, i) for i in range(n))
    if n < 2:
        return g
    if edges is None:
        edges = boundary_edges(spec)
    ii, jj = np.triu_indices(n, k=1)
    # region vertices padded to a common count by repeating the last one (repeats leave hulls unchanged)
    coords = [np.asarray(r.exterior.coords)[:-1] for r in regions]
    kmax = max(len(c) for c in coords)
    pad = np.stack([np.vstack([c, np.repeat(c[-1:], kmax - len(c), axis=0)]) for c in coords])
    hulls = shapely.convex_hull(shapely.multipoints(np.concatenate([pad[ii], pad[jj]], axis=1)))
    blocked = hulls_entered_by_edges(hulls, edges, spec.tol.length)
    g.add_edges_from((int(i), int(j)) for i, j in zip(ii[~blocked], jj[~blocked]))
    return g


def hulls_entered_by_edges(hulls: np.ndarray, edges: np.ndarray, tol_len: float) -> np.ndarray:
    """For convex polygons ``hulls`` (H,), whether some segment of ``edges`` (E, 2, 2) meets their interior
    shrunk by ``tol_len``. Returns (H,) bool."""
    H = len(hulls)
    lines = shapely.linestrings(edges)
    tree = shapely.STRtree(lines)
    h_idx, e_idx = tree.query(hulls, predicate="intersects")
    out = np.zeros(H, dtype=bool)
    if len(h_idx) == 0:
        return out
    # padded ccw hull vertices (H, K, 2) and a mask of real hull edges
    xy, ring_of = shapely.get_coordinates(shapely.get_exterior_ring(hulls), return_index=True)
    counts = np.bincount(ring_of, minlength=H)  # closed rings: first point repeated
    K = int(counts.max()) - 1
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    local = np.arange(len(xy)) - starts[ring_of]
    pad = np.zeros((H, K + 1, 2))
    pad[ring_of, local] = xy
    valid = np.arange(K)[None, :] < (counts - 1)[:, None]  # (H, K)
    a = pad[:, :-1]
    b = pad[:, 1:]
    area2 = cross(a, b).sum(axis=1) * 1.0
    flip = area2 < 0  # make each hull ccw by flipping its edge normals
    ab = b - a
    ln = np.linalg.norm(ab, axis=-1)
    ln = np.where(valid & (ln > 0), ln, 1.0)
    sign = np.where(flip, -1.0, 1.0)[:, None]
    for s in range(0, len(h_idx), 200_000):
        h, e = h_idx[s : s + 200_000], e_idx[s : s + 200_000]
        p, q = edges[e, 0], edges[e, 1]  # (C, 2)
        # signed distance inside each hull edge's line, at both segment ends: (C, K)
        f0 = sign[h] * cross(ab[h], p[:, None, :] - a[h]) / ln[h] - tol_len
        f1 = sign[h] * cross(ab[h], q[:, None, :] - a[h]) / ln[h] - tol_len
        df = f1 - f0
        with np.errstate(divide="ignore", invalid="ignore"):
            root = -f0 / df
        lo = np.where(df > 0, root, -np.inf)  # f rises: feasible for s >= root
        hi = np.where(df < 0, root, np.inf)  # f falls: feasible for s <= root
        never = (np.abs(df) <= 0) & (f0 < 0)
        lo = np.where(valid[h], lo, -np.inf)
        hi = np.where(valid[h], hi, np.inf)
        never &= valid[h]
        s_lo = np.maximum(lo.max(axis=1), 0.0)
        s_hi = np.minimum(hi.min(axis=1), 1.0)
        seg_len = np.linalg.norm(q - p, axis=1)
        enters = (~never.any(axis=1)) & ((s_hi - s_lo) * seg_len > tol_len)
        np.logical_or.at(out, h[enters], True)
    return out


def reduced_visibility_graph(reflex: list[ReflexVertex], bitans: list[Bitangent]) -> nx.Graph:
    """RVG: reflex vertices joined by bitangent segments (polygon edges between reflex vertices included).

    Edge attributes: ``weight`` (length) and ``polygon_edge``.
    """
    g = nx.Graph()
    for v in reflex:
        g.add_node(v.index, xy=tuple(v.xy))
    for b in bitans:
        g.add_edge(b.i, b.j, weight=b.length, polygon_edge=b.is_polygon_edge)
    return g


def remove_forbidden_edges(rvg: nx.Graph, reflex: list[ReflexVertex], spec: MapSpec) -> nx.Graph:
    """A copy of the RVG without the map's ``forbidden_rvg_edges``; names any that is not an RVG edge."""
    out = rvg.copy()
    if not spec.forbidden_rvg_edges:
        return out
    xy = np.array([v.xy for v in reflex]) if reflex else np.empty((0, 2))

    def vertex_at(p, k):
        if len(xy):
            d = np.linalg.norm(xy - np.asarray(p), axis=1)
            i = int(np.argmin(d))
            if d[i] <= 1e3 * spec.tol.length:
                return i
        raise MapError(f"forbidden_rvg_edges[{k}]: ({p[0]:.9g}, {p[1]:.9g}) is not a reflex vertex of the map")

    for k, (p, q) in enumerate(spec.forbidden_rvg_edges):
        i, j = vertex_at(p, k), vertex_at(q, k)
        if not rvg.has_edge(i, j):
            raise MapError(
                f"forbidden_rvg_edges[{k}]: ({p[0]:.9g}, {p[1]:.9g})–({q[0]:.9g}, {q[1]:.9g}) is not an RVG edge"
            )
        if out.has_edge(i, j):
            out.remove_edge(i, j)
    return out


def leg_directions(u: ReflexVertex, w: ReflexVertex, angle_tol: float = 1e-9) -> tuple[str | None, str | None]:
    """(departure direction at u, arrival direction at w) of the leg u→w (definitions §3).

    A leg leaves u ccw if both edges at u lie weakly left of u→w, cw if both lie weakly right; it
    arrives at w ccw if both edges at w lie weakly left of u→w. ``None`` when the edges straddle the
    line (not a bitangent).
    """
    d = unit(w.xy - u.xy)

    def side(v: ReflexVertex) -> str | None:
        c = cross(d, np.array([unit(v.prev_xy - v.xy), unit(v.next_xy - v.xy)]))
        if (c >= -angle_tol).all():
            return CCW
        if (c <= angle_tol).all():
            return CW
        return None

    return side(u), side(w)


def taut_leg_table(rvg: nx.Graph, reflex: list[ReflexVertex]) -> dict[tuple[int, int], tuple[str, str]]:
    """For every RVG edge in both orientations (u, w): (leave direction at u, arrival direction at w)."""
    table = {}
    for i, j in rvg.edges():
        for u, w in ((i, j), (j, i)):
            dep, arr = leg_directions(reflex[u], reflex[w])
            table[(u, w)] = (dep, arr)
    return table
