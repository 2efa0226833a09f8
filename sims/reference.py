"""A plain, one-trajectory-at-a-time reference of the simulation step (docs/step.md).

NumPy + shapely + precompute's exact geodesics, float64, written straight from docs/step.md for
clarity rather than speed. It is the oracle that ``pe_jax/kernel.py`` is checked against and the
baseline its benchmarks compare with, so it never imports JAX.

Conventions (as in precompute/): direction index 0 is ccw, 1 is cw; ``tol`` is a length,
1e-9 · map scale. Step numbers count from 1 (the state after the first step).

Choices where docs/step.md leaves room (each is marked "choice:" below):

* parallel edges in the free-length ray cast: an edge counts as parallel to u when
  |cross(u, e)| ≤ 1e-12·|e|; the free length is clamped at 0 (a blocking h in [−tol, 0) gives 0);
* sector classification of φ uses the angle tolerance of sector_of (1e-9 rad) and maps angles within
  1e-9 of 2π to 0, so it agrees with ``ReflexVertex.sector_of`` everywhere; an evader standing on v
  itself (|v − q| ≤ tol, φ undefined) gets both directions;
* ``follow``: a reflex vertex within tol of P_t is not a "first point" of the geodesic (else a
  pursuer standing on a reflex vertex would never move);
* ``s_empty_steps`` and ``min_slack`` include the escape step (the pursuer decides before the check
  that detects the escape);
* pursuers other than ``s_set`` still get the S-set diagnostics: a step is S-empty when no candidate
  is in S, and the recorded min slack is that of the point the pursuer actually moved to.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import shapely

from precompute.build import MapGeometry
from precompute.geometry import cross
from precompute.omega import OmegaResult
from precompute.threats import DIR_CCW, DIR_CW

EVADERS = ("random_walk", "static")
PURSUERS = ("s_set", "static", "follow", "classic")

#: Angle tolerance (radians) of the sector classification, the same as ReflexVertex.sector_of's.
ANGLE_TOL = 1e-9
#: An edge is parallel to the ray when |cross(u, e)| ≤ PARALLEL · |e|.
PARALLEL = 1e-12
#: A blocked mover stops this many tol short of the obstacle.
BACKOFF = 1000.0


@dataclass(frozen=True)
class ReferenceConfig:
    vp: float
    ve: float
    dt: float
    steps: int
    n_headings: int = 32
    evader: str = "random_walk"
    pursuer: str = "s_set"
    turn_sigma: float = 0.3


class Reference:
    """docs/step.md for one trajectory. ``omega`` must be computed at ratio vp/ve."""

    def __init__(self, geom: MapGeometry, omega: OmegaResult, cfg: ReferenceConfig):
        if cfg.evader not in EVADERS:
            raise ValueError(f"unknown evader policy {cfg.evader!r} (known: {', '.join(EVADERS)})")
        if cfg.pursuer not in PURSUERS:
            raise ValueError(f"unknown pursuer policy {cfg.pursuer!r} (known: {', '.join(PURSUERS)})")
        self.geom = geom
        self.omega = omega
        self.cfg = cfg
        self.tol = 1e-9 * geom.spec.tol.scale
        self.ratio = cfg.vp / cfg.ve
        # regions are closed: a point within tol of a region belongs to it (what regions_containing does;
        # the tree is built once here instead of once per query)
        self._region_tree = shapely.STRtree(np.array(geom.regions, dtype=object))
        # Ω(v, δ) as segments, per state; an empty border has none
        self._omega_segments = {s: omega.segments(s) for s in omega.masks}
        phis = 2 * np.pi * np.arange(cfg.n_headings) / cfg.n_headings
        self._headings = np.stack([np.cos(phis), np.sin(phis)], axis=1)  # (K, 2)

    # ------------------------------------------------------------------------------------------
    # moving inside W

    def free_length(self, p, u, max_len) -> float:
        """How far one can move from p along the unit direction u inside W, at most max_len."""
        return float(self._free_lengths(p, np.asarray(u, dtype=np.float64)[None], max_len)[0])

    def _free_lengths(self, p, U, max_len) -> np.ndarray:
        """free_length from p along each unit direction of U (K, 2). → (K,)

        Every boundary edge a→b (W on its left, e = b − a) that the ray p + h·u meets (edge parameter
        s within tol of [0, 1], not parallel) at h > tol blocks at h; one met at |h| ≤ tol blocks
        only if u points to its outside (cross(e, u) < 0). The result is min(max_len, blocking h).
        """
        p = np.asarray(p, dtype=np.float64)
        tol = self.tol
        a, b = self.geom.edges[:, 0], self.geom.edges[:, 1]  # (E, 2)
        e = b - a
        le = np.linalg.norm(e, axis=1)  # (E,)
        u = U[:, None, :]  # (K, 1, 2)
        den = cross(u, e)  # (K, E)
        ap = a - p
        hits = np.abs(den) > PARALLEL * le  # choice: parallel (or degenerate) edges never block
        safe = np.where(hits, den, 1.0)
        # p + h·u = a + s·e  ⇒  h = cross(a − p, e)/cross(u, e), s = cross(a − p, u)/cross(u, e)
        h = cross(ap, e) / safe
        s = cross(ap, u) / safe
        hits &= (s >= -tol / le) & (s <= 1 + tol / le)
        outward = cross(e, u) < 0
        blocks = hits & ((h > tol) | ((np.abs(h) <= tol) & outward))
        best = np.minimum(float(max_len), np.where(blocks, h, np.inf).min(axis=1))
        return np.maximum(best, 0.0)  # choice: a blocking h in [−tol, 0] gives 0

    def move(self, p, u, length):
        """Move from p along unit u by ``length``, stopping short of the boundary. → (point, blocked)"""
        p, u = np.asarray(p, dtype=np.float64), np.asarray(u, dtype=np.float64)
        m, blocked = self._move_lengths(self._free_lengths(p, u[None], length), length)
        return p + m[0] * u, bool(blocked[0])

    def _move_lengths(self, free, length):
        """Move lengths for free lengths ``free`` and a wanted ``length``: blocked movers stop
        1000·tol short of the obstacle. → (lengths, blocked)"""
        blocked = free < length
        return np.where(blocked, np.maximum(free - BACKOFF * self.tol, 0.0), length), blocked

    def candidates(self, P) -> np.ndarray:
        """c_0 = P, then one move of length ≤ vp·dt along each of the K headings φ_k = 2πk/K. → (K+1, 2)"""
        P = np.asarray(P, dtype=np.float64)
        L = self.cfg.vp * self.cfg.dt
        m, _ = self._move_lengths(self._free_lengths(P, self._headings, L), L)
        return np.vstack([P[None], P[None] + m[:, None] * self._headings])

    # ------------------------------------------------------------------------------------------
    # regions, threats, constraints

    def regions(self, x) -> np.ndarray:
        """Ids of the (closed) regions containing x, within tol, sorted."""
        return self._regions_of(np.asarray(x, dtype=np.float64)[None])[0]

    def _regions_of(self, pts) -> list[np.ndarray]:
        """regions() of each point of (P, 2), in one tree query."""
        pi, ri = self._region_tree.query(shapely.points(pts), predicate="dwithin",
                                         distance=self.geom.spec.tol.inside_growth)
        out = [[] for _ in range(len(pts))]
        for p, r in zip(pi, ri):
            out[int(p)].append(int(r))
        return [np.array(sorted(o), dtype=int) for o in out]

    def _adjacent(self, ra: np.ndarray, rb: np.ndarray) -> bool:
        """Some region of ra is MVG-adjacent to some region of rb."""
        return bool(len(ra) and len(rb) and self.geom.mvg_mat[np.ix_(ra, rb)].any())

    def _predecessor(self, E, v: int) -> np.ndarray:
        """q: the point before reflex vertex v on the shortest path E → v (E itself if v is visible)."""
        E = np.asarray(E, dtype=np.float64)
        xy = self.geom.reflex[v].xy
        if self.geom.geodesic.visible(E, xy)[0]:
            return E
        _, pts = self.geom.geodesic.path(E, xy)
        # path() may end with v twice (when its last reflex hop is v itself): skip copies of v
        for q in pts[::-1]:
            if np.linalg.norm(q - xy) > self.tol:
                return q
        return E

    def admissible(self, E, v: int) -> tuple[bool, bool]:
        """Rounding directions (ccw, cw) admissible at reflex vertex v for an evader at E."""
        return self.directions(v, self._predecessor(E, v) - self.geom.reflex[v].xy)

    def directions(self, v: int, phi) -> tuple[bool, bool]:
        """(ccw, cw) for the direction φ = v → q: sector A (ccw angle from e_a at most sweep − π)
        → ccw only; B (angle in (π, sweep]) → cw only; otherwise (M) both."""
        rv = self.geom.reflex[v]
        phi = np.asarray(phi, dtype=np.float64)
        if np.linalg.norm(phi) <= self.tol:  # choice: the evader stands on v, so φ is undefined
            return True, True
        ang = float(rv.angle_of(phi))  # ccw from e_a, in [0, 2π)
        if ang > 2 * np.pi - ANGLE_TOL:  # choice: just below 2π is e_a itself
            ang = 0.0
        if ang <= rv.sweep - np.pi + ANGLE_TOL:
            return True, False
        if np.pi + ANGLE_TOL < ang <= rv.sweep + ANGLE_TOL:
            return False, True
        return True, True

    def _admissible_threats(self, E, P) -> list[tuple[int, int, float]]:
        """(v, δ, d(E, v)) for the threats of the regions of P with δ admissible from E, in (v, δ) order."""
        rp = self.regions(P)
        if len(rp) == 0:
            return []
        table = self.geom.threats[rp].any(axis=0)  # (R, 2): the union over the regions of P
        if not table.any():
            return []
        dE = self.geom.geodesic.to_reflex(np.asarray(E, dtype=np.float64)[None])[0]  # (R,)
        out = []
        for v in range(self.geom.num_reflex):
            if not table[v].any():
                continue
            ok = self.admissible(E, v)
            for d in (DIR_CCW, DIR_CW):
                if table[v, d] and ok[d]:
                    out.append((v, d, float(dE[v])))
        return out

    def constraints(self, E, P) -> list[tuple[int, int, float]]:
        """Active constraints (v, δ, bound) with bound = d(E, v)·vp/ve, for the threats of the regions
        of P whose direction is admissible from E."""
        return [(v, d, dist * self.ratio) for v, d, dist in self._admissible_threats(E, P)]

    def _omega_distances(self, pts, constraints) -> np.ndarray:
        """d(p, Ω(v, δ)) for every point and constraint (inf for an empty Ω). → (P, C)"""
        pts = np.atleast_2d(np.asarray(pts, dtype=np.float64))
        out = np.full((len(pts), len(constraints)), np.inf)
        segs, owner = [], []
        for k, (v, d, _) in enumerate(constraints):
            for s in self._omega_segments[(v, d)]:
                segs.append(s)
                owner.append(k)
        if not segs:
            return out
        segs = np.array(segs)
        owner = np.array(owner)
        dist, _ = self.geom.geodesic.to_segments(pts, segs[:, 0], segs[:, 1])  # (P, S)
        for k in range(len(constraints)):
            cols = owner == k
            if cols.any():
                out[:, k] = dist[:, cols].min(axis=1)
        return out

    def _min_slacks(self, pts, constraints) -> np.ndarray:
        """min over constraints of bound − d(p, Ω) per point (+inf with no constraint). → (P,)"""
        pts = np.atleast_2d(np.asarray(pts, dtype=np.float64))
        if not constraints:
            return np.full(len(pts), np.inf)
        bounds = np.array([b for _, _, b in constraints])
        return (bounds[None, :] - self._omega_distances(pts, constraints)).min(axis=1)

    def min_slack(self, c, constraints) -> float:
        """min over the constraints of d(E, v)·vp/ve − d(c, Ω(v, δ)); +inf with no constraint, −inf
        when some Ω is empty."""
        return float(self._min_slacks(np.asarray(c)[None], constraints)[0])

    # ------------------------------------------------------------------------------------------
    # the two players

    def _s_set(self, E_new, P, cands):
        """region_ok and min_slack of each candidate for S(E_new, P)."""
        re = self.regions(E_new)
        region_ok = np.array([self._adjacent(rc, re) for rc in self._regions_of(cands)])
        cons = self.constraints(E_new, P)
        return region_ok, self._min_slacks(cands, cons), cons

    def pursuer_step(self, E_new, P):
        """One pursuer move given the evader's next position. → (P_new, s_empty, chosen_min_slack, detail)"""
        E_new = np.asarray(E_new, dtype=np.float64)
        P = np.asarray(P, dtype=np.float64)
        cands = self.candidates(P)
        region_ok, slack, cons = self._s_set(E_new, P, cands)
        in_s = region_ok & (slack >= -self.tol)
        s_empty = not in_s.any()
        detail = {"candidates": cands, "region_ok": region_ok, "min_slack": slack, "in_s": in_s,
                  "constraints": cons}
        policy = self.cfg.pursuer
        if policy == "s_set":
            # the member of S with the largest min slack, or any candidate's if S is empty; np.argmax
            # returns the lowest index among equal maxima (members have slack ≥ −tol > −inf)
            k = int(np.argmax(slack if s_empty else np.where(in_s, slack, -np.inf)))
            detail["chosen"] = k
            return cands[k], s_empty, float(slack[k]), detail
        if policy == "static":
            P_new = P.copy()
        elif policy == "follow":
            P_new = self._follow(E_new, P)
        else:  # classic
            P_new, k = self._classic(E_new, P, cands)
            detail["chosen"] = k
        return P_new, s_empty, self.min_slack(P_new, cons), detail

    def _follow(self, E_new, P) -> np.ndarray:
        """vp·dt (or less) straight towards the first point of the geodesic P → E_new."""
        geo = self.geom.geodesic
        if geo.visible(P, E_new)[0]:
            target = E_new
        else:
            direct = geo.to_reflex_direct(P[None])[0]  # |P − u| if visible, else inf
            direct = np.where(np.linalg.norm(geo.xy - P, axis=1) <= self.tol, np.inf, direct)  # choice
            total = direct + geo.to_reflex(E_new[None])[0]
            if not np.isfinite(total).any():
                return P.copy()
            target = geo.xy[int(np.argmin(total))]
        gap = target - P
        dist = float(np.linalg.norm(gap))
        if dist <= self.tol:
            return P.copy()
        step = min(self.cfg.vp * self.cfg.dt, dist)
        return target.copy() if step >= dist else P + gap / dist * step

    def _classic(self, E_new, P, cands):
        """Towards the prevention ray of the most urgent admissible threat (smallest d(E_new, v))."""
        threats = self._admissible_threats(E_new, P)
        if not threats:
            return P.copy(), 0
        v, d, _ = min(threats, key=lambda t: t[2])  # min() keeps the first of equal distances
        ray = self.geom.prevention_ray(v, d)
        dist, _ = self.geom.geodesic.to_segments(cands, ray.start[None], ray.end[None])
        k = int(np.argmin(dist[:, 0]))
        return cands[k], k

    def evader_step(self, E, heading, z):
        """One evader move. → (E_new, heading_new)"""
        E = np.asarray(E, dtype=np.float64)
        if self.cfg.evader == "static":
            return E.copy(), heading
        heading = heading + self.cfg.turn_sigma * float(z)
        u = np.array([math.cos(heading), math.sin(heading)])
        E_new, blocked = self.move(E, u, self.cfg.ve * self.cfg.dt)
        if blocked:
            heading = heading + math.pi
        return E_new, heading

    # ------------------------------------------------------------------------------------------
    # a whole trajectory

    def surveillance(self, E, P) -> bool:
        """Some region of P is MVG-adjacent to some region of E."""
        return self._adjacent(self.regions(P), self.regions(E))

    def line_of_sight(self, E, P) -> bool:
        return bool(self.geom.geodesic.visible(np.asarray(E, dtype=np.float64), np.asarray(P, dtype=np.float64))[0])

    def run(self, E0, P0, heading0: float = 0.0, z: np.ndarray | None = None) -> dict:
        """T steps from (E0, P0). ``z`` are the standard normals z_1..z_T of the random walk (drawn
        from ``np.random.default_rng(0)`` when None)."""
        T = self.cfg.steps
        if z is None:
            z = np.random.default_rng(0).standard_normal(T)
        z = np.asarray(z, dtype=np.float64)
        if self.cfg.evader == "random_walk" and len(z) < T:
            raise ValueError(f"need {T} normals z, got {len(z)}")
        E = np.asarray(E0, dtype=np.float64).copy()
        P = np.asarray(P0, dtype=np.float64).copy()
        heading = float(heading0)
        res = {
            "escaped": False,
            "escape_step": -1,
            "los_lost_step": -1,
            "first_s_empty_step": -1,
            "s_empty_steps": 0,
            "min_slack": math.inf,
            "start_surveilled": self.surveillance(E, P),  # not part of step.md: step 0 is never checked
        }
        trace = [(E.copy(), P.copy())]
        for t in range(1, T + 1):
            E, heading = self.evader_step(E, heading, z[t - 1] if self.cfg.evader == "random_walk" else 0.0)
            P, s_empty, slack, _ = self.pursuer_step(E, P)
            if s_empty:
                res["s_empty_steps"] += 1
                if res["first_s_empty_step"] < 0:
                    res["first_s_empty_step"] = t
            res["min_slack"] = min(res["min_slack"], slack)
            trace.append((E.copy(), P.copy()))
            if res["los_lost_step"] < 0 and not self.line_of_sight(E, P):
                res["los_lost_step"] = t
            if not self.surveillance(E, P):
                res["escaped"] = True
                res["escape_step"] = t
                break
        # escape is absorbing: E and P stay put for the remaining steps
        while len(trace) < T + 1:
            trace.append((E.copy(), P.copy()))
        res["final_E"] = E
        res["final_P"] = P
        res["final_heading"] = heading
        res["trace"] = trace
        return res
