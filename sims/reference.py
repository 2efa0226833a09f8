"""A plain, one-trajectory-at-a-time reference of the simulation step (docs/step.md).

NumPy + shapely + precompute's exact geodesics, float64, written straight from docs/step.md for
clarity rather than speed. It is the oracle that ``pe_jax/kernel.py`` is checked against and the
baseline its benchmarks compare with, so it never imports JAX. A run's settings are a
:class:`pe_jax.spec.RunSpec` (JAX-free); the reference reads vp, ve, dt, steps, n_headings, the two
policy names, turn_sigma, evader_headings and waypoints, and ignores the rest (n, seed, starts, …).

Policies live in two registries keyed by the kernel's names, :data:`EVADER_POLICIES` and
:data:`PURSUER_POLICIES`, filled by the :func:`evader_policy` and :func:`pursuer_policy` decorators:
adding a policy is one registered method here (and one in the kernel). An evader's step function maps
(E, P, heading, state, z, w) to (E_new, heading, state, choice); a pursuer's gets the step's S-set
diagnostics, computed by :meth:`Reference.pursuer_step` for every pursuer, and returns the new P and
the candidate it moved to (None when it does not pick among the candidates).

Conventions (as in precompute/): direction index 0 is ccw, 1 is cw; ``tol`` is a length,
``precompute.tolerances.kernel_tolerance(scale)`` (1e-9 · map scale). Step numbers count from 1 (the
state after the first step).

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

Planning evaders (docs/step.md "Evader policies that plan") and traces:

* ``toward``: X within tol of E counts as visible; when the step reaches f (L ≥ |f − E|) the evader
  lands exactly on f; the reflex vertex minimising |E − u| + d(u, X) is an exact argmin (lowest
  index on exact ties, as ``follow``); if no first point exists (X unreachable, impossible in a
  connected W) the evader stays;
* the rounding step's ray cast ignores the two boundary edges incident to v. Taken literally
  (``move`` from v) it is blocked at h = 0 whenever sweep(v) > 3π/2 (spike's a and b: 7π/4): the
  normal of one edge points to the outside of the other incident edge, which free_length's |h| ≤ tol
  rule counts as blocking, so the evader would sit on v for ever. The normal is at π/2 from an
  incident edge, always inside the interior wedge (sweep > π), so those two edges cannot block it;
  every other edge blocks as in free_length, and a blocked rounding step backs off ``backoff`` as ``move``;
* ties of t_e − t_pe (most urgent threat) are within ``tol / min(ve, vp)`` (a time): the lowest
  flattened index whose t_e − t_pe is at most the least + that tolerance; symmetric maps (the spike
  scenario) give ties that are exact only up to rounding;
* ``adversary`` dashes when t_e < t_pe − tol / min(ve, vp) (an exact tie, as at the spike scenario's
  start, is not a feasible escape); its options tie within ``tol`` (a slack is a length): the lowest o
  whose reply value is at most the least + tol; every active threat gets a dash option (no cap: the
  reference has no threat slots);
* ``rvg_tour``: nearest reflex vertex by exact argmin of d(E, v) (lowest index on ties); neighbours of a
  target are its RVG neighbours other than itself; a map without reflex vertices: the evader stays;
  ``w`` must hold at least T numbers in [0, 1) (ValueError otherwise);
* ``waypoints``: every waypoint must lie in W (ValueError otherwise); non-empty ``waypoints`` are
  validated whatever the evader, empty ones only matter for the ``waypoints`` evader;
* the per-step ``evader_choice`` of ``run`` (not in docs/step.md): waypoints → i, rvg_tour → the target,
  shortest_escape → the flattened index dashed at (−1: stayed), adversary → the option o taken (a
  feasible-escape dash is recorded as the option that dashes at the same threat, H + 1 + j); −1 for
  random_walk and static; one entry per step taken (up to the escape);
* traces: n = T // stride rows, after steps stride, 2·stride, …; rows after an escape repeat the
  frozen state; ``run`` returns the full path (t = 0..T) as ``path`` and the strided trace as
  ``trace`` (None when trace_stride = 0).

The eq. 3.1 guard (docs/step.md "The eq. 3.1 guard", ``spec.guard == "eq31"``) and escape accounting:

* distances to regions are precompute.starts' exact ones (``distances_to_regions``,
  ``prevention_distances``, ``escapable_regions``, ``region_first_point``), with the same closed-region
  membership as :meth:`Reference.regions` (``regions_containing``, within the inside tolerance), so
  :meth:`Reference.guard_slack` is −vp · ``eq31_margin`` (tests/test_reference_guard.py);
* with ``guard = "none"`` the guard slack is not computed: ``SSet.guard_slack`` (and the detail's) is
  +inf for every candidate and ``SSet.score`` is eq. 5.1's min slack itself, so every number is the
  thesis pursuer's; ``start_guarded`` is computed whatever the guard;
* the adversary's region-dash targets (G = :data:`REGION_DASHES`): picked one at a time as the lowest
  region index whose gap is within ``time_tol`` of the least gap left (choice: the spec's "ties in
  gap go to the lower region index" read with the time tolerance of every other tie; on exact ties it
  is a stable sort), then sorted by index; so the feasible region escape's target (the lowest index
  within time_tol of the least gap) is always one of them, and its ``evader_choice`` is the option
  index of the same region dash, 1 + H + (number of active threats) + its position;
* the region dash lands exactly on its first point f when L ≥ |f − E| (as ``toward``); the reflex
  vertices within tol of E are left out both of the min_w that x0 is compared with and of the choice of
  w (exact argmin, lowest index on exact ties); with no first point the evader stays;
* ``slack_before_escape`` of an escape at step n ≥ 2 is ``step_slack[n − 2]`` (step n − 1's slack,
  the score with the guard); for n = 1 the start's (min_slack(P_0) for S(E_0, P_0), with the guard
  min(that, the exact guard slack of P_0 against E_0)).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import shapely

from pe_jax.spec import GUARDS, RunSpec
from precompute import starts as region_distances
from precompute.build import MapGeometry
from precompute.geometry import cross
from precompute.omega import OmegaResult
from precompute.threats import DIR_CCW, DIR_CW
from precompute.tolerances import kernel_tolerance, wall_backoff

#: Angle tolerance (radians) of the sector classification, the same as ReflexVertex.sector_of's.
ANGLE_TOL = 1e-9
#: An edge is parallel to the ray when |cross(u, e)| ≤ PARALLEL · |e|.
PARALLEL = 1e-12
#: G: the adversary's region-dash options with the guard (docs/step.md "The eq. 3.1 guard").
REGION_DASHES = 4


def lowest_within(x, tol) -> int:
    """The lowest index i with x[i] ≤ min(x) + tol: docs/step.md's ties (mirror images tie up to rounding)."""
    x = np.asarray(x, dtype=np.float64)
    return int(np.flatnonzero(x <= x.min() + tol)[0])


# ----------------------------------------------------------------------------------------------
# the policy registries: one method of Reference per policy, keyed by the kernel's names


@dataclass(frozen=True)
class EvaderPolicy:
    """A registered evader: ``fn(ref, E, P, heading, state, z, w) → (E_new, heading, state, choice)``.

    ``plans``: it plans from (E, P) and its ``state`` (docs/step.md "Evader policies that plan"; one
    step is :meth:`Reference.plan_step`, else :meth:`Reference.evader_step`); ``uses_z`` / ``uses_w``:
    it reads the step's standard normal z / uniform w in [0, 1) (``run`` checks them and passes them
    only then, else 0.0); ``start_state``: its state before step 1."""

    fn: Callable
    plans: bool = False
    uses_z: bool = False
    uses_w: bool = False
    start_state: int = -1


class SSet(NamedTuple):
    """The S-set diagnostics of one pursuer step, computed for every pursuer: the K+1 candidates,
    region_ok and eq. 5.1's min slack per candidate, membership of S (S_g with the guard), whether it
    is empty, the active constraints (v, δ, bound), and per candidate the eq. 3.1 guard slack (+inf
    for every candidate with ``guard = "none"``, where it is not computed) and the score
    min(min_slack, guard_slack) that the s_set pursuer maximises (min_slack itself without the guard)."""

    candidates: np.ndarray
    region_ok: np.ndarray
    min_slack: np.ndarray
    in_s: np.ndarray
    s_empty: bool
    constraints: list
    guard_slack: np.ndarray | None = None
    score: np.ndarray | None = None


#: evader name → EvaderPolicy (the kernel's names, pe_jax.kernel.EVADER_POLICIES)
EVADER_POLICIES: dict[str, EvaderPolicy] = {}
#: pursuer name → fn(ref, E_new, P, s: SSet) → (P_new, k): k the candidate moved to (its min slack is
#: the step's), or None (the min slack is evaluated at P_new); the kernel's names
PURSUER_POLICIES: dict[str, Callable] = {}


def _register(registry: dict, name: str, record):
    def add(fn):
        if name in registry:
            raise ValueError(f"policy '{name}' registered twice")
        registry[name] = record(fn)
        return fn

    return add


def evader_policy(name: str, *, plans: bool = False, uses_z: bool = False, uses_w: bool = False,
                  start_state: int = -1):
    """Register ``fn(ref, E, P, heading, state, z, w) → (E_new, heading, state, choice)`` as evader ``name``."""
    return _register(EVADER_POLICIES, name, lambda fn: EvaderPolicy(fn, plans, uses_z, uses_w, start_state))


def pursuer_policy(name: str):
    """Register ``fn(ref, E_new, P, s: SSet) → (P_new, k or None)`` as pursuer ``name``."""
    return _register(PURSUER_POLICIES, name, lambda fn: fn)


def _lookup(registry: dict, side: str, name: str):
    """The registered policy ``name``; ValueError naming the known ones if there is none."""
    if name not in registry:
        raise ValueError(f"unknown {side} policy {name!r} (known: {', '.join(registry)})")
    return registry[name]


class Reference:
    """docs/step.md for one trajectory with the settings of ``spec``. ``omega`` must be computed at
    ratio vp/ve."""

    def __init__(self, geom: MapGeometry, omega: OmegaResult, spec: RunSpec):
        self._evader = _lookup(EVADER_POLICIES, "evader", spec.evader)
        self._pursuer = _lookup(PURSUER_POLICIES, "pursuer", spec.pursuer)
        self.geom = geom
        self.omega = omega
        self.spec = spec
        self.tol = kernel_tolerance(geom.spec.tol.scale, x64=True)
        self.backoff = wall_backoff(geom.spec.tol.scale, x64=True)  # blocked movers stop this far short
        self.ratio = spec.vp / spec.ve
        if spec.guard not in GUARDS:
            raise ValueError(f"unknown guard {spec.guard!r} (known: {', '.join(GUARDS)})")
        #: whether the S set is the guarded one, S_g (docs/step.md "The eq. 3.1 guard")
        self.guarded = spec.guard == "eq31"
        # regions are closed: a point within tol of a region belongs to it (what regions_containing does;
        # the tree is built once here instead of once per query)
        self._region_tree = shapely.STRtree(np.array(geom.regions, dtype=object))
        # Ω(v, δ) as segments, per state; an empty border has none
        self._omega_segments = {s: omega.segments(s) for s in omega.masks}
        phis = 2 * np.pi * np.arange(spec.n_headings) / spec.n_headings
        self._headings = np.stack([np.cos(phis), np.sin(phis)], axis=1)  # (K, 2)
        # times tie within this (a length over the slower speed)
        self.time_tol = self.tol / min(spec.vp, spec.ve)
        if spec.evader == "adversary" and int(spec.evader_headings) < 1:
            raise ValueError(f"the adversary needs evader_headings >= 1, got {spec.evader_headings}")
        H = max(int(spec.evader_headings), 1)
        psis = 2 * np.pi * np.arange(H) / H
        self._evader_headings = np.stack([np.cos(psis), np.sin(psis)], axis=1)  # (H, 2)
        self._waypoints = self._check_waypoints(spec)
        # d(u, w_i) for every waypoint and reflex vertex u, for toward()
        self._waypoint_dist = (geom.geodesic.to_reflex(self._waypoints) if len(self._waypoints)
                               else np.zeros((0, geom.num_reflex)))
        # per reflex vertex, the boundary edges incident to it (ignored by its rounding step)
        R = geom.num_reflex
        self._incident = np.zeros((R, len(geom.edges)), dtype=bool)
        for v in range(R):
            xy = geom.reflex[v].xy
            self._incident[v] = ((np.linalg.norm(geom.edges[:, 0] - xy, axis=1) <= self.tol)
                                 | (np.linalg.norm(geom.edges[:, 1] - xy, axis=1) <= self.tol))
        # inward normals of the rounding steps: [v, ccw] the left normal of edge b (prev → v),
        # [v, cw] the left normal of edge a (v → next)
        self._round_normal = np.zeros((R, 2, 2))
        for v in range(R):
            ea, eb = geom.reflex[v].e_a, geom.reflex[v].e_b
            self._round_normal[v, DIR_CW] = [-ea[1], ea[0]]  # edge a has direction e_a
            self._round_normal[v, DIR_CCW] = [eb[1], -eb[0]]  # edge b has direction −e_b
        self._neighbours = [sorted(int(u) for u in geom.rvg.neighbors(v) if int(u) != v) if v in geom.rvg else []
                            for v in range(R)]

    def _check_waypoints(self, spec) -> np.ndarray:
        wp = spec.waypoints
        if len(wp) == 0:
            if spec.evader == "waypoints":
                raise ValueError("the waypoints evader needs a non-empty RunSpec.waypoints "
                                 "((x, y), ...)")
            return np.zeros((0, 2))
        try:
            arr = np.asarray(wp, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"waypoints must be (x, y) pairs, got {wp!r}") from exc
        if arr.ndim != 2 or arr.shape[1] != 2:
            raise ValueError(f"waypoints must be (x, y) pairs, got shape {arr.shape}")
        for k, w in enumerate(arr):
            if not self.geom.spec.contains(w):
                raise ValueError(f"waypoint {k} ({w[0]:g}, {w[1]:g}) lies outside the map '{self.geom.spec.name}'")
        return arr

    # ------------------------------------------------------------------------------------------
    # moving inside W

    def free_length(self, p, u, max_len) -> float:
        """How far one can move from p along the unit direction u inside W, at most max_len."""
        return float(self._free_lengths(p, np.asarray(u, dtype=np.float64)[None], max_len)[0])

    def _free_lengths(self, p, U, max_len, skip=None) -> np.ndarray:
        """free_length from p along each unit direction of U (K, 2). → (K,)

        Every boundary edge a→b (W on its left, e = b − a) that the ray p + h·u meets (edge parameter
        s within tol of [0, 1], not parallel) at h > tol blocks at h; one met at |h| ≤ tol blocks
        only if u points to its outside (cross(e, u) < 0). The result is min(max_len, blocking h).
        Edges marked in ``skip`` (E,) never block (the rounding step's incident edges).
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
        if skip is not None:
            blocks &= ~np.asarray(skip, dtype=bool)[None, :]
        best = np.minimum(float(max_len), np.where(blocks, h, np.inf).min(axis=1))
        return np.maximum(best, 0.0)  # choice: a blocking h in [−tol, 0] gives 0

    def move(self, p, u, length):
        """Move from p along unit u by ``length``, stopping short of the boundary. → (point, blocked)"""
        p, u = np.asarray(p, dtype=np.float64), np.asarray(u, dtype=np.float64)
        m, blocked = self._move_lengths(self._free_lengths(p, u[None], length), length)
        return p + m[0] * u, bool(blocked[0])

    def _move_lengths(self, free, length):
        """Move lengths for free lengths ``free`` and a wanted ``length``: blocked movers stop
        ``backoff`` short of the obstacle. → (lengths, blocked)"""
        blocked = free < length
        return np.where(blocked, np.maximum(free - self.backoff, 0.0), length), blocked

    def candidates(self, P) -> np.ndarray:
        """c_0 = P, then one move of length ≤ vp·dt along each of the K headings φ_k = 2πk/K. → (K+1, 2)"""
        P = np.asarray(P, dtype=np.float64)
        L = self.spec.vp * self.spec.dt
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

    def s_set(self, E_new, P, cands=None) -> SSet:
        """The S-set diagnostics of S(E_new, P) (S_g with the guard) for the candidates of P (or
        ``cands``): docs/step.md step 3 and "The eq. 3.1 guard"."""
        E_new = np.asarray(E_new, dtype=np.float64)
        P = np.asarray(P, dtype=np.float64)
        cands = self.candidates(P) if cands is None else np.atleast_2d(np.asarray(cands, dtype=np.float64))
        region_ok, slack, cons = self._s_set(E_new, P, cands)
        if self.guarded:
            guard = self.guard_slack(E_new, cands)
            score = np.minimum(slack, guard)
        else:  # not computed: the thesis' S set, the score is eq. 5.1's min slack itself
            guard = np.full(len(cands), np.inf)
            score = slack
        in_s = region_ok & (score >= -self.tol)
        return SSet(cands, region_ok, slack, in_s, not in_s.any(), cons, guard, score)

    def s_empty_cause(self, s: SSet) -> str:
        """Why S (S_g) is empty (docs/step.md "Escape accounting"): "region" if no candidate keeps MVG
        adjacency, else "threat" if each candidate with region_ok violates eq. 5.1, else "guard"; ""
        when S is not empty."""
        if not s.s_empty:
            return ""
        if not s.region_ok.any():
            return "region"
        if not (s.region_ok & (s.min_slack >= -self.tol)).any():
            return "threat"
        return "guard"

    def score_at(self, E_new, x, constraints) -> float:
        """The step's slack at a point x that is no candidate (pursuers returning k = None): eq.
        5.1's min slack for ``constraints``, with the guard min(that, guard slack of x against E_new)."""
        m = self.min_slack(x, constraints)
        if self.guarded:
            m = min(m, float(self.guard_slack(E_new, np.asarray(x, dtype=np.float64)[None])[0]))
        return m

    def pursuer_step(self, E_new, P):
        """One move of the pursuer ``spec.pursuer`` given the evader's next position, with the S-set
        diagnostics every pursuer gets. → (P_new, s_empty, chosen_slack, detail); the chosen slack is
        the score (eq. 5.1's min slack without the guard) of the point moved to."""
        E_new = np.asarray(E_new, dtype=np.float64)
        P = np.asarray(P, dtype=np.float64)
        s = self.s_set(E_new, P)
        detail = {"candidates": s.candidates, "region_ok": s.region_ok, "min_slack": s.min_slack,
                  "guard_slack": s.guard_slack, "score": s.score, "in_s": s.in_s,
                  "constraints": s.constraints, "s_empty_cause": self.s_empty_cause(s)}
        P_new, k = self._pursuer(self, E_new, P, s)
        if k is not None:
            detail["chosen"] = k
        chosen = float(s.score[k]) if k is not None else self.score_at(E_new, P_new, s.constraints)
        return P_new, s.s_empty, chosen, detail

    @pursuer_policy("s_set")
    def _pursue_s_set(self, E_new, P, s: SSet):
        """The member of S with the largest min slack, or any candidate's if S is empty; ties within
        tol go to the lowest index (mirror-image candidates tie up to rounding). With the guard: the
        member of S_g with the largest score min(min_slack, guard slack), likewise."""
        score = s.score if s.s_empty else np.where(s.in_s, s.score, -np.inf)
        k = lowest_within(-score, self.tol)
        return s.candidates[k], k

    @pursuer_policy("static")
    def _pursue_static(self, E_new, P, s: SSet):
        """Stays at P: candidate 0."""
        return P.copy(), 0

    @pursuer_policy("follow")
    def _pursue_follow(self, E_new, P, s: SSet):
        """vp·dt (or less) straight towards the first point of the geodesic P → E_new."""
        geo = self.geom.geodesic
        if geo.visible(P, E_new)[0]:
            target = E_new
        else:
            direct = geo.to_reflex_direct(P[None])[0]  # |P − u| if visible, else inf
            direct = np.where(np.linalg.norm(geo.xy - P, axis=1) <= self.tol, np.inf, direct)  # choice
            total = direct + geo.to_reflex(E_new[None])[0]
            if not np.isfinite(total).any():
                return P.copy(), None
            target = geo.xy[int(np.argmin(total))]
        gap = target - P
        dist = float(np.linalg.norm(gap))
        if dist <= self.tol:
            return P.copy(), None
        step = min(self.spec.vp * self.spec.dt, dist)
        return (target.copy() if step >= dist else P + gap / dist * step), None

    @pursuer_policy("classic")
    def _pursue_classic(self, E_new, P, s: SSet):
        """Towards the prevention ray of the most urgent admissible threat (smallest d(E_new, v))."""
        threats = self._admissible_threats(E_new, P)
        if not threats:
            return P.copy(), 0
        # ties within tol go to the lowest index, for the threat and for the candidate (docs/step.md)
        d_threat = np.array([t[2] for t in threats])
        v, d, _ = threats[lowest_within(d_threat, self.tol)]
        ray = self.geom.prevention_ray(v, d)
        dist, _ = self.geom.geodesic.to_segments(s.candidates, ray.start[None], ray.end[None])
        k = lowest_within(dist[:, 0], self.tol)
        return s.candidates[k], k

    # ------------------------------------------------------------------------------------------
    # evaders that do not plan

    def evader_step(self, E, heading, z):
        """One move of an evader that does not plan (random_walk, static); ``z`` the step's standard
        normal. → (E_new, heading_new)"""
        policy = self._evader
        if policy.plans:
            raise ValueError(f"{self.spec.evader!r} is a planning evader: use plan_step")
        E_new, heading, _, _ = policy.fn(self, np.asarray(E, dtype=np.float64), None, heading, -1, z, 0.0)
        return E_new, heading

    @evader_policy("random_walk", uses_z=True)
    def _evade_random_walk(self, E, P, heading, state, z, w):
        """Turn by turn_sigma·z, then move ve·dt along the heading; turn back (+π) when blocked."""
        heading = heading + self.spec.turn_sigma * float(z)
        u = np.array([math.cos(heading), math.sin(heading)])
        E_new, blocked = self.move(E, u, self.spec.ve * self.spec.dt)
        if blocked:
            heading = heading + math.pi
        return E_new, heading, state, -1

    @evader_policy("static")
    def _evade_static(self, E, P, heading, state, z, w):
        """Stays at E."""
        return E.copy(), heading, state, -1

    # ------------------------------------------------------------------------------------------
    # evaders that plan (docs/step.md "Evader policies that plan")

    def first_point(self, E, X, dX=None):
        """The first point f of the geodesic E → X: X if the segment E–X lies in W, else the reflex
        vertex u visible from E (one within tol of E does not count) minimising |E − u| + d(u, X),
        lowest index on ties. ``dX`` (R,) is d(u, X) for every reflex u. None if there is none."""
        E = np.asarray(E, dtype=np.float64)
        X = np.asarray(X, dtype=np.float64)
        geo = self.geom.geodesic
        if np.linalg.norm(X - E) <= self.tol or geo.visible(E, X)[0]:
            return X
        if self.geom.num_reflex == 0:
            return None
        if dX is None:
            dX = geo.to_reflex(X[None])[0]
        direct = geo.to_reflex_direct(E[None])[0]
        direct = np.where(np.linalg.norm(geo.xy - E, axis=1) <= self.tol, np.inf, direct)
        total = direct + dX
        if not np.isfinite(total).any():  # choice: no first point, the evader stays
            return None
        return geo.xy[int(np.argmin(total))]

    def toward(self, E, X, L, dX=None) -> np.ndarray:
        """min(L, |f − E|) straight towards the first point f of the geodesic E → X (one leg per step)."""
        E = np.asarray(E, dtype=np.float64)
        f = self.first_point(E, X, dX)
        if f is None:
            return E.copy()
        return self._leg(E, f, L)

    def _leg(self, E, f, L) -> np.ndarray:
        """min(L, |f − E|) straight from E towards f, landing exactly on f when it is reached."""
        gap = f - E
        dist = float(np.linalg.norm(gap))
        if dist == 0.0:
            return E.copy()
        if L >= dist:  # choice: a step that reaches f lands exactly on it
            return np.array(f, dtype=np.float64)
        return E + gap / dist * L

    def rounding_step(self, E, v: int, d: int, L) -> np.ndarray:
        """Move by L along the inward normal of the wall edge on the far side of v (δ = cw: edge a,
        δ = ccw: edge b), stopping at walls; the two edges at v never block (choice, see above)."""
        E = np.asarray(E, dtype=np.float64)
        u = self._round_normal[v, d]
        free = self._free_lengths(E, u[None], L, skip=self._incident[v])
        m, _ = self._move_lengths(free, L)
        return E + m[0] * u

    def dash(self, E, v: int, d: int, L) -> np.ndarray:
        """The rounding step at (v, δ) if E is within tol of v, else toward(E, v, L)."""
        E = np.asarray(E, dtype=np.float64)
        xy = self.geom.reflex[v].xy
        if np.linalg.norm(E - xy) <= self.tol:
            return self.rounding_step(E, v, d, L)
        return self.toward(E, xy, L, dX=self.geom.geodesic.D[:, v])

    def threat_times(self, E, P) -> list[tuple[int, int, float, float]]:
        """(v, δ, t_e, t_pe) of every active threat of (E, P), in flattened (2v + δ) order: t_e =
        d(E, v)/ve, t_pe = d(P, ρ(v, δ))/vp with ρ the whole prevention ray."""
        threats = self._admissible_threats(E, P)
        if not threats:
            return []
        rays = [self.geom.prevention_ray(v, d) for v, d, _ in threats]
        dist, _ = self.geom.geodesic.to_segments(np.asarray(P, dtype=np.float64)[None],
                                                 np.array([r.start for r in rays]), np.array([r.end for r in rays]))
        return [(v, d, dE / self.spec.ve, float(dist[0, k]) / self.spec.vp)
                for k, (v, d, dE) in enumerate(threats)]

    def _urgent(self, times) -> int:
        """Position in ``times`` of the most urgent threat: the least t_e − t_pe, the lowest index
        among those within time_tol of it (choice); −1 if there is none."""
        if not times:
            return -1
        gap = np.array([te - tpe for _, _, te, tpe in times])
        return lowest_within(gap, self.time_tol)

    def most_urgent(self, E, P) -> tuple[int, float, float]:
        """(flattened index 2v + δ, t_e, t_pe) of the most urgent active threat; (−1, inf, inf) if none."""
        times = self.threat_times(E, P)
        j = self._urgent(times)
        if j < 0:
            return -1, math.inf, math.inf
        v, d, te, tpe = times[j]
        return 2 * v + d, te, tpe

    def reply_values(self, options, P) -> np.ndarray:
        """The S-set pursuer's reply value for each evader position E'_o of ``options`` (O, 2): max over
        the candidates c of P of min_slack(c) for S(E'_o, P) (with the guard: the score min(min_slack,
        guard slack against E'_o)) if region_ok(c), else −inf. → (O,)"""
        P = np.asarray(P, dtype=np.float64)
        options = np.atleast_2d(np.asarray(options, dtype=np.float64))
        cands = self.candidates(P)
        reg_c = self._regions_of(cands)
        if self.guarded:  # d(c, Prev(R)) and c's escapable regions do not depend on the evader
            esc_c, prev_c = self._guard_parts(cands)
            dE_reg = region_distances.distances_to_regions(self.geom, options)  # (O, num_regions)
        rp = self.regions(P)
        table = (self.geom.threats[rp].any(axis=0) if len(rp)
                 else np.zeros((self.geom.num_reflex, 2), dtype=bool))
        states = [(int(v), int(d)) for v, d in zip(*np.nonzero(table))]  # (v, δ) order
        # d(c, Ω(v, δ)) does not depend on the evader: once per step
        om = self._omega_distances(cands, [(v, d, 0.0) for v, d in states]) if states else None
        dE_all = self.geom.geodesic.to_reflex(options) if states else None
        out = np.empty(len(options))
        for o, Eo in enumerate(options):
            re = self.regions(Eo)
            ok = np.array([self._adjacent(rc, re) for rc in reg_c])
            slack = np.full(len(cands), np.inf)
            adm = {}
            for k, (v, d) in enumerate(states):
                if v not in adm:
                    adm[v] = self.admissible(Eo, v)
                if adm[v][d]:
                    slack = np.minimum(slack, dE_all[o, v] * self.ratio - om[:, k])
            if self.guarded:
                slack = np.minimum(slack, self._guard_from(dE_reg[o], esc_c, prev_c))
            out[o] = np.where(ok, slack, -np.inf).max()
        return out

    # ------------------------------------------------------------------------------------------
    # the eq. 3.1 guard (docs/step.md "The eq. 3.1 guard")

    def _guard_parts(self, pts):
        """Per point: its escapable regions (MVG-adjacent to no region of it) and d(x, Prev(R)).
        → (n, num_regions) bool, (n, num_regions)"""
        pts = np.atleast_2d(np.asarray(pts, dtype=np.float64))
        member = region_distances._membership(self.geom, pts)
        return (region_distances.escapable_regions(self.geom, pts, member),
                region_distances.prevention_distances(self.geom, pts, member))

    def _guard_from(self, dE, esc, prev) -> np.ndarray:
        """Guard slacks min over escapable R of d(E, R)·vp/ve − d(x, Prev(R)) (+inf where nothing is
        escapable), from d(E, R) (num_regions,) and :meth:`_guard_parts` of the points. → (n,)"""
        return np.where(esc, np.asarray(dE)[None, :] * self.ratio - prev, np.inf).min(axis=1)

    def guard_slack(self, E, pts) -> np.ndarray:
        """The exact eq. 3.1 guard slack of each point of ``pts`` (n, 2) against the evader at E:
        min over the point's escapable regions R of d(E, R)·vp/ve − d(x, Prev(R)), +inf when nothing
        is escapable; −vp · ``precompute.starts.eq31_margin``. Computed whatever ``spec.guard``. → (n,)"""
        E = np.asarray(E, dtype=np.float64).reshape(2)
        pts = np.atleast_2d(np.asarray(pts, dtype=np.float64))
        if not len(pts):
            return np.zeros(0)
        dE = region_distances.distances_to_regions(self.geom, E[None])[0]
        return self._guard_from(dE, *self._guard_parts(pts))

    def region_gaps(self, E, P) -> tuple[np.ndarray, np.ndarray]:
        """P's escapable regions (increasing index) and their gaps d(E, R)/ve − d(P, Prev(R))/vp (a
        time: negative where the evader reaches R before the pursuer reaches a prevention region).
        → (regions (m,), gaps (m,))"""
        E = np.asarray(E, dtype=np.float64)
        esc, prev = self._guard_parts(np.asarray(P, dtype=np.float64)[None])
        regs = np.flatnonzero(esc[0])
        if not len(regs):
            return regs, np.zeros(0)
        dE = region_distances.distances_to_regions(self.geom, E[None])[0]
        return regs, dE[regs] / self.spec.ve - prev[0, regs] / self.spec.vp

    def region_dash_targets(self, E, P, G: int = 4) -> tuple[list[int], np.ndarray, np.ndarray]:
        """The adversary's region-dash targets: the G escapable regions of P of least gap (fewer if
        fewer are escapable; exact ties in gap go to the lower index), in increasing region index.
        → (targets, escapable regions, their gaps)"""
        regs, gaps = self.region_gaps(E, P)
        picked = regs[np.argsort(gaps, kind="stable")[:G]]
        return sorted(int(r) for r in picked), regs, gaps

    def toward_region(self, E, region: int, L) -> np.ndarray:
        """The region dash: min(L, |f − E|) straight towards the first point f of the geodesic E → R,
        or towards the region's vertex average when E is already in the (closed) region
        (``precompute.starts.region_first_point``)."""
        E = np.asarray(E, dtype=np.float64)
        f = region_distances.region_first_point(self.geom, E, region, self.tol)
        return E.copy() if f is None else self._leg(E, f, L)

    def plan_step(self, E, P, state: int, w: float = 0.0) -> tuple[np.ndarray, int, int]:
        """One move of a planning evader from (E_t, P_t). ``state``: the waypoint index (waypoints) or
        the target reflex vertex, −1 = none (rvg_tour); ignored otherwise. → (E_new, state, choice)"""
        policy = self._evader
        if not policy.plans:
            raise ValueError(f"{self.spec.evader!r} is not a planning evader")
        E_new, _, state, choice = policy.fn(self, np.asarray(E, dtype=np.float64), np.asarray(P, dtype=np.float64),
                                            0.0, state, 0.0, w)
        return E_new, state, choice

    @evader_policy("shortest_escape", plans=True)
    def _evade_shortest_escape(self, E, P, heading, state, z, w):
        """Dash at the most urgent active threat; stay when there is none."""
        L = self.spec.ve * self.spec.dt
        times = self.threat_times(E, P)
        j = self._urgent(times)
        if j < 0:
            return E.copy(), heading, state, -1
        v, d, _, _ = times[j]
        return self.dash(E, v, d, L), heading, state, 2 * v + d

    @evader_policy("waypoints", plans=True, start_state=0)
    def _evade_waypoints(self, E, P, heading, state, z, w):
        """Toward waypoint ``state``, moving on to the next once on it (the last one is kept)."""
        L = self.spec.ve * self.spec.dt
        i = int(state)
        wp = self._waypoints
        if np.linalg.norm(E - wp[i]) <= self.tol and i < len(wp) - 1:
            i += 1
        return self.toward(E, wp[i], L, dX=self._waypoint_dist[i]), heading, i, i

    @evader_policy("rvg_tour", plans=True, uses_w=True)
    def _evade_rvg_tour(self, E, P, heading, state, z, w):
        """Toward the target reflex vertex ``state`` (first the nearest one); once on it, on to the RVG
        neighbour picked by the uniform w."""
        L = self.spec.ve * self.spec.dt
        target = int(state)
        if self.geom.num_reflex == 0:
            return E.copy(), heading, -1, -1
        if target < 0:
            target = int(np.argmin(self.geom.geodesic.to_reflex(E[None])[0]))
        nb = self._neighbours[target]
        if np.linalg.norm(E - self.geom.reflex[target].xy) <= self.tol and nb:
            target = nb[int(math.floor(float(w) * len(nb)))]
        xy = self.geom.reflex[target].xy
        return self.toward(E, xy, L, dX=self.geom.geodesic.D[:, target]), heading, target, target

    @evader_policy("adversary", plans=True)
    def _evade_adversary(self, E, P, heading, state, z, w):
        """A feasible escape if there is one, else the option (stay, H headings, a dash per active
        threat; with the guard also G = 4 region dashes) whose S-set reply value is least."""
        L = self.spec.ve * self.spec.dt
        times = self.threat_times(E, P)
        j = self._urgent(times)
        H = len(self._evader_headings)
        if j >= 0 and times[j][2] < times[j][3] - self.time_tol:  # an escape is feasible: take it
            v, d, _, _ = times[j]
            return self.dash(E, v, d, L), heading, state, H + 1 + j
        targets = []
        if self.guarded:
            targets, regs, gaps = self.region_dash_targets(E, P, REGION_DASHES)
            if len(regs) and gaps.min() < -self.time_tol:  # a region is reached first: escape there
                r = int(regs[lowest_within(gaps, self.time_tol)])
                k = targets.index(r) if r in targets else len(targets)  # the choice index: informational
                return self.toward_region(E, r, L), heading, state, H + 1 + len(times) + k
        opts = [E.copy()]
        m, _ = self._move_lengths(self._free_lengths(E, self._evader_headings, L), L)
        opts.extend(E[None] + m[:, None] * self._evader_headings)
        opts.extend(self.dash(E, v, d, L) for v, d, _, _ in times)
        opts.extend(self.toward_region(E, r, L) for r in targets)
        reply = self.reply_values(np.array(opts), P)
        o = lowest_within(reply, self.tol)
        return opts[o], heading, state, o

    # ------------------------------------------------------------------------------------------
    # a whole trajectory

    def surveillance(self, E, P) -> bool:
        """Some region of P is MVG-adjacent to some region of E."""
        return self._adjacent(self.regions(P), self.regions(E))

    def start_in_s(self, E, P) -> bool:
        """P ∈ S(E, P): the pursuer starts in the S set of its own start (docs/step.md "Escape
        accounting"; eq. 5.1 only, whatever the guard)."""
        return self._start(E, P)[0]

    def start_guarded(self, E, P) -> bool:
        """start_in_s and the exact guard slack of P against E is ≥ −tol (whatever the guard)."""
        return self._start(E, P)[1]

    def _start(self, E, P) -> tuple[bool, bool, float, float]:
        """(start_in_s, start_guarded, min_slack(P) for S(E, P), guard slack of P against E)."""
        E = np.asarray(E, dtype=np.float64)
        P = np.asarray(P, dtype=np.float64)
        slack = self.min_slack(P, self.constraints(E, P))
        guard = float(self.guard_slack(E, P[None])[0])
        in_s = self._adjacent(self.regions(P), self.regions(E)) and slack >= -self.tol
        return bool(in_s), bool(in_s and guard >= -self.tol), slack, guard

    def escape_kind(self, E_prev, E_new, P_new) -> tuple[str, int]:
        """The kind of an escape by the move E_prev → E_new with the pursuer at P_new, and the region
        escaped into (the lowest-index region of E_new that no region of P_new sees): "type2" if the
        move passes within ve·Δt (+ tol) of a reflex vertex touching one of those regions, else "type1"."""
        rp = self.regions(P_new)
        esc = [int(r) for r in self.regions(E_new) if not (len(rp) and self.geom.mvg_mat[rp, r].any())]
        if not esc:
            return "", -1
        a, b = np.asarray(E_prev, dtype=np.float64), np.asarray(E_new, dtype=np.float64)
        reach = self.spec.ve * self.spec.dt + self.tol
        for v, pairs in enumerate(self.geom.incidence):
            if any(r in esc for r, _ in pairs):
                xy = self.geom.reflex[v].xy
                d = b - a
                along = 0.0 if not d.any() else min(max(float(np.dot(xy - a, d) / np.dot(d, d)), 0.0), 1.0)
                if np.linalg.norm(a + along * d - xy) <= reach:
                    return "type2", esc[0]
        return "type1", esc[0]

    def line_of_sight(self, E, P) -> bool:
        return bool(self.geom.geodesic.visible(np.asarray(E, dtype=np.float64), np.asarray(P, dtype=np.float64))[0])

    def run(self, E0, P0, heading0: float = 0.0, z: np.ndarray | None = None, w: np.ndarray | None = None,
            trace_stride: int = 0) -> dict:
        """T steps from (E0, P0). ``z`` are the standard normals z_1..z_T of the random walk (drawn
        from ``np.random.default_rng(0)`` when None); ``w`` the per-step uniforms in [0, 1) of
        rvg_tour (zeros when None). The result holds docs/step.md's per-trajectory results, the full
        ``path`` [(E_t, P_t) for t = 0..T], ``evader_choice`` (one int per step taken, see the module
        docstring) and, when ``trace_stride`` = k > 0, ``trace``: arrays E (n, 2), P (n, 2), threat (n,)
        (flattened 2v + δ of the most urgent threat, −1 if none), t_e (n,), t_pe (n,) (inf if none),
        s_empty (n,) and slack (n,) of the step that led there, recorded after steps k, 2k, …
        (n = T // k) from the state after the step; ``step_s_empty`` and ``step_slack`` hold those
        of every step taken (up to the escape). With the guard, the S set and the steps' slacks are
        S_g's and the scores (docs/step.md "The eq. 3.1 guard"). Escape accounting (docs/step.md):
        ``start_in_s``, ``start_guarded``, ``first_s_empty_cause`` ("region", "threat", "guard"),
        ``escape_kind``, ``escape_region``, ``in_s_before_escape``, ``slack_before_escape`` (NaN without
        an escape)."""
        T = self.spec.steps
        policy = self._evader
        if z is None:
            z = np.random.default_rng(0).standard_normal(T)
        z = np.asarray(z, dtype=np.float64)
        if policy.uses_z and len(z) < T:
            raise ValueError(f"need {T} normals z, got {len(z)}")
        w = np.zeros(T) if w is None else np.asarray(w, dtype=np.float64)
        if policy.uses_w:
            if w.ndim != 1 or len(w) < T:
                raise ValueError(f"need {T} uniforms w, got shape {w.shape}")
            if not ((w[:T] >= 0) & (w[:T] < 1)).all():
                raise ValueError("the uniforms w must lie in [0, 1)")
        k = int(trace_stride)
        if k < 0 or k != trace_stride:
            raise ValueError(f"trace_stride must be an integer >= 0, got {trace_stride!r}")
        E = np.asarray(E0, dtype=np.float64).copy()
        P = np.asarray(P0, dtype=np.float64).copy()
        heading = float(heading0)
        state = policy.start_state
        start_in_s, start_guarded, start_slack, start_guard = self._start(E, P)
        if self.guarded:
            start_slack = min(start_slack, start_guard)
        res = {
            "escaped": False,
            "escape_step": -1,
            "los_lost_step": -1,
            "first_s_empty_step": -1,
            "s_empty_steps": 0,
            "min_slack": math.inf,
            "start_surveilled": self.surveillance(E, P),  # not part of step.md: step 0 is never checked
            "start_in_s": start_in_s,
            "start_guarded": start_guarded,
            "first_s_empty_cause": "",
            "escape_kind": "",
            "escape_region": -1,
            "in_s_before_escape": False,
            "slack_before_escape": math.nan,
        }
        path = [(E.copy(), P.copy())]
        choices = []
        step_s_empty, step_slack = [], []  # per step taken: S-empty flag, min slack of P_{t+1}
        rows = []  # trace rows (E, P, threat, t_e, t_pe, s_empty, slack)
        s_empty, slack = False, math.inf  # "the last step's", before any step

        def record():
            idx, te, tpe = self.most_urgent(E, P)
            rows.append((E.copy(), P.copy(), idx, te, tpe, s_empty, slack))

        for t in range(1, T + 1):
            E, heading, state, choice = policy.fn(self, E, P, heading, state, z[t - 1] if policy.uses_z else 0.0,
                                                  float(w[t - 1]) if policy.uses_w else 0.0)
            choices.append(choice)
            E_prev = path[-1][0]
            if t == 1:  # the start's: S_g membership and score with the guard
                in_s_before, slack_before = (start_guarded if self.guarded else start_in_s), start_slack
            else:
                in_s_before, slack_before = not s_empty, slack
            P, s_empty, slack, detail = self.pursuer_step(E, P)
            step_s_empty.append(bool(s_empty))
            step_slack.append(float(slack))
            if s_empty:
                res["s_empty_steps"] += 1
                if res["first_s_empty_step"] < 0:
                    res["first_s_empty_step"] = t
                    res["first_s_empty_cause"] = detail["s_empty_cause"]
            res["min_slack"] = min(res["min_slack"], slack)
            path.append((E.copy(), P.copy()))
            if res["los_lost_step"] < 0 and not self.line_of_sight(E, P):
                res["los_lost_step"] = t
            escaped = not self.surveillance(E, P)
            if k and t % k == 0:
                record()
            if escaped:
                res["escaped"] = True
                res["escape_step"] = t
                res["escape_kind"], res["escape_region"] = self.escape_kind(E_prev, E, P)
                res["in_s_before_escape"] = bool(in_s_before)
                res["slack_before_escape"] = float(slack_before)
                break
        # escape is absorbing: E and P stay put for the remaining steps
        while len(path) < T + 1:
            path.append((E.copy(), P.copy()))
        if k:
            n = T // k
            if len(rows) < n:
                idx, te, tpe = self.most_urgent(E, P)
                rows.extend([(E.copy(), P.copy(), idx, te, tpe, s_empty, slack)] * (n - len(rows)))
            res["trace"] = {
                "E": np.array([r[0] for r in rows]).reshape(n, 2),
                "P": np.array([r[1] for r in rows]).reshape(n, 2),
                "threat": np.array([r[2] for r in rows], dtype=int).reshape(n),
                "t_e": np.array([r[3] for r in rows], dtype=np.float64).reshape(n),
                "t_pe": np.array([r[4] for r in rows], dtype=np.float64).reshape(n),
                "s_empty": np.array([r[5] for r in rows], dtype=bool).reshape(n),
                "slack": np.array([r[6] for r in rows], dtype=np.float64).reshape(n),
            }
        else:
            res["trace"] = None
        res["final_E"] = E
        res["final_P"] = P
        res["final_heading"] = heading
        res["final_evader_state"] = state
        res["evader_choice"] = np.array(choices, dtype=int)
        res["step_s_empty"] = np.array(step_s_empty, dtype=bool)
        res["step_slack"] = np.array(step_slack, dtype=np.float64)
        res["path"] = path
        return res
