"""Exact geodesic (shortest-path-inside-W) distances: point↔point with the path, and point↔segment.

Shortest paths in a polygon bend only at reflex vertices, so d(p, q) is |pq| when q is visible from p
and otherwise min over reflex u visible from p and w visible from q of |pu| + D[u, w] + |wq|, where D
holds the all-pairs shortest distances of the visibility graph among reflex vertices (Floyd–Warshall).
The batched functions take point arrays and return distance arrays, so callers never loop in Python.
"""

from __future__ import annotations

import numpy as np
import shapely

from precompute.geometry import ReflexVertex, grown_polygon, segments_inside
from precompute.mapio import MapSpec


#: Bytes of the (rows, K, J) temporary that :func:`min_plus` reduces at a time. At once, office256's
#: Geodesic.to_reflex of 4,612 ray samples made a 2.4 GB temporary (Ω's whole peak), and the start
#: table's reflex-to-region distances (precompute.starts) one of 1.8 GB (README, "Scale").
MIN_PLUS_BLOCK_BYTES = 64 * 2**20


def min_plus(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """min over k of A[i, k] + B[k, j], in blocks of rows (min and + are exact: the same values as
    at once). (P, K), (K, J) → (P, J)"""
    rows = max(1, MIN_PLUS_BLOCK_BYTES // max(1, A.shape[1] * B.shape[1] * A.itemsize))
    out = np.empty((A.shape[0], B.shape[1]), dtype=np.result_type(A, B))
    for i in range(0, A.shape[0], rows):
        out[i : i + rows] = (A[i : i + rows, :, None] + B[None]).min(axis=1)
    return out


class Geodesic:
    """Geodesic distances in one map. Built once; every query is vectorised over its points."""

    def __init__(self, spec: MapSpec, reflex: list[ReflexVertex], grown=None):
        self.spec = spec
        self.grown = grown if grown is not None else grown_polygon(spec)
        self.xy = np.array([v.xy for v in reflex]).reshape(-1, 2)  # (R, 2)
        n = len(self.xy)
        ii, jj = np.triu_indices(n, k=1)
        vis = np.zeros((n, n), dtype=bool)
        if len(ii):
            ok = segments_inside(spec, self.xy[ii], self.xy[jj], self.grown)
            vis[ii, jj] = ok
            vis[jj, ii] = ok
        np.fill_diagonal(vis, True)
        self.reflex_visible = vis  # (R, R)
        d = np.linalg.norm(self.xy[:, None] - self.xy[None], axis=-1)
        D = np.where(vis, d, np.inf)
        nxt = np.where(vis, np.arange(n)[None, :], -1)  # next hop from i towards j
        for k in range(n):
            via = D[:, k : k + 1] + D[k : k + 1, :]
            better = via < D
            D = np.where(better, via, D)
            nxt = np.where(better, nxt[:, k : k + 1], nxt)
        self.D = D  # (R, R) shortest distances between reflex vertices
        self.next_hop = nxt  # (R, R) the vertex after i on the shortest path i → j

    def __setstate__(self, state: dict) -> None:
        # An unpickled shapely geometry (the geometry cache) says it is prepared, yet tests about 3×
        # slower until it is prepared again (benchmarks/precompute_shortcuts.py cached-omega: office128,
        # 100,000 covers 1.35 s against 0.50; Ω from the cache 5.6 s against 1.9 from a built geometry).
        self.__dict__.update(state)
        shapely.destroy_prepared(self.grown)
        shapely.prepare(self.grown)

    # ------------------------------------------------------------------------------------------
    # building blocks

    def visible(self, p: np.ndarray, q: np.ndarray) -> np.ndarray:
        """Whether segments p[k]→q[k] lie in W. (K, 2), (K, 2) → (K,) bool."""
        p, q = np.atleast_2d(p), np.atleast_2d(q)
        return segments_inside(self.spec, p, q, self.grown)

    def to_reflex_direct(self, pts: np.ndarray) -> np.ndarray:
        """|p − u| where u is visible from p, else inf. (P, 2) → (P, R)."""
        P, R = len(pts), len(self.xy)
        if R == 0:
            return np.zeros((P, 0))
        a = np.repeat(pts, R, axis=0)
        b = np.tile(self.xy, (P, 1))
        vis = self.visible(a, b).reshape(P, R)
        d = np.linalg.norm(pts[:, None] - self.xy[None], axis=-1)
        return np.where(vis, d, np.inf)

    def to_reflex(self, pts, direct: np.ndarray | None = None) -> np.ndarray:
        """d(p, w) for every reflex vertex w. (P, 2) → (P, R); ``direct`` is ``to_reflex_direct(pts)``
        when the caller already has it."""
        pts = np.atleast_2d(np.asarray(pts, dtype=np.float64))
        if direct is None:
            direct = self.to_reflex_direct(pts)
        if direct.shape[1] == 0:
            return direct
        return min_plus(direct, self.D)

    # ------------------------------------------------------------------------------------------
    # point ↔ point

    def distances(self, P, Q) -> np.ndarray:
        """Geodesic distance matrix between point sets. (P, 2), (Q, 2) → (P, Q)."""
        P = np.atleast_2d(np.asarray(P, dtype=np.float64))
        Q = np.atleast_2d(np.asarray(Q, dtype=np.float64))
        nP, nQ = len(P), len(Q)
        vis = self.visible(np.repeat(P, nQ, axis=0), np.tile(Q, (nP, 1))).reshape(nP, nQ)
        out = np.linalg.norm(P[:, None] - Q[None], axis=-1)
        if (~vis).any() and len(self.xy):
            dP = self.to_reflex(P)  # (nP, R)
            dQ = self.to_reflex_direct(Q)  # (nQ, R)
            via = (dP[:, None, :] + dQ[None, :, :]).min(axis=-1)
            out = np.where(vis, out, via)
        elif (~vis).any():
            out = np.where(vis, out, np.inf)
        return out

    def distance(self, p, q) -> float:
        return float(self.distances(np.asarray(p)[None], np.asarray(q)[None])[0, 0])

    def path(self, p, q) -> tuple[float, np.ndarray]:
        """The shortest path p → q inside W: (length, (L, 2) points from p to q)."""
        p = np.asarray(p, dtype=np.float64)
        q = np.asarray(q, dtype=np.float64)
        if self.visible(p, q)[0]:
            return float(np.linalg.norm(q - p)), np.array([p, q])
        if len(self.xy) == 0:
            return float("inf"), np.empty((0, 2))
        dp = self.to_reflex_direct(p[None])[0]  # (R,)
        dq = self.to_reflex_direct(q[None])[0]
        total = dp[:, None] + self.D + dq[None, :]
        u, w = np.unravel_index(int(np.argmin(total)), total.shape)
        length = float(total[u, w])
        if not np.isfinite(length):
            return length, np.empty((0, 2))
        hops = [u]
        while hops[-1] != w:
            hops.append(int(self.next_hop[hops[-1], w]))
        return length, np.vstack([p, self.xy[hops], q])

    # ------------------------------------------------------------------------------------------
    # point ↔ segment

    def _visible_to_segments(self, src: np.ndarray, A: np.ndarray, B: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Straight-line distance from each source to the nearest point of each segment among the
        candidates {end a, end b, foot of the perpendicular} that it sees (inf if none).
        (P, 2), (S, 2), (S, 2) → distances (P, S), points (P, S, 2)."""
        ab = B - A
        L2 = np.maximum((ab * ab).sum(-1), 1e-300)
        t = (((src[:, None, :] - A[None]) * ab[None]).sum(-1) / L2).clip(0, 1)  # (P, S)
        foot = A[None] + t[..., None] * ab[None]
        cands = np.stack([np.broadcast_to(A, foot.shape), np.broadcast_to(B, foot.shape), foot], axis=2)  # (P, S, 3, 2)
        from_ = np.broadcast_to(src[:, None, None, :], cands.shape)
        vis = self.visible(from_.reshape(-1, 2), cands.reshape(-1, 2)).reshape(cands.shape[:-1])
        d = np.where(vis, np.linalg.norm(cands - from_, axis=-1), np.inf)
        k = d.argmin(axis=-1)
        return np.take_along_axis(d, k[..., None], axis=-1)[..., 0], np.take_along_axis(cands, k[..., None, None], axis=2)[:, :, 0]

    def to_segments(self, pts, seg_a, seg_b) -> tuple[np.ndarray, np.ndarray]:
        """d(p, segment) for every point and segment, with the nearest point of the segment.

        The nearest point x* of a segment is an end point or the foot of the perpendicular from the
        last bend w of the path (w ∈ {p} ∪ reflex vertices), so the distance is the minimum of
        d(p, w) + |w − x| over those candidates x visible from w. The reflex part is computed once
        for all points. (P, 2), (S, 2), (S, 2) → distances (P, S), nearest points (P, S, 2).
        """
        pts = np.atleast_2d(np.asarray(pts, dtype=np.float64))
        A = np.atleast_2d(np.asarray(seg_a, dtype=np.float64))
        B = np.atleast_2d(np.asarray(seg_b, dtype=np.float64))
        dist, near = self._visible_to_segments(pts, A, B)
        if len(self.xy):
            d_w, x_w = self._visible_to_segments(self.xy, A, B)  # (R, S)
            via = self.to_reflex(pts)[:, :, None] + d_w[None]  # (P, R, S)
            k = via.argmin(axis=1)  # (P, S)
            best = np.take_along_axis(via, k[:, None, :], axis=1)[:, 0]
            better = best < dist
            dist = np.where(better, best, dist)
            near = np.where(better[..., None], x_w[k, np.arange(len(A))[None, :]], near)
        return dist, near

    def reflex_to_segments(self, seg_a, seg_b) -> np.ndarray:
        """d(u, segment) for every reflex vertex u. (S, 2), (S, 2) → (R, S)."""
        A = np.atleast_2d(np.asarray(seg_a, dtype=np.float64))
        B = np.atleast_2d(np.asarray(seg_b, dtype=np.float64))
        d_w, _ = self._visible_to_segments(self.xy, A, B)
        return (self.D[:, :, None] + d_w[None]).min(axis=1)

    def to_segment(self, p, a, b) -> tuple[float, np.ndarray]:
        d, x = self.to_segments(np.asarray(p)[None], np.asarray(a)[None], np.asarray(b)[None])
        return float(d[0, 0]), x[0, 0]
