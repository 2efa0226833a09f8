"""The batched simulation kernel (DESIGN §5–§6, docs/step.md): one pure step for one trajectory,
``lax.scan`` over time, ``vmap`` over trajectories, ``jit`` at the boundary.

Static configuration (:class:`SimConfig`: counts, policy names, sizes) is a frozen, hashable
dataclass; every number (:class:`SimParams`: speeds, Δt, turn scale, tolerance) and the map
(:class:`~precompute.tensors.MapTensors`) are pytrees passed as arguments, so a new speed or map
does not retrace. Shapes: B trajectories, R reflex vertices, K+1 pursuer candidates, T threat slots.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial

import jax
import jax.numpy as jnp

from pe_jax import geometry as G
from precompute.errors import PeJaxError
from precompute.tensors import MapTensors

from pe_jax.kernel_names import EVADERS, PURSUERS  # noqa: E402
#: Blocked movers stop this many tolerances short of the wall (so they stay strictly inside W).
WALL_MARGIN = 1000.0


@dataclass(frozen=True)
class SimConfig:
    """Static configuration: changing it recompiles."""

    steps: int
    n_headings: int = 32
    evader: str = "random_walk"
    pursuer: str = "s_set"
    max_threats: int = 1  # threat slots; take MapTensors.max_threats
    trace_stride: int = 0  # 0: no traces; k: record E, P every k steps

    def __post_init__(self):
        if self.evader not in EVADERS:
            raise PeJaxError(f"unknown evader policy '{self.evader}' (known: {', '.join(EVADERS)})")
        if self.pursuer not in PURSUERS:
            raise PeJaxError(f"unknown pursuer policy '{self.pursuer}' (known: {', '.join(PURSUERS)})")
        if self.steps < 1 or self.n_headings < 1 or self.max_threats < 1 or self.trace_stride < 0:
            raise PeJaxError(f"invalid simulation configuration: {self}")


@partial(jax.tree_util.register_dataclass, data_fields=["vp", "ve", "dt", "turn_sigma", "tol"], meta_fields=[])
@dataclass(frozen=True)
class SimParams:
    """Numeric parameters (a pytree; vmap over it to sweep speeds)."""

    vp: jax.Array  # () pursuer speed
    ve: jax.Array  # () evader speed
    dt: jax.Array  # () time step
    turn_sigma: jax.Array  # () random-walk heading noise per step, radians
    tol: jax.Array  # () geometric tolerance, a length


_STATE_FIELDS = ["E", "P", "heading", "escaped", "escape_step", "los_lost_step", "first_s_empty_step",
                 "s_empty_steps", "min_slack"]


@partial(jax.tree_util.register_dataclass, data_fields=_STATE_FIELDS, meta_fields=[])
@dataclass(frozen=True)
class TrajState:
    """One trajectory's state and running results (batched: every field gets a leading B axis)."""

    E: jax.Array  # (2,) evader
    P: jax.Array  # (2,) pursuer
    heading: jax.Array  # () random-walk heading
    escaped: jax.Array  # () bool
    escape_step: jax.Array  # () int32, −1 if none
    los_lost_step: jax.Array  # () int32, −1 if none
    first_s_empty_step: jax.Array  # () int32, −1 if none
    s_empty_steps: jax.Array  # () int32
    min_slack: jax.Array  # () float, +inf if never constrained


def initial_state(E0, P0, heading0) -> TrajState:
    """Start states from (B, 2), (B, 2), (B,) arrays (or unbatched (2,), (2,), ())."""
    E0, P0, heading0 = jnp.asarray(E0), jnp.asarray(P0), jnp.asarray(heading0)
    shape = heading0.shape
    minus1 = jnp.full(shape, -1, dtype=jnp.int32)
    return TrajState(E=E0, P=P0, heading=heading0, escaped=jnp.zeros(shape, bool), escape_step=minus1,
                     los_lost_step=minus1, first_s_empty_step=minus1,
                     s_empty_steps=jnp.zeros(shape, jnp.int32), min_slack=jnp.full(shape, jnp.inf, heading0.dtype))


# ----------------------------------------------------------------------------------------------
# moves and policies


def move(p, u, length, t: MapTensors, tol):
    """Move from p along unit u by ``length``, stopping short of a wall. → (new point, blocked)."""
    free = G.free_length(p, u, length, t, tol)
    blocked = free < length
    step = jnp.where(blocked, jnp.maximum(free - WALL_MARGIN * tol, 0.0), length)
    return p + step * u, blocked


def evader_move(cfg: SimConfig, prm: SimParams, t: MapTensors, s: TrajState, z):
    """E_{t+1} and the new heading. ``z`` is this step's standard normal."""
    if cfg.evader == "static":
        return s.E, s.heading
    heading = s.heading + prm.turn_sigma * z
    u = jnp.stack([jnp.cos(heading), jnp.sin(heading)])
    E_new, blocked = move(s.E, u, prm.ve * prm.dt, t, prm.tol)
    return E_new, jnp.where(blocked, heading + jnp.pi, heading)


def candidates(cfg: SimConfig, prm: SimParams, t: MapTensors, P):
    """P itself and the move along each of K evenly spaced headings. → (K+1, 2)"""
    phi = 2 * jnp.pi * jnp.arange(cfg.n_headings, dtype=P.dtype) / cfg.n_headings
    u = jnp.stack([jnp.cos(phi), jnp.sin(phi)], axis=-1)
    moved, _ = jax.vmap(lambda d: move(P, d, prm.vp * prm.dt, t, prm.tol))(u)
    return jnp.concatenate([P[None], moved], axis=0)


def active_threats(cfg: SimConfig, t: MapTensors, P, dE, qE, tol):
    """The pursuer region's threats (v, δ) whose δ is admissible from the evader, gathered into T
    slots: vertex (T,), direction (T,), valid (T,)."""
    ids, ok = G.regions_of(P, t, tol)
    thr = (t.threats[jnp.maximum(ids, 0)] & ok[:, None, None]).any(axis=0)  # (R, 2)
    R = t.reflex_xy.shape[0]
    adm = G.rounding_directions(jnp.arange(R), qE, t, tol)  # (R, 2)
    active = (thr & adm).reshape(-1)
    (idx,) = jnp.nonzero(active, size=cfg.max_threats, fill_value=0)
    valid = jnp.arange(cfg.max_threats) < active.sum()
    return idx // 2, idx % 2, valid


def s_set_choice(cfg: SimConfig, prm: SimParams, t: MapTensors, E_new, P, cands):
    """DESIGN §5's S-set pursuer: index of the chosen candidate, S-empty flag, its min slack."""
    tol = prm.tol
    directE = G.reflex_direct(E_new, t, tol)
    dE, qE = G.geodesic_to_reflex(E_new, directE, t, tol)
    v_idx, d_idx, valid = active_threats(cfg, t, P, dE, qE, tol)
    bound = dE[v_idx] * prm.vp / prm.ve  # (T,)
    ids_E, ok_E = G.regions_of(E_new, t, tol)

    def judge(c):
        ids_c, ok_c = G.regions_of(c, t, tol)
        region_ok = G.mvg_adjacent(ids_c, ok_c, ids_E, ok_E, t)
        d_omega = G.distance_to_omega(c, G.reflex_direct(c, t, tol), v_idx, d_idx, t, tol)
        slack = jnp.where(valid, bound - d_omega, jnp.inf)
        return region_ok, slack.min()

    region_ok, min_slack = jax.vmap(judge)(cands)  # (K+1,), (K+1,)
    in_s = region_ok & (min_slack >= -tol)
    any_s = in_s.any()
    score = jnp.where(any_s, jnp.where(in_s, min_slack, -jnp.inf), min_slack)
    k = jnp.argmax(score)  # first maximum: the lowest index on ties
    return k, ~any_s, min_slack[k]


def follow_target(t: MapTensors, P, E_new, tol):
    """First point of the geodesic P → E: E if visible, else the best visible reflex vertex."""
    directP = G.reflex_direct(P, t, tol)
    # a reflex vertex the pursuer stands on is not the next point of its path
    directP = jnp.where(jnp.sqrt(((t.reflex_xy - P) ** 2).sum(-1)) <= tol, jnp.inf, directP)
    directE = G.reflex_direct(E_new, t, tol)
    dE, _ = G.geodesic_to_reflex(E_new, directE, t, tol)
    u = jnp.argmin(directP + dE)
    visible = G.segment_clear(P, E_new, t, tol)
    return jnp.where(visible, E_new, t.reflex_xy[u])


def pursuer_move(cfg: SimConfig, prm: SimParams, t: MapTensors, s: TrajState, E_new):
    """P_{t+1}, S-empty flag, the chosen candidate's min slack."""
    inf = jnp.asarray(jnp.inf, s.P.dtype)
    if cfg.pursuer == "static":
        return s.P, jnp.asarray(False), inf
    if cfg.pursuer == "follow":
        target = follow_target(t, s.P, E_new, prm.tol)
        gap = target - s.P
        dist = jnp.sqrt((gap * gap).sum())
        step = jnp.minimum(prm.vp * prm.dt, dist)
        return s.P + jnp.where(dist > 0, step / jnp.maximum(dist, jnp.finfo(dist.dtype).tiny), 0.0) * gap, jnp.asarray(False), inf
    cands = candidates(cfg, prm, t, s.P)
    if cfg.pursuer == "s_set":
        k, empty, slack = s_set_choice(cfg, prm, t, E_new, s.P, cands)
        return cands[k], empty, slack
    # classic: towards the prevention ray of the admissible threat the evader reaches first
    tol = prm.tol
    dE, qE = G.geodesic_to_reflex(E_new, G.reflex_direct(E_new, t, tol), t, tol)
    v_idx, d_idx, valid = active_threats(cfg, t, s.P, dE, qE, tol)
    j = jnp.argmin(jnp.where(valid, dE[v_idx], jnp.inf))
    dist = jax.vmap(lambda c: G.distance_to_prevention_ray(c, G.reflex_direct(c, t, tol), v_idx[j][None],
                                                            d_idx[j][None], t, tol)[0])(cands)
    k = jnp.where(valid.any(), jnp.argmin(dist), 0)
    return cands[k], jnp.asarray(False), inf


# ----------------------------------------------------------------------------------------------
# the step and the rollout


def step(cfg: SimConfig, prm: SimParams, t: MapTensors, s: TrajState, z, n):
    """One step t → t+1 (``n`` = t+1, the step number) of one trajectory. → new TrajState."""
    E_new, heading = evader_move(cfg, prm, t, s, z)
    P_new, s_empty, slack = pursuer_move(cfg, prm, t, s, E_new)
    ids_E, ok_E = G.regions_of(E_new, t, prm.tol)
    ids_P, ok_P = G.regions_of(P_new, t, prm.tol)
    surveilled = G.mvg_adjacent(ids_P, ok_P, ids_E, ok_E, t)
    los = G.segment_clear(E_new, P_new, t, prm.tol)
    live = ~s.escaped  # escape is absorbing: nothing moves or counts afterwards
    escaped_now = live & ~surveilled
    keep = lambda new, old: jnp.where(live, new, old)  # noqa: E731
    return TrajState(
        E=keep(E_new, s.E),
        P=keep(P_new, s.P),
        heading=keep(heading, s.heading),
        escaped=s.escaped | escaped_now,
        escape_step=jnp.where(escaped_now, n, s.escape_step),
        los_lost_step=jnp.where(live & ~los & (s.los_lost_step < 0), n, s.los_lost_step),
        first_s_empty_step=jnp.where(live & s_empty & (s.first_s_empty_step < 0), n, s.first_s_empty_step),
        s_empty_steps=s.s_empty_steps + (live & s_empty).astype(jnp.int32),
        min_slack=jnp.where(live, jnp.minimum(s.min_slack, slack), s.min_slack),
    )


def rollout(cfg: SimConfig, prm: SimParams, t: MapTensors, s0: TrajState, key):
    """``cfg.steps`` steps of one trajectory with ``lax.scan``. → (final state, trace or None).

    The random-walk normals come from ``key`` (one per step); the trace (if ``cfg.trace_stride``)
    holds E and P after every ``trace_stride``-th step: (steps // stride, 2) each."""
    z = jax.random.normal(key, (cfg.steps,), dtype=s0.E.dtype)
    return rollout_with_noise(cfg, prm, t, s0, z)


def rollout_with_noise(cfg: SimConfig, prm: SimParams, t: MapTensors, s0: TrajState, z):
    """As :func:`rollout` with the per-step normals given: z (steps,)."""
    def body(s, xs):
        zn, n = xs
        s2 = step(cfg, prm, t, s, zn, n)
        return s2, ((s2.E, s2.P) if cfg.trace_stride else None)

    ns = jnp.arange(1, cfg.steps + 1, dtype=jnp.int32)
    final, trace = jax.lax.scan(body, s0, (z, ns))
    if cfg.trace_stride and trace is not None:
        trace = jax.tree_util.tree_map(lambda x: x[cfg.trace_stride - 1 :: cfg.trace_stride], trace)
    return final, trace


@partial(jax.jit, static_argnums=0)
def simulate_batch(cfg: SimConfig, prm: SimParams, t: MapTensors, s0: TrajState, keys):
    """vmap of :func:`rollout` over B trajectories: s0 fields (B, ...), keys (B, 2)."""
    return jax.vmap(lambda s, k: rollout(cfg, prm, t, s, k))(s0, keys)


@partial(jax.jit, static_argnums=0)
def simulate_batch_with_noise(cfg: SimConfig, prm: SimParams, t: MapTensors, s0: TrajState, z):
    """vmap of :func:`rollout_with_noise`: z (B, steps)."""
    return jax.vmap(lambda s, zz: rollout_with_noise(cfg, prm, t, s, zz))(s0, z)


def make_params(vp, ve, dt, turn_sigma, scale, dtype=None) -> SimParams:
    """SimParams with the tolerance chosen for the float width: 1e-9·scale in float64, 2e-5·scale in float32."""
    dt_ = jnp.zeros((), dtype).dtype if dtype is not None else jnp.zeros(()).dtype
    rel = 1e-9 if dt_ == jnp.float64 else 2e-5
    f = lambda x: jnp.asarray(x, dt_)  # noqa: E731
    return SimParams(vp=f(vp), ve=f(ve), dt=f(dt), turn_sigma=f(turn_sigma), tol=f(rel * scale))


def config_for(t: MapTensors, **kw) -> SimConfig:
    """A SimConfig whose threat slots fit the map."""
    import numpy as np

    return SimConfig(max_threats=int(np.asarray(t.max_threats)), **kw)
