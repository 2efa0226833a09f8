"""The adversary evader by brute force (issue 15, item 3; docs/step.md "Evader policies that plan").

The reference's adversary (``Reference.plan_step`` with evader ``adversary``) is checked, state by
state, against a brute-force evaluation of docs/step.md written here from the spec alone:

* (b) the feasible-escape rule: it dashes at the most urgent active threat (least t_e − t_pe, ties
  within tol/min(ve, vp) to the lowest flattened index) exactly when t_e < t_pe − tol/min(ve, vp),
  with t_e = d(E, v)/ve and t_pe = d(P, ρ(v, δ))/vp, ρ the whole prevention ray;
* (a) otherwise the one-step minimax: the options (stay, H heading moves of length ve·dt stopping
  short of walls, a dash per active threat) are scored by the S-set pursuer's best reply, max over
  the pursuer's K + 1 candidates c that keep MVG adjacency with the option of the least slack
  d(X, v)·vp/ve − d(c, Ω(v, δ)) over the threats of P's regions admissible from X (−inf if no
  candidate keeps adjacency), and the evader takes the least (ties within tol: lowest option index).

Nothing of the reference's S-set machinery is called for the expected values: regions, MVG adjacency
(read from ``geom.mvg``), free lengths, pursuer candidates, predecessors and sectors, active threats,
slacks and the argmin are all computed below from precompute's exact geometry (``geom.geodesic``,
``geom.regions``, ``geom.mvg``, ``geom.threats``, ``geom.prevention_ray``, ``omega.segments``). The only
piece of the reference that is reused is its dash point (``Reference.dash``), which
:func:`_check_dash` verifies on its own (inside W, at most ve·dt, along the geodesic to v or along the
rounding normal).

States: random (E, P) in W with surveillance holding, with E uniform, near a wall (blocked heading
moves), near an inflection ray or its end on the wall (options across a sector boundary), or on a
reflex vertex (rounding steps); three pillar5 states whose minimax move is a blocked heading move;
spike's mirror axis (options that tie up to rounding); and the spike scenario's start with E nudged
towards a spike vertex by fractions of the time tolerance (the boundary of the feasible-escape rule:
the exact tie t_e = t_pe = 2 at t = 0 must not dash).
"""

from __future__ import annotations

import math
from collections import Counter
from functools import cache

import numpy as np
import pytest
import shapely
from helpers import geometry

from pe_jax.spec import RunSpec
from precompute.geometry import SECTOR_A, SECTOR_B
from precompute.omega import compute_omega
from precompute.threats import DIR_CCW, DIR_CW
from sims.reference import Reference

VE = 1.0
DT = 0.05
H = 8  # evader headings
K = 32  # pursuer headings (RunSpec's default n_headings)
#: (map, vp/ve, random states): small maps, speed ratios where the decision varies
CASES = [("spike", 1.0, 70), ("spike", 1.5, 70), ("zigzag4", 1.0, 60), ("zigzag4", 1.5, 60),
         ("l_shape", 1.0, 25), ("l_shape", 1.5, 25), ("pillar5", 1.0, 60), ("pillar5", 1.5, 60)]
#: an edge counts as parallel to a ray when |cross(u, e)| ≤ PARALLEL·|e| (the reference's choice)
PARALLEL = 1e-12
BACKOFF = 1000.0
#: option kinds
STAY, HEADING, DASH = "stay", "heading", "dash"


@cache
def _omega(name: str, ratio: float):
    return compute_omega(geometry(name), ratio)


def _reference(name: str, vp: float) -> Reference:
    spec = RunSpec(vp=vp, ve=VE, dt=DT, steps=1, evader="adversary", pursuer="s_set", evader_headings=H,
                   n_headings=K)
    return Reference(geometry(name), _omega(name, vp / VE), spec)


# ----------------------------------------------------------------------------------------------
# docs/step.md from scratch


class BruteForce:
    """docs/step.md's adversary, evaluated option by option from precompute's geometry."""

    def __init__(self, name: str, vp: float, ve: float = VE, dt: float = DT):
        self.geom = g = geometry(name)
        self.omega = _omega(name, vp / ve)
        self.vp, self.ve, self.dt = vp, ve, dt
        self.ratio = vp / ve
        self.tol = 1e-9 * g.spec.tol.scale  # docs/step.md: 1e-9·scale in float64
        self.time_tol = self.tol / min(ve, vp)
        self.growth = g.spec.tol.inside_growth
        self.regions_arr = np.array(g.regions, dtype=object)
        n = g.num_regions
        self.adj = np.eye(n, dtype=bool)
        for i, j in g.mvg.edges():
            self.adj[i, j] = self.adj[j, i] = True
        self.vxy = np.array([r.xy for r in g.reflex]).reshape(-1, 2)
        ang = 2 * np.pi * np.arange(H) / H
        self.e_headings = np.stack([np.cos(ang), np.sin(ang)], axis=1)
        ang = 2 * np.pi * np.arange(K) / K
        self.p_headings = np.stack([np.cos(ang), np.sin(ang)], axis=1)
        self.omega_segs = {s: self.omega.segments(s) for s in self.omega.masks}

    # moving -----------------------------------------------------------------------------------

    def free_length(self, p, u, L) -> float:
        """docs/step.md "Free length", edge by edge."""
        tol = self.tol
        best = L
        for a, b in self.geom.edges:
            e = b - a
            le = math.hypot(e[0], e[1])
            den = u[0] * e[1] - u[1] * e[0]  # cross(u, e)
            if abs(den) <= PARALLEL * le:
                continue
            w = a - p
            h = (w[0] * e[1] - w[1] * e[0]) / den  # p + h·u = a + s·e
            s = (w[0] * u[1] - w[1] * u[0]) / den
            if not (-tol / le <= s <= 1 + tol / le):
                continue
            outward = e[0] * u[1] - e[1] * u[0] < 0  # cross(e, u) < 0
            if h > tol or (abs(h) <= tol and outward):
                best = min(best, h)
        return max(best, 0.0)

    def move(self, p, u, L) -> np.ndarray:
        free = self.free_length(p, u, L)
        m = max(free - BACKOFF * self.tol, 0.0) if free < L else L
        return p + m * u

    def candidates(self, P) -> np.ndarray:
        L = self.vp * self.dt
        return np.array([P] + [self.move(P, u, L) for u in self.p_headings])

    # regions, threats -------------------------------------------------------------------------

    def regions(self, pts) -> np.ndarray:
        """(N, n_regions) bool: the closed regions containing each point (within tol)."""
        pts = np.atleast_2d(pts)
        return shapely.distance(self.regions_arr[None, :], shapely.points(pts)[:, None]) <= self.growth

    def adjacent(self, ra, rb) -> bool:
        return bool(self.adj[np.ix_(ra, rb)].any())

    def threat_states(self, P) -> list[tuple[int, int]]:
        """(v, δ) in flattened order: the union of the threat tables of P's regions."""
        rp = np.flatnonzero(self.regions(P)[0])
        table = self.geom.threats[rp].any(axis=0) if len(rp) else np.zeros((self.geom.num_reflex, 2), bool)
        return [(v, d) for v in range(self.geom.num_reflex) for d in (DIR_CCW, DIR_CW) if table[v, d]]

    def admissible(self, X, v: int, dX) -> tuple[bool, bool]:
        """(ccw, cw) admissible at v for an evader at X; dX = d(X, u) for every reflex u."""
        geo = self.geom.geodesic
        xy = self.vxy[v]
        if np.linalg.norm(X - xy) <= self.tol:
            return True, True  # on v: φ undefined
        if geo.visible(X, xy)[0]:
            q = X
        else:  # the reflex vertex before v on the shortest path: d(X, u) + |u − v| = d(X, v), u sees v
            best, q = math.inf, None
            for u in range(self.geom.num_reflex):
                if u == v or not geo.visible(self.vxy[u], xy)[0]:
                    continue
                total = dX[u] + np.linalg.norm(self.vxy[u] - xy)
                if total < best:
                    best, q = total, self.vxy[u]
            assert q is not None and abs(best - dX[v]) <= 1e-9 * self.geom.spec.tol.scale
        sector = int(self.geom.reflex[v].sector_of(q - xy))
        if sector == SECTOR_A:
            return True, False
        if sector == SECTOR_B:
            return False, True
        return True, True  # M (or, by rounding, outside)

    def active(self, X, states) -> list[tuple[int, int]]:
        dX = self.geom.geodesic.to_reflex(np.asarray(X)[None])[0]
        adm = {v: self.admissible(X, v, dX) for v in {v for v, _ in states}}
        return [(v, d) for v, d in states if adm[v][d]]

    # the two rules ----------------------------------------------------------------------------

    def times(self, E, P, active):
        """t_e, t_pe of each active threat."""
        geo = self.geom.geodesic
        dE = geo.to_reflex(E[None])[0]
        rays = [self.geom.prevention_ray(v, d) for v, d in active]
        dP, _ = geo.to_segments(P[None], np.array([r.start for r in rays]), np.array([r.end for r in rays]))
        te = np.array([dE[v] for v, _ in active]) / self.ve
        return te, dP[0] / self.vp

    def urgent(self, te, tpe) -> int:
        gap = te - tpe
        return int(np.flatnonzero(gap <= gap.min() + self.time_tol)[0])

    def reply_values(self, options, P, states) -> np.ndarray:
        """The S-set pursuer's best reply to each option."""
        geo = self.geom.geodesic
        cands = self.candidates(P)
        reg_c = self.regions(cands)
        reg_o = self.regions(options)
        d_om = np.full((len(cands), len(states)), np.inf)  # d(c, Ω(v, δ)), inf for an empty Ω
        for k, s in enumerate(states):
            segs = self.omega_segs[s]
            if segs:
                segs = np.array(segs)
                d_om[:, k] = geo.to_segments(cands, segs[:, 0], segs[:, 1])[0].min(axis=1)
        out = np.empty(len(options))
        for o, X in enumerate(options):
            dX = geo.to_reflex(X[None])[0]
            adm = {v: self.admissible(X, v, dX) for v in {v for v, _ in states}}
            slack = np.full(len(cands), np.inf)
            for k, (v, d) in enumerate(states):
                if adm[v][d]:
                    slack = np.minimum(slack, dX[v] * self.ratio - d_om[:, k])
            ok = np.array([self.adjacent(np.flatnonzero(rc), np.flatnonzero(reg_o[o])) for rc in reg_c])
            out[o] = slack[ok].max() if ok.any() else -np.inf
        return out


def _check_dash(bf: BruteForce, E, v: int, d: int, X):
    """The reference's dash point at (v, δ) obeys docs/step.md: inside W, at most ve·dt from E, and
    the rounding step along the wall's inward normal (E on v) or a leg of the geodesic E → v."""
    g = bf.geom
    L = bf.ve * bf.dt
    tol = bf.tol
    step = float(np.linalg.norm(X - E))
    assert g.spec.contains(X), (E, v, d, X)
    assert step <= L + tol, (E, v, d, X)
    rv = g.reflex[v]
    if np.linalg.norm(E - rv.xy) <= tol:  # rounding step: δ = cw → left normal of v → next, ccw → of prev → v
        edge = rv.next_xy - rv.xy if d == DIR_CW else rv.xy - rv.prev_xy
        n = np.array([-edge[1], edge[0]]) / np.linalg.norm(edge)
        assert step > 0 and np.allclose((X - E) / step, n, atol=1e-9), (E, v, d, X)
        return
    # toward(E, v, L): one straight leg of a shortest path, so d(X, v) = d(E, v) − |X − E|, and the
    # leg is a full L unless it ends on a bend (a reflex vertex) or on v
    geo = g.geodesic
    dE, dX = geo.to_reflex(E[None])[0][v], geo.to_reflex(X[None])[0][v]
    assert abs(dX - (dE - step)) <= 1e-9 * g.spec.tol.scale, (E, v, d, X, dE, dX, step)
    on_bend = np.linalg.norm(bf.vxy - X, axis=1).min() <= tol
    assert abs(step - L) <= tol or on_bend, (E, v, d, X, step)


def expected_choice(bf: BruteForce, ref: Reference, E, P):
    """docs/step.md's adversary at (E, P) → (branch, option index o, option point, kind, detail)."""
    L = bf.ve * bf.dt
    states = bf.threat_states(P)
    active = bf.active(E, states)
    on_vertex = bool(len(bf.vxy)) and np.linalg.norm(bf.vxy - E, axis=1).min() <= bf.tol and bool(active)
    gap = None  # t_e − t_pe of the most urgent threat (None: no active threat)
    if active:
        te, tpe = bf.times(E, P, active)
        j = bf.urgent(te, tpe)
        gap = te[j] - tpe[j]
        if te[j] < tpe[j] - bf.time_tol:  # a feasible escape: dash at the most urgent threat
            v, d = active[j]
            X = ref.dash(E, v, d, L)
            _check_dash(bf, E, v, d, X)
            return "dash", H + 1 + j, X, DASH, {"gap": gap, "blocked": 0, "rounding": on_vertex}
    # the options: stay, H heading moves, a dash per active threat (flattened order)
    opts = [E.copy()] + [bf.move(E, u, L) for u in bf.e_headings]
    for v, d in active:
        X = ref.dash(E, v, d, L)
        _check_dash(bf, E, v, d, X)
        opts.append(X)
    opts = np.array(opts)
    steps = np.linalg.norm(opts[1:H + 1] - E, axis=1)
    assert (steps <= L + bf.tol).all() and all(bf.geom.spec.contains(X) for X in opts[1:H + 1])
    for u, X in zip(bf.e_headings, opts[1:H + 1]):  # the reference's move() agrees with the one here
        assert np.array_equal(ref.move(E, u, L)[0], X), (E, u)
    values = bf.reply_values(opts, P, states)
    o = int(np.flatnonzero(values <= values.min() + bf.tol)[0])  # ties within tol: the lowest index
    kind = STAY if o == 0 else HEADING if o <= H else DASH
    # rivals: other options with a finite value within 10·tol of the least (mirror images, close calls)
    near = (values <= values.min() + 10 * bf.tol) & np.isfinite(values)
    near[o] = False
    tie_decides = int(np.argmin(values)) != o  # an exact argmin would take a later option
    blocked = steps < L - bf.tol
    return "minimax", o, opts[o], kind, {"values": values, "close": int(near.sum()), "tie_decides": tie_decides,
                                         "rounding": on_vertex,
                                         "gap": gap, "blocked": int(blocked.sum()),
                                         "chose_blocked": bool(kind == HEADING and blocked[o - 1])}


# ----------------------------------------------------------------------------------------------
# states


#: how the random states' E are drawn, in turn: uniform in W, near an inflection ray (options on both
#: sides of a sector boundary), near a ray's end on the wall (heading moves across the boundary that
#: stop at the wall), near a wall (blocked heading moves)
E_KINDS = ("uniform", "uniform", "near_ray", "ray_end", "near_wall")


def _random_point(rng, g, kind: str = "uniform"):
    xmin, ymin, xmax, ymax = g.spec.polygon.bounds
    L = VE * DT
    while True:
        if kind == "near_wall":  # within 1.5 steps of the boundary
            a, b = g.edges[rng.integers(len(g.edges))]
            e = b - a
            n = np.array([-e[1], e[0]]) / np.linalg.norm(e)  # W on the left
            x = a + rng.uniform(0.05, 0.95) * e + rng.uniform(0.0, 1.5 * L) * n
        elif kind == "near_ray":  # within a step of an inflection ray (a sector boundary of its vertex)
            r = g.rays[rng.integers(len(g.rays))]
            d = r.end - r.start
            n = np.array([-d[1], d[0]]) / np.linalg.norm(d)
            x = r.start + rng.uniform(0.02, 0.98) * d + rng.uniform(-L, L) * n
        elif kind == "ray_end":  # within a step of where an inflection ray meets the wall
            x = g.rays[rng.integers(len(g.rays))].end + rng.uniform(-L, L, 2)
        else:
            x = np.array([rng.uniform(xmin, xmax), rng.uniform(ymin, ymax)])
        if g.spec.polygon.contains(shapely.Point(x)):
            return x


def random_states(name: str, n: int, seed: int):
    """n random (E, P) with surveillance (E drawn by E_KINDS in turn), plus one with E on each reflex vertex."""
    g = geometry(name)
    rng = np.random.default_rng(seed)
    out = []
    while len(out) < n:
        E = _random_point(rng, g, E_KINDS[len(out) % len(E_KINDS)])
        P = _random_point(rng, g)
        if g.surveillance_holds(E, P):
            out.append((E, P))
    for v in g.reflex:
        for _ in range(1000):
            P = _random_point(rng, g)
            if g.surveillance_holds(v.xy, P):
                out.append((v.xy.copy(), P))
                break
    return out


def spike_axis_states():
    """E and P on spike's mirror axis x = 0: mirror-image options tie up to rounding."""
    g = geometry("spike")
    out = []
    for ye in (0.5, 1.5, 2.5, 3.5):
        for yp in (-0.5, 1.0, 3.0, 6.0):
            E, P = np.array([0.0, ye]), np.array([-4.0 if yp == 6.0 else 0.0, yp])
            if g.surveillance_holds(E, P):
                out.append((E, P))
    return out


#: pillar5 states (found by a search near the inflection rays' ends) whose minimax move is a heading
#: move blocked by a wall, so that such a choice (and its 1000·tol back-off) is always compared
PILLAR5_BLOCKED = [((0.030187596528464956, 9.495976289882952), (9.655537199016635, 7.604156406201772)),
                   ((8.126358337975674, 9.985725291755418), (8.816275183845004, 2.904179516189237)),
                   ((0.04538875922751043, 9.455513289874268), (10.420099742987366, 5.94776761058022))]


# ----------------------------------------------------------------------------------------------
# the checks


def _compare(name: str, vp: float, states, log: list):
    ref = _reference(name, vp)
    bf = BruteForce(name, vp)
    bad = []
    for E, P in states:
        assert bf.geom.surveillance_holds(E, P)
        branch, o, X, kind, info = expected_choice(bf, ref, E, P)
        E_new, _, choice = ref.plan_step(E, P, -1)
        log.append((name, vp, branch, kind, info))
        if choice != o or not np.allclose(E_new, X, rtol=0, atol=1e-12 * bf.geom.spec.tol.scale):
            extra = ""
            if branch == "minimax":
                vals = info["values"]
                theirs = vals[choice] if 0 <= choice < len(vals) else None
                extra = f" values {np.array2string(vals, precision=12)} (the reference's option's value {theirs})"
            bad.append(f"{name} vp={vp} E={E.tolist()} P={P.tolist()}: expected {branch} option {o} at {X.tolist()}, "
                       f"reference chose {choice} at {E_new.tolist()}{extra}")
    return bad


@pytest.fixture(scope="module")
def outcomes():
    """Every compared state's (map, vp, branch, kind, info), and the mismatches."""
    log, bad = [], []
    for i, (name, ratio, n) in enumerate(CASES):
        bad += _compare(name, ratio * VE, random_states(name, n, seed=1500 + i), log)
    for ratio in (1.0, 1.5):
        bad += _compare("spike", ratio * VE, spike_axis_states(), log)
        bad += _compare("pillar5", ratio * VE, [(np.array(E), np.array(P)) for E, P in PILLAR5_BLOCKED], log)
    return log, bad


def test_adversary_is_the_brute_force_minimax(outcomes):
    log, bad = outcomes
    assert not bad, f"{len(bad)} of {len(log)} states disagree:\n" + "\n".join(bad[:10])


def test_brute_force_comparison_is_not_vacuous(outcomes):
    log, _ = outcomes
    branches = Counter(b for _, _, b, _, _ in log)
    kinds = Counter(k for _, _, b, k, _ in log if b == "minimax")
    per_map = Counter((n, b) for n, _, b, _, _ in log)
    constrained = sum(1 for _, _, b, _, i in log if b == "minimax" and np.isfinite(i["values"]).any()
                      and len(np.unique(i["values"])) > 1)
    ties = sum(1 for _, _, b, _, i in log if b == "minimax" and i["close"] > 0)
    tie_decides = sum(1 for _, _, b, _, i in log if b == "minimax" and i["tie_decides"])
    # (b) from both sides: dashes, and minimax steps that had an active threat but no feasible escape
    no_escape = sum(1 for _, _, b, _, i in log if b == "minimax" and i["gap"] is not None)
    blocked = sum(1 for _, _, b, _, i in log if b == "minimax" and i["blocked"] > 0)
    chose_blocked = sum(1 for _, _, b, _, i in log if b == "minimax" and i["chose_blocked"])
    rounding = Counter(b for _, _, b, _, i in log if i["rounding"])
    print(f"\n{len(log)} states: branches {dict(branches)} (minimax with an active threat {no_escape}); "
          f"minimax kinds {dict(kinds)}; "
          f"per map {dict(per_map)}; minimax with distinct finite values {constrained}; with near-ties {ties} "
          f"(the tie rule beats an exact argmin {tie_decides}); "
          f"with a blocked heading move {blocked} (chosen {chose_blocked}); "
          f"E on a reflex vertex (dashes are rounding steps) {dict(rounding)}")
    assert branches["dash"] > 0 and branches["minimax"] > 0 and no_escape > 0
    assert kinds[STAY] > 0 and kinds[HEADING] > 0 and kinds[DASH] > 0
    # both branches on the two maps the issue names
    for name in ("spike", "zigzag4"):
        assert per_map[(name, "dash")] > 0 and per_map[(name, "minimax")] > 0, name
    assert constrained > 0  # the values decide, not just the tie rule
    assert ties > 0 and tie_decides > 0  # options within tol of the least (mirror images): the tie rule decides
    assert blocked > 0 and chose_blocked > 0  # heading moves that stop short of a wall, one of them chosen
    assert sum(rounding.values()) > 0  # dash options that are rounding steps


# ----------------------------------------------------------------------------------------------
# (b) at the boundary: the spike scenario's exact tie t_e = t_pe = 2


#: (vertex nudged towards, frac, dashes, position of the most urgent threat among the two active ones)
BOUNDARY = [
    (0, 0.0, False, 0),  # the exact tie t_e = t_pe = 2 (both threats; the lower index is the most urgent)
    (0, 0.5, False, 0),
    (0, 0.9, False, 0),
    (0, 1.1, True, 0),
    (0, 2.0, True, 0),
    (0, 100.0, True, 0),
    # towards the second vertex: its gap is −frac·tol, the first's −frac/2·tol (cos 60°); at frac = 1.5
    # the first is within tol of the least, so it is the most urgent, and −0.75·tol is no escape
    (1, 1.5, False, 0),
    (1, 4.0, True, 1),  # the first (−2·tol) is no longer within tol of the least (−4·tol)
]


@pytest.mark.parametrize("target, frac, dashes, urgent", BOUNDARY)
def test_feasible_escape_boundary_on_the_spike_scenario(target, frac, dashes, urgent):
    g = geometry("spike")
    sc = g.spec.scenario("slower_evader")
    ref = _reference("spike", sc.vp)
    bf = BruteForce("spike", sc.vp, sc.ve)
    assert sc.ve == VE and bf.time_tol == bf.tol  # ve < vp: time_tol = tol/ve, and ve = 1
    E0, P = np.array(sc.evader, dtype=float), np.array(sc.pursuer, dtype=float)
    assert np.allclose([v.xy for v in g.reflex], [[1.0, 4.0], [-1.0, 4.0]])
    # nudge E straight towards the target vertex (visible): its t_e drops by frac·time_tol
    v_xy = g.reflex[target].xy
    E = E0 + frac * bf.time_tol * bf.ve * (v_xy - E0) / np.linalg.norm(v_xy - E0)
    active = bf.active(E, bf.threat_states(P))
    assert [v for v, _ in active] == [0, 1]
    te, tpe = bf.times(E, P, active)
    assert np.allclose(te, 2.0, atol=1e-6) and np.allclose(tpe, 2.0, atol=1e-6)  # the scenario's tie
    gap = te - tpe
    want = -frac * bf.time_tol * np.array([1.0, 0.5] if target == 0 else [0.5, 1.0])
    assert np.allclose(gap, want, rtol=1e-3, atol=1e-14), (gap, want)
    assert bf.urgent(te, tpe) == urgent
    branch, o, X, _, _ = expected_choice(bf, ref, E, P)
    assert (branch == "dash") == dashes
    E_new, _, choice = ref.plan_step(E, P, -1)
    assert choice == o and np.allclose(E_new, X, rtol=0, atol=1e-12)
    if dashes:  # recorded as the option that dashes at the most urgent threat
        assert choice == H + 1 + urgent
    else:
        assert choice <= H + len(active)
