"""Start configurations that pass the thesis' eq. 3.1 test, and the test itself (DESIGN §2).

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
  such an R is no escape target. It is the same convention as DESIGN's ground-truth surveillance ("some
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
from w leaves from its last bend w'). Visibility tests are skipped where the MVG already answers them
(a point of R_i sees every point of R when (R_i, R) ∈ MVG) and where the bent route is no longer than
|p x0| (a lower bound). ``Geodesic.to_segments`` on the regions' edges gives the same numbers and is
what the tests compare against.
"""

from __future__ import annotations

import math
import weakref
from dataclasses import dataclass

import numpy as np
import shapely

from precompute.errors import PeJaxError

#: Points processed per block in the (points × regions × edges) and (points × reflex × regions) arrays.
_CHUNK = 512


class StartSamplingError(PeJaxError):
    """Not enough start pairs satisfying surveillance and eq. 3.1 were found within the allowed tries."""


# ----------------------------------------------------------------------------------------------
# per-geometry tables, built once


@dataclass
class _RegionTable:
    """Per-map data for region distances (built once per MapGeometry, see :func:`_table`)."""

    edge_a: np.ndarray  # (num_regions, max_edges, 2) region edges, padded by repeating the last edge
    edge_b: np.ndarray  # (num_regions, max_edges, 2)
    reflex_member: np.ndarray  # (num_reflex, num_regions) bool: region contains the reflex vertex
    reflex_sees: np.ndarray  # (num_reflex, num_regions) bool: some region at w is MVG-adjacent to R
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
    _TABLES[key] = (weakref.ref(geom, lambda _ref, key=key: _TABLES.pop(key, None)), table)
    return table


def _build_table(geom) -> _RegionTable:
    rings = [np.asarray(r.exterior.coords)[:-1] for r in geom.regions]
    max_e = max(len(r) for r in rings)
    nreg = len(rings)
    edge_a = np.empty((nreg, max_e, 2))
    edge_b = np.empty((nreg, max_e, 2))
    for i, r in enumerate(rings):
        a, b = r, np.roll(r, -1, axis=0)
        k = len(r)
        edge_a[i, :k], edge_b[i, :k] = a, b
        edge_a[i, k:], edge_b[i, k:] = a[-1], b[-1]
    tol = float(geom.spec.tol.length)
    boundary = geom.geodesic.grown.boundary
    shapely.prepare(boundary)
    nrx = geom.num_reflex
    reflex_member = np.zeros((nrx, nreg), dtype=bool)
    if nrx:
        xy = geom.geodesic.xy
        reflex_member = _membership(geom, xy)
        mvg = geom.mvg_mat
        reflex_sees = (reflex_member.astype(np.int32) @ mvg.astype(np.int32)) > 0
        # direct part: |w x0(w)| where w sees its projection on R, else inf
        eu, x0 = _euclid_to_regions(xy, edge_a, edge_b)
        direct = np.where(reflex_member, 0.0, eu)
        todo = ~reflex_member & ~reflex_sees
        wi, ri = np.nonzero(todo)
        if len(wi):
            vis = _visible(boundary, xy[wi], x0[wi, ri])
            direct[wi[~vis], ri[~vis]] = np.inf
        # d(w, R) = min_w' D[w, w'] + direct(w', R)
        reflex_to_region = (geom.geodesic.D[:, :, None] + direct[None]).min(axis=1)
    else:
        reflex_sees = reflex_member.copy()
        reflex_to_region = np.zeros((0, nreg))
    return _RegionTable(edge_a, edge_b, reflex_member, reflex_sees, reflex_to_region, tol, boundary)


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


def _membership(geom, pts: np.ndarray) -> np.ndarray:
    """(n, num_regions) bool: which closed regions contain each point (``geom.regions_containing``)."""
    regs = geom.regions_containing(pts)
    m = np.zeros((len(pts), geom.num_regions), dtype=bool)
    lens = np.fromiter((len(r) for r in regs), dtype=np.int64, count=len(regs))
    if lens.sum():
        m[np.repeat(np.arange(len(pts)), lens), np.concatenate(regs)] = True
    return m


def _euclid_to_regions(pts: np.ndarray, edge_a: np.ndarray, edge_b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Euclidean distance from each point to each region's boundary and the nearest boundary point
    (for a point outside a convex region: its projection on the region). → (n, R), (n, R, 2)."""
    ab = edge_b - edge_a  # (R, M, 2)
    L2 = np.maximum((ab * ab).sum(-1), 1e-300)  # (R, M)
    rel = pts[:, None, None, :] - edge_a[None]  # (n, R, M, 2)
    t = ((rel * ab[None]).sum(-1) / L2[None]).clip(0.0, 1.0)
    foot = edge_a[None] + t[..., None] * ab[None]
    d = np.linalg.norm(pts[:, None, None, :] - foot, axis=-1)  # (n, R, M)
    k = d.argmin(axis=-1)
    best = np.take_along_axis(d, k[..., None], axis=-1)[..., 0]
    near = np.take_along_axis(foot, k[..., None, None], axis=2)[:, :, 0]
    return best, near


def _to_reflex(geom, pts: np.ndarray, member: np.ndarray, table: _RegionTable) -> np.ndarray:
    """Geodesic d(p, w) for every reflex vertex w. (n, 2) → (n, num_reflex).

    Same as ``Geodesic.to_reflex``, with the visibility test skipped where the MVG implies it."""
    geod = geom.geodesic
    xy = geod.xy
    sees_reg = (member.astype(np.int32) @ geom.mvg_mat.astype(np.int32)) > 0  # (n, R) p sees all of R
    shortcut = (sees_reg.astype(np.int32) @ table.reflex_member.T.astype(np.int32)) > 0  # (n, W)
    d = np.linalg.norm(pts[:, None] - xy[None], axis=-1)
    pi, wi = np.nonzero(~shortcut)
    if len(pi):
        vis = _visible(table.boundary, pts[pi], xy[wi])
        d[pi[~vis], wi[~vis]] = np.inf
    return (d[:, :, None] + geod.D[None]).min(axis=1)


def distances_to_regions(geom, pts, member: np.ndarray | None = None) -> np.ndarray:
    """Geodesic distance from each point to each closed region of ``geom`` (0 inside it).

    (n, 2) → (n, num_regions). ``member`` is the (n, num_regions) containment matrix when the caller
    has it. Exact (see the module docstring); points must lie in W.
    """
    pts = np.atleast_2d(np.asarray(pts, dtype=np.float64))
    table = _table(geom)
    if member is None:
        member = _membership(geom, pts)
    out = np.empty((len(pts), geom.num_regions))
    for s in range(0, len(pts), _CHUNK):
        sl = slice(s, s + _CHUNK)
        out[sl] = _distances_block(geom, pts[sl], member[sl], table)
    return out


def _distances_block(geom, pts: np.ndarray, member: np.ndarray, table: _RegionTable) -> np.ndarray:
    eu, x0 = _euclid_to_regions(pts, table.edge_a, table.edge_b)
    sees = (member.astype(np.int32) @ geom.mvg_mat.astype(np.int32)) > 0  # p sees all of R
    if geom.num_reflex:
        dpw = _to_reflex(geom, pts, member, table)  # (n, W)
        via = (dpw[:, :, None] + table.reflex_to_region[None]).min(axis=1)  # (n, R)
    else:
        via = np.full(eu.shape, np.inf)
    d = np.where(sees, eu, via)
    # p might see its projection although the MVG does not say so: test only where that would help
    pi, ri = np.nonzero(~sees & (eu < via))
    if len(pi):
        vis = _visible(table.boundary, pts[pi], x0[pi, ri])
        d[pi[vis], ri[vis]] = eu[pi[vis], ri[vis]]
    d[member] = 0.0
    return d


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


# ----------------------------------------------------------------------------------------------
# eq. 3.1


def eq31_margin(geom, E, P, vp, ve) -> np.ndarray:
    """The evader's best immediate advantage: max over escapable regions R (for the regions containing
    P) of ``t_pe(R) − t_e(R)``, with t_e = d(E, R)/Ve and t_pe = min over prevention regions R' of
    d(P, R')/Vp; −inf where nothing is escapable. (n, 2), (n, 2) → (n,) float, in time units.

    choice: P in several regions → escapable means MVG-adjacent to none of them (see module docstring).
    """
    E, P = _points("E", E), _points("P", P)
    margin, _ = _margin_and_threshold(geom, E, P, *_check_speeds(vp, ve))
    return margin


def _margin_and_threshold(geom, E, P, vp, ve):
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
    mvg = geom.mvg_mat
    mvg_i = mvg.astype(np.int32)
    # choice: escapable = MVG-adjacent to no region containing P (the pursuer-favourable reading)
    escapable = (mP.astype(np.int32) @ mvg_i) == 0  # (n, R)
    dE = distances_to_regions(geom, E, mE)
    dP = distances_to_regions(geom, P, mP)
    # min over prevention regions R' ~ R of d(P, R'), for every R
    dP_prev = np.empty_like(dP)
    for r in range(geom.num_regions):
        dP_prev[:, r] = dP[:, mvg[r]].min(axis=1)
    margin_r = np.where(escapable, dP_prev / vp - dE / ve, -np.inf)
    margin = margin_r.max(axis=1) if margin_r.shape[1] else np.full(len(E), -np.inf)
    # choice: ties go to the pursuer — each distance gets the length tolerance in its favour
    threshold = table.tol * (1.0 / ve + 1.0 / vp)
    return margin, threshold


def escapes_at_once(geom, E, P, vp, ve) -> np.ndarray:
    """Eq. 3.1: whether the evader at E[k] can escape at once from the pursuer at P[k].

    True where some escapable region R of the pursuer's region(s) has d(E, R)/Ve < min over the
    prevention regions R' of R of d(P, R')/Vp (geodesic distances to closed regions, 0 inside).
    (n, 2), (n, 2), speeds → (n,) bool. Raises :class:`PeJaxError` for points outside W or bad speeds.

    choice: when P lies in several closed regions (on a shared edge), the escapable regions are those
    MVG-adjacent to none of them — what P really sees, DESIGN's surveillance convention, and the reading
    most favourable to the pursuer (an escape here is an escape for every single region containing P).
    choice: ties go to the pursuer (the thesis' constraint is t_e ≥ t_pe): an escape needs
    (d(E, R) + tol)/Ve < (d(P, R') − tol)/Vp with tol the map's length tolerance, so the exact tie of
    thesis Table 4.1 (t_e = t_pe = 2) is no escape, and the answer is monotone in Vp.
    """
    E, P = _points("E", E), _points("P", P)
    vp, ve = _check_speeds(vp, ve)
    if len(E) == 0 and len(P) == 0:
        return np.zeros(0, dtype=bool)
    margin, threshold = _margin_and_threshold(geom, E, P, vp, ve)
    return margin > threshold


# ----------------------------------------------------------------------------------------------
# sampling


def eq31_starts(geom, n: int, vp, ve, rng=None, max_tries: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """``n`` start pairs (E, P), each point uniform in W, such that surveillance holds
    (``geom.surveillance_holds_many``) and the evader cannot escape at once (not :func:`escapes_at_once`).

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
        seen = geom.surveillance_holds_many(E, P)
        E, P = E[seen], P[seen]
        watched += len(E)
        if not len(E):
            continue
        keep = ~escapes_at_once(geom, E, P, vp, ve)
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
