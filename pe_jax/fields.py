"""The geodesic distance field: exact values at grid nodes, interpolated from the visible corners.

The kernel's exact geodesics (:mod:`pe_jax.geometry`) test visibility against every boundary edge,
for every reflex vertex and every Ω-segment, for every candidate: far too slow for thousands of
trajectories on office58. The field stores, at the nodes of a square grid of spacing h (MapTensors
``field_*``), the exact values of d(·, v), d(·, Ω(v, δ)), d(·, ρ(v, δ)) and the admissible rounding
directions, computed once by those exact functions. A query point x is answered from the corners of
its cell that lie in W and that x sees (a test against the cell's few edges only), with bilinear
weights renormalised over them.

Error bound: a geodesic distance f is 1-Lipschitz along any segment inside W, so |f(x) − f(c)| ≤
|x − c| for every corner c that x sees; the weighted mean over those corners is therefore within
max |x − c| ≤ √2·h of f(x) (:func:`error_bound`), plus float rounding at the nodes. The
admissible directions are those of the visible corner with the largest weight (the kernel classifies
x's own direction instead where x sees the vertex); they can differ from x's own near a ridge of the
shortest-path map. A point that sees none of its
cell's corners (possible only in a gap of W narrower than h) gets inf; ``tests/test_fields.py``
measures that this does not happen at random points of the bundled maps.
"""

from __future__ import annotations

import dataclasses
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from pe_jax import geometry as G
from pe_jax import tensors as PT
from precompute.maptensors import MapTensors

#: A visible corner keeps at least this weight, so a point on a cell side still uses its corners.
MIN_WEIGHT = 1e-3
ADM_CCW, ADM_CW = 1, 2


def error_bound(t: MapTensors) -> float:
    """The interpolation error bound √2·h (a length)."""
    return float(np.sqrt(2.0) * np.asarray(t.field_frame)[2])


def error_bound_of(t: MapTensors):
    """:func:`error_bound` inside jit (a traced scalar)."""
    return jnp.sqrt(2.0) * t.field_frame[2]


def _node_values(x, t: MapTensors, tol):
    """Exact values at one node x: (5R,) distances and (R,) admissibility bits."""
    R = t.reflex_xy.shape[0]
    direct = G.reflex_direct(x, t, tol)
    dist, q = G.geodesic_to_reflex(x, direct, t, tol)
    adm = G.rounding_directions(jnp.arange(R), q, t, tol)
    bits = adm[:, 0].astype(jnp.uint8) * ADM_CCW + adm[:, 1].astype(jnp.uint8) * ADM_CW
    v = jnp.repeat(jnp.arange(R), 2)
    d = jnp.tile(jnp.arange(2), R)
    omega = G.distance_to_omega(x, direct, v, d, t, tol)
    ray = G.distance_to_prevention_ray(x, direct, v, d, t, tol)
    return jnp.concatenate([dist, omega, ray]), bits


@jax.jit
def _values_chunk(xs, t: MapTensors, tol):
    return jax.vmap(lambda x: _node_values(x, t, tol))(xs)


def field_nodes(t: MapTensors):
    """The field's nodes in W: their points (K, 2) and their rows (K,) in the flattened (GX·GY) grid."""
    x0, y0, h = (float(v) for v in np.asarray(t.field_frame)[:3])
    gx, gy = t.field_node_inside.shape
    X, Y = np.meshgrid(x0 + h * np.arange(gx), y0 + h * np.arange(gy), indexing="ij")
    rows = np.flatnonzero(np.asarray(t.field_node_inside).ravel())
    return np.stack([X.ravel(), Y.ravel()], axis=1)[rows], rows


def _by_chunks(chunk_fn, t: MapTensors, tol: float, chunk: int, on_progress):
    """``chunk_fn(xs, device tensors, tol)`` over the field's nodes in chunks of ``chunk`` (the last one
    padded: one compiled shape), calling ``on_progress(done, total)`` after each. → yields (rows of
    the chunk's nodes, its outputs as NumPy, cut to those nodes)"""
    dev = PT.to_device(t)
    pts, rows = field_nodes(t)
    tol_ = jnp.asarray(tol, dev.edges.dtype)
    for start in range(0, len(pts), chunk):
        block = pts[start : start + chunk]
        xs = jnp.asarray(np.concatenate([block, np.repeat(block[-1:], chunk - len(block), axis=0)]), dev.edges.dtype)
        out = jax.tree_util.tree_map(lambda a: np.asarray(a)[: len(block)], chunk_fn(xs, dev, tol_))
        yield rows[start : start + len(block)], out
        if on_progress is not None:
            on_progress(min(start + chunk, len(pts)), len(pts))


def _field_dtype():
    """float64 if JAX has x64 enabled, else float32 (the fields' values)."""
    return np.float64 if jnp.zeros(()).dtype == jnp.float64 else np.float32


def with_field(t: MapTensors, tol: float, chunk: int = 2048, on_progress=None) -> MapTensors:
    """``t`` (NumPy arrays, as precompute/ made it) with ``field_values`` and ``field_admissible``
    filled in by the exact kernel functions, in float64 if JAX has x64 enabled, else float32.
    ``on_progress(done, total)`` is called after each chunk of nodes."""
    if t.has_field:
        return t
    gx, gy = t.field_node_inside.shape
    R = t.num_reflex
    values = np.full((gx * gy, 5 * R), np.inf, dtype=_field_dtype())
    bits = np.zeros((gx * gy, R), dtype=np.uint8)
    for rows, (v, b) in _by_chunks(_values_chunk, t, tol, chunk, on_progress):
        values[rows], bits[rows] = v, b
    return t._replace(field_values=values.reshape(gx, gy, 5 * R), field_admissible=bits.reshape(gx, gy, R))


def _guard_node_values(x, t: MapTensors, tol):
    """Exact d(x, R) and d(x, Prev(R)) for every region R at one node. → (2N,)"""
    ids, ok = G.regions_of(x, t, tol)
    seen = G.seen_rows(G.mvg_words_of(ids, ok, t), t.num_regions)
    d, _, _ = G.distances_to_regions(x, G.reflex_direct(x, t, tol), seen, t, tol)
    return jnp.concatenate([d, G.prevention_distances(d, t)])


@jax.jit
def _guard_chunk(xs, t: MapTensors, tol):
    return jax.vmap(lambda x: _guard_node_values(x, t, tol))(xs)


def guard_field(t: MapTensors, tol: float, chunk: int = 1024, on_progress=None) -> np.ndarray:
    """The eq. 3.1 guard's field columns (GX, GY, 2N) at ``t``'s field nodes: exact d(·, R) at [0, N)
    and d(·, Prev(R)) at N + R (docs/step.md "The eq. 3.1 guard"), inf at nodes outside W; float64
    with x64, else float32. They do not depend on the speeds: one per map and float width."""
    gx, gy = t.field_node_inside.shape
    N = t.num_regions
    values = np.full((gx * gy, 2 * N), np.inf, dtype=_field_dtype())
    for rows, v in _by_chunks(_guard_chunk, t, tol, chunk, on_progress):
        values[rows] = v
    return values.reshape(gx, gy, 2 * N)


# ----------------------------------------------------------------------------------------------
# queries (inside the kernel)


@partial(jax.tree_util.register_dataclass, data_fields=["i", "j", "w"], meta_fields=[])
@dataclasses.dataclass(frozen=True)
class Corners:
    """The corners of a point's cell that it sees: node indices i, j (4,) and weights w (4,), zero
    for corners outside W or hidden (unnormalised)."""

    i: jax.Array
    j: jax.Array
    w: jax.Array


def corners(x, t: MapTensors, tol) -> Corners:
    """The visible corners of x's cell with their bilinear weights."""
    x0, y0, h = t.field_frame[0], t.field_frame[1], t.field_frame[2]
    i, j = G.field_cell(x, t)
    ax = jnp.clip((x[0] - x0) / h - i, 0.0, 1.0)
    ay = jnp.clip((x[1] - y0) / h - j, 0.0, 1.0)
    ci = i + jnp.array([0, 1, 0, 1])
    cj = j + jnp.array([0, 0, 1, 1])
    w = jnp.stack([(1 - ax) * (1 - ay), ax * (1 - ay), (1 - ax) * ay, ax * ay])
    nodes = jnp.stack([x0 + h * ci, y0 + h * cj], axis=-1)
    edges, wedges, valid = G.local_edges(x, t)
    seen = jax.vmap(lambda c: G.segment_clear_among(x, c, edges, wedges, valid, tol))(nodes)
    seen = seen & t.field_node_inside[ci, cj]
    return Corners(i=ci, j=cj, w=jnp.where(seen, w + MIN_WEIGHT, 0.0))


def interpolate(c: Corners, cols, t: MapTensors, values=None):
    """Field values at columns ``cols`` (T,) for the point of ``c`` (from ``values``, default
    ``t.field_values``; or ``t.guard_values``); inf if it sees no corner. → (T,)"""
    values = t.field_values if values is None else values
    vals = values[c.i[:, None], c.j[:, None], cols[None, :]]  # (4, T)
    total = c.w.sum()
    num = jnp.where(c.w[:, None] > 0, c.w[:, None] * vals, 0.0).sum(0)
    return jnp.where(total > 0, num / jnp.where(total > 0, total, 1.0), jnp.inf)


def admissible(c: Corners, v_idx, t: MapTensors):
    """Admissible rounding directions at reflex vertices v_idx (T,) from the heaviest visible
    corner. → (T, 2) bool [ccw, cw]; both when no corner is visible."""
    k = jnp.argmax(c.w)
    bits = t.field_admissible[c.i[k], c.j[k], v_idx]
    none = c.w[k] <= 0
    return jnp.stack([((bits & ADM_CCW) > 0) | none, ((bits & ADM_CW) > 0) | none], axis=-1)


def omega_columns(v_idx, d_idx, R: int):
    return R + 2 * v_idx + d_idx


def ray_columns(v_idx, d_idx, R: int):
    return 3 * R + 2 * v_idx + d_idx
