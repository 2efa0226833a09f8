"""The batched simulation kernel (definitions §5–§6, docs/step.md): one pure step for one trajectory,
``lax.scan`` over time, ``vmap`` over trajectories, ``jit`` at the boundary.

Static configuration (:class:`SimConfig`: counts, policy names, sizes, the geodesic mode) is a
frozen, hashable dataclass; every number (:class:`SimParams`: speeds, Δt, turn scale, tolerance,
waypoints) and the map (:class:`~precompute.tensors.MapTensors`) are pytrees passed as arguments,
so a new speed or map of the same shapes does not retrace.

Geodesic modes: ``exact`` evaluates every geodesic with visibility tests against all boundary edges
(docs/step.md to the letter; the reference agrees with it); ``field`` answers the many geodesic
queries of the S set (candidates, adversary options, the evader's bound) from the distance field of
:mod:`pe_jax.fields` (error ≤ √2·h) and keeps exact geometry for moves, regions, surveillance, line
of sight and the evader's own path planning. Shapes: R reflex vertices, C = K+1 pursuer candidates,
T threat slots, O adversary options.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from pe_jax import fields as F
from pe_jax import geometry as G
from pe_jax.spec import ESCAPE_KINDS, GEODESIC_MODES, GUARDS, S_EMPTY_CAUSES, RunSpec
from precompute.errors import PeJaxError
from precompute.maptensors import GUARD_CODE_INF, MapTensors
from precompute.tolerances import kernel_tolerance, wall_backoff

#: The guarded adversary's region dashes: towards this many escapable regions of least t_e − t_pe.
REGION_DASHES = 4
#: The field mode's guard minimum is taken over this many regions of least lower bound: exact where
#: the bound certifies it, else replaced by a lower bound of it (:func:`field_guard_slacks`).
GUARD_REGIONS = 32


@dataclass(frozen=True)
class SimConfig:
    """Static configuration: changing it recompiles. Built from a RunSpec by :func:`config_for`."""

    steps: int
    n_headings: int  # K pursuer headings (candidates: P plus K moves)
    evader: str  # a name of EVADER_POLICIES
    pursuer: str  # a name of PURSUER_POLICIES
    max_threats: int  # T threat slots: MapTensors.max_threats
    trace_stride: int  # 0: no traces; k: record every k-th step
    evader_headings: int  # H headings of the adversary
    geodesic: str  # "exact" or "field"
    guard: str  # "none" or "eq31": the S set judged by (pe_jax.spec.GUARDS)
    start_guard: bool  # evaluate the exact guard at t = 0 (start_guarded): with the guard or guarded starts
    local_moves: bool = False  # moves test only the field cell's edges (needs every move ≤ the margin)
    guard_window: int = 1  # m: every move ends within m field cells of its start (field_guard_slacks' bound)

    def __post_init__(self):
        for side, name, registry in (("evader", self.evader, EVADER_POLICIES),
                                     ("pursuer", self.pursuer, PURSUER_POLICIES)):
            if name not in registry:
                raise PeJaxError(f"unknown {side} policy '{name}' (known: {', '.join(registry)})")
        if self.geodesic not in GEODESIC_MODES:
            raise PeJaxError(f"unknown geodesic mode '{self.geodesic}' (known: {', '.join(GEODESIC_MODES)})")
        if self.guard not in GUARDS:
            raise PeJaxError(f"unknown guard '{self.guard}' (known: {', '.join(GUARDS)})")
        if (self.steps < 1 or self.n_headings < 1 or self.max_threats < 1 or self.trace_stride < 0
                or self.evader_headings < 1):
            raise PeJaxError(f"invalid simulation configuration: {self}")


# ----------------------------------------------------------------------------------------------
# the policy registries: one function per policy, keyed by the names the reference uses too

#: evader name → fn(cfg, prm, t, s, z, w, ctx) → (E_{t+1}, heading, goal[, judged]). ``ctx`` is the
#: S-set pursuer's Reply at P_t (the adversary models that pursuer); z, w: this step's normal and
#: uniform. ``judged``, where not None: :func:`judge_parts`' row of E_{t+1} (region_ok, score, eq. 5.1
#: slack (C,) each of ctx's candidates, E_{t+1}'s evader_view) for an E_{t+1} in W (the adversary has
#: judged it among its options); otherwise the step keeps E_{t+1} in W and judges it.
EVADER_POLICIES: dict[str, Callable] = {}
#: pursuer name → fn(cfg, prm, t, s, E_new, ctx, judged) → (P_{t+1}, its min slack or None). ``judged``
#: = (region_ok, min slack) of ctx's candidates against E_{t+1} and E_{t+1}'s evader_view for ctx's
#: slots: a pursuer that moves to a candidate returns that candidate's slack; None (a pursuer off the
#: candidates): the step evaluates P_{t+1}.
PURSUER_POLICIES: dict[str, Callable] = {}


def _register(registry: dict, name: str):
    def add(fn):
        if name in registry:
            raise ValueError(f"policy '{name}' registered twice")
        registry[name] = fn
        return fn

    return add


def evader_policy(name: str):
    """Register ``fn(cfg, prm, t, s, z, w, ctx) → (E_new, heading, goal[, judged])`` as evader ``name``."""
    return _register(EVADER_POLICIES, name)


def pursuer_policy(name: str):
    """Register ``fn(cfg, prm, t, s, E_new, ctx, judged) → (P_new, slack or None)`` as pursuer ``name``."""
    return _register(PURSUER_POLICIES, name)


@partial(jax.tree_util.register_dataclass,
         data_fields=["vp", "ve", "dt", "turn_sigma", "tol", "backoff", "waypoints"], meta_fields=[])
@dataclass(frozen=True)
class SimParams:
    """Numeric parameters (a pytree; vmap over it to sweep speeds)."""

    vp: jax.Array  # () pursuer speed
    ve: jax.Array  # () evader speed
    dt: jax.Array  # () time step
    turn_sigma: jax.Array  # () random-walk heading noise per step, radians
    tol: jax.Array  # () geometric tolerance, a length
    backoff: jax.Array  # () how far short of a wall a blocked mover stops, a length
    waypoints: jax.Array  # (M, 2) the waypoints evader's route (M ≥ 1)


_STATE_FIELDS = ["E", "P", "heading", "goal", "escaped", "escape_step", "los_lost_step", "first_s_empty_step",
                 "s_empty_steps", "min_slack", "s_empty", "slack", "start_in_s", "start_guarded",
                 "first_s_empty_cause", "escape_kind", "escape_region", "in_s_before_escape", "slack_before_escape"]

#: the codes of escape_kind and first_s_empty_cause: 1 + the index in pe_jax.spec's name tuples, 0 none
TYPE1, TYPE2 = 1 + ESCAPE_KINDS.index("type1"), 1 + ESCAPE_KINDS.index("type2")
CAUSE_REGION, CAUSE_THREAT, CAUSE_GUARD = (1 + S_EMPTY_CAUSES.index(c) for c in ("region", "threat", "guard"))


@partial(jax.tree_util.register_dataclass, data_fields=_STATE_FIELDS, meta_fields=[])
@dataclass(frozen=True)
class TrajState:
    """One trajectory's state and running results (batched: every field gets a leading B axis)."""

    E: jax.Array  # (2,) evader
    P: jax.Array  # (2,) pursuer
    heading: jax.Array  # () random-walk heading
    goal: jax.Array  # () int32: waypoint index (waypoints) or target reflex vertex (rvg_tour); −1 at the start
    escaped: jax.Array  # () bool
    escape_step: jax.Array  # () int32, −1 if none
    los_lost_step: jax.Array  # () int32, −1 if none
    first_s_empty_step: jax.Array  # () int32, −1 if none
    s_empty_steps: jax.Array  # () int32
    min_slack: jax.Array  # () float, +inf if never constrained
    s_empty: jax.Array  # () bool: the last step taken was S-empty (False at the start)
    slack: jax.Array  # () float: the min slack (score, guarded) of the last step's P_{t+1}; at the start P_0's (set
    #                   by rollout; +inf before)
    start_in_s: jax.Array  # () bool: P_0 ∈ S(E_0, P_0) (set by rollout)
    start_guarded: jax.Array  # () bool: also the exact eq. 3.1 guard holds at the start (set by rollout)
    first_s_empty_cause: jax.Array  # () int32: CAUSE_* code of the first S-empty step (0: none)
    escape_kind: jax.Array  # () int32: TYPE1 or TYPE2 (0: no escape)
    escape_region: jax.Array  # () int32: the region escaped into (−1: no escape)
    in_s_before_escape: jax.Array  # () bool: the step before the escape was not S-empty (t = 0: start_in_s, or
    #                                start_guarded with the guard)
    slack_before_escape: jax.Array  # () float: ``slack`` of the state before the escape (NaN: no escape)


@partial(jax.tree_util.register_dataclass, data_fields=["E", "P", "threat", "t_e", "t_pe", "s_empty", "slack"],
         meta_fields=[])
@dataclass(frozen=True)
class Trace:
    """Every ``trace_stride``-th state after the step (batched: (B, n, ...)): positions, the most
    urgent threat (flattened 2v + δ, −1 if none) with its t_e and t_pe (inf if none), and the S-set
    diagnostics of the step that led there (frozen after an escape, like the positions)."""

    E: jax.Array  # (n, 2)
    P: jax.Array  # (n, 2)
    threat: jax.Array  # (n,) int32
    t_e: jax.Array  # (n,)
    t_pe: jax.Array  # (n,)
    s_empty: jax.Array  # (n,) bool
    slack: jax.Array  # (n,)


def initial_state(E0, P0, heading0) -> TrajState:
    """Start states from (B, 2), (B, 2), (B,) arrays (or unbatched (2,), (2,), ())."""
    E0, P0, heading0 = jnp.asarray(E0), jnp.asarray(P0), jnp.asarray(heading0)
    shape = heading0.shape
    minus1 = jnp.full(shape, -1, dtype=jnp.int32)
    return TrajState(E=E0, P=P0, heading=heading0, goal=minus1,
                     escaped=jnp.zeros(shape, bool), escape_step=minus1, los_lost_step=minus1,
                     first_s_empty_step=minus1, s_empty_steps=jnp.zeros(shape, jnp.int32),
                     min_slack=jnp.full(shape, jnp.inf, heading0.dtype), s_empty=jnp.zeros(shape, bool),
                     slack=jnp.full(shape, jnp.inf, heading0.dtype), start_in_s=jnp.zeros(shape, bool),
                     start_guarded=jnp.zeros(shape, bool), first_s_empty_cause=jnp.zeros(shape, jnp.int32),
                     escape_kind=jnp.zeros(shape, jnp.int32), escape_region=minus1,
                     in_s_before_escape=jnp.zeros(shape, bool),
                     slack_before_escape=jnp.full(shape, jnp.nan, heading0.dtype))


# ----------------------------------------------------------------------------------------------
# moving


def move(cfg: SimConfig, prm: SimParams, p, u, length, t: MapTensors):
    """Move from p along unit u by ``length``, stopping ``prm.backoff`` short of a wall. → (new point, blocked)"""
    if cfg.local_moves:
        edges, _, valid = G.local_edges(p, t)
        free = G.free_length_among(p, u, length, edges, valid, prm.tol)
    else:
        free = G.free_length(p, u, length, t, prm.tol)
    return p + stopped_length(prm, free, length) * u, free < length


def stopped_length(prm: SimParams, free, length):
    """How far a mover wanting ``length`` with ``free`` room goes: all of it if unblocked, else
    ``prm.backoff`` short of the wall (docs/step.md "Free length")."""
    return jnp.where(free < length, jnp.maximum(free - prm.backoff, 0.0), length)


def _unit(gap):
    dist = jnp.sqrt((gap * gap).sum(-1))
    return gap / jnp.maximum(dist, jnp.finfo(gap.dtype).tiny)[..., None], dist


def straight_towards(p, f, length):
    """min(length, |f − p|) straight from p towards f, landing exactly on f when it reaches it."""
    u, dist = _unit(f - p)
    return jnp.where(length >= dist, f, p + length * u)


def headings(n: int, dtype):
    phi = 2 * jnp.pi * jnp.arange(n, dtype=dtype) / n
    return jnp.stack([jnp.cos(phi), jnp.sin(phi)], axis=-1)


def candidates(cfg: SimConfig, prm: SimParams, t: MapTensors, P):
    """P itself and the move along each of K evenly spaced headings. → (C, 2)"""
    moved, _ = jax.vmap(lambda d: move(cfg, prm, P, d, prm.vp * prm.dt, t))(headings(cfg.n_headings, P.dtype))
    return jnp.concatenate([P[None], moved], axis=0)


# ----------------------------------------------------------------------------------------------
# threats and geodesic queries


@partial(jax.tree_util.register_dataclass, data_fields=["v", "d", "valid"], meta_fields=[])
@dataclass(frozen=True)
class Slots:
    """The threat table of the pursuer's regions gathered into T slots in flattened (2v + δ) order:
    ascending among the valid slots, which need not come first (invalid slots hold some threat of the
    cell that the pursuer's own regions lack, or padding)."""

    v: jax.Array  # (T,) reflex vertex
    d: jax.Array  # (T,) direction 0 ccw, 1 cw
    valid: jax.Array  # (T,) bool


def threat_slots(cfg: SimConfig, t: MapTensors, P, tol) -> Slots:
    """P's threat slots: the threats of P's region-grid cell (MapTensors.region_grid_threats), valid
    where a region holding P has them. Gathering the cell's list costs C·T lookups; compacting the
    (2R,) union of P's regions' threats with jnp.nonzero instead cost office58's random walk 8 % of
    its updates/s (README, "Scale")."""
    ids, ok = G.regions_of(P, t, tol)
    listed = t.region_grid_threats[G.region_cell(P, t)]  # (T,), −1 padded
    idx = jnp.maximum(listed, 0)
    v, d = idx // 2, idx % 2
    held = (t.threats[jnp.maximum(ids, 0)[:, None], v[None], d[None]] & ok[:, None]).any(axis=0)
    return Slots(v=v, d=d, valid=held & (listed >= 0))


@partial(jax.tree_util.register_dataclass, data_fields=["dist", "adm"], meta_fields=[])
@dataclass(frozen=True)
class EvaderView:
    """What the S set needs of an evader position: d(E, v) of each slot's vertex and whether the
    slot's direction is admissible from E."""

    dist: jax.Array  # (T,)
    adm: jax.Array  # (T,) bool


def evader_view(cfg: SimConfig, t: MapTensors, X, slots: Slots, tol, corners: F.Corners | None = None,
                direct=None) -> EvaderView:
    """What the S set needs of the evader at X; in the field mode from X's ``corners``, in the exact
    mode from ``direct`` = G.reflex_direct(X) (each computed if not given)."""
    if cfg.geodesic == "field":
        c = F.corners(X, t, tol) if corners is None else corners
        dist = F.interpolate(c, slots.v, t)
        # where X sees v (within the field's error) the geodesic's last leg is X → v itself: classify
        # φ = v → X exactly, as the exact mode does. A corner's class can lie across a sector
        # boundary that X sits on, and every rounding step lands on one.
        sees = dist <= jnp.sqrt(((X - t.reflex_xy[slots.v]) ** 2).sum(-1)) + F.error_bound_of(t)
        own = G.rounding_directions_by_cross(slots.v, jnp.broadcast_to(X, (slots.v.shape[0], 2)), t, tol)
        adm = jnp.where(sees[:, None], own, F.admissible(c, slots.v, t))
    else:
        direct = G.reflex_direct(X, t, tol) if direct is None else direct
        dist_all, q = G.geodesic_to_reflex(X, direct, t, tol)
        dist = dist_all[slots.v]
        adm = G.rounding_directions(slots.v, q[slots.v], t, tol)
    return EvaderView(dist=dist, adm=jnp.take_along_axis(adm, slots.d[:, None], axis=1)[:, 0])


def omega_distances(cfg: SimConfig, t: MapTensors, c, slots: Slots, tol, corners: F.Corners | None = None,
                    direct=None):
    """d(c, Ω(v, δ)) per slot; in the field mode from c's ``corners``, in the exact mode from
    ``direct`` = G.reflex_direct(c) (each computed if not given). → (T,)"""
    if cfg.geodesic == "field":
        corners = F.corners(c, t, tol) if corners is None else corners
        return F.interpolate(corners, F.omega_columns(slots.v, slots.d, t.reflex_xy.shape[0]), t)
    direct = G.reflex_direct(c, t, tol) if direct is None else direct
    return G.distance_to_omega(c, direct, slots.v, slots.d, t, tol)


def ray_distances(cfg: SimConfig, t: MapTensors, c, slots: Slots, tol, corners: F.Corners | None = None,
                  direct=None):
    """d(c, ρ(v, δ)) to each slot's whole prevention ray; ``corners``, ``direct`` as in
    :func:`omega_distances`. → (T,)"""
    if cfg.geodesic == "field":
        corners = F.corners(c, t, tol) if corners is None else corners
        return F.interpolate(corners, F.ray_columns(slots.v, slots.d, t.reflex_xy.shape[0]), t)
    direct = G.reflex_direct(c, t, tol) if direct is None else direct
    return G.distance_to_prevention_ray(c, direct, slots.v, slots.d, t, tol)


def pursuer_ray_distances(cfg: SimConfig, prm: SimParams, t: MapTensors, ctx: Reply):
    """:func:`ray_distances` of P_t (candidate 0 of ``ctx``) for ctx's slots, from the corners or the
    visibility ctx already holds for it. → (T,)"""
    at_P = lambda x: None if x is None else jax.tree_util.tree_map(lambda a: a[0], x)  # noqa: E731
    return ray_distances(cfg, t, ctx.cands[0], ctx.slots, prm.tol, at_P(ctx.cand_corners), at_P(ctx.cand_direct))


def min_slacks(prm: SimParams, view: EvaderView, d_omega, slots: Slots):
    """min over the active constraints of d(E, v)·vp/ve − d(c, Ω) for each evader position and
    candidate: view fields (O, T), d_omega (C, T) → (O, C), +inf where nothing is constrained."""
    active = slots.valid & view.adm  # (O, T)
    bound = view.dist * (prm.vp / prm.ve)
    # an unrolled min over the T slots of (O, C) planes: batched, this is elementwise work on whole
    # planes instead of short reductions along the last axis (measured 6× faster on office58).
    # Inactive slots are skipped, not given an infinite bound: an empty Ω(v, δ) has d = inf, and
    # inf − inf would be NaN (an active slot with an empty border gives −inf: never satisfiable)
    acc = jnp.full((bound.shape[0], d_omega.shape[0]), jnp.inf, d_omega.dtype)
    for j in range(d_omega.shape[1]):
        acc = jnp.where(active[:, j : j + 1], jnp.minimum(acc, bound[:, j : j + 1] - d_omega[None, :, j]), acc)
    return acc


def _lowest_within(x, tol):
    """The lowest index i with x[i] ≤ min(x) + tol (ties within tol: mirror images tie up to rounding)."""
    return G.first_true(x <= x.min() + tol)


def time_tol(prm: SimParams):
    """The tolerance of comparisons between times: tol over the slower speed."""
    return prm.tol / jnp.minimum(prm.ve, prm.vp)


def most_urgent(cfg: SimConfig, prm: SimParams, t: MapTensors, E, P, slots: Slots | None = None,
                view: EvaderView | None = None, d_ray=None):
    """The active threat with the least t_e − t_pe. ``slots``: P's threat slots, ``view``: the
    evader_view of E for them, ``d_ray``: P's ray_distances for them, where the caller has them
    (computing them again would trace another copy of their segment tests into the step).
    → (flattened index or −1, t_e, t_pe)"""
    slots = threat_slots(cfg, t, P, prm.tol) if slots is None else slots
    view = evader_view(cfg, t, E, slots, prm.tol) if view is None else view
    t_e = view.dist / prm.ve
    t_pe = (ray_distances(cfg, t, P, slots, prm.tol) if d_ray is None else d_ray) / prm.vp
    active = slots.valid & view.adm
    gap = jnp.where(active, t_e - t_pe, jnp.inf)
    j = _lowest_within(gap, time_tol(prm))  # ties within a time tolerance
    some = active.any()
    inf = jnp.asarray(jnp.inf, E.dtype)
    return (jnp.where(some, 2 * slots.v[j] + slots.d[j], -1).astype(jnp.int32), jnp.where(some, t_e[j], inf),
            jnp.where(some, t_pe[j], inf))


# ----------------------------------------------------------------------------------------------
# the pursuer's reply (shared by the S-set pursuer and the adversary that models it)


@partial(jax.tree_util.register_dataclass,
         data_fields=["cands", "slots", "d_omega", "cand_regions", "mvg_words", "escapable", "d_prev", "cand_corners",
                      "cand_direct", "prev_upper"],
         meta_fields=[])
@dataclass(frozen=True)
class Reply:
    """The pursuer's candidates from P_t and what does not depend on the evader's next position."""

    cands: jax.Array  # (C, 2)
    slots: Slots
    d_omega: jax.Array  # (C, T)
    cand_regions: tuple[jax.Array, jax.Array]  # (C, Cr) int32 ids, (C, Cr) bool: each candidate's regions (G.regions_of)
    mvg_words: jax.Array | None  # (C, W) int32: the regions MVG-adjacent to some region of each candidate,
    #                                packed (G.mvg_words_of; G.word_bits tests regions, G.seen_rows unpacks),
    #                                where many points are judged or the guard needs them (uses_candidate_words)
    escapable: jax.Array | None  # (C, N) bool with the guard in the exact mode (the regions no region of c
    #                               sees; the field mode reads them from mvg_words where needed), else None
    d_prev: jax.Array | None  # (C, N) d(c, Prev(R)) with the guard in the exact mode, else None
    cand_corners: F.Corners | None  # (C, 4) each: the candidates' field corners in the field mode, else None
    cand_direct: jax.Array | None  # (C, R): G.reflex_direct of each candidate in the exact mode, else None
    prev_upper: jax.Array | None  # (N,) with the guard in the field mode: ≥ d(c, Prev(R)) for every
    #                                candidate c that has R escapable (−inf where none has; +inf if unknown)


def shared_local_edges(cfg: SimConfig, t: MapTensors, near):
    """The local edges of ``near``, a point within one local move of every point whose field corners
    are taken (the pursuer's P for its candidates, the adversary's E for its options): their cells
    lie in the 3 × 3 around near's, which its list covers, so one gather serves them all (F.corners'
    ``local``). None (each point its own) without local moves or without ``near``."""
    return G.local_edges(near, t) if near is not None and cfg.local_moves else None


def uses_candidate_words(cfg: SimConfig) -> bool:
    """Whether a context holds its candidates' packed MVG rows (Reply.mvg_words): with the guard,
    which reads them, and for the adversary, which judges many positions against one context."""
    return cfg.guard == "eq31" or cfg.evader == "adversary"


def reply_context(cfg: SimConfig, prm: SimParams, t: MapTensors, P) -> Reply:
    """The context of the pursuer at P_t: its C candidates (:func:`candidates`) judged later."""
    return context_for(cfg, prm, t, P, candidates(cfg, prm, t, P), near=P)


def context_for(cfg: SimConfig, prm: SimParams, t: MapTensors, P, pts, near=None) -> Reply:
    """What judging the points ``pts`` (C, 2) as pursuer positions needs from the pursuer at P (its
    threat slots) without the evader's next position. ``near``: as in :func:`shared_local_edges`
    (P for its own candidates)."""
    slots = threat_slots(cfg, t, P, prm.tol)
    # each candidate's corners (field mode) or visible reflex vertices (exact mode) serve its Ω
    # distances, its guard distances and, for P_t, the prevention rays' (pursuer_ray_distances)
    corners = direct = None
    if cfg.geodesic == "field":
        local = shared_local_edges(cfg, t, near)
        corners = jax.vmap(lambda c: F.corners(c, t, prm.tol, local))(pts)
    else:
        direct = jax.vmap(lambda c: G.reflex_direct(c, t, prm.tol))(pts)
    d_omega = jax.vmap(lambda c, cn, dr: omega_distances(cfg, t, c, slots, prm.tol, cn, dr))(pts, corners, direct)
    ids, ok = jax.vmap(lambda c: G.regions_of(c, t, prm.tol))(pts)
    # one row per candidate, so each evader position costs C·W operations instead of C·Cr² lookups;
    # but C·Cr·W lookups once per step, where one evader position is judged: office128's random walk
    # spent half its step building them (Cr = 39, W = 54), so there the judge works from the
    # evader's side (region_tests)
    words = G.mvg_words_of(ids, ok, t) if uses_candidate_words(cfg) else None  # (C, W)
    escapable = d_prev = prev_upper = None
    if cfg.guard == "eq31" and cfg.geodesic == "field":  # d(c, Prev(R)) at the regions each judge selects
        prev_upper = prevention_upper_bound(cfg, t, P, pts, corners, words)
    elif cfg.guard == "eq31":  # unpacked once per context: every judge of the step reuses it
        seen = G.seen_rows(words, t.mvg.shape[0])
        escapable = ~seen
        d_prev = jax.vmap(lambda c, sn, dr: prevention_distances(t, c, sn, prm.tol, dr))(pts, seen, direct)
    return Reply(cands=pts, slots=slots, d_omega=d_omega, cand_regions=(ids, ok), mvg_words=words,
                 escapable=escapable, d_prev=d_prev,
                 cand_corners=corners, cand_direct=direct, prev_upper=prev_upper)


def guard_columns(corners: F.Corners, cols, t: MapTensors):
    """The guard's field columns ``cols`` (K,) interpolated at a point's ``corners``: d(·, R) at
    column R, d(·, Prev(R)) at N + R. → (K,)"""
    return F.interpolate(corners, cols, t, guard=True)


def region_distances(mode: str, t: MapTensors, X, seen, tol):
    """d(X, R) for every region (docs/step.md "The eq. 3.1 guard"), from the guard's field columns in
    the ``field`` geodesic mode; ``seen`` (N,): the regions MVG-adjacent to a region of X. → (N,)"""
    if mode == "field":
        return guard_columns(F.corners(X, t, tol), jnp.arange(t.mvg.shape[0]), t)
    return G.distances_to_regions(X, G.reflex_direct(X, t, tol), seen, t, tol)[0]


def prevention_distances(t: MapTensors, c, seen, tol, direct=None):
    """d(c, Prev(R)) for every region R, exactly (the field mode reads its guard columns at the
    regions a judge selects: :func:`field_guard_slacks`); ``direct`` = G.reflex_direct(c) (computed
    if not given). → (N,)"""
    direct = G.reflex_direct(c, t, tol) if direct is None else direct
    return G.prevention_distances(G.distances_to_regions(c, direct, seen, t, tol)[0], t)


def guard_slacks(prm: SimParams, d_E, d_prev, escapable):
    """The guard slack min over escapable R of d(E', R)·vp/ve − d(c, Prev(R)) for each evader position
    and candidate: d_E (O, N), d_prev (C, N), escapable (C, N) → (O, C), +inf where nothing is escapable."""
    gap = d_E[:, None, :] * (prm.vp / prm.ve) - d_prev[None]
    return jnp.where(escapable[None], gap, jnp.inf).min(axis=-1)


# The guard's minimum in the field mode, pruned (docs/step.md "The eq. 3.1 guard"). Every field value
# at a point is a convex combination of the values at the corners of its cell, so the nodes of a
# window of cells around E' (around P) bound d(E', R) from below (d(c, Prev(R)) from above) for every
# option E' (candidate c) in the window: lb(R) = min d(·, R)·vp/ve − max d(·, Prev(R)) ≤ every gap
# at R. The exact gaps at the GUARD_REGIONS regions of least lb give the minimum wherever it is at or
# below the largest chosen lb; elsewhere that lb, a lower bound of the minimum, stands in for it, so
# the guard errs on its own side. A fallback to all N regions was measured and dropped: under vmap a
# lax.cond on the batch's flag (or a while_loop) that never ran still cost the step 1.8× on the CPU,
# and no uncertified minimum occurred in the runs the README's "Scale" counts.


def _window_values(x, m: int, t: MapTensors, lo: int, size: int):
    """Columns [lo, lo + size) of the guard's field, as codes (the callers reduce them first: the
    decoding is monotone), at the nodes of the cells within m cells of x's cell (the window; a block
    clamped to the grid, so near its border a shifted window that still holds them): (n, n, size)
    uint16 with n = 2m + 2 (the callers use the nodes :func:`_corners_in_window` marks)."""
    i0, j0, n = _window_origin(x, m, t)
    return jax.lax.dynamic_slice(t.guard_values, (i0, j0, jnp.asarray(lo, i0.dtype)), (n, n, size))


def _window_reduce(codes, used, empty, op):
    """op (jnp.minimum or jnp.maximum) over the ``used`` (n, n) nodes of ``codes`` (n, n, K), ``empty``
    where none is. → (K,)"""
    acc = jnp.full(codes.shape[-1:], empty, codes.dtype)
    for a in range(codes.shape[0]):
        for b in range(codes.shape[1]):
            acc = jnp.where(used[a, b], op(acc, codes[a, b]), acc)
    return acc


def _window_origin(x, m: int, t: MapTensors):
    """The first node (i0, j0) of x's window and its side n: the cells within m of x's cell, the
    block clamped to the grid. Clamped here, not by dynamic_slice: it reads a negative start from the
    end of the axis (allow_negative_indices), which put the window of a point in the grid's first m
    cells at the far side of the grid, outside W (README, "Escape kinds"). → i0, j0, n"""
    i, j = G.field_cell(x, t)
    gx, gy = t.field_node_inside.shape
    n = min(2 * m + 2, gx, gy)
    return jnp.clip(i - m, 0, gx - n), jnp.clip(j - m, 0, gy - n), n


def _corners_in_window(x, m: int, t: MapTensors, corners: F.Corners):
    """Which nodes of x's window (:func:`_window_values`: the same clamped block) are a visible corner
    of some point of ``corners`` (K, 4): every field value at those points is a convex combination of
    them alone. Bounding over these instead of every node of the window keeps out the nodes across a
    wall, whose distances can be tens of metres longer (README, "Escape kinds"). → (n, n) bool"""
    i0, j0, n = _window_origin(x, m, t)
    di, dj = corners.i - i0, corners.j - j0
    if n * n <= 31:  # one bit per node, ORed over the corners: measured faster than the comparisons
        marked = (corners.w > 0) & (di >= 0) & (di < n) & (dj >= 0) & (dj < n)
        at = jnp.where(marked, di * n + dj, 0).astype(jnp.int32)
        bits = jnp.where(marked, jnp.left_shift(jnp.ones((), jnp.int32), at), jnp.zeros((), jnp.int32))
        mask = jax.lax.reduce(bits.reshape(-1), jnp.zeros((), jnp.int32), jax.lax.bitwise_or, (0,))
        return ((mask >> jnp.arange(n * n, dtype=jnp.int32)) & 1).reshape(n, n) == 1
    seen = (corners.w > 0).reshape(-1, 1, 1)
    rows = di.reshape(-1, 1, 1) == jnp.arange(n)[None, :, None]
    cols = dj.reshape(-1, 1, 1) == jnp.arange(n)[None, None, :]
    # compared with every node, not scattered: a scatter of the 4K corners was slower (README,
    # "Escape kinds")
    return (seen & rows & cols).any(axis=0)


def _within_window(xs, x, m: int, t: MapTensors):
    """Every point of xs (K, 2) lies in a field cell within m cells of x's. → () bool"""
    i, j = G.field_cell(x, t)
    ik, jk = jax.vmap(lambda p: G.field_cell(p, t))(xs)
    return ((jnp.abs(ik - i) <= m) & (jnp.abs(jk - j) <= m)).all()


def prevention_upper_bound(cfg: SimConfig, t: MapTensors, P, pts, cand_corners: F.Corners, words):
    """An upper bound of d(c, Prev(R)) over the candidates ``pts`` (C, 2) that have R escapable
    (``words`` (C, W): their packed MVG rows): the largest value at the nodes of P's window that are a
    visible corner of some candidate; −inf where no candidate has R escapable, +inf everywhere if a
    candidate lies outside the window or sees no corner (its value is then inf). → (N,)"""
    N = t.mvg.shape[0]
    codes = _window_values(P, cfg.guard_window, t, N, N)
    used = _corners_in_window(P, cfg.guard_window, t, cand_corners)
    upper = F.decode_guard(_window_reduce(codes, used, 0, jnp.maximum), t.guard_quantum)
    upper = jnp.where(used.any(), upper, -jnp.inf)
    bounded = _within_window(pts, P, cfg.guard_window, t) & (cand_corners.w.sum(-1) > 0).all()
    seen_by_all = jax.lax.reduce(words, jnp.full((), -1, words.dtype), jax.lax.bitwise_and, (0,))  # (W,)
    escapable_by_some = ~G.seen_rows(seen_by_all, N)
    return jnp.where(escapable_by_some, jnp.where(bounded, upper, jnp.inf), -jnp.inf)


def field_guard_slacks(cfg: SimConfig, prm: SimParams, t: MapTensors, ctx: Reply, Xs, pruned: bool = True,
                       corners_X: F.Corners | None = None):
    """:func:`guard_slacks` of the evader positions Xs (O, 2) against ctx's candidates in the field
    mode, and whether each is the exact minimum over all regions. ``pruned`` (the step's judges):
    from O·C·GUARD_REGIONS gaps instead of O·C·N, equal to the minimum where the lower bound
    certifies it, else a lower bound of it (the comment above); it needs the candidates within
    cfg.guard_window cells of P and, where the options have more corners than the window has nodes,
    the options within as many of Xs[0] (else the bound is −inf).
    Not ``pruned``: all N regions, for any points. ``corners_X``: the field corners of Xs (computed if
    not given). → slack (O, C), exact (O, C) bool"""
    N = t.mvg.shape[0]
    if corners_X is None:
        corners_X = jax.vmap(lambda X: F.corners(X, t, prm.tol))(Xs)
    d_prev_at = lambda cols: jax.vmap(lambda c: guard_columns(c, N + cols, t))(ctx.cand_corners)  # noqa: E731
    d_E_at = lambda cols: jax.vmap(lambda c: guard_columns(c, cols, t))(corners_X)  # noqa: E731
    k = GUARD_REGIONS
    if N <= k or not pruned:
        every = jnp.arange(N)
        slack = guard_slacks(prm, d_E_at(every), d_prev_at(every), ~G.seen_rows(ctx.mvg_words, N))
        return slack, jnp.ones(slack.shape, bool)
    _, _, n = _window_origin(Xs[0], cfg.guard_window, t)
    if corners_X.w.size < n * n:
        # fewer corners than window nodes (the random walk's one option): the min over the visible
        # corners' own rows, the same nodes the window's mask marks, and a bound wherever the options
        # lie (measured 0.90 of the guarded random walk's step: README, "Scale")
        rows = t.guard_values[corners_X.i.reshape(-1), corners_X.j.reshape(-1), :N]  # (4·O, N)
        lower = F.decode_guard(jnp.where(corners_X.w.reshape(-1, 1) > 0, rows, GUARD_CODE_INF).min(axis=0),
                               t.guard_quantum)
    else:
        codes = _window_values(Xs[0], cfg.guard_window, t, 0, N)
        used = _corners_in_window(Xs[0], cfg.guard_window, t, corners_X)
        lower = F.decode_guard(_window_reduce(codes, used, GUARD_CODE_INF, jnp.minimum), t.guard_quantum)
        lower = jnp.where(_within_window(Xs, Xs[0], cfg.guard_window, t), lower, -jnp.inf)
    bound = lower * (prm.vp / prm.ve) - ctx.prev_upper
    bound = jnp.where(jnp.isnan(bound), -jnp.inf, bound)  # inf − inf: nothing known
    # every region left out has a bound ≥ the largest chosen one; the outputs are used whole, since
    # slicing them makes XLA's CPU backend turn top_k into a full sort (measured: 110 µs at N = 697)
    neg, chosen = jax.lax.top_k(-bound, k)
    next_bound = -neg.min()
    slack = guard_slacks(prm, d_E_at(chosen), d_prev_at(chosen), ~G.word_bits(ctx.mvg_words, chosen))
    blind = corners_X.w.sum(-1) <= 0  # an option that sees no corner: d(E', ·) = inf, its slacks exact
    exact = (next_bound == jnp.inf) | (slack <= next_bound) | blind[:, None]
    return jnp.where(exact, slack, next_bound), exact


def _seen_rows(t: MapTensors, Xs, tol):
    """(O, N) bool: the regions MVG-adjacent to some region of each point of Xs (O, 2)."""
    ids, ok = jax.vmap(lambda X: G.regions_of(X, t, tol))(Xs)
    return G.seen_rows(G.mvg_words_of(ids, ok, t), t.mvg.shape[0])


def s_set_evaluation(cfg: SimConfig, prm: SimParams, t: MapTensors, E, P, pts):
    """The S set S(E, P) of definitions §5 at the points ``pts`` (C, 2), as the S-set pursuer judges its
    candidates: region_ok (C,) (some region of the point is MVG-adjacent to some region of E) and
    the min slack (C,) min over the threats of P's regions admissible from E of d(E, v)·Vp/Ve −
    d(point, Ω(v, δ)) (+inf where none constrains). A point is in S iff region_ok and slack ≥ −tol
    (:func:`s_set_choice`). With ``cfg.guard`` the min slack is the guarded score, min(eq. 5.1 slack,
    guard slack). Unbatched; vmap or jit it as needed (``cfg`` static)."""
    return judge(cfg, prm, t, context_for(cfg, prm, t, P, pts), E, pruned=False)


def judge(cfg: SimConfig, prm: SimParams, t: MapTensors, ctx: Reply, X, pruned: bool = True):
    """Each candidate against the evader at X: region_ok (C,) and min slack (C,) (the score with the
    guard; ``pruned``: :func:`field_guard_slacks`)."""
    region_ok, score, _, _ = judge_parts(cfg, prm, t, ctx, X[None], pruned)
    return region_ok[0], score[0]


def judge_many(cfg: SimConfig, prm: SimParams, t: MapTensors, ctx: Reply, Xs):
    """Each candidate against each evader position of Xs (O, 2): region_ok (O, C), min slack (O, C)
    (the score with the guard)."""
    return judge_parts(cfg, prm, t, ctx, Xs)[:2]


def region_tests(t: MapTensors, ctx: Reply, ids, ok):
    """Whether some region of each candidate is MVG-adjacent to some region of each point, from the
    points' regions ``ids``, ``ok`` (O, Cr). → (O, C) bool

    With the candidates' words (ctx.mvg_words): where they are few (W ≤ C), ANDed with the points'
    own region bits, O·(Cr + C)·W comparisons (office58's adversary: 0.74 of the step against the
    lookups); else the words' bits looked up at the points' regions, O·Cr·C lookups (office128's
    adversary, W = 54: 0.72 of the comparisons'). Without them (one position judged a step), each
    point's own words at the candidates' regions (ctx.cand_regions)."""
    words = ctx.mvg_words
    if words is not None and words.shape[-1] <= words.shape[0]:
        mine = G.membership_words(ids, ok, words.shape[-1])  # (O, W)
        return ((words[None] & mine[:, None]) != 0).any(axis=-1)
    if words is not None:
        return (G.word_bits(words, jnp.maximum(ids, 0)) & ok[None]).any(axis=-1).T
    cand_ids, cand_ok = ctx.cand_regions
    seen_words = G.mvg_words_of(ids, ok, t)  # (O, W)
    return jax.vmap(lambda w: (G.word_bits(w, jnp.maximum(cand_ids, 0)) & cand_ok).any(axis=-1))(seen_words)


def judge_parts(cfg: SimConfig, prm: SimParams, t: MapTensors, ctx: Reply, Xs, pruned: bool = True, near=None):
    """:func:`judge_many` with the eq. 5.1 part apart: region_ok (O, C), score (O, C) (= eq. 5.1's min
    slack without the guard; min(it, guard slack) with it), eq. 5.1's min slack (O, C) and the
    evader_view of each point of Xs (fields (O, T)). ``near``: as in :func:`shared_local_edges`
    (the adversary's E for its options)."""
    ids, ok = jax.vmap(lambda X: G.regions_of(X, t, prm.tol))(Xs)  # (O, Cr)
    region_ok = region_tests(t, ctx, ids, ok)
    corners = None
    if cfg.geodesic == "field":
        local = shared_local_edges(cfg, t, near)
        corners = jax.vmap(lambda X: F.corners(X, t, prm.tol, local))(Xs)
    view = jax.vmap(lambda X, cn: evader_view(cfg, t, X, ctx.slots, prm.tol, cn))(Xs, corners)
    slack = min_slacks(prm, view, ctx.d_omega, ctx.slots)
    if cfg.guard != "eq31":
        return region_ok, slack, slack, view
    if cfg.geodesic == "field":
        guard = field_guard_slacks(cfg, prm, t, ctx, Xs, pruned, corners)[0]
        return region_ok, jnp.minimum(slack, guard), slack, view
    seen = G.seen_rows(G.mvg_words_of(ids, ok, t), t.mvg.shape[0])  # (O, N)
    d_E = jax.vmap(lambda X, sn: region_distances(cfg.geodesic, t, X, sn, prm.tol))(Xs, seen)
    return region_ok, jnp.minimum(slack, guard_slacks(prm, d_E, ctx.d_prev, ctx.escapable)), slack, view


def exact_guard_slack(prm: SimParams, t: MapTensors, E, P):
    """The guard slack of the point P against the evader at E with exact distances (any mode). → ()"""
    seen_E, seen_P = _seen_rows(t, jnp.stack([E, P]), prm.tol)
    d_E = region_distances("exact", t, E, seen_E, prm.tol)
    d_prev = prevention_distances(t, P, seen_P, prm.tol)
    return guard_slacks(prm, d_E[None], d_prev[None], ~seen_P[None])[0, 0]


def pruned_exact_guard_slack(prm: SimParams, t: MapTensors, E, P):
    """:func:`exact_guard_slack` with E's exact distances to GUARD_REGIONS regions instead of all N
    (the N·E segment tests of E's half), and whether that is the exact minimum over all N. Every
    guard code of a visible corner n of E's field cell bounds d(E, R) from below (d(n, R) ≤ |n E| +
    d(E, R), and d(·, R) is rounded down), so with P's exact d(P, Prev(R)) each region's gap has a
    lower bound; the exact gaps at the regions of least bound give the minimum wherever it is at or
    below the least bound left out. The same distances at those regions, so the same bits where
    certified. Needs the guard's field (``t.guard_values``). → slack (), certified () bool"""
    N, tol = t.mvg.shape[0], prm.tol
    seen_E, seen_P = _seen_rows(t, jnp.stack([E, P]), tol)
    d_prev = prevention_distances(t, P, seen_P, tol)  # (N,), exact
    escapable = ~seen_P
    corners = F.corners(E, t, tol)
    codes = F.decode_guard(t.guard_values[corners.i, corners.j, :N], t.guard_quantum)  # (4, N)
    below = codes - jnp.sqrt(((F.node_xy(corners.i, corners.j, t) - E) ** 2).sum(-1))[:, None]
    below = jnp.where(corners.w[:, None] > 0, below, -jnp.inf).max(axis=0)  # ≤ d(E, R), up to rounding
    below = below - (tol + 1e-5 * jnp.abs(below))  # the float rounding of both sides
    bound = jnp.where(escapable, below * (prm.vp / prm.ve) - d_prev, jnp.inf)
    bound = jnp.where(jnp.isnan(bound), -jnp.inf, bound)
    neg, chosen = jax.lax.top_k(-bound, GUARD_REGIONS)
    next_bound = -neg.min()
    # d(E, R) at the chosen regions: distances_to_regions on their rows of the tensors
    at = t._replace(region_halfplanes=t.region_halfplanes[chosen], reflex_region_dist=t.reflex_region_dist[:, chosen])
    x0 = G.closest_points_of_regions(E, t, tol)[0][chosen]
    d_E = G.distances_to_regions(E, G.reflex_direct(E, t, tol), seen_E[chosen], at, tol, x0=x0)[0]
    slack = guard_slacks(prm, d_E[None], d_prev[chosen][None], escapable[chosen][None])[0, 0]
    return slack, (next_bound == jnp.inf) | (slack <= next_bound)


def prunes_start_guard(cfg: SimConfig, t: MapTensors) -> bool:
    """Whether the start's exact guard is taken by :func:`pruned_exact_guard_slack` (the field mode
    with the guard's field, more regions than it judges)."""
    return cfg.start_guard and cfg.geodesic == "field" and t.has_guard_field and t.mvg.shape[0] > GUARD_REGIONS


def start_guard_slacks(cfg: SimConfig, prm: SimParams, t: MapTensors, E, P):
    """:func:`exact_guard_slack` of B starts E, P (B, 2), by :func:`pruned_exact_guard_slack` where
    :func:`prunes_start_guard`; if any start is not certified, the whole batch's exact slacks are
    computed (a lax.cond on the batch, so it costs only when taken) and stand in where it is not.
    The same values either way. → (B,)"""
    def every():
        return jax.vmap(lambda e, p: exact_guard_slack(prm, t, e, p))(E, P)

    if not prunes_start_guard(cfg, t):
        return every()
    slack, certified = jax.vmap(lambda e, p: pruned_exact_guard_slack(prm, t, e, p))(E, P)
    return jax.lax.cond(certified.all(), lambda: slack, lambda: jnp.where(certified, slack, every()))


def start_evaluation(cfg: SimConfig, prm: SimParams, t: MapTensors, E, P, guard):
    """The start's accounting (docs/step.md "Escape accounting"): start_in_s (P ∈ S(E, P), eq. 5.1),
    start_guarded (also the exact guard slack ``guard`` ≥ −tol, from :func:`start_guard_slacks`) and
    P's slack (eq. 5.1's; with ``cfg.guard`` the lesser of it and the exact guard slack). Without
    ``cfg.start_guard`` the guard is not read. → () bool, () bool, () float"""
    plain = dataclasses.replace(cfg, guard="none")
    region_ok, slack = s_set_evaluation(plain, prm, t, E, P, P[None])
    in_s = region_ok[0] & (slack[0] >= -prm.tol)
    if not cfg.start_guard:  # the exact guard costs N·E segment tests: more than 50 steps on office58
        return in_s, jnp.zeros((), bool), slack[0]
    score = jnp.minimum(slack[0], guard) if cfg.guard == "eq31" else slack[0]
    return in_s, in_s & (guard >= -prm.tol), score


def start_evaluations(cfg: SimConfig, prm: SimParams, t: MapTensors, E, P):
    """:func:`start_evaluation` of B starts E, P (B, 2), the exact guard by :func:`start_guard_slacks`.
    → (B,) bool, (B,) bool, (B,) float"""
    guard = start_guard_slacks(cfg, prm, t, E, P) if cfg.start_guard else jnp.zeros(E.shape[:1], E.dtype)
    return jax.vmap(lambda e, p, g: start_evaluation(cfg, prm, t, e, p, g))(E, P, guard)


def s_set_choice(region_ok, min_slack, tol):
    """definitions §5's choice: index of the chosen candidate, S-empty flag, its min slack."""
    in_s = region_ok & (min_slack >= -tol)
    any_s = in_s.any()
    score = jnp.where(any_s, jnp.where(in_s, min_slack, -jnp.inf), min_slack)
    k = _lowest_within(-score, tol)  # the largest score, ties within tol: the lowest index
    return k, ~any_s, min_slack[k]


# ----------------------------------------------------------------------------------------------
# evaders


def _reflex_direct_from(E, t: MapTensors, tol):
    """|E − u| for visible reflex u, with a vertex E stands on excluded (it is no first point)."""
    direct = G.reflex_direct(E, t, tol)
    return direct, jnp.where(jnp.sqrt(((t.reflex_xy - E) ** 2).sum(-1)) <= tol, jnp.inf, direct)


def towards_vertex(E, v, direct, hop_direct, t: MapTensors, length, tol):
    """docs/step.md's geodesic step from E towards reflex vertex v (one leg)."""
    visible = jnp.isfinite(direct[v]) | (jnp.sqrt(((E - t.reflex_xy[v]) ** 2).sum()) <= tol)
    u = G.first_argmin(hop_direct + t.reflex_dist[:, v])
    return straight_towards(E, jnp.where(visible, t.reflex_xy[v], t.reflex_xy[u]), length)


def rounding_normal(t: MapTensors, v, d):
    """Inward normal of the wall on the far side of v when rounding it in direction d."""
    ea, eb = t.reflex_e_a[v], t.reflex_e_b[v]
    normal_a = jnp.stack([-ea[..., 1], ea[..., 0]], axis=-1)  # left of v → next
    normal_b = jnp.stack([eb[..., 1], -eb[..., 0]], axis=-1)  # left of previous → v
    return jnp.where((d == 1)[..., None], normal_a, normal_b)


def dash(cfg: SimConfig, prm: SimParams, t: MapTensors, E, v, d, direct, hop_direct):
    """The rounding step at v in direction d if E is on v, else the geodesic step towards v."""
    L = prm.ve * prm.dt
    xy = t.reflex_xy[v]
    on_v = jnp.sqrt(((E - xy) ** 2).sum()) <= prm.tol
    # the two edges at v never block the rounding step: its normal lies inside v's free wedge, and
    # the |h| ≤ tol rule of free_length would block it at h = 0 when sweep(v) > 3π/2
    edges, _, valid = G.local_edges(E, t) if cfg.local_moves else (t.edges, None, jnp.ones(t.edges.shape[0], bool))
    near = lambda x: jnp.sqrt(((x - xy) ** 2).sum(-1)) <= prm.tol  # noqa: E731
    incident = near(edges[:, 0]) | near(edges[:, 1])
    u = rounding_normal(t, v, d)
    free = G.free_length_among(E, u, L, edges, valid & ~incident, prm.tol)
    rounded = E + stopped_length(prm, free, L) * u
    return jnp.where(on_v, rounded, towards_vertex(E, v, direct, hop_direct, t, L, prm.tol))


def waypoint_step(cfg: SimConfig, prm: SimParams, t: MapTensors, s: TrajState):
    M = prm.waypoints.shape[0]
    i = jnp.maximum(s.goal, 0)
    at = jnp.sqrt(((s.E - prm.waypoints[i]) ** 2).sum()) <= prm.tol
    i = jnp.where(at & (i < M - 1), i + 1, i)
    X = prm.waypoints[i]
    direct, hop = _reflex_direct_from(s.E, t, prm.tol)
    # d(u, X) for every reflex u: through the last reflex vertex that sees X
    d_from = jnp.min(t.reflex_dist + G.reflex_direct(X, t, prm.tol)[None, :], axis=1)
    u = G.first_argmin(hop + d_from)
    seen = G.segment_clear(s.E, X, t, prm.tol) | (jnp.sqrt(((s.E - X) ** 2).sum()) <= prm.tol)
    f = jnp.where(seen, X, t.reflex_xy[u])
    return straight_towards(s.E, f, prm.ve * prm.dt), i


def rvg_step(prm: SimParams, t: MapTensors, s: TrajState, w):
    direct, hop = _reflex_direct_from(s.E, t, prm.tol)
    dist, _ = G.geodesic_to_reflex(s.E, direct, t, prm.tol)
    target = jnp.where(s.goal < 0, G.first_argmin(dist), s.goal)
    nbrs = t.rvg_adjacent[target]
    deg = nbrs.sum()
    at = jnp.sqrt(((s.E - t.reflex_xy[target]) ** 2).sum()) <= prm.tol
    k = jnp.minimum(jnp.floor(w * deg).astype(jnp.int32), deg - 1)
    chosen = G.first_true(jnp.cumsum(nbrs) > k)  # the k-th neighbour in index order
    target = jnp.where(at & (deg > 0), chosen, target)
    return towards_vertex(s.E, target, direct, hop, t, prm.ve * prm.dt, prm.tol), target


def adversary_step(cfg: SimConfig, prm: SimParams, t: MapTensors, s: TrajState, ctx: Reply):
    """One-step minimax against the modelled S-set pursuer (docs/step.md). → E_{t+1} and, without
    the guard, the step's judgement of it (:func:`judge_parts`' row of the option it is, with
    stay_in_w applied here); with the guard None, since its region escape need not be an option
    and the field mode's pruned guard of the options depends on E's window."""
    L = prm.ve * prm.dt
    direct, hop = _reflex_direct_from(s.E, t, prm.tol)
    slots = ctx.slots  # P_t's threat slots
    dashes = jax.vmap(lambda v, d: dash(cfg, prm, t, s.E, v, d, direct, hop))(slots.v, slots.d)  # (T, 2)
    moved, _ = jax.vmap(lambda u: move(cfg, prm, s.E, u, L, t))(headings(cfg.evader_headings, s.E.dtype))
    options = jnp.concatenate([s.E[None], moved, dashes], axis=0)  # (O, 2): E first
    dash_first = 1 + cfg.evader_headings
    if cfg.guard == "eq31":
        region_opts, region_ok_opts, region_escape, region_feasible = region_dashes(cfg, prm, t, s.E, ctx, direct, hop)
        options = jnp.concatenate([options, region_opts])
    judged = judge_parts(cfg, prm, t, ctx, options, near=s.E)  # (O, C) each, and the options' views (O, T)
    region_ok, slack, _, views = judged
    view_E = jax.tree_util.tree_map(lambda a: a[0], views)
    urgent, t_e, t_pe = most_urgent(cfg, prm, t, s.E, s.P, slots, view_E, pursuer_ray_distances(cfg, prm, t, ctx))
    slot_of = G.first_true((2 * slots.v + slots.d) == urgent)
    option_ok = jnp.concatenate([jnp.ones(dash_first, bool), slots.valid & view_E.adm]
                                + ([region_ok_opts] if cfg.guard == "eq31" else []))
    feasible = t_e < t_pe - time_tol(prm)  # the most urgent threat's dash escapes
    value = jnp.where(option_ok, jnp.where(region_ok, slack, -jnp.inf).max(axis=1), jnp.inf)
    chosen = jnp.where(feasible, dash_first + slot_of, _lowest_within(value, prm.tol))
    if cfg.guard == "eq31":
        return jnp.where(feasible | ~region_feasible, options[chosen], region_escape), None
    chosen = jnp.where(G.regions_of(options[chosen], t, prm.tol)[1].any(), chosen, 0)  # stay_in_w: E is option 0
    return options[chosen], jax.tree_util.tree_map(lambda a: a[chosen], judged)


def towards_region(prm: SimParams, t: MapTensors, E, r, hop_direct, seen):
    """docs/step.md's region dash: one geodesic step from E towards the closed region r (towards its
    vertex average once E is in it)."""
    if not t.reflex_xy.shape[0]:  # a convex map: every region sees every other, nothing is escapable
        return E
    x0_all, inside_all = G.closest_points_of_regions(E, t, prm.tol)
    x0, inside = x0_all[r], inside_all[r]
    valid = t.region_valid[r]
    centre = jnp.where(valid[:, None], t.region_edges[r, :, 0], 0.0).sum(0) / valid.sum()
    via = hop_direct + t.reflex_region_dist[:, r]  # (R,)
    w = G.first_argmin(via)
    clear = seen[r] | G.segment_clear(E, x0, t, prm.tol)
    straight = clear & (jnp.sqrt(((x0 - E) ** 2).sum()) <= via[w] + prm.tol)
    f = jnp.where(straight, x0, t.reflex_xy[w])
    # E on R's boundary (inside, closed, yet surveilled): into the interior, where the escape happens
    return straight_towards(E, jnp.where(inside, centre, f), prm.ve * prm.dt)


def region_dashes(cfg: SimConfig, prm: SimParams, t: MapTensors, E, ctx: Reply, direct, hop):
    """The guarded adversary's region options (docs/step.md "The eq. 3.1 guard"): dashes towards the
    REGION_DASHES escapable regions of P_t (candidate 0) of least gap d(E, R)/ve − d(P_t, Prev(R))/vp,
    in region order, with their validity, and the dash of a feasible escape (least gap below −time
    tolerance) with whether there is one. → (G, 2), (G,) bool, (2,), () bool"""
    seen_E = _seen_rows(t, E[None], prm.tol)[0]
    d_E = region_distances(cfg.geodesic, t, E, seen_E, prm.tol)
    escapable = ~G.seen_rows(ctx.mvg_words[0], t.mvg.shape[0])
    if cfg.geodesic == "field":
        N = t.mvg.shape[0]
        d_prev = guard_columns(jax.tree_util.tree_map(lambda a: a[0], ctx.cand_corners), N + jnp.arange(N), t)
    else:
        d_prev = ctx.d_prev[0]
    gap = jnp.where(escapable, d_E / prm.ve - d_prev / prm.vp, jnp.inf)
    chosen = jnp.sort(jnp.argsort(gap, stable=True)[: min(REGION_DASHES, gap.shape[0])])
    dash_to = jax.vmap(lambda r: towards_region(prm, t, E, r, hop, seen_E))
    j = _lowest_within(gap, time_tol(prm))
    return (dash_to(chosen), jnp.isfinite(gap[chosen]), dash_to(j[None])[0],
            gap[j] < -time_tol(prm))


@evader_policy("random_walk")
def random_walk(cfg: SimConfig, prm: SimParams, t: MapTensors, s: TrajState, z, w, ctx):
    """The heading turns by turn_sigma·z; a blocked move turns it around."""
    heading = s.heading + prm.turn_sigma * z
    u = jnp.stack([jnp.cos(heading), jnp.sin(heading)])
    E_new, blocked = move(cfg, prm, s.E, u, prm.ve * prm.dt, t)
    return E_new, jnp.where(blocked, heading + jnp.pi, heading), s.goal


@evader_policy("static")
def static_evader(cfg: SimConfig, prm: SimParams, t: MapTensors, s: TrajState, z, w, ctx):
    return s.E, s.heading, s.goal


@evader_policy("waypoints")
def waypoints_evader(cfg: SimConfig, prm: SimParams, t: MapTensors, s: TrajState, z, w, ctx):
    E_new, goal = waypoint_step(cfg, prm, t, s)
    return E_new, s.heading, goal


@evader_policy("rvg_tour")
def rvg_tour(cfg: SimConfig, prm: SimParams, t: MapTensors, s: TrajState, z, w, ctx):
    E_new, goal = rvg_step(prm, t, s, w)
    return E_new, s.heading, goal


@evader_policy("adversary")
def adversary(cfg: SimConfig, prm: SimParams, t: MapTensors, s: TrajState, z, w, ctx: Reply):
    E_new, judged = adversary_step(cfg, prm, t, s, ctx)
    return E_new, s.heading, s.goal, judged


@evader_policy("shortest_escape")
def shortest_escape(cfg: SimConfig, prm: SimParams, t: MapTensors, s: TrajState, z, w, ctx):
    """The dash at the most urgent threat, or stay."""
    direct, hop = _reflex_direct_from(s.E, t, prm.tol)
    view = evader_view(cfg, t, s.E, ctx.slots, prm.tol, direct=direct)
    urgent, _, _ = most_urgent(cfg, prm, t, s.E, s.P, ctx.slots, view, pursuer_ray_distances(cfg, prm, t, ctx))
    v, d = jnp.maximum(urgent, 0) // 2, jnp.maximum(urgent, 0) % 2
    return jnp.where(urgent >= 0, dash(cfg, prm, t, s.E, v, d, direct, hop), s.E), s.heading, s.goal


# ----------------------------------------------------------------------------------------------
# pursuers


def follow_target(t: MapTensors, P, E_new, tol):
    """First point of the geodesic P → E: E if visible, else the best visible reflex vertex."""
    _, directP = _reflex_direct_from(P, t, tol)
    dE, _ = G.geodesic_to_reflex(E_new, G.reflex_direct(E_new, t, tol), t, tol)
    u = G.first_argmin(directP + dE)
    return jnp.where(G.segment_clear(P, E_new, t, tol), E_new, t.reflex_xy[u])


@pursuer_policy("s_set")
def s_set(cfg: SimConfig, prm: SimParams, t: MapTensors, s: TrajState, E_new, ctx: Reply, judged):
    """definitions §5: the member of S(E_{t+1}, P_t) of largest min slack."""
    k, _, slack = s_set_choice(*judged[:2], prm.tol)
    return ctx.cands[k], slack


@pursuer_policy("static")
def static_pursuer(cfg: SimConfig, prm: SimParams, t: MapTensors, s: TrajState, E_new, ctx, judged):
    return s.P, judged[1][0]  # P_t is candidate 0


@pursuer_policy("follow")
def follow(cfg: SimConfig, prm: SimParams, t: MapTensors, s: TrajState, E_new, ctx, judged):
    """vp·dt along the geodesic P → E_{t+1}."""
    return straight_towards(s.P, follow_target(t, s.P, E_new, prm.tol), prm.vp * prm.dt), None


@pursuer_policy("classic")
def classic(cfg: SimConfig, prm: SimParams, t: MapTensors, s: TrajState, E_new, ctx: Reply, judged):
    """Towards the prevention ray of the admissible threat the evader reaches first."""
    slots = ctx.slots
    view = judged[2]
    active = slots.valid & view.adm
    d_threat = jnp.where(active, view.dist, jnp.inf)
    j = _lowest_within(d_threat, prm.tol)
    first = Slots(v=slots.v[j][None], d=slots.d[j][None], valid=jnp.ones(1, bool))
    dist = jax.vmap(lambda c, cn, dr: ray_distances(cfg, t, c, first, prm.tol, cn, dr)[0])(
        ctx.cands, ctx.cand_corners, ctx.cand_direct)
    k = jnp.where(active.any(), _lowest_within(dist, prm.tol), 0)
    return ctx.cands[k], judged[1][k]


# ----------------------------------------------------------------------------------------------
# the step and the rollout


def step(cfg: SimConfig, prm: SimParams, t: MapTensors, s: TrajState, z, w, n):
    """One step t → t+1 (``n`` = t+1, the step number) of one trajectory. → new TrajState."""
    # the S-set pursuer's view of this step, whoever pursues: the adversary models that pursuer, and
    # every pursuer gets its S-set diagnostics (S-empty when no candidate is in S(E_{t+1}, P_t); the
    # min slack of the point it moved to)
    ctx = reply_context(cfg, prm, t, s.P)
    E_new, heading, goal, *judged_new = EVADER_POLICIES[cfg.evader](cfg, prm, t, s, z, w, ctx)
    if judged_new and judged_new[0] is not None:  # an evader that judged E_{t+1} already (it is in W)
        region_ok, score, slack51, view_new = judged_new[0]
    else:
        E_new = stay_in_w(t, s.E, E_new, prm.tol)
        region_ok, score, slack51, view_new = jax.tree_util.tree_map(
            lambda a: a[0], judge_parts(cfg, prm, t, ctx, E_new[None]))
    judged = (region_ok, score, view_new)
    P_new, slack = PURSUER_POLICIES[cfg.pursuer](cfg, prm, t, s, E_new, ctx, judged)
    s_empty = ~(region_ok & (score >= -prm.tol)).any()
    if slack is None:
        slack = judge(cfg, prm, t, context_for(cfg, prm, t, s.P, P_new[None]), E_new)[1][0]
    P_new = stay_in_w(t, s.P, P_new, prm.tol)
    ids_E, ok_E = G.regions_of(E_new, t, prm.tol)
    ids_P, ok_P = G.regions_of(P_new, t, prm.tol)
    seen = G.regions_seen(ids_P, ok_P, ids_E, t)  # (CrE,): the regions of E_{t+1} that P_{t+1} sees
    surveilled = (seen & ok_E).any()
    los = G.segment_clear(E_new, P_new, t, prm.tol)
    live = ~s.escaped  # escape is absorbing: nothing moves or counts afterwards
    escaped_now = live & ~surveilled
    kind, region = escape_kind(prm, t, s.E, E_new, ids_E, ok_E & ~seen)
    cause = jnp.where(~region_ok.any(), CAUSE_REGION,
                      jnp.where((region_ok & (slack51 >= -prm.tol)).any(), CAUSE_GUARD, CAUSE_THREAT)).astype(jnp.int32)
    first_empty = live & s_empty & (s.first_s_empty_step < 0)
    start_member = s.start_guarded if cfg.guard == "eq31" else s.start_in_s
    keep = lambda new, old: jnp.where(live, new, old)  # noqa: E731
    return TrajState(
        E=keep(E_new, s.E),
        P=keep(P_new, s.P),
        heading=keep(heading, s.heading),
        goal=keep(goal, s.goal),
        escaped=s.escaped | escaped_now,
        escape_step=jnp.where(escaped_now, n, s.escape_step),
        los_lost_step=jnp.where(live & ~los & (s.los_lost_step < 0), n, s.los_lost_step),
        first_s_empty_step=jnp.where(first_empty, n, s.first_s_empty_step),
        s_empty_steps=s.s_empty_steps + (live & s_empty).astype(jnp.int32),
        min_slack=jnp.where(live, jnp.minimum(s.min_slack, slack), s.min_slack),
        s_empty=keep(s_empty, s.s_empty),
        slack=keep(slack, s.slack),
        start_in_s=s.start_in_s,
        start_guarded=s.start_guarded,
        first_s_empty_cause=jnp.where(first_empty, cause, s.first_s_empty_cause),
        escape_kind=jnp.where(escaped_now, kind, s.escape_kind),
        escape_region=jnp.where(escaped_now, region, s.escape_region),
        in_s_before_escape=jnp.where(escaped_now, jnp.where(n == 1, start_member, ~s.s_empty), s.in_s_before_escape),
        slack_before_escape=jnp.where(escaped_now, s.slack, s.slack_before_escape),
    )


def stay_in_w(t: MapTensors, X, X_new, tol):
    """X_new, or X where X_new lies in no region (is outside W). A leg that grazes a wall within tol
    counts as clear (closed W), and in float32 tol is 2·10⁻⁵·scale: a planning evader's straight leg
    along a wall could end that far inside an obstacle, and the next move, starting inside, would
    meet no edge to stop it (measured on spike, `pe-jax verify`). In float64 no move leaves W, so
    this never changes a step of docs/step.md (the agreement tests run float64)."""
    _, ok = G.regions_of(X_new, t, tol)
    return jnp.where(ok.any(), X_new, X)


def escape_kind(prm: SimParams, t: MapTensors, E_prev, E_new, ids, escape_ok):
    """The kind of an escape by the move E_prev → E_new into the regions ``ids`` where ``escape_ok``
    (regions of E_new that no region of the pursuer sees), and the lowest such region (−1 if none):
    TYPE2 if the move passes within ve·Δt of a reflex vertex that touches one of those
    regions (it went around that vertex), else TYPE1 (docs/step.md "Escape accounting")."""
    v = t.reflex_xy  # (R, 2)
    d = E_new - E_prev
    along = jnp.clip(((v - E_prev) @ d) / jnp.maximum(d @ d, jnp.finfo(d.dtype).tiny), 0.0, 1.0)
    near = jnp.sqrt((((E_prev + along[:, None] * d) - v) ** 2).sum(-1)) <= prm.ve * prm.dt + prm.tol  # (R,)
    touched = t.region_reflex[jnp.maximum(ids, 0)] & escape_ok[:, None]  # (Cr, R)
    kind = jnp.where((touched & near[None, :]).any(), TYPE2, TYPE1).astype(jnp.int32)
    big = jnp.iinfo(jnp.int32).max
    region = jnp.min(jnp.where(escape_ok, ids, big))
    return kind, jnp.where(region == big, -1, region).astype(jnp.int32)


def step_noise(cfg: SimConfig, key, dtype):
    """One trajectory's noise from its key: per step a standard normal (random walk) and a uniform
    (rvg_tour). → z (steps,), w (steps,)"""
    kz, kw = jax.random.split(key)
    return jax.random.normal(kz, (cfg.steps,), dtype=dtype), jax.random.uniform(kw, (cfg.steps,), dtype=dtype)


def started(cfg: SimConfig, prm: SimParams, t: MapTensors, s0: TrajState) -> TrajState:
    """The start state with its start accounting (start_in_s, start_guarded, slack = P_0's score):
    :func:`start_evaluations` of a batch of one, as :func:`start_batch` takes B at once."""
    in_s, guarded, score = (a[0] for a in start_evaluations(cfg, prm, t, s0.E[None], s0.P[None]))
    return dataclasses.replace(s0, start_in_s=in_s, start_guarded=guarded, slack=score)


def start_config(cfg: SimConfig) -> SimConfig:
    """``cfg`` with only what :func:`started` reads kept (the geodesic mode, the guard, start_guard,
    the threat slots; the rest at fixed valid values), the key of the start's program."""
    return SimConfig(steps=1, n_headings=1, evader="static", pursuer="static", max_threats=cfg.max_threats,
                     trace_stride=0, evader_headings=1, geodesic=cfg.geodesic, guard=cfg.guard,
                     start_guard=cfg.start_guard)


def start_batch(cfg: SimConfig, prm: SimParams, t: MapTensors, s0: TrajState) -> TrajState:
    """:func:`started` for B start states (s0 fields (B, ...)), compiled for :func:`start_config`
    (cfg): one start program serves every evader, pursuer, horizon and trace stride on a map, and
    the rollout's program holds no copy of the start's S-set evaluation (a quarter of the kernel's
    instructions: benchmarks/compile_costs.py)."""
    return _start_program(start_config(cfg), prm, t, s0)


@partial(jax.jit, static_argnums=0)
def _start_program(cfg: SimConfig, prm: SimParams, t: MapTensors, s0: TrajState) -> TrajState:
    in_s, guarded, score = start_evaluations(cfg, prm, t, s0.E, s0.P)
    return dataclasses.replace(s0, start_in_s=in_s, start_guarded=guarded, slack=score)


def trace_row(cfg: SimConfig, prm: SimParams, t: MapTensors, s: TrajState) -> Trace:
    """The trace row of one state: positions, the most urgent threat with t_e and t_pe, S-empty, slack."""
    return Trace(s.E, s.P, *most_urgent(cfg, prm, t, s.E, s.P), s.s_empty, s.slack)


def rollout(cfg: SimConfig, prm: SimParams, t: MapTensors, s0: TrajState, key):
    """``cfg.steps`` steps of one trajectory with ``lax.scan`` from ``s0``, a :func:`started` state.
    → (final state, Trace or None).

    The noise comes from ``key`` (:func:`step_noise`); the trace (if ``cfg.trace_stride``) holds
    every ``trace_stride``-th state: (steps // stride, ...)."""
    return rollout_with_noise(cfg, prm, t, s0, *step_noise(cfg, key, s0.E.dtype))


def rollout_with_noise(cfg: SimConfig, prm: SimParams, t: MapTensors, s0: TrajState, z, w=None):
    """As :func:`rollout` with the per-step normals z (steps,) and uniforms w (steps,) given."""
    w = jnp.zeros_like(z) if w is None else w
    ns = jnp.arange(1, cfg.steps + 1, dtype=jnp.int32)

    def run(s, xs, padded=False):
        def body(s, x):
            s2 = step(cfg, prm, t, s, *x)
            if padded:  # a padding step (its ns is 0) keeps the state
                s2 = jax.tree_util.tree_map(partial(jnp.where, x[2] > 0), s2, s)
            return s2, None

        return jax.lax.scan(body, s, xs)[0]

    stride = cfg.trace_stride
    if not stride:
        return run(s0, (z, w, ns)), None
    # an outer scan over blocks of ``stride`` steps records once per block: memory ∝ steps / stride.
    # Where stride does not divide the steps, the last block is padded with steps that leave the
    # state as it is, and its row dropped: one copy of the step in the program, not two (a second
    # scan for the rest: spike, waypoints, 60 steps, stride 7, 15,634 HLO instructions against
    # 10,509 now and 10,385 at stride 6; benchmarks/compile_costs.py).
    n_rec, extra = cfg.steps // stride, -cfg.steps % stride
    n_blocks = n_rec + (extra > 0)
    padded = jax.tree_util.tree_map(lambda x: jnp.concatenate([x, jnp.zeros((extra,), x.dtype)]), (z, w, ns))
    blocks = jax.tree_util.tree_map(lambda x: x.reshape(n_blocks, stride), padded)

    def block(s, xs):
        s2 = run(s, xs, padded=extra > 0)
        return s2, trace_row(cfg, prm, t, s2)

    s, trace = jax.lax.scan(block, s0, blocks)
    return s, jax.tree_util.tree_map(lambda x: x[:n_rec], trace)


def simulate_batch(cfg: SimConfig, prm: SimParams, t: MapTensors, s0: TrajState, keys):
    """B trajectories from the start states s0 (fields (B, ...)) with keys (B,): the start's accounting
    (:func:`start_batch`), then :func:`rollout_batch`. → (final state, Trace or None)"""
    return rollout_batch(cfg, prm, t, start_batch(cfg, prm, t, s0), keys)


@partial(jax.jit, static_argnums=0)
def rollout_batch(cfg: SimConfig, prm: SimParams, t: MapTensors, s0: TrajState, keys):
    """vmap of :func:`rollout` over B started trajectories: s0 fields (B, ...), keys (B,)."""
    return jax.vmap(lambda s, k: rollout(cfg, prm, t, s, k))(s0, keys)


def simulate_batch_with_noise(cfg: SimConfig, prm: SimParams, t: MapTensors, s0: TrajState, z, w=None):
    """As :func:`simulate_batch` with the normals z and uniforms w (B, steps) given."""
    return rollout_batch_with_noise(cfg, prm, t, start_batch(cfg, prm, t, s0), z, w)


@partial(jax.jit, static_argnums=0)
def rollout_batch_with_noise(cfg: SimConfig, prm: SimParams, t: MapTensors, s0: TrajState, z, w=None):
    """vmap of :func:`rollout_with_noise` over B started trajectories: z, w (B, steps)."""
    w = jnp.zeros_like(z) if w is None else w
    return jax.vmap(lambda s, zz, ww: rollout_with_noise(cfg, prm, t, s, zz, ww))(s0, z, w)


def make_params(spec: RunSpec, scale: float, dtype=None) -> SimParams:
    """SimParams of a run for a map of this scale (prefer :meth:`RunSpec.kernel_params`): floats of
    ``dtype`` (default: JAX's default float) and the tolerance and wall back-off of that float width
    (:func:`precompute.tolerances.kernel_tolerance`, :func:`~precompute.tolerances.wall_backoff`)."""
    dt_ = jnp.zeros((), dtype).dtype if dtype is not None else jnp.zeros(()).dtype
    f = lambda x: jnp.asarray(x, dt_)  # noqa: E731
    wp = np.zeros((1, 2)) if not spec.waypoints else np.asarray(spec.waypoints, dtype=np.float64).reshape(-1, 2)
    for name in ("vp", "ve", "dt"):
        v = getattr(spec, name)
        if not (np.isfinite(v) and v > 0):
            raise PeJaxError(f"{name} must be a positive number, got {v}")
    x64 = dt_ == jnp.float64
    return SimParams(vp=f(spec.vp), ve=f(spec.ve), dt=f(spec.dt), turn_sigma=f(spec.turn_sigma),
                     tol=f(kernel_tolerance(scale, x64=x64)), backoff=f(wall_backoff(scale, x64=x64)), waypoints=f(wp))


def config_for(t: MapTensors, spec: RunSpec, prm: SimParams | None = None) -> SimConfig:
    """The SimConfig of a run (prefer :meth:`RunSpec.kernel_config`), its threat slots sized to the
    map. In ``field`` mode (needs ``t.has_field``) moves test only local edges when every move fits
    in the field's margin (which needs ``prm``)."""
    if spec.geodesic == "field" and not np.asarray(t.field_values).shape[0]:
        raise PeJaxError("the field geodesic mode needs the distance field: pe_jax.fields.with_field(tensors, tol)")
    local, window = False, 1
    if prm is not None:
        longest = float(max(prm.vp, prm.ve) * prm.dt)
        local = spec.geodesic == "field" and longest <= float(np.asarray(t.field_frame)[3])
        if spec.geodesic == "field":
            window = max(1, int(np.ceil(longest / float(np.asarray(t.field_frame)[2]))))
    if spec.guard == "eq31" and spec.geodesic == "field" and not np.asarray(t.guard_values).shape[0]:
        raise PeJaxError("the guard in the field mode needs the guard's field: pe_jax.fields.guard_field(tensors, tol)")
    return SimConfig(steps=spec.steps, n_headings=spec.n_headings, evader=spec.evader, pursuer=spec.pursuer,
                     max_threats=int(t.max_threats), trace_stride=spec.trace_stride,
                     evader_headings=spec.evader_headings, geodesic=spec.geodesic, guard=spec.guard,
                     start_guard=spec.guard == "eq31" or spec.starts == "guarded", local_moves=local,
                     guard_window=window)
