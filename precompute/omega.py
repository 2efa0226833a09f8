"""Ω-borders (definitions §3–§4, thesis §5.3.1): escape paths over the RVG, the per-path refinement of
Algorithms 1–3, the fixed point over (vertex, direction) states, and the environment-only verdict.

A state (v, δ) is a reflex vertex with a rounding direction (δ = 0 ccw, 1 cw); its prevention ray
ρ(v, δ) is discretised into samples (both end points included) and a border is a boolean mask over
them. Reach(X, r) keeps the samples within geodesic distance r (+ ``REACH_TOL`` · scale) of some
sample of X; the distances between the samples of the two rays of every RVG leg are computed once
(:class:`LegDistances`) and reused for every speed ratio.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import networkx as nx
import numpy as np
import shapely

from precompute.build import MapGeometry
from precompute.errors import PeJaxError
from precompute.threats import DIR_CCW, DIR_CW, PREVENTION_RAY

#: Reach comparisons d ≤ r allow this much (× map scale) so that single-point borders — the reflex
#: vertex itself, where d = r exactly — survive floating-point rounding.
REACH_TOL = 1e-9
#: Default sample spacing of the prevention rays, as a fraction of the map scale.
DEFAULT_SPACING_FRACTION = 1 / 200
#: Default cap on the number of enumerated escape paths.
DEFAULT_PATH_CAP = 10**6
#: Default cap on the refinement passes of one cycle.
DEFAULT_CYCLE_CAP = 10_000

DIR_NAMES = ("ccw", "cw")
DIR_INDEX = {"ccw": DIR_CCW, "cw": DIR_CW}

State = tuple[int, int]  # (reflex vertex, direction)


class PathExplosion(PeJaxError):
    """Escape-path enumeration passed its cap."""


@dataclass(frozen=True)
class EscapePath:
    """A taut sequence of states; a cycle returns from its last state to its first (definitions §3)."""

    states: tuple[State, ...]
    cycle: bool = False

    def __str__(self) -> str:
        s = " → ".join(f"{v}({DIR_NAMES[d]})" for v, d in self.states)
        return s + (f" → {self.states[0][0]}({DIR_NAMES[self.states[0][1]]})" if self.cycle else "")


def default_spacing(geom: MapGeometry) -> float:
    """DEFAULT_SPACING_FRACTION of the map's rotation-invariant scale: the longer side of its
    minimum-area bounding rectangle (shapely's oriented envelope). A rotated copy of a map gets the
    same samples per ray, which the bounding box (the tolerances' scale) would not give; for a map
    whose least rectangle is its axis-aligned box the two agree (every bundled map but zigzag4)."""
    env = np.asarray(shapely.oriented_envelope(geom.spec.polygon).exterior.coords)
    side = float(np.linalg.norm(np.diff(env, axis=0), axis=1).max())
    return (side if side > 0 else geom.spec.tol.scale) * DEFAULT_SPACING_FRACTION


def state_ray_index(state: State) -> int:
    """Index into ``geom.rays`` of the prevention ray of (v, δ)."""
    v, d = state
    return 2 * v + PREVENTION_RAY[d]


# ----------------------------------------------------------------------------------------------
# taut successors and path enumeration


def successors(geom: MapGeometry, rvg: nx.Graph | None = None) -> dict[State, list[State]]:
    """Taut successors: (w, δ') follows (v, δ) iff the RVG leg v→w leaves v in δ and arrives in δ'."""
    rvg = geom.rvg if rvg is None else rvg
    succ: dict[State, list[State]] = {(v.index, d): [] for v in geom.reflex for d in (DIR_CCW, DIR_CW)}
    for u, w in rvg.edges():
        for a, b in ((u, w), (w, u)):
            dep, arr = geom.legs[(a, b)]
            if dep is not None and arr is not None:
                succ[(a, DIR_INDEX[dep])].append((b, DIR_INDEX[arr]))
    for lst in succ.values():
        lst.sort()
    return succ


def single_vertex_paths(geom: MapGeometry) -> list[EscapePath]:
    return [EscapePath(((v.index, d),)) for v in geom.reflex for d in (DIR_CCW, DIR_CW)]


def tree_paths(geom: MapGeometry, cap: int = DEFAULT_PATH_CAP) -> list[EscapePath]:
    """The thesis' enumeration on a tree RVG: from every root, the path to every leaf, cut at its
    first non-taut vertex (the evader cannot round a vertex both ways), plus the single-vertex paths.
    """
    rvg = geom.rvg
    if rvg.number_of_nodes() and not nx.is_tree(rvg):
        raise PeJaxError(
            f"--paths tree needs a tree RVG, but the RVG of '{geom.spec.name}' has "
            f"{rvg.number_of_edges()} edges on {rvg.number_of_nodes()} vertices "
            f"({'disconnected' if not nx.is_connected(rvg) else 'with cycles'}); "
            "use --paths simple:H or --method fixedpoint"
        )
    paths = single_vertex_paths(geom)
    seen = {p.states for p in paths}
    leaves = [n for n in rvg.nodes() if rvg.degree(n) <= 1]
    for root in rvg.nodes():
        tree_pred = nx.single_source_shortest_path(rvg, root)
        for leaf in leaves:
            if leaf == root:
                continue
            verts = tree_pred[leaf]
            states = _taut_prefix(geom, verts)
            if len(states) > 1 and states not in seen:
                seen.add(states)
                paths.append(EscapePath(states))
                if len(paths) > cap:
                    raise PathExplosion(_explosion_message(len(paths), cap, "tree"))
    return paths


def _taut_prefix(geom: MapGeometry, verts: list[int]) -> tuple[State, ...]:
    dep0, arr = geom.legs[(verts[0], verts[1])]
    states = [(verts[0], DIR_INDEX[dep0]), (verts[1], DIR_INDEX[arr])]
    for k in range(1, len(verts) - 1):
        dep, arr = geom.legs[(verts[k], verts[k + 1])]
        if DIR_INDEX[dep] != states[-1][1]:
            break
        states.append((verts[k + 1], DIR_INDEX[arr]))
    return tuple(states)


def simple_paths(geom: MapGeometry, horizon: int, cap: int = DEFAULT_PATH_CAP) -> list[EscapePath]:
    """All taut simple paths of at most ``horizon`` vertices, and the taut cycles among them
    (a path whose last state has its first state as a taut successor)."""
    if horizon < 1:
        raise PeJaxError(f"simple:H needs H ≥ 1, got {horizon}")
    succ = successors(geom)
    paths: list[EscapePath] = []

    def push(p: EscapePath) -> None:
        paths.append(p)
        if len(paths) > cap:
            raise PathExplosion(_explosion_message(len(paths), cap, f"simple:{horizon}"))

    for start in sorted(succ):
        stack: list[tuple[State, ...]] = [(start,)]
        while stack:
            states = stack.pop()
            push(EscapePath(states))
            last = states[-1]
            used = {v for v, _ in states}
            for nxt in succ[last]:
                if nxt == states[0] and len(states) > 1:
                    push(EscapePath(states, cycle=True))
                elif nxt[0] not in used and len(states) < horizon:
                    stack.append(states + (nxt,))
    return paths


def _explosion_message(count: int, cap: int, mode: str) -> str:
    return (
        f"escape-path enumeration ({mode}) passed the cap of {cap:,} paths (reached {count:,}); "
        "use --paths simple:H with a smaller H, or --method fixedpoint, which needs no enumeration"
    )


def parse_paths_mode(mode: str) -> tuple[str, int | None]:
    if mode == "tree":
        return "tree", None
    if mode.startswith("simple:"):
        try:
            h = int(mode.split(":", 1)[1])
        except ValueError:
            h = 0
        if h >= 1:
            return "simple", h
    raise PeJaxError(f"unknown --paths '{mode}': use tree or simple:H with H ≥ 1")


def enumerate_paths(geom: MapGeometry, mode: str, cap: int = DEFAULT_PATH_CAP) -> list[EscapePath]:
    kind, h = parse_paths_mode(mode)
    return tree_paths(geom, cap) if kind == "tree" else simple_paths(geom, h, cap)


def path_counts(paths: list[EscapePath]) -> dict[str, int]:
    return {
        "total": len(paths),
        "single_vertex": sum(len(p.states) == 1 for p in paths),
        "sequences": sum(len(p.states) > 1 and not p.cycle for p in paths),
        "cycles": sum(p.cycle for p in paths),
        "longest": max((len(p.states) for p in paths), default=0),
    }


# ----------------------------------------------------------------------------------------------
# ray samples and the leg distance matrices


@dataclass
class LegDistances:
    """Samples of every prevention ray and geodesic distances between the samples of RVG legs.

    ``samples[k]`` is (n_k, 2) for ray k of ``geom.rays``; ``pair[(k, l)]`` is (n_k, n_l).
    ``vertex_distance[(u, w)]`` is the geodesic distance between reflex vertices u and w.
    """

    spacing: float
    samples: list[np.ndarray]
    pair: dict[tuple[int, int], np.ndarray]
    vertex_distance: dict[tuple[int, int], float]
    seconds: float = 0.0

    @property
    def num_samples(self) -> int:
        return sum(len(s) for s in self.samples)


def sample_ray(start: np.ndarray, end: np.ndarray, spacing: float) -> np.ndarray:
    """Evenly spaced samples from start to end, both included, at most ``spacing`` apart. → (n, 2)."""
    length = float(np.linalg.norm(end - start))
    n = max(2, int(math.ceil(length / spacing - 1e-9)) + 1)
    t = np.linspace(0.0, 1.0, n)[:, None]
    return start[None] * (1 - t) + end[None] * t


def leg_distances(geom: MapGeometry, spacing: float | None = None, rvg: nx.Graph | None = None) -> LegDistances:
    """Sample the prevention rays and compute the sample distance matrices of every taut RVG leg."""
    t0 = time.perf_counter()
    spacing = default_spacing(geom) if spacing is None else float(spacing)
    if not (spacing > 0 and math.isfinite(spacing)):
        raise PeJaxError(f"--spacing must be a positive length, got {spacing}")
    samples = [sample_ray(r.start, r.end, spacing) for r in geom.rays]
    succ = successors(geom, rvg)
    wanted: set[tuple[int, int]] = set()
    vdist: dict[tuple[int, int], float] = {}
    geod = geom.geodesic
    for (v, d), lst in succ.items():
        for w, d2 in lst:
            k, l = state_ray_index((v, d)), state_ray_index((w, d2))
            wanted.add((min(k, l), max(k, l)))
            vdist[(v, w)] = vdist[(w, v)] = float(geod.D[v, w])
    pair: dict[tuple[int, int], np.ndarray] = {}
    if wanted:
        flat = np.concatenate(samples)
        offs = np.concatenate([[0], np.cumsum([len(s) for s in samples])])
        direct = geod.to_reflex_direct(flat)  # (S, R) straight-line where visible, else inf
        to_reflex = geod.to_reflex(flat, direct)  # (S, R) geodesic sample → reflex vertex
        hulls = shapely.convex_hull(
            shapely.multipoints([np.vstack([samples[k][[0, -1]], samples[l][[0, -1]]]) for k, l in sorted(wanted)])
        )
        all_visible = shapely.covers(geod.grown, hulls)  # whole ray pair mutually visible
        for (k, l), vis_all in zip(sorted(wanted), all_visible):
            P, Q = samples[k], samples[l]
            eu = np.linalg.norm(P[:, None] - Q[None], axis=-1)
            if vis_all:
                pair[(k, l)] = eu
                continue
            vis = geod.visible(np.repeat(P, len(Q), axis=0), np.tile(Q, (len(P), 1))).reshape(len(P), len(Q))
            via = (to_reflex[offs[k] : offs[k + 1], None, :] + direct[None, offs[l] : offs[l + 1], :]).min(-1)
            pair[(k, l)] = np.where(vis, eu, via)
    return LegDistances(spacing=spacing, samples=samples, pair=pair, vertex_distance=vdist,
                        seconds=time.perf_counter() - t0)


def _matrix(legs: LegDistances, k: int, l: int) -> np.ndarray:
    """Distances (n_k, n_l) between the samples of rays k and l."""
    return legs.pair[(k, l)] if k <= l else legs.pair[(l, k)].T


def reach(legs: LegDistances, src_ray: int, src_mask: np.ndarray, dst_ray: int, radius: float, tol: float) -> np.ndarray:
    """Samples of ray ``dst_ray`` within ``radius`` of a sample of ``src_ray`` in ``src_mask``. → (n_dst,) bool."""
    if not src_mask.any():
        return np.zeros(len(legs.samples[dst_ray]), dtype=bool)
    D = _matrix(legs, src_ray, dst_ray)
    return D[src_mask].min(axis=0) <= radius + tol


# ----------------------------------------------------------------------------------------------
# Ω per path (Algorithms 1–3) and the fixed point


@dataclass
class PathRefinement:
    """Masks Ω_1..Ω_n (Ω_{n+1} for cycles) of one path, with the forward pass kept for drawing."""

    path: EscapePath
    forward: list[np.ndarray]
    final: list[np.ndarray]
    iterations: int = 1
    cap_hit: bool = False


def refine_path(path: EscapePath, legs: LegDistances, ratio: float, tol: float,
                cycle_cap: int = DEFAULT_CYCLE_CAP) -> PathRefinement:
    """Thesis Algorithms 1–3 on one path: forward then backward refinement; cycles repeat with
    Ω_{n+1} ← Ω_1 until Ω_1 stops shrinking (then Ω_{n+1} ⊆ Ω_1) or empties."""
    states = list(path.states) + ([path.states[0]] if path.cycle else [])
    rays = [state_ray_index(s) for s in states]
    radii = [legs.vertex_distance[(states[i][0], states[i + 1][0])] * ratio for i in range(len(states) - 1)]
    full = [np.ones(len(legs.samples[k]), dtype=bool) for k in rays]
    omega1 = full[0]
    iterations, cap_hit, forward = 0, False, None
    while True:
        iterations += 1
        masks = [m.copy() for m in full]
        masks[0] = omega1.copy()
        if path.cycle:
            masks[-1] = omega1.copy()
        for i in range(len(masks) - 1):
            masks[i + 1] &= reach(legs, rays[i], masks[i], rays[i + 1], radii[i], tol)
        if forward is None:
            forward = [m.copy() for m in masks]
        for i in range(len(masks) - 1, 0, -1):
            masks[i - 1] &= reach(legs, rays[i], masks[i], rays[i - 1], radii[i - 1], tol)
        if not path.cycle:
            break
        new1 = masks[0]
        if not new1.any() or np.array_equal(new1, omega1) or iterations >= cycle_cap:
            cap_hit = iterations >= cycle_cap and new1.any() and not np.array_equal(new1, omega1)
            omega1 = new1
            break
        omega1 = new1
    return PathRefinement(path=path, forward=forward, final=masks, iterations=iterations, cap_hit=cap_hit)


@dataclass
class OmegaResult:
    """Ω(v, δ) for every state, as masks over the samples of its prevention ray."""

    geom: MapGeometry
    legs: LegDistances
    ratio: float
    method: str
    masks: dict[State, np.ndarray]
    paths: dict = field(default_factory=dict)
    iterations: int = 0
    cap_hit: bool = False
    timings: dict[str, float] = field(default_factory=dict)

    def samples(self, state: State) -> np.ndarray:
        return self.legs.samples[state_ray_index(state)]

    def is_empty(self, state: State) -> bool:
        return not self.masks[state].any()

    def empty_states(self) -> list[State]:
        return [s for s in sorted(self.masks) if self.is_empty(s)]

    def segments(self, state: State) -> list[np.ndarray]:
        """The border as maximal runs of kept samples: a list of (2, 2) [start, end] (a single
        sample is a zero-length segment)."""
        m, xy = self.masks[state], self.samples(state)
        out = []
        idx = np.flatnonzero(m)
        if len(idx) == 0:
            return out
        breaks = np.flatnonzero(np.diff(idx) > 1)
        starts = np.concatenate([[idx[0]], idx[breaks + 1]])
        ends = np.concatenate([idx[breaks], [idx[-1]]])
        return [np.array([xy[a], xy[b]]) for a, b in zip(starts, ends)]

    def to_json(self) -> dict:
        borders = []
        for v, d in sorted(self.masks):
            ray = self.geom.rays[state_ray_index((v, d))]
            borders.append({
                "vertex": v,
                "vertex_xy": self.geom.reflex[v].xy.tolist(),
                "direction": DIR_NAMES[d],
                "ray": [ray.start.tolist(), ray.end.tolist()],
                "segments": [s.tolist() for s in self.segments((v, d))],
                "kept_samples": int(self.masks[(v, d)].sum()),
                "samples": int(len(self.masks[(v, d)])),
                "empty": self.is_empty((v, d)),
            })
        return {
            "map": self.geom.spec.name,
            "sha256": self.geom.spec.sha256,
            "ratio": self.ratio,
            "method": self.method,
            "spacing": self.legs.spacing,
            "borders": borders,
            "paths": self.paths,
            "iterations": self.iterations,
            "iteration_cap_hit": self.cap_hit,
            "timings": self.timings,
        }


def omega_per_path(geom: MapGeometry, legs: LegDistances, ratio: float, paths: list[EscapePath],
                   cycle_cap: int = DEFAULT_CYCLE_CAP,
                   on_progress: Callable[[int, int], None] | None = None) -> OmegaResult:
    """Ω(v, δ) = ∩ of Ω_1 over the enumerated paths starting with (v, δ).

    ``on_progress(done, total)`` is called every few thousand paths (long enumerations take minutes).
    """
    t0 = time.perf_counter()
    tol = REACH_TOL * geom.spec.tol.scale
    masks = {s: np.ones(len(legs.samples[state_ray_index(s)]), dtype=bool)
             for s in ((v.index, d) for v in geom.reflex for d in (DIR_CCW, DIR_CW))}
    max_it, cap_hit, cycle_its = 0, False, []
    for n_done, p in enumerate(paths):
        if on_progress is not None and n_done % 2000 == 0:
            on_progress(n_done, len(paths))
        if len(p.states) == 1:
            continue
        r = refine_path(p, legs, ratio, tol, cycle_cap)
        masks[p.states[0]] &= r.final[0]
        if p.cycle:
            cycle_its.append(r.iterations)
        max_it = max(max_it, r.iterations)
        cap_hit |= r.cap_hit
    info = path_counts(paths)
    if cycle_its:
        info["cycle_iterations_max"] = max(cycle_its)
        info["cycle_iterations_mean"] = float(np.mean(cycle_its))
    return OmegaResult(geom=geom, legs=legs, ratio=ratio, method="thesis", masks=masks, paths=info,
                       iterations=max_it, cap_hit=cap_hit,
                       timings={"refinement": time.perf_counter() - t0})


def omega_fixed_point(geom: MapGeometry, legs: LegDistances, ratio: float, max_iterations: int = 100_000) -> OmegaResult:
    """The greatest Ω with Ω(v, δ) = ρ(v, δ) ∩ ⋂ over taut successors (w, δ') of
    Reach(Ω(w, δ'), d(v, w)·Vp/Ve), iterated from the full rays (a worklist over states whose
    successors changed) until no mask changes."""
    t0 = time.perf_counter()
    tol = REACH_TOL * geom.spec.tol.scale
    succ = successors(geom)
    pred: dict[State, list[State]] = {s: [] for s in succ}
    for s, lst in succ.items():
        for t in lst:
            pred[t].append(s)
    masks = {s: np.ones(len(legs.samples[state_ray_index(s)]), dtype=bool) for s in succ}
    work = [s for s in sorted(succ) if succ[s]]
    queued = set(work)
    updates = 0
    sweeps = 0
    while work and updates < max_iterations:
        # process in rounds so the reported iteration count means "passes until stable"
        sweeps += 1
        current, work = work, []
        queued.clear()
        for s in current:
            k = state_ray_index(s)
            new = masks[s].copy()
            for t in succ[s]:
                new &= reach(legs, state_ray_index(t), masks[t], k, legs.vertex_distance[(s[0], t[0])] * ratio, tol)
                if not new.any():
                    break
            updates += 1
            if not np.array_equal(new, masks[s]):
                masks[s] = new
                for p in pred[s]:
                    if p not in queued:
                        queued.add(p)
                        work.append(p)
    return OmegaResult(geom=geom, legs=legs, ratio=ratio, method="fixedpoint", masks=masks,
                       paths={"states": len(succ), "taut_legs": sum(len(v) for v in succ.values())},
                       iterations=sweeps, cap_hit=bool(work),
                       timings={"fixed point": time.perf_counter() - t0})


def compute_omega(geom: MapGeometry, ratio: float, method: str = "fixedpoint", paths_mode: str = "tree",
                  spacing: float | None = None, legs: LegDistances | None = None,
                  paths: list[EscapePath] | None = None, path_cap: int = DEFAULT_PATH_CAP,
                  on_progress: Callable[[int, int], None] | None = None) -> OmegaResult:
    """Ω-borders at Vp/Ve = ``ratio`` by ``method`` ("thesis" over ``paths_mode`` paths, or "fixedpoint")."""
    if not (ratio >= 0 and math.isfinite(ratio)):
        raise PeJaxError(f"the velocity ratio Vp/Ve must be a non-negative number, got {ratio}")
    timings = {}
    if legs is None:
        legs = leg_distances(geom, spacing)
        timings["leg distances"] = legs.seconds
    if method == "thesis":
        if paths is None:
            t0 = time.perf_counter()
            paths = enumerate_paths(geom, paths_mode, path_cap)
            timings["path enumeration"] = time.perf_counter() - t0
        res = omega_per_path(geom, legs, ratio, paths, on_progress=on_progress)
        res.paths = {"mode": paths_mode, **res.paths}
    elif method == "fixedpoint":
        res = omega_fixed_point(geom, legs, ratio)
    else:
        raise PeJaxError(f"unknown --method '{method}': use thesis or fixedpoint")
    res.timings = {**timings, **res.timings}
    return res


# ----------------------------------------------------------------------------------------------
# the environment-only verdict


@dataclass
class CriticalRatio:
    ratio: float | None  # least Vp/Ve with no empty Ω (None: empty even at the upper bound)
    below: float | None  # a ratio just below it (within ``resolution``), where some Ω is empty
    collapsing: list[State]  # the states empty just below the critical ratio
    evaluations: int
    resolution: float


def critical_ratio(geom: MapGeometry, method: str = "fixedpoint", paths_mode: str = "tree",
                   spacing: float | None = None, resolution: float = 1e-3, upper: float = 1e3) -> CriticalRatio:
    """Least Vp/Ve at which no Ω(v, δ) is empty, by bisection (Ω grows with Vp/Ve) to ``resolution``
    (> 0: a bisection to 0 would never end)."""
    if not (math.isfinite(resolution) and resolution > 0) or not (math.isfinite(upper) and upper > 0):
        raise PeJaxError(f"critical_ratio needs a positive resolution and upper bound, got {resolution}, {upper}")
    legs = leg_distances(geom, spacing)
    paths = enumerate_paths(geom, paths_mode) if method == "thesis" else None
    evals = 0

    def empties(r: float) -> list[State]:
        nonlocal evals
        evals += 1
        return compute_omega(geom, r, method, paths_mode, legs=legs, paths=paths).empty_states()

    if empties(0.0) == []:
        return CriticalRatio(0.0, None, [], evals, resolution)
    hi = 1.0
    while empties(hi):
        hi *= 2
        if hi > upper:
            return CriticalRatio(None, upper, empties(upper), evals, resolution)
    lo = 0.0
    while hi - lo > resolution:
        mid = 0.5 * (lo + hi)
        if empties(mid):
            lo = mid
        else:
            hi = mid
    return CriticalRatio(hi, lo, empties(lo), evals, resolution)


def compare_borders(inner: OmegaResult, outer: OmegaResult) -> list[dict]:
    """Per state, how ``inner`` (e.g. the fixed point) differs from ``outer`` (e.g. the per-path
    result) on the same samples: samples kept only by one of them and the length they span."""
    rows = []
    for s in sorted(inner.masks):
        a, b = inner.masks[s], outer.masks[s]
        xy = inner.samples(s)
        only_outer = b & ~a
        only_inner = a & ~b
        step = float(np.linalg.norm(xy[1] - xy[0])) if len(xy) > 1 else 0.0
        rows.append({
            "vertex": s[0],
            "direction": DIR_NAMES[s[1]],
            "inner_samples": int(a.sum()),
            "outer_samples": int(b.sum()),
            "only_in_outer": int(only_outer.sum()),
            "only_in_inner": int(only_inner.sum()),
            "length_difference": step * int(only_outer.sum()),
            "where": [xy[i].tolist() for i in np.flatnonzero(only_outer)[[0, -1]]] if only_outer.any() else [],
        })
    return rows
