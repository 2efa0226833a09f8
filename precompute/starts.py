"""Start configurations that pass the thesis' eq. 3.1 test, and the test itself (definitions §2).

Eq. 3.1 (thesis §3.5): for the pursuer's region R_j the escapable regions are the R with
(R_j, R) ∉ MVG, and the prevention regions of such an R are the R' with (R', R) ∈ MVG. The pursuer
prevents every immediate escape while, for every escapable R,

    d(E, R) ≥ d(P, R') · Ve / Vp    for some prevention region R' of R,

so the evader **can escape at once** when some escapable R has d(E, R)/Ve < min_{R'} d(P, R')/Vp.
Distances are geodesic (inside W) from a point to a closed region: 0 inside it, otherwise the
geodesic distance to its boundary.

Choices (each also stated where it is applied):

* choice: **P on a shared edge.** When P lies in several (closed) regions, the escapable regions are
  those MVG-adjacent to *none* of them. This is what P geometrically guarantees: every point of every
  region adjacent to any region containing P is seen from P (int(conv(R_j ∪ R)) ⊂ W and P ∈ R_j), so
  such an R is no escape target. It is the same convention as definitions.md's ground-truth surveillance ("some
  region containing P"), and it is the reading most favourable to the pursuer: it flags an escape only
  if every single-region reading ``R_j ∋ P`` flags one (the escapable set is the intersection of the
  single-region sets, and the condition on an escapable R does not depend on j). The thesis itself
  writes configurations ⟨E_i, P_j⟩ with one region per player, so this only settles a measure-zero case.
* choice: **ties go to the pursuer.** The thesis' constraint is ``t_e ≥ t_pe`` (the pursuer prevents an
  escape when it arrives at the same time), so equality is *not* an escape. To make that hold in float64
  (the spike scenario of thesis Table 4.1 is an exact tie, t_e = t_pe = 2), each distance is given a
  slack of the map's length tolerance in the pursuer's favour: an escape needs
  ``(d(E, R) + tol) / Ve < (min d(P, R') − tol) / Vp``. This keeps the test monotone in Vp.
* E needs no choice: d(E, R) is a distance from a point, whatever region E is in. An E already inside an
  escapable region (surveillance already lost) escapes at once unless P is on a prevention region.

How the distances are computed (exactly, without sampling). For a point p outside a convex region R
let x0 be the Euclidean projection of p on R. The shortest path p → R either bends at a reflex vertex w
first, giving d(p, w) + d(w, R), or is a straight segment to the nearest point of R that p sees. Along
the part of ∂R facing p the Euclidean distance is unimodal with its minimum at x0, so the nearest
visible point is x0 itself (when p sees it) or an end of a visible stretch, where the segment from p
grazes a reflex vertex w — and then d(p, w) + d(w, R) is no longer. Hence

    d(p, R) = min( |p x0| if p sees x0,  min_w d(p, w) + d(w, R) ),

and the same formula with d(p, w) replaced by the reflex-to-reflex geodesic D gives d(w, R) (the path
from w leaves from its last bend w'); it is enough to take as d(p, w) the straight |p w| over the w that
p sees. Visibility tests are skipped where the MVG already answers them (a point of R_i sees every point
of R when (R_i, R) ∈ MVG) and where the bent route is no longer than |p x0| (a lower bound), so each
distance starts as a pair of bounds |p x0| ≤ d ≤ bent route, and :func:`escapes_at_once` decides most
pairs from the bounds, testing visibility only where a decision needs it. ``Geodesic.to_segments`` on
the regions' edges gives the same numbers (the tests compare them).

Only NumPy and shapely are used (never JAX); per-map tables are built once and cached per MapGeometry.
"""

from __future__ import annotations

import math
import weakref
from dataclasses import dataclass

import numpy as np
import shapely

from precompute.errors import PeJaxError
from precompute.geodesic import min_plus

#: Points processed per block in the (points × regions × edges) and (points × reflex × regions) arrays.
_CHUNK = 512
#: (E, P) pairs decided together by :func:`escapes_at_once` (its working arrays are pairs × regions).
_PAIR_BLOCK = 8192


class StartSamplingError(PeJaxError):
    """Not enough start pairs satisfying surveillance and eq. 3.1 were found within the allowed tries."""


# ----------------------------------------------------------------------------------------------
# per-geometry tables, built once


@dataclass
class _RegionTable:
    """Per-map data for region distances (built once per MapGeometry, see :func:`_table`)."""

    edge_a: np.ndarray  # (num_regions, max_edges, 2) region edges, padded by repeating the last edge
    edge_b: np.ndarray  # (num_regions, max_edges, 2)
    flat_a: np.ndarray  # (S, 2) all region edges, grouped by region
    flat_b: np.ndarray  # (S, 2)
    flat_start: np.ndarray  # (num_regions,) index of each region's first edge in flat_*
    mvg_f: np.ndarray  # (num_regions, num_regions) float32 MVG matrix (for BLAS boolean products)
    nb_idx: np.ndarray  # concatenated MVG neighbour lists (the prevention regions of each region)
    nb_start: np.ndarray  # (num_regions,) start of each region's list in nb_idx
    nb_len: np.ndarray  # (num_regions,) length of each region's list
    reflex_member_f: np.ndarray  # (num_reflex, num_regions) float32: region contains the reflex vertex
    reflex_to_region: np.ndarray  # (num_reflex, num_regions) geodesic d(w, R)
    tol: float  # the map's length tolerance
    boundary: object  # prepared boundary of W grown by the inside tolerance (see :func:`_visible`)


_TABLES: dict[int, tuple[weakref.ref, _RegionTable]] = {}


def _table(geom) -> _RegionTable:
    """The cached :class:`_RegionTable` of ``geom`` (keyed by identity, dropped when geom is freed)."""
    key = id(geom)
    hit = _TABLES.get(key)
    if hit is not None and hit[0]() is geom:
        return hit[1]
    table = _build_table(geom)
    try:
        ref = weakref.ref(geom, lambda _ref, key=key: _TABLES.pop(key, None))
    except TypeError:  # not weak-referenceable: no caching
        return table
    _TABLES[key] = (ref, table)
    return table


def _build_table(geom) -> _RegionTable:
    rings = [np.asarray(r.exterior.coords)[:-1] for r in geom.regions]
    nreg = len(rings)
    max_e = max(len(r) for r in rings)
    edge_a = np.empty((nreg, max_e, 2))
    edge_b = np.empty((nreg, max_e, 2))
    for i, r in enumerate(rings):
        a, b = r, np.roll(r, -1, axis=0)
        k = len(r)
        edge_a[i, :k], edge_b[i, :k] = a, b
        edge_a[i, k:], edge_b[i, k:] = a[-1], b[-1]
    flat_a = np.concatenate(rings)
    flat_b = np.concatenate([np.roll(r, -1, axis=0) for r in rings])
    flat_start = np.concatenate([[0], np.cumsum([len(r) for r in rings])[:-1]]).astype(np.intp)
    mvg = geom.mvg_mat
    nbs = [np.flatnonzero(mvg[r]) for r in range(nreg)]  # never empty: the diagonal is true
    nb_idx = np.concatenate(nbs)
    nb_start = np.concatenate([[0], np.cumsum([len(x) for x in nbs])[:-1]]).astype(np.intp)
    boundary = geom.geodesic.grown.boundary
    shapely.prepare(boundary)
    xy = geom.geodesic.xy
    nrx = len(xy)
    reflex_member = _membership(geom, xy) if nrx else np.zeros((0, nreg), dtype=bool)
    table = _RegionTable(
        edge_a=edge_a, edge_b=edge_b, flat_a=flat_a, flat_b=flat_b, flat_start=flat_start,
        mvg_f=mvg.astype(np.float32), nb_idx=nb_idx, nb_start=nb_start,
        nb_len=np.array([len(x) for x in nbs], dtype=np.intp),
        reflex_member_f=reflex_member.astype(np.float32), reflex_to_region=np.zeros((nrx, nreg)),
        tol=float(geom.spec.tol.length), boundary=boundary,
    )
    if nrx:
        # d(w, R) = min_w' D[w, w'] + direct(w', R), direct = |w' x0(w')| where w' sees x0, else inf
        eu = _euclid_to_regions(xy, table)
        direct = np.where(reflex_member, 0.0, eu)
        sees = _bool_product(reflex_member, table.mvg_f)
        wi, ri = np.nonzero(~reflex_member & ~sees)
        if len(wi):
            vis = _visible(boundary, xy[wi], _projections(xy[wi], ri, table))
            direct[wi[~vis], ri[~vis]] = np.inf
        # in blocks of rows: at once, office256's (R, R, N) temporary was 1.8 GB (README, "Scale")
        table.reflex_to_region = min_plus(geom.geodesic.D, direct)
    return table


# ----------------------------------------------------------------------------------------------
# building blocks


def _visible(boundary, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Whether segments a[k]→b[k] lie in W, for start points a[k] in W. (K, 2), (K, 2) → (K,) bool.

    Same answer as ``Geodesic.visible`` (covered by W grown by the inside tolerance): a segment that
    starts inside the grown W lies in it iff it does not meet its boundary. A prepared-boundary
    ``intersects`` is several times faster than ``covers`` on the polygon.
    """
    if not len(a):
        return np.zeros(0, dtype=bool)
    return ~shapely.intersects(boundary, shapely.linestrings(np.stack([a, b], axis=1)))


def _bool_product(a: np.ndarray, b_f32: np.ndarray) -> np.ndarray:
    """Boolean matrix product: out[i, j] = any_k a[i, k] & b[k, j]; b given as float32 0/1 (BLAS; exact
    for fewer than 2^24 terms)."""
    return (a.astype(np.float32) @ b_f32) > 0.5


def _membership(geom, pts: np.ndarray) -> np.ndarray:
    """(n, num_regions) bool: which closed regions contain each point (``geom.regions_containing``)."""
    regs = geom.regions_containing(pts)
    m = np.zeros((len(pts), geom.num_regions), dtype=bool)
    lens = np.fromiter((len(r) for r in regs), dtype=np.int64, count=len(regs))
    if lens.sum():
        m[np.repeat(np.arange(len(pts)), lens), np.concatenate(regs)] = True
    return m


def _euclid_to_regions(pts: np.ndarray, table: _RegionTable) -> np.ndarray:
    """Euclidean distance from each point to each region's boundary (for a point outside a convex
    region, the distance to the region). (n, 2) → (n, num_regions)."""
    A, B = table.flat_a, table.flat_b
    ab = B - A
    L2 = np.maximum((ab * ab).sum(-1), 1e-300)
    out = np.empty((len(pts), len(table.flat_start)))
    for s in range(0, len(pts), _CHUNK):
        p = pts[s : s + _CHUNK]
        rx = p[:, None, 0] - A[None, :, 0]
        ry = p[:, None, 1] - A[None, :, 1]
        t = ((rx * ab[:, 0] + ry * ab[:, 1]) / L2).clip(0.0, 1.0)
        dx = rx - t * ab[:, 0]
        dy = ry - t * ab[:, 1]
        out[s : s + _CHUNK] = np.minimum.reduceat(dx * dx + dy * dy, table.flat_start, axis=1)
    return np.sqrt(out)


def _projections(pts: np.ndarray, regs: np.ndarray, table: _RegionTable) -> np.ndarray:
    """The point of region regs[k]'s boundary nearest to pts[k]. (K, 2), (K,) → (K, 2)."""
    a, b = table.edge_a[regs], table.edge_b[regs]  # (K, M, 2)
    ab = b - a
    L2 = np.maximum((ab * ab).sum(-1), 1e-300)
    t = (((pts[:, None] - a) * ab).sum(-1) / L2).clip(0.0, 1.0)
    foot = a + t[..., None] * ab
    k = np.linalg.norm(pts[:, None] - foot, axis=-1).argmin(axis=1)
    return foot[np.arange(len(pts)), k]


def _grouped_min(rows: np.ndarray, vals: np.ndarray, n: int) -> np.ndarray:
    """out[k] = min of vals[i] over i with rows[i] == k (rows sorted), inf for empty groups."""
    out = np.full((n, vals.shape[1]), np.inf)
    if len(rows):
        first = np.flatnonzero(np.r_[True, rows[1:] != rows[:-1]])
        out[rows[first]] = np.minimum.reduceat(vals, first, axis=0)
    return out


@dataclass
class _Bounds:
    """Distances from points to every region, as bounds lb ≤ d ≤ ub that :meth:`refine` makes exact.

    lb is |p x0| (Euclidean), ub the bent route min_w d(p, w) + d(w, R) or |p x0| where the MVG says p
    sees R; ``todo`` marks the entries where they differ, i.e. where one visibility test of p → x0
    decides between them (the module docstring says why that is exact)."""

    pts: np.ndarray
    member: np.ndarray  # (n, R) bool
    lb: np.ndarray  # (n, R)
    ub: np.ndarray  # (n, R)
    todo: np.ndarray  # (n, R) bool

    def refine(self, table: _RegionTable, mask: np.ndarray | None = None) -> None:
        """Make the entries under ``mask`` (all when None) exact."""
        sel = self.todo if mask is None else self.todo & mask
        pi, ri = np.nonzero(sel)
        if not len(pi):
            return
        vis = _visible(table.boundary, self.pts[pi], _projections(self.pts[pi], ri, table))
        self.ub[pi[vis], ri[vis]] = self.lb[pi[vis], ri[vis]]
        self.lb[pi[~vis], ri[~vis]] = self.ub[pi[~vis], ri[~vis]]
        self.todo[pi, ri] = False

    def refine_pairs(self, table: _RegionTable, k: np.ndarray, r: np.ndarray) -> None:
        """Make the entries (k[i], r[i]) exact."""
        sel = self.todo[k, r]
        if not sel.any():
            return
        key = np.unique(k[sel] * self.todo.shape[1] + r[sel])
        pi, ri = np.divmod(key, self.todo.shape[1])
        vis = _visible(table.boundary, self.pts[pi], _projections(self.pts[pi], ri, table))
        self.ub[pi[vis], ri[vis]] = self.lb[pi[vis], ri[vis]]
        self.lb[pi[~vis], ri[~vis]] = self.ub[pi[~vis], ri[~vis]]
        self.todo[pi, ri] = False


def _lower(pts: np.ndarray, member: np.ndarray, table: _RegionTable) -> np.ndarray:
    """The lower bound |p x0| of d(p, R) (0 inside R). (n, 2) → (n, num_regions)."""
    eu = _euclid_to_regions(pts, table)
    eu[member] = 0.0
    return eu


def _bounds(geom, pts: np.ndarray, member: np.ndarray, table: _RegionTable, eu: np.ndarray | None = None) -> _Bounds:
    n, nreg = len(pts), geom.num_regions
    sees = _bool_product(member, table.mvg_f)  # p sees every point of R
    eu = _lower(pts, member, table) if eu is None else eu.copy()
    via = np.full((n, nreg), np.inf)
    xy = geom.geodesic.xy
    if len(xy):
        D = geom.geodesic.D
        dpw = np.linalg.norm(pts[:, None] - xy[None], axis=-1)  # (n, W)
        sc = _bool_product(sees, table.reflex_member_f.T)  # w in a region p sees: visible
        # a vertex w matters as a first bend only if |p w| beats the route through a vertex p is
        # known to see (triangle inequality of D and d(·, R)), so only those get a visibility test
        k1, w1 = np.nonzero(sc)
        ub_w = _grouped_min(k1, dpw[k1, w1][:, None] + D[w1], n)
        pi, wi = np.nonzero(~sc & (dpw < ub_w))
        vis = _visible(table.boundary, pts[pi], xy[wi])
        seen = sc.copy()
        seen[pi[vis], wi[vis]] = True
        k2, w2 = np.nonzero(seen)  # sorted by point
        for s in range(0, len(k2), 8 * _CHUNK):
            kk, ww = k2[s : s + 8 * _CHUNK], w2[s : s + 8 * _CHUNK]
            part = _grouped_min(kk - kk[0], dpw[kk, ww][:, None] + table.reflex_to_region[ww], kk[-1] - kk[0] + 1)
            via[kk[0] : kk[-1] + 1] = np.minimum(via[kk[0] : kk[-1] + 1], part)
    exact = sees | member | (eu >= via)
    ub = np.where(sees | member, eu, via)
    lb = np.where(exact, ub, eu)
    return _Bounds(pts=pts, member=member, lb=lb, ub=ub, todo=~exact)


def _prevention_min(table: _RegionTable, dP: np.ndarray) -> np.ndarray:
    """out[k, R] = min over the prevention regions R' of R (R' ~ R in the MVG) of dP[k, R']."""
    out = np.empty_like(dP)
    step = max(1, (1 << 22) // max(1, len(table.nb_idx)))
    for s in range(0, len(dP), step):
        out[s : s + step] = np.minimum.reduceat(dP[s : s + step][:, table.nb_idx], table.nb_start, axis=1)
    return out


def distances_to_regions(geom, pts, member: np.ndarray | None = None) -> np.ndarray:
    """Geodesic distance from each point to each closed region of ``geom`` (0 inside it).

    (n, 2) → (n, num_regions). ``member`` is the (n, num_regions) containment matrix when the caller
    has it. Exact (see the module docstring); points must lie in W.
    """
    pts = np.atleast_2d(np.asarray(pts, dtype=np.float64))
    table = _table(geom)
    if member is None:
        member = _membership(geom, pts)
    b = _bounds(geom, pts, member, table)
    b.refine(table)
    return b.ub


def prevention_distances(geom, pts, member: np.ndarray | None = None, d: np.ndarray | None = None) -> np.ndarray:
    """d(x, Prev(R)) for each point and region: min over the regions R' MVG-adjacent to R (R included)
    of d(x, R') (docs/step.md "The eq. 3.1 guard"). ``d`` is :func:`distances_to_regions` of the points
    when the caller has it. (n, 2) → (n, num_regions)."""
    pts = np.atleast_2d(np.asarray(pts, dtype=np.float64))
    if d is None:
        d = distances_to_regions(geom, pts, member)
    return _prevention_min(_table(geom), d)


def escapable_regions(geom, pts, member: np.ndarray | None = None) -> np.ndarray:
    """(n, num_regions) bool: the regions MVG-adjacent to no region containing each point (the
    escapable regions of a pursuer there; see the module docstring's choice)."""
    pts = np.atleast_2d(np.asarray(pts, dtype=np.float64))
    if member is None:
        member = _membership(geom, pts)
    return ~_bool_product(member, _table(geom).mvg_f)


def guard_slacks(geom, E, P, vp, ve) -> np.ndarray:
    """The eq. 3.1 guard slack of each pursuer point P[k] against the evader E (one point, or one per
    P): min over the escapable regions R of P[k] of d(E, R)·vp/ve − d(P[k], Prev(R)), +inf where
    nothing is escapable (docs/step.md "The eq. 3.1 guard"). A length; equal to
    ``−vp · eq31_margin(geom, E, P, vp, ve)`` (the same distances, grouped per pursuer point).
    (2,) or (n, 2), (n, 2) → (n,)."""
    P = _points("P", P)
    E = _points("E", E)
    vp, ve = _check_speeds(vp, ve)
    if len(E) not in (1, len(P)):
        raise PeJaxError(f"E must be one point or one per P, got {len(E)} for {len(P)}")
    if not len(P):
        return np.zeros(0)
    mP = _membership(geom, P)
    dE = distances_to_regions(geom, E)
    dPrev = prevention_distances(geom, P, mP)
    esc = escapable_regions(geom, P, mP)
    return np.where(esc, dE * (vp / ve) - dPrev, np.inf).min(axis=1)


def region_first_point(geom, x, region: int, tol: float) -> np.ndarray | None:
    """The first point f of the geodesic from x to the closed region ``region`` (docs/step.md, the
    adversary's region dash): when x lies in the region already (within the inside tolerance, as
    ``regions_containing``; on its boundary, else it would have escaped), the vertex average of the
    region's ring, an interior point, so that the dash enters the interior and the escape happens; else, with x0 the Euclidean closest point of the region to x and w over
    the reflex vertices visible from x and farther than ``tol`` from it, x0 if x sees x0 (a region
    of x is MVG-adjacent to the region, or the segment x–x0 lies in W) and |x x0| ≤ min_w (|x w| +
    d(w, R)) + tol, else the w of least |x w| + d(w, R) (lowest index on exact ties). None when
    there is no first point (impossible in a connected W)."""
    x = np.asarray(x, dtype=np.float64).reshape(2)
    r = int(region)
    table = _table(geom)
    member = _membership(geom, x[None])[0]
    if member[r]:
        return np.asarray(geom.regions[r].exterior.coords)[:-1].mean(axis=0)
    x0 = _projections(x[None], np.array([r]), table)[0]
    geo = geom.geodesic
    if len(geo.xy):
        direct = geo.to_reflex_direct(x[None])[0]
        direct = np.where(np.linalg.norm(geo.xy - x, axis=1) <= tol, np.inf, direct)
        total = direct + table.reflex_to_region[:, r]
    else:
        total = np.zeros(0)
    best = float(total.min()) if len(total) else math.inf
    sees = bool(geom.mvg_mat[np.flatnonzero(member), r].any()) or bool(geo.visible(x, x0)[0])
    if sees and float(np.linalg.norm(x0 - x)) <= best + tol:
        return x0
    if not math.isfinite(best):
        return None
    return geo.xy[int(np.argmin(total))].copy()


def _check_speeds(vp, ve) -> tuple[float, float]:
    vp, ve = float(vp), float(ve)
    for name, v in (("vp", vp), ("ve", ve)):
        if not (math.isfinite(v) and v > 0):
            raise PeJaxError(f"{name} must be a positive finite speed, got {v}")
    return vp, ve


def _points(name: str, x) -> np.ndarray:
    a = np.asarray(x, dtype=np.float64)
    if a.ndim == 1:
        a = a[None]
    if a.ndim != 2 or a.shape[1] != 2:
        raise PeJaxError(f"{name} must have shape (n, 2), got {np.shape(x)}")
    return a


def _setup(geom, E, P, vp, ve):
    E, P = _points("E", E), _points("P", P)
    vp, ve = _check_speeds(vp, ve)
    if len(E) != len(P):
        raise PeJaxError(f"E and P must hold the same number of points, got {len(E)} and {len(P)}")
    table = _table(geom)
    mE, mP = _membership(geom, E), _membership(geom, P)
    outside = ~mE.any(axis=1) | ~mP.any(axis=1)
    if outside.any():
        k = int(np.flatnonzero(outside)[0])
        raise PeJaxError(
            f"{int(outside.sum())} of {len(E)} (E, P) pairs have a point outside the map W "
            f"(first: E={E[k].tolist()}, P={P[k].tolist()})"
        )
    # choice: escapable = MVG-adjacent to no region containing P (the pursuer-favourable reading)
    escapable = ~_bool_product(mP, table.mvg_f)  # (n, R)
    return E, P, vp, ve, table, mE, mP, escapable


# ----------------------------------------------------------------------------------------------
# eq. 3.1


def eq31_margin(geom, E, P, vp, ve) -> np.ndarray:
    """The evader's best immediate advantage: max over escapable regions R (for the regions containing
    P) of ``t_pe(R) − t_e(R)``, with t_e = d(E, R)/Ve and t_pe = min over prevention regions R' of
    d(P, R')/Vp; −inf where nothing is escapable. (n, 2), (n, 2) → (n,) float, in time units.
    :func:`escapes_at_once` is ``margin > tol · (1/Ve + 1/Vp)`` (tol the map's length tolerance).

    choice: P in several regions → escapable means MVG-adjacent to none of them (see module docstring).
    """
    E, P, vp, ve, table, mE, mP, escapable = _setup(geom, E, P, vp, ve)
    if not len(E):
        return np.zeros(0)
    dE = distances_to_regions(geom, E, mE)
    dP = distances_to_regions(geom, P, mP)
    margin = np.where(escapable, _prevention_min(table, dP) / vp - dE / ve, -np.inf)
    return margin.max(axis=1)


def escapes_at_once(geom, E, P, vp, ve) -> np.ndarray:
    """Eq. 3.1: whether the evader at E[k] can escape at once from the pursuer at P[k].

    True where some escapable region R of the pursuer's region(s) has d(E, R)/Ve < min over the
    prevention regions R' of R of d(P, R')/Vp (geodesic distances to closed regions, 0 inside).
    (n, 2), (n, 2), speeds → (n,) bool. Raises :class:`PeJaxError` for points outside W or bad speeds.

    choice: when P lies in several closed regions (on a shared edge), the escapable regions are those
    MVG-adjacent to none of them — what P really sees, definitions.md's surveillance convention, and the reading
    most favourable to the pursuer (an escape here is an escape for every single region containing P).
    This is also the more faithful reading of thesis eq. 3.1, which is stated for a pursuer in one region
    R_j: every region adjacent to any region containing P is seen from P, so none of them is escapable.
    choice: ties go to the pursuer (the thesis' constraint is t_e ≥ t_pe): an escape needs
    (d(E, R) + tol)/Ve < (d(P, R') − tol)/Vp with tol the map's length tolerance, so the exact tie of
    thesis Table 4.1 (t_e = t_pe = 2) is no escape, and the answer is monotone in Vp.

    Exactly :func:`eq31_margin` ``> tol · (1/Ve + 1/Vp)``, but faster: pairs are decided from cheap bounds
    on the distances where they suffice, candidate regions are tried most promising first, and only the
    distances a decision needs are made exact.
    """
    E, P, vp, ve, table, mE, mP, escapable = _setup(geom, E, P, vp, ve)
    return _escapes(geom, table, E, P, mE, mP, escapable, vp, ve)


def _pair_neighbours(table: _RegionTable, k: np.ndarray, r: np.ndarray):
    """Flattened (row, prevention region) pairs for the pairs (k[i], r[i]), and each pair's offset."""
    deg = table.nb_len[r]
    first = np.cumsum(deg) - deg
    rows = np.repeat(k, deg)
    pos = np.arange(int(deg.sum())) - np.repeat(first, deg) + np.repeat(table.nb_start[r], deg)
    return rows, table.nb_idx[pos], first


def _prevention_min_pairs(table: _RegionTable, X: np.ndarray, k: np.ndarray, r: np.ndarray) -> np.ndarray:
    """min over the prevention regions R' of r[i] of X[k[i], R']. → (len(k),)."""
    if not len(k):
        return np.zeros(0)
    rows, cols, first = _pair_neighbours(table, k, r)
    return np.minimum.reduceat(X[rows, cols], first)


def _first_success(cand: np.ndarray, score: np.ndarray, test, rows: np.ndarray) -> np.ndarray:
    """For each row in ``rows``, whether ``test(k, r)`` holds for some candidate column r of
    ``cand[k]``; candidates are tried in decreasing ``score``, a few per row and round (a row stops at
    its first success). → (len(rows),) bool."""
    out = np.zeros(len(rows), dtype=bool)
    if not len(rows):
        return out
    c = cand[rows]
    sc = np.where(c, score[rows], -np.inf)
    order = np.argsort(-sc, axis=1, kind="stable")
    count = c.sum(axis=1)
    active = np.flatnonzero(count > 0)
    j, m = 0, 2
    while len(active):
        cols = order[active, j : j + m]  # (a, m)
        valid = (j + np.arange(cols.shape[1]))[None, :] < count[active, None]
        ai, ci = np.nonzero(valid)
        ok = test(rows[active[ai]], cols[ai, ci])
        hit = np.zeros(len(active), dtype=bool)
        hit[ai[ok]] = True
        out[active[hit]] = True
        j += m
        m *= 2
        active = active[~hit & (count[active] > j)]
    return out


def _escapes(geom, table, E, P, mE, mP, escapable, vp, ve) -> np.ndarray:
    n = len(E)
    if n > _PAIR_BLOCK:  # bound the (pairs × regions) working arrays
        return np.concatenate([
            _escapes(geom, table, E[s : s + _PAIR_BLOCK], P[s : s + _PAIR_BLOCK], mE[s : s + _PAIR_BLOCK],
                     mP[s : s + _PAIR_BLOCK], escapable[s : s + _PAIR_BLOCK], vp, ve)
            for s in range(0, n, _PAIR_BLOCK)
        ])
    out = np.zeros(n, dtype=bool)
    if not n:
        return out
    tol = table.tol
    bE = _bounds(geom, E, mE, table)
    lbP = _lower(P, mP, table)  # enough for step 1; the full bounds of P only for the rows left

    def t_e(d):
        return (d + tol) / ve

    def t_pe(d):
        return (d - tol) / vp

    # 1. certain escapes: the evader's longest possible time beats the pursuer's shortest possible one
    #    (R itself is one of its prevention regions, so t_pe(lb d(P, R)) bounds the test from above)
    cand = escapable & (t_e(bE.ub) < t_pe(lbP))
    score = t_pe(lbP) - t_e(bE.ub)

    def sure(k, r):
        return t_e(bE.ub[k, r]) < t_pe(_prevention_min_pairs(table, lbP, k, r))

    out[:] = _first_success(cand, score, sure, np.arange(n))
    rest = np.flatnonzero(~out)
    if not len(rest):
        return out
    # 2. the rest, exactly, over the regions that an escape might go to
    bP = _bounds(geom, P[rest], mP[rest], table, eu=lbP[rest])
    bE = _Bounds(E[rest], mE[rest], bE.lb[rest], bE.ub[rest], bE.todo[rest])
    escapable = escapable[rest]
    cand = escapable & (t_e(bE.lb) < t_pe(bP.ub))
    score = t_pe(bP.ub) - t_e(bE.lb)

    def exact(k, r):
        maybe = t_e(bE.lb[k, r]) < t_pe(_prevention_min_pairs(table, bP.ub, k, r))
        k, r = k[maybe], r[maybe]
        bE.refine_pairs(table, k, r)
        rows, cols, _ = _pair_neighbours(table, k, r)
        bP.refine_pairs(table, rows, cols)
        ok = np.zeros(len(maybe), dtype=bool)
        ok[maybe] = t_e(bE.ub[k, r]) < t_pe(_prevention_min_pairs(table, bP.ub, k, r))
        return ok

    out[rest] = _first_success(cand, score, exact, np.arange(len(rest)))
    return out


# ----------------------------------------------------------------------------------------------
# sampling


def eq31_starts(geom, n: int, vp, ve, rng=None, max_tries: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """``n`` start pairs (E, P), each point uniform in W, such that surveillance holds
    (``geom.surveillance_holds_many``: some region containing P is MVG-adjacent to some region containing
    E; computed here in one matrix product) and the evader cannot escape at once (not
    :func:`escapes_at_once`).

    Points are drawn uniformly from W's bounding box and kept when ``shapely.contains_xy(W, ·)``; the
    pairs are independent draws conditioned on the two tests (rejection sampling), in acceptance order.
    ``rng`` is a ``numpy.random.Generator`` or a seed. ``max_tries`` caps the number of candidate pairs
    drawn from the bounding box (default ``max(100_000, 1000 * n)``); if fewer than ``n`` pairs pass by
    then, :class:`StartSamplingError` (a :class:`PeJaxError`) says how many did and why.
    Returns E, P, each (n, 2) float64.
    """
    n = int(n)
    if n < 0:
        raise PeJaxError(f"n must be non-negative, got {n}")
    vp, ve = _check_speeds(vp, ve)
    rng = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
    if max_tries is None:
        max_tries = max(100_000, 1000 * n)
    max_tries = int(max_tries)
    table = _table(geom)
    W = geom.spec.polygon
    lo = np.array(W.bounds[:2], dtype=np.float64)
    hi = np.array(W.bounds[2:], dtype=np.float64)
    E_out, P_out = [], []
    found = tried = inside_pairs = watched = 0
    while found < n and tried < max_tries:
        # batch size from the acceptance rate so far (at least 1024, at most 2^17 pairs)
        rate = (found + 1) / (tried + 1) if tried else 0.05
        batch = int(np.clip(1.3 * (n - found) / rate, 1024, 1 << 17))
        batch = min(batch, max_tries - tried)
        tried += batch
        E = rng.uniform(lo, hi, size=(batch, 2))
        P = rng.uniform(lo, hi, size=(batch, 2))
        ok = shapely.contains_xy(W, E[:, 0], E[:, 1]) & shapely.contains_xy(W, P[:, 0], P[:, 1])
        E, P = E[ok], P[ok]
        inside_pairs += len(E)
        if not len(E):
            continue
        mE, mP = _membership(geom, E), _membership(geom, P)
        seen_P = _bool_product(mP, table.mvg_f)  # regions seen by a region containing P
        seen = (seen_P & mE).any(axis=1)  # = geom.surveillance_holds_many(E, P), vectorised
        E, P, mE, mP, seen_P = E[seen], P[seen], mE[seen], mP[seen], seen_P[seen]
        watched += len(E)
        if not len(E):
            continue
        keep = ~_escapes(geom, table, E, P, mE, mP, ~seen_P, vp, ve)
        E_out.append(E[keep])
        P_out.append(P[keep])
        found += int(keep.sum())
    if found < n:
        raise StartSamplingError(
            f"eq31_starts on map '{geom.spec.name}' (Vp={vp:g}, Ve={ve:g}): found {found} of {n} start pairs "
            f"in {tried} tries ({inside_pairs} with both points in W, {watched} of those under surveillance, "
            f"{found} of those with no immediate eq. 3.1 escape); raise max_tries or the pursuer's speed"
        )
    E = np.concatenate(E_out)[:n] if E_out else np.zeros((0, 2))
    P = np.concatenate(P_out)[:n] if P_out else np.zeros((0, 2))
    return E, P


def random_starts(geom, n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """n (E, P) pairs uniform in W with surveillance holding at t = 0. → (n, 2), (n, 2)"""
    poly = geom.spec.polygon
    xmin, ymin, xmax, ymax = poly.bounds
    E, P = np.empty((0, 2)), np.empty((0, 2))
    for _ in range(1000):
        m = max(4 * (n - len(E)), 64)
        e = rng.uniform([xmin, ymin], [xmax, ymax], size=(m, 2))
        p = rng.uniform([xmin, ymin], [xmax, ymax], size=(m, 2))
        ok = shapely.contains_xy(poly, e[:, 0], e[:, 1]) & shapely.contains_xy(poly, p[:, 0], p[:, 1])
        e, p = e[ok], p[ok]
        keep = geom.surveillance_holds_many(e, p) if len(e) else np.zeros(0, dtype=bool)
        E, P = np.vstack([E, e[keep]]), np.vstack([P, p[keep]])
        if len(E) >= n:
            return E[:n], P[:n]
    raise PeJaxError(f"could not draw {n} start states with surveillance holding in '{geom.spec.name}'")
