"""The region graphs AG and MVG, the reduced visibility graph RVG and taut-leg directions (definitions §2–§3)."""

from __future__ import annotations

import networkx as nx
import numpy as np
import shapely
from shapely.geometry import Polygon
from shapely.geometry.polygon import orient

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


#: region pairs tested per block in the MVG: bounds its memory (measured, all 2.3 M pairs of a
#: 2163-region floor at once took 14 GB)
MVG_BLOCK = 20_000
#: the share of ∂W's edges, the longest, that the MVG's centroid pruning tests
PRUNE_EDGE_SHARE = 0.25


def mutual_visibility_graph(regions: list[Polygon], spec: MapSpec, edges: np.ndarray | None = None) -> nx.Graph:
    """MVG: A ~ B iff int(conv(A ∪ B)) ⊂ W.

    A, B ⊂ W, so int(conv(A ∪ B)) leaves W exactly when some edge of ∂W enters the open hull; that
    is tested by clipping each nearby boundary edge against the hull shrunk by ``tol.length`` (a
    Cyrus–Beck clip, vectorised over all (pair, edge) candidates from an STR-tree's bounding-box
    query). Every region is adjacent to itself (a self-loop on each node).

    The hull of two convex regions is the intersection of the half-planes of their edges that keep
    the other region inside, and of the two bridges (:func:`_pair_hulls`), all in NumPy: building
    the hulls as shapely geometries cost 20 µs a pair, most of the MVG's time. A pair whose centroid
    segment properly crosses an edge of ∂W is blocked without a clip (:func:`_centroids_blocked`),
    and whole groups of such pairs before any test per pair (:func:`_groups_blocked`).
    Pairs go in blocks of :data:`MVG_BLOCK`, so memory stays flat as the region count grows.
    """
    n = len(regions)
    g = nx.Graph()
    g.add_nodes_from(range(n))
    g.add_edges_from((i, i) for i in range(n))
    if n < 2:
        return g
    if edges is None:
        edges = boundary_edges(spec)
    tol = spec.tol.length
    # ccw region vertices padded to a common count by repeating the last one: a padded edge has zero
    # length (never a half-plane) and a repeated point changes no hull; with each vertex's ring
    # neighbours (previous, next), a padding copy having its original's
    coords = [np.asarray(r.exterior.coords)[:-1] for r in regions]
    nverts = np.array([len(c) for c in coords])
    kmax = int(nverts.max())

    def padded(rows):
        return np.concatenate([rows, np.repeat(rows[-1:], kmax - len(rows), axis=0)])

    pts = np.stack([padded(c) for c in coords])  # (N, K, 2)
    nbr = np.stack([padded(np.stack([np.roll(c, 1, axis=0), np.roll(c, -1, axis=0)], axis=1)) for c in coords])
    arr = np.array(regions, dtype=object)
    centroids = shapely.get_coordinates(shapely.centroid(arr))
    inradius = shapely.distance(shapely.points(centroids), shapely.boundary(arr))
    bounds = shapely.bounds(arr)
    edge_tree = shapely.STRtree(shapely.linestrings(edges))
    # the pruning needs only some edges to be sound; the longest walls block most pairs, and a tree of
    # fewer edges answers a long centroid segment with fewer candidates
    length = np.linalg.norm(edges[:, 1] - edges[:, 0], axis=1)
    walls = edges[length >= np.quantile(length, 1 - PRUNE_EDGE_SHARE)]
    wall_tree = shapely.STRtree(shapely.linestrings(walls))
    ii, jj = np.triu_indices(n, k=1)
    group, groups_blocked = _groups_blocked(bounds, centroids, walls, wall_tree, tol)
    deep = inradius > 2 * tol
    keep = ~(groups_blocked[group[ii], group[jj]] & deep[ii] & deep[jj])
    ii, jj = ii[keep], jj[keep]
    # pairs by their larger vertex count, so that a block pads to its own count, not the map's: the
    # bridge search costs K² a pair (office128: K = 8 for the map, 3.8 on average)
    by_size = np.argsort(np.maximum(nverts[ii], nverts[jj]), kind="stable")
    ii, jj = ii[by_size], jj[by_size]
    for s in range(0, len(ii), MVG_BLOCK):
        i, j = ii[s : s + MVG_BLOCK], jj[s : s + MVG_BLOCK]
        for e, tree in ((walls, wall_tree), (edges, edge_tree)):  # the long walls first, then every edge
            keep = ~_centroids_blocked(centroids[i], centroids[j], np.minimum(inradius[i], inradius[j]), e, tree, tol)
            i, j = i[keep], j[keep]
        if len(i) == 0:
            continue
        k = int(np.maximum(nverts[i], nverts[j]).max())  # the padding copies beyond k change no hull
        a, b, valid, ok = _pair_hulls(pts[i, :k], pts[j, :k], nbr[i, :k], nbr[j, :k], tol)
        lo = np.minimum(bounds[i, :2], bounds[j, :2])
        hi = np.maximum(bounds[i, 2:], bounds[j, 2:])
        c, e = edge_tree.query(shapely.box(lo[:, 0], lo[:, 1], hi[:, 0], hi[:, 1]))
        blocked = _clip_enters(a, b, valid, c, edges[e], tol, len(i))
        if not ok.all():  # no bridge found (degenerate): the hull from shapely, as before
            bad = np.flatnonzero(~ok)
            hulls = shapely.convex_hull(shapely.multipoints(np.concatenate([pts[i[bad], :k], pts[j[bad], :k]], axis=1)))
            blocked[bad] = hulls_entered_by_edges(hulls, edges, tol, tree=edge_tree)
        g.add_edges_from(zip(i[~blocked].tolist(), j[~blocked].tolist()))
    return g


#: Regions per cell (about) of the grid that groups them for :func:`_groups_blocked`.
MVG_GROUP_SIZE = 8


def _groups_blocked(bounds: np.ndarray, centroids: np.ndarray, walls: np.ndarray, tree: shapely.STRtree,
                    tol: float) -> tuple[np.ndarray, np.ndarray]:
    """The centroid prune for whole groups of regions at once. The regions are grouped by the cell of
    a square grid that holds their centroid (about MVG_GROUP_SIZE a cell); two groups are blocked when
    one wall crosses every segment between their bounding boxes properly, both ways by more than
    3·``tol``: its line separates the boxes, one end of it lies left of every line from a corner of
    one box to a corner of the other and its other end right. Each of these distances is concave in
    either end of the segment, so the corners decide. Then the centroid segment of every pair of their
    regions crosses the wall so, and :func:`_centroids_blocked` would block each pair whose regions
    are deep enough: the MVG is the same, without a test per pair (office256: N regions → N²/2 pairs).
    ``tree`` holds ``walls`` (candidates are those crossing the segment between the boxes' centres).
    office128: 45 % of the pairs, MVG 14.3 → 12.7 s (benchmarks/precompute_shortcuts.py groups).
    (Its converse, groups whose boxes' hull no edge enters, so that all their pairs are MVG edges,
    held for 1.6 % of office128's pairs in a check not kept: not built.)
    → (each region's group (N,), whether two groups are blocked (G, G) bool, symmetric)"""
    n = len(centroids)
    lo, span = centroids.min(0), np.maximum(np.ptp(centroids, axis=0), tol)
    cell = np.sqrt(span[0] * span[1] * MVG_GROUP_SIZE / n)
    _, group = np.unique(np.floor((centroids - lo) / cell).astype(np.int64), axis=0, return_inverse=True)
    group = group.ravel()
    G = int(group.max()) + 1
    box_lo, box_hi = np.full((G, 2), np.inf), np.full((G, 2), -np.inf)
    np.minimum.at(box_lo, group, bounds[:, :2])
    np.maximum.at(box_hi, group, bounds[:, 2:])
    blocked = np.zeros((G, G), dtype=bool)
    g1, g2 = np.triu_indices(G, k=1)
    centre = (box_lo + box_hi) / 2
    rows, w = tree.query(shapely.linestrings(np.stack([centre[g1], centre[g2]], axis=1)), predicate="intersects")
    cm = 3 * tol

    def corners(g):  # (C, 4, 2)
        x0, y0, x1, y1 = box_lo[g, 0], box_lo[g, 1], box_hi[g, 0], box_hi[g, 1]
        return np.stack([np.stack([x0, y0], -1), np.stack([x1, y0], -1), np.stack([x0, y1], -1), np.stack([x1, y1], -1)], 1)

    for s in range(0, len(rows), 200_000):
        r, k = rows[s : s + 200_000], w[s : s + 200_000]
        P, Q = corners(g1[r]), corners(g2[r])  # (C, 4, 2)
        a, b = walls[k, 0], walls[k, 1]
        e = b - a
        le = np.linalg.norm(e, axis=1)[:, None]
        sp = cross(e[:, None, :], P - a[:, None, :]) / le  # (C, 4)
        sq = cross(e[:, None, :], Q - a[:, None, :]) / le
        apart = (((sp < -cm).all(1) & (sq > cm).all(1)) | ((sp > cm).all(1) & (sq < -cm).all(1)))
        d = Q[:, None, :, :] - P[:, :, None, :]  # (C, 4, 4, 2): corner of one box → corner of the other
        nd = d / np.maximum(np.linalg.norm(d, axis=-1, keepdims=True), 1e-300)
        sa = cross(nd, a[:, None, None, :] - P[:, :, None, :]).reshape(len(r), 16)
        sb = cross(nd, b[:, None, None, :] - P[:, :, None, :]).reshape(len(r), 16)
        straddle = ((sa > cm).all(1) & (sb < -cm).all(1)) | ((sa < -cm).all(1) & (sb > cm).all(1))
        hit = r[apart & straddle]
        blocked[g1[hit], g2[hit]] = True
    return group, blocked | blocked.T


def _centroids_blocked(u: np.ndarray, v: np.ndarray, inradius: np.ndarray, edges: np.ndarray,
                       tree: shapely.STRtree, tol: float) -> np.ndarray:
    """(C,) whether the centroid segment u→v of each pair properly crosses an edge of ∂W, both ways by
    more than ``tol``, where both centroids lie deeper than 2·``tol`` in their regions. Then the edge
    enters the hull shrunk by ``tol`` for more than ``tol`` (distance to a convex set's boundary is
    concave, so the crossing point is as deep as the shallower centroid): the pair is not in the MVG."""
    c, e = tree.query(shapely.linestrings(np.stack([u, v], axis=1)))
    out = np.zeros(len(u), dtype=bool)
    if len(c) == 0:
        return out
    p, q = edges[e, 0], edges[e, 1]
    uv = v[c] - u[c]
    pq = q - p
    with np.errstate(divide="ignore", invalid="ignore"):
        d1 = cross(uv, p - u[c]) / np.linalg.norm(uv, axis=1)
        d2 = cross(uv, q - u[c]) / np.linalg.norm(uv, axis=1)
        d3 = cross(pq, u[c] - p) / np.linalg.norm(pq, axis=1)
        d4 = cross(pq, v[c] - p) / np.linalg.norm(pq, axis=1)
    proper = (d1 * d2 < 0) & (d3 * d4 < 0) & (np.minimum(np.abs(d1), np.abs(d2)) > tol) & (np.minimum(np.abs(d3), np.abs(d4)) > tol)
    proper &= inradius[c] > 2 * tol
    out[c[proper]] = True
    return out


def _pair_hulls(A: np.ndarray, B: np.ndarray, A_nbr: np.ndarray, B_nbr: np.ndarray, tol: float):
    """Half-planes of conv(A ∪ B) for convex ccw polygons A, B (C, K, 2), padded by repeating a vertex;
    ``A_nbr``, ``B_nbr`` (C, K, 2, 2): each vertex's previous and next vertex on its ring.

    Rows: A's edges that keep every vertex of B on their left (within ``tol``·1e-3), the same of B's,
    and the two bridges: the first pair (a, b) with both polygons on the left of a→b, and of b→a
    (checked at the neighbours of a and of b only, which suffices for convex polygons). For regions
    with disjoint interiors the hull's boundary is a chain of A, a bridge, a chain of B and a bridge,
    so these rows are its facets' lines (more rows on the same lines change nothing).
    → a, b (C, 2K+2, 2) row lines a→b with the hull on the left, valid (C, 2K+2), ok (C,) both bridges found.
    """
    eps = 1e-3 * tol
    C, K, _ = A.shape
    rows_a, rows_b, valid = [], [], []
    for X, Y in ((A, B), (B, A)):  # X's edges that keep Y on their left
        X1 = np.roll(X, -1, axis=1)
        d = X1 - X
        ln = np.linalg.norm(d, axis=-1)
        side = cross(d[:, :, None, :], Y[:, None, :, :] - X[:, :, None, :])  # (C, K, K)
        rows_a.append(X)
        rows_b.append(X1)
        valid.append((ln > eps) & (side >= -eps * ln[..., None]).all(axis=-1))
    ok = np.ones(C, dtype=bool)
    for X, Y, Xn, Yn in ((A, B, A_nbr, B_nbr), (B, A, B_nbr, A_nbr)):  # the bridge x_p → y_q, K² candidates
        x = X[:, :, None, :]  # (C, K, 1, 2)
        d = Y[:, None, :, :] - x  # (C, K, K, 2)
        ln = np.linalg.norm(d, axis=-1)
        lim = -eps * ln
        good = ln > eps
        for w in (Xn[:, :, None, 0], Xn[:, :, None, 1], Yn[:, None, :, 0], Yn[:, None, :, 1]):
            good &= cross(d, w - x) >= lim
        good = good.reshape(C, K * K)
        first = np.argmax(good, axis=1)
        found = good[np.arange(C), first]
        ok &= found
        rows_a.append(X[np.arange(C), first // K][:, None])
        rows_b.append(Y[np.arange(C), first % K][:, None])
        valid.append(found[:, None])
    return np.concatenate(rows_a, axis=1), np.concatenate(rows_b, axis=1), np.concatenate(valid, axis=1), ok


def _clip_enters(a: np.ndarray, b: np.ndarray, valid: np.ndarray, owner: np.ndarray, segs: np.ndarray,
                 tol: float, count: int) -> np.ndarray:
    """Cyrus–Beck: whether, for each convex polygon given by half-plane rows a→b (inside on the left,
    (H, M, 2), ``valid`` (H, M)), some segment ``segs[k]`` (C, 2, 2) of it (``owner[k]``) runs inside
    the polygon shrunk by ``tol`` for more than ``tol``. Returns (count,) bool."""
    out = np.zeros(count, dtype=bool)
    ab = b - a
    ln = np.linalg.norm(ab, axis=-1)
    ln = np.where(valid & (ln > 0), ln, 1.0)
    for s in range(0, len(owner), 200_000):
        h, p, q = owner[s : s + 200_000], segs[s : s + 200_000, 0], segs[s : s + 200_000, 1]
        # signed distance inside each row's line, at both segment ends: (C, M)
        f0 = cross(ab[h], p[:, None, :] - a[h]) / ln[h] - tol
        f1 = cross(ab[h], q[:, None, :] - a[h]) / ln[h] - tol
        df = f1 - f0
        with np.errstate(divide="ignore", invalid="ignore"):
            root = -f0 / df
        v = valid[h]
        lo = np.where(v & (df > 0), root, -np.inf)  # f rises: feasible for s >= root
        hi = np.where(v & (df < 0), root, np.inf)  # f falls: feasible for s <= root
        never = (v & (np.abs(df) <= 0) & (f0 < 0)).any(axis=1)
        s_lo = np.maximum(lo.max(axis=1), 0.0)
        s_hi = np.minimum(hi.min(axis=1), 1.0)
        enters = ~never & ((s_hi - s_lo) * np.linalg.norm(q - p, axis=1) > tol)
        np.logical_or.at(out, h[enters], True)
    return out


def hulls_entered_by_edges(hulls: np.ndarray, edges: np.ndarray, tol_len: float,
                           tree: shapely.STRtree | None = None) -> np.ndarray:
    """For convex polygons ``hulls`` (H,) (shapely), whether some segment of ``edges`` (E, 2, 2) meets
    their interior shrunk by ``tol_len``. ``tree``: an STR-tree of ``edges`` as linestrings, when the
    caller has one. Returns (H,) bool."""
    if tree is None:
        tree = shapely.STRtree(shapely.linestrings(edges))
    h_idx, e_idx = tree.query(hulls, predicate="intersects")
    if len(h_idx) == 0:
        return np.zeros(len(hulls), dtype=bool)
    # padded hull vertices (H, K+1, 2), each ring made ccw, and a mask of real hull edges
    hulls = shapely.orient_polygons(hulls) if hasattr(shapely, "orient_polygons") else np.array(
        [orient(h) for h in hulls], dtype=object)
    xy, ring_of = shapely.get_coordinates(shapely.get_exterior_ring(hulls), return_index=True)
    counts = np.bincount(ring_of, minlength=len(hulls))  # closed rings: first point repeated
    K = int(counts.max()) - 1
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    pad = np.zeros((len(hulls), K + 1, 2))
    pad[ring_of, np.arange(len(xy)) - starts[ring_of]] = xy
    valid = np.arange(K)[None, :] < (counts - 1)[:, None]
    return _clip_enters(pad[:, :-1], pad[:, 1:], valid, h_idx, edges[e_idx], tol_len, len(hulls))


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
